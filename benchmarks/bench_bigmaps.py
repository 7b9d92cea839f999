"""Benchmark loading big maps in every format; prints a markdown table.

For each size (default 1e5 and 1e6 vertices) a grid map is generated once (``--dir``, reused
if present): ``W x H`` vertices 1 m apart, an edge to the right and one down from each vertex,
every 50th connection a door (a switch, ``p_open`` 0.5, weight 9: 1 m plus the
door's 8 s), other weights = lengths.  It is written in
each format with the project's own writers: planner-svc JSON and YAML, CTP (``.graph``), a Nav2
route graph (``.geojson``, :func:`~planner_svc.model.export.to_geojson`) and an Open-RMF nav
graph (``.yaml``, :func:`~planner_svc.model.export.to_rmf`).

Each load runs in a fresh subprocess (``planner_svc.model.mapfile.load_map``, the ``validate``
command's path: file to :class:`UGraph`); the child reports its wall time and its peak RSS
(``VmHWM`` in ``/proc/self/status``: ``ru_maxrss`` would include the peak of the benchmark's own
process, which forked it, across the exec) and its RSS after the imports, before the load.
The table gives the median of ``--runs`` runs: wall seconds, CPU seconds of the load (the fair
figure on a shared machine), peak RSS, and bytes per vertex of the load itself (peak minus the
RSS before loading, over the vertex count).  ``--tree DIR`` loads each map also with the
``planner_svc`` package found in ``DIR`` (for example ``git archive main planner_svc | tar -x
-C DIR``), in the next row.  Each load is bounded: an address-space limit (``--cap-gb``, default
6 GiB) and a wall-clock timeout (``--timeout``, default 1800 s); a load over either is shown as
such in its row and the benchmark goes on with the next one.

Run with ``nice``: ``nice -n 10 .venv/bin/python benchmarks/bench_bigmaps.py [--sizes 100000,1000000]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

FORMATS = ("json", "yaml", "ctp", "nav2", "rmf")
_SUFFIX = {"json": ".json", "yaml": ".yaml", "ctp": ".graph", "nav2": ".geojson", "rmf": ".rmf.yaml"}
_FMT = {"json": "json", "yaml": "yaml", "ctp": "ctp", "nav2": "geojson", "rmf": "rmf"}

CHILD = r"""
import resource, sys, time
if int(sys.argv[3]):
    resource.setrlimit(resource.RLIMIT_AS, (int(sys.argv[3]),) * 2)
from planner_svc.model.mapfile import load_map
try:
    from planner_svc.model.limits import MapLimits
    kw = {"limits": MapLimits(max_map_vertices=10_000_000, max_map_connections=40_000_000)}
except ImportError:  # a tree from before issue 15 (--tree), for a before/after comparison
    kw = {}
def rss_now():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()
before = rss_now()
t, c = time.perf_counter(), time.process_time()
g = load_map(sys.argv[1], fmt=sys.argv[2], **kw)
dt, cpu = time.perf_counter() - t, time.process_time() - c
with open("/proc/self/status") as f:  # VmHWM: this process's own peak (ru_maxrss keeps the
    peak = next(int(l.split()[1]) * 1024 for l in f if l.startswith("VmHWM:"))  # parent's across exec)
print(dt, cpu, peak, before, g.n_vertices)
"""


def grid(n: int) -> dict[str, Any]:
    """A planner-svc map document: a grid of about ``n`` vertices (module doc)."""
    w = int(math.sqrt(n))
    h = n // w
    vertices = [{"id": f"v{i}", "x": float(i % w), "y": float(i // w)} for i in range(w * h)]
    edges: list[dict[str, Any]] = []
    switches: list[dict[str, Any]] = []
    k = 0
    for i in range(w * h):
        x, y = i % w, i // w
        for j, ok in ((i + 1, x + 1 < w), (i + w, y + 1 < h)):
            if not ok:
                continue
            k += 1
            if k % 50 == 0:
                switches.append({"id": f"d{k}", "from": f"v{i}", "to": f"v{j}", "weight": 9.0, "p_open": 0.5})
            else:
                edges.append({"from": f"v{i}", "to": f"v{j}", "weight": 1.0})
    return {"name": f"grid{w}x{h}", "vertices": vertices, "edges": edges, "switches": switches}


def ctp_text(doc: dict[str, Any]) -> str:
    num = {v["id"]: i + 1 for i, v in enumerate(doc["vertices"])}
    lines = [f"p {len(num)} {len(doc['edges']) + len(doc['switches'])}"]
    lines += [f"e {num[e['from']]} {num[e['to']]} 1 {e['weight']}" for e in doc["edges"]]
    lines += [f"e {num[s['from']]} {num[s['to']]} {s['p_open']} {s['weight']}" for s in doc["switches"]]
    return "\n".join(lines) + "\n"


def write_maps(n: int, folder: Path, formats: Sequence[str] = FORMATS) -> dict[str, Path]:
    """The map files of about ``n`` vertices in ``folder``: those of ``formats`` that are
    missing are written (each to a temporary name, then renamed: a run stopped while writing
    leaves no truncated map for the next run to load)."""
    from planner_svc.model.export import to_geojson, to_rmf
    from planner_svc.model.mapcheck import validate

    out = {f: folder / f"grid{n}{_SUFFIX[f]}" for f in FORMATS}
    missing = [f for f in formats if not out[f].exists()]
    if not missing:
        return out
    doc = grid(n)
    dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
    for f in missing:
        if f == "json":
            text = json.dumps(doc)
        elif f == "yaml":
            text = yaml.dump(doc, Dumper=dumper, default_flow_style=None, sort_keys=False)
        elif f == "ctp":
            text = ctp_text(doc)
        elif f == "nav2":
            text = json.dumps(to_geojson(validate(doc), nav2=True))
        else:
            text = yaml.dump(to_rmf(validate(doc)), Dumper=dumper, default_flow_style=None, sort_keys=False)
        part = out[f].with_name(out[f].name + ".part")
        part.write_text(text)
        part.replace(out[f])
        del text
    return out


ROOT = Path(__file__).resolve().parents[1]


def measure(
    path: Path, fmt: str, tree: Path | None = None, cap: int = 0, timeout: float | None = None
) -> tuple[float, float, int, int, int]:
    """Load ``path`` in a fresh process with the ``planner_svc`` of ``tree`` (default: this
    checkout's), under an address-space limit of ``cap`` bytes (0: none), killed after
    ``timeout`` wall seconds (:class:`subprocess.TimeoutExpired`; ``None``: none).  The child runs in
    the tree's folder: ``python -c`` puts the working directory first on ``sys.path``, so a
    child started here would import this checkout whatever ``PYTHONPATH`` says."""
    where = ROOT if tree is None else tree.resolve()
    env = {**os.environ, "PYTHONPATH": str(where)}
    r = subprocess.run(
        [sys.executable, "-c", CHILD, str(path.resolve()), _FMT[fmt], str(cap)],
        capture_output=True,
        text=True,
        check=False,
        env=env,
        cwd=where,
        timeout=timeout,
    )
    if r.returncode != 0 and cap and "MemoryError" in r.stderr:
        raise MemoryError(f"loading {path} needs more than --cap-gb")
    if r.returncode != 0:
        raise SystemExit(f"loading {path} failed:\n{r.stderr[-3000:]}")
    dt, cpu, peak, before, nv = r.stdout.split()
    return float(dt), float(cpu), int(peak), int(before), int(nv)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="100000,1000000", help="vertex counts, comma-separated")
    ap.add_argument("--runs", type=int, default=3, help="loads per map (the median is shown)")
    ap.add_argument("--formats", default=",".join(FORMATS))
    ap.add_argument(
        "--dir", type=Path, help="where the generated maps are kept (default: a temporary folder)"
    )
    ap.add_argument(
        "--tree",
        type=Path,
        help="also load with the planner_svc of this source tree (an older commit), side by side",
    )
    ap.add_argument(
        "--cap-gb",
        type=float,
        default=6.0,
        help="address-space limit of each load (GiB; 0: none): a load over it is shown as such",
    )
    ap.add_argument(
        "--timeout",
        type=float,
        default=1800.0,
        help="wall seconds a load may take (0: no limit): a load over it is killed and shown as such",
    )
    args = ap.parse_args()
    cap = int(args.cap_gb * 2**30)
    timeout = args.timeout or None
    folder = args.dir or Path(tempfile.mkdtemp(prefix="bigmaps-"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"maps in {folder}; median of {args.runs} loads, each in a fresh process\n")
    trees: list[Path | None] = [None] + ([args.tree] if args.tree else [])
    print("| code | format | vertices | file MB | load s | CPU s | peak RSS MB | RSS before MB | B/vertex |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for n in (int(s) for s in args.sizes.split(",")):
        paths = write_maps(n, folder, args.formats.split(","))
        for fmt in args.formats.split(","):
            for tree in trees:
                code = "this" if tree is None else tree.name
                try:
                    runs = [measure(paths[fmt], fmt, tree, cap, timeout) for _ in range(args.runs)]
                except (MemoryError, subprocess.TimeoutExpired) as exc:
                    memory = isinstance(exc, MemoryError)
                    over = f"over the {args.cap_gb:g} GiB cap" if memory else f"over the {timeout:g} s"
                    print(f"| {code} | {fmt} | {n:,} | | {over} | | | | |", flush=True)
                    continue
                dt = statistics.median(r[0] for r in runs)
                cpu = statistics.median(r[1] for r in runs)
                peak = statistics.median(r[2] for r in runs)
                before = statistics.median(r[3] for r in runs)
                nv = runs[0][4]
                size = paths[fmt].stat().st_size
                print(
                    f"| {code} | {fmt} | {nv:,} | {size / 1e6:.1f} | {dt:.2f} | {cpu:.2f} |"
                    f" {peak / 2**20:,.0f} | {before / 2**20:,.0f} | {(peak - before) / nv:,.0f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
