"""Start-up cost of the command line: CPU time of fresh processes, beside ``python -c pass``.

Each row runs its command ``--repeat`` times (default 10) in a fresh process and reports the
median CPU time (user + system, from the child's rusage) and wall time; the rows alternate
(round robin), so that load on a shared machine hits every row alike.  The kernels are
compiled into the user cache first (``planner-svc warmup``), so "plan" rows measure a warm
start, as every run after the first one after an install.  Targets (issue 13): ``--help`` and
``--version`` under 0.15 s of CPU, a plan of a bundled example under 0.4 s.

``--baseline DIR`` also runs every row on another checkout's ``planner_svc`` (``DIR`` on
``PYTHONPATH``, e.g. ``git archive main | tar -x -C DIR``), interleaved with this one's, and
prints both side by side with their ratio (``planner_replay`` always comes from this install).

    python benchmarks/bench_startup.py [--repeat 10] [--baseline DIR]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "planner_svc" / "examples"
PY = sys.executable
# Every command runs in an empty folder: ``python -m`` puts the working directory first on
# sys.path, and a checkout there (this one, when run from its root) would shadow --baseline.
CWD = tempfile.mkdtemp(prefix="bench-startup-")

ROWS: list[tuple[str, list[str], float | None]] = [
    ("python -c pass", [PY, "-c", "pass"], None),
    ("python -c 'import numba'", [PY, "-c", "import numba"], None),
    ("planner-svc --version", [PY, "-m", "planner_svc", "--version"], 0.15),
    ("planner-svc --help", [PY, "-m", "planner_svc", "--help"], 0.15),
    ("planner-replay --help", [PY, "-m", "planner_replay", "--help"], 0.15),
    ("planner-svc plan --help", [PY, "-m", "planner_svc", "plan", "--help"], None),
    (
        "plan figure2.json (4 vertices)",
        [PY, "-m", "planner_svc", "plan", str(EX / "figure2.json"), "--from", "A", "--to", "B"],
        0.4,
    ),
    (
        "plan office.json (8 vertices)",
        [PY, "-m", "planner_svc", "plan", str(EX / "office.json"), "--from", "lobby", "--to", "lab"],
        0.4,
    ),
    ("plan test00_5.graph (5 vertices)", [PY, "-m", "planner_svc", "plan", str(EX / "test00_5.graph")], 0.4),
    (
        "plan test00_8.graph (8 vertices, 3729 expansions)",
        [PY, "-m", "planner_svc", "plan", str(EX / "test00_8.graph")],
        None,
    ),
    (
        "plan figure2.json --planner optimistic",
        [
            PY,
            "-m",
            "planner_svc",
            "plan",
            str(EX / "figure2.json"),
            "--from",
            "A",
            "--to",
            "B",
            "--planner",
            "optimistic",
        ],
        0.4,
    ),
]


def measure(cmd: list[str], env: dict[str, str] | None = None) -> tuple[float, float]:
    """(CPU seconds of the child, wall seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, cwd=CWD)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}\n{err}")
    return ru.ru_utime + ru.ru_stime, wall


def _env_with(baseline: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(baseline), *filter(None, [env.get("PYTHONPATH")])])
    return env


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=10, help="fresh processes per row (default 10)")
    ap.add_argument(
        "--baseline",
        type=Path,
        metavar="DIR",
        help="another checkout to measure side by side (default: none)",
    )
    args = ap.parse_args()
    variants: list[tuple[str, dict[str, str] | None]] = [("now", None)]
    if args.baseline is not None:
        if not (args.baseline / "planner_svc" / "__init__.py").is_file():
            raise SystemExit(f"error [bad_argument]: {args.baseline} has no planner_svc/ package")
        variants.insert(0, ("before", _env_with(args.baseline.resolve())))
    for _, env in variants:
        subprocess.run([PY, "-m", "planner_svc", "warmup"], check=True, capture_output=True, env=env, cwd=CWD)
    cpu: dict[tuple[str, str], list[float]] = {}
    wall: dict[tuple[str, str], list[float]] = {}
    for _ in range(args.repeat):
        for name, cmd, _ in ROWS:
            for tag, env in variants:
                c, w = measure(cmd, env)
                cpu.setdefault((tag, name), []).append(c)
                wall.setdefault((tag, name), []).append(w)
    med = {k: statistics.median(v) for k, v in cpu.items()}
    wmed = {k: statistics.median(v) for k, v in wall.items()}
    base = med[("now", "python -c pass")]
    bytecode = "off" if os.environ.get("PYTHONDONTWRITEBYTECODE") else "on"
    print(
        f"CPU time per fresh process, median of {args.repeat} (round robin); python {sys.version.split()[0]};"
        f" bytecode cache writing {bytecode}; load average {os.getloadavg()[0]:.1f} at the end"
    )
    print()
    if args.baseline is None:
        print("| command | CPU s | wall s | CPU - python -c pass | target CPU | |")
        print("|---|---:|---:|---:|---:|---|")
    else:
        print(
            "| command | CPU s before | CPU s now | before / now | wall s now"
            " | CPU - python -c pass | target CPU | |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|---|")
    for name, _, target in ROWS:
        c = med[("now", name)]
        w = wmed[("now", name)]
        verdict = "" if target is None else ("ok" if c < target else "OVER")
        tgt = "" if target is None else f"< {target:.2f}"
        if args.baseline is None:
            print(f"| {name} | {c:.3f} | {w:.3f} | {c - base:+.3f} | {tgt} | {verdict} |")
        else:
            b = med[("before", name)]
            print(
                f"| {name} | {b:.3f} | {c:.3f} | {b / c:.1f}x | {w:.3f} | {c - base:+.3f}"
                f" | {tgt} | {verdict} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
