"""Start-up cost of the command line: CPU time of fresh processes, beside ``python -c pass``.

Each row runs its command ``--repeat`` times (default 10) in a fresh process and reports the
median CPU time (user + system, from the child's rusage) and wall time; the rows alternate
(round robin), so that load on a shared machine hits every row alike.  The kernels are
compiled into the user cache first (``planner-svc warmup``), so "plan" rows measure a warm
start, as every run after the first one after an install.  Targets (issue 13): ``--help`` and
``--version`` under 0.15 s of CPU, a plan of a bundled example under 0.4 s.

    python benchmarks/bench_startup.py [--repeat 10]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EX = ROOT / "planner_svc" / "examples"
PY = sys.executable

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
    ("plan test00_5.graph (5 vertices)", [PY, "-m", "planner_svc", "plan", str(EX / "test00_5.graph")], 0.4),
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


def measure(cmd: list[str]) -> tuple[float, float]:
    """(CPU seconds of the child, wall seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, ru = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode() if proc.stderr else ""
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: exit {proc.returncode}\n{err}")
    return ru.ru_utime + ru.ru_stime, wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=10, help="fresh processes per row (default 10)")
    args = ap.parse_args()
    subprocess.run([PY, "-m", "planner_svc", "warmup"], check=True, capture_output=True)
    cpu: dict[str, list[float]] = {name: [] for name, _, _ in ROWS}
    wall: dict[str, list[float]] = {name: [] for name, _, _ in ROWS}
    for _ in range(args.repeat):
        for name, cmd, _ in ROWS:
            c, w = measure(cmd)
            cpu[name].append(c)
            wall[name].append(w)
    base = statistics.median(cpu["python -c pass"])
    print(
        f"CPU time per fresh process, median of {args.repeat} (round robin); python {sys.version.split()[0]}"
    )
    print()
    print("| command | CPU s | wall s | CPU - python -c pass | target CPU | |")
    print("|---|---:|---:|---:|---:|---|")
    for name, _, target in ROWS:
        c = statistics.median(cpu[name])
        w = statistics.median(wall[name])
        verdict = "" if target is None else ("ok" if c < target else "OVER")
        tgt = "" if target is None else f"< {target:.2f}"
        print(f"| {name} | {c:.3f} | {w:.3f} | {c - base:+.3f} | {tgt} | {verdict} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
