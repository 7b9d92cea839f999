"""Benchmark presets for ``planner-svc evaluate`` on the public CTP instances.

Usage::

    python benchmarks/evaluate_ctp.py small10 [--episodes N] [--seed S] [--out DIR]
    python benchmarks/evaluate_ctp.py aaai20  [...]
    python benchmarks/evaluate_ctp.py aaai50  [...]
    python benchmarks/evaluate_ctp.py aaai20 --print   # only print the command line
    python benchmarks/evaluate_ctp.py guard20 [...]    # also guard50: UCTO vs its base policy

``small10`` scores objective A on the ten 10-vertex instances (prior worlds) with the exact
optimum and each planner's ratio to it; ``aaai20`` / ``aaai50`` score objective C (solvable
worlds only, as in Bonet & Geffner's tables) on the AAAI-10 sets; ``guard20`` / ``guard50``
put UCTO at 250, 1000 and 4000 rollouts, with ``guard`` 0 and 2, beside the optimistic policy
it rolls out (issue 19 item 3).  Each writes a table to
stdout and ``DIR/NAME.json`` plus ``DIR/NAME.png`` (default ``out/``).  The instances are read
from ``$PLANNER_SVC_CTP_DIR`` (the variable the tests use) or ``../shared/benchmarks/ctp``
beside the repository.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path

from planner_svc.cli.evaluate import evaluate_main

ROOT = Path(__file__).resolve().parents[1]
CTP = Path(os.environ.get("PLANNER_SVC_CTP_DIR", ROOT.parent / "shared" / "benchmarks" / "ctp"))

# The planners' settings for objective C (planning in solvable worlds, as the CTP literature does).
C_PLANNERS = [
    "optimistic",
    "hop:condition=solvable",
    "oro:condition=solvable",
    "ucto:rollouts=2000,condition=solvable,backup=mean,widen=0,c_explore=2",
    "ucto:rollouts=8000,condition=solvable",
    "ucto:rollouts=8000,condition=solvable,rollout_bias=1",
    "auto:condition=solvable",  # issue 19 item 5: never worse than optimistic on any public set
]
PRESETS: dict[str, dict[str, object]] = {
    "small10": {
        "maps": [f"test0{i}_10.graph" for i in range(10)],
        "worlds": "prior",
        "episodes": 1000,
        "extra": ["--exact-budget", "20000000"],
        "planners": [
            "exact",
            "optimistic",
            "hop",
            "oro",
            "ucto:rollouts=2000,backup=mean,widen=0,c_explore=2",
            "ucto:rollouts=8000",
            "auto",
        ],
    },
    "aaai20": {
        "maps": [f"test0{i}_20_T.graph" for i in range(10)],
        "worlds": "solvable",
        "episodes": 300,
        "extra": [],
        "planners": C_PLANNERS,
    },
    "aaai50": {
        "maps": [f"test0{i}_50_T.graph" for i in range(10)],
        "worlds": "solvable",
        "episodes": 200,
        "extra": [],
        "planners": [*C_PLANNERS[:3], "ucto:rollouts=2000,condition=solvable", "auto:condition=solvable"],
    },
}
# Issue 19 item 3: UCTO against its rollout policy at small budgets, with and without the guard.
GUARD_PLANNERS = ["optimistic"] + [
    f"ucto:rollouts={r},condition=solvable,guard={g}" for r in (250, 1000, 4000) for g in (0, 2)
]
for _size in (20, 50):
    PRESETS[f"guard{_size}"] = {
        "maps": [f"test0{i}_{_size}_T.graph" for i in range(10)],
        "worlds": "solvable",
        "episodes": 100,
        "extra": [],
        "planners": GUARD_PLANNERS,
    }


def command(preset: str, episodes: int | None, seed: int, out: Path, planners: list[str] | None) -> list[str]:
    p = PRESETS[preset]
    argv = [str(CTP / m) for m in p["maps"]]  # type: ignore[attr-defined]
    argv += ["--worlds", str(p["worlds"]), "--episodes", str(episodes or p["episodes"]), "--seed", str(seed)]
    argv += list(p["extra"])  # type: ignore[call-overload]
    for spec in planners or p["planners"]:  # type: ignore[attr-defined]
        argv += ["--planner", spec]
    argv += ["--json", str(out / f"{preset}.json"), "--plot", str(out / f"{preset}.png")]
    return argv


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("preset", choices=sorted(PRESETS))
    ap.add_argument("--episodes", type=int)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--out", type=Path, default=ROOT / "out")
    ap.add_argument("--planner", action="append", help="override the preset's planners (repeatable)")
    ap.add_argument("--print", action="store_true", help="print the equivalent command and exit")
    args = ap.parse_args(argv)
    cmd = command(args.preset, args.episodes, args.seed, args.out, args.planner)
    print("planner-svc evaluate " + " ".join(shlex.quote(c) for c in cmd), file=sys.stderr)
    if args.print:
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    return evaluate_main(cmd)


if __name__ == "__main__":
    sys.exit(main())
