"""The memory and speed of one ``ucto`` decision's search tree under ``max_search_bytes`` (issue 15).

``memory``: a ``ucto`` plan and its first decision (the uncontrolled start's search, then the
search after observing at the start) with ``--budget`` rollouts and ``--bound`` bytes
(``max_search_bytes``; 0: none), in this process: the search's own peak of tree bytes
(``UCTPolicy.tree_bytes``) and the peak resident growth (``VmHWM`` after resetting it through
``/proc/self/clear_refs``, Linux), with the plan's estimate and the decision::

    prlimit --as=4294967296 python benchmarks/bench_uct_tree.py memory --budget 1000000

``ab``: this tree's ``uct_search`` and the one of ``--base`` (a ``git archive`` of an older
commit, unpacked; its ``planner_svc/planning/uct.py`` is loaded as a module beside this tree's
kernels, which must be the same), alternately in one process on the same sampled worlds:
CPU seconds per search and rollouts per CPU second (median of ``--runs``), and whether every
array the searches return is the base's::

    git archive main | tar -x -C /tmp/base
    python benchmarks/bench_uct_tree.py ab --base /tmp/base --budget 100000 --runs 7
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from planner_svc.model.ctp import parse_ctp
from planner_svc.model.knowledge import Config
from planner_svc.model.ugraph import UGraph
from planner_svc.planning import uct
from planner_svc.planning.base import Task, stop_array
from planner_svc.planning.registry import MAX_SEARCH_BYTES, planner_from_spec
from planner_svc.planning.rollout import rng_for

EXAMPLES_DIR = Path(__file__).resolve().parents[1] / "planner_svc" / "examples"


def _status(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no {field} in /proc/self/status")


def memory(g: UGraph, budget: int, bound: int, seed: int) -> dict[str, Any]:
    task = Task(g, 0, g.n_vertices - 1)
    inc = g.incident[0]
    cfg = Config(0, task.knowledge.known | inc, task.knowledge.on | inc)
    planner_from_spec("ucto:rollouts=100", seed=seed).plan(task, 100).policy.decide(cfg)  # compiled
    Path("/proc/self/clear_refs").write_text("5")  # reset the peak
    base = _status("VmRSS")
    c0 = time.process_time()
    plan = planner_from_spec("ucto", seed=seed, max_search_bytes=bound).plan(task, budget)
    c1 = time.process_time()
    decision = plan.policy.decide(cfg)
    return {
        "budget": budget,
        "max_search_bytes": bound,
        "tree_bytes": plan.policy.tree_bytes,  # type: ignore[attr-defined]
        "peak_growth_bytes": _status("VmHWM") - base,
        "plan_rollouts_per_cpu_s": round(budget / (c1 - c0)),
        "expected_cost": plan.expected_cost,
        "decision": repr(decision),
    }


def _load_base(base: Path) -> Any:
    spec = importlib.util.spec_from_file_location("base_uct", base / "planner_svc" / "planning" / "uct.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def ab(g: UGraph, budget: int, base: Path, runs: int, seed: int) -> dict[str, Any]:
    old = _load_base(base)
    task = Task(g, 0, g.n_vertices - 1)
    pol = uct.UCTPlanner(seed, budget).policy(task, budget)
    a = pol.arrays
    st = a.status(task.knowledge.known, task.knowledge.on)
    rng = rng_for("ucto-plan", seed, task.start, task.knowledge.known, task.knowledge.on)
    rows = a.sample_worlds(rng, st, budget, a.start, "none").rows
    reach = np.zeros(len(rows), dtype=np.bool_)
    uct.K.reachable_in_worlds(a.n, a.goal, a.start, a.fptr, a.fto, a.fsw, rows, reach)

    def args(w: Any, r: Any) -> tuple[Any, ...]:
        return (
            a.n, a.goal, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw, a.iptr, a.isw,
            a.start, st, w, pol.c_explore, pol.prune, pol.bellman, pol.widen, pol.fmul, pol.rmul,
            r, pol.penalty, pol.safe, stop_array(None),
        )  # fmt: skip

    searches = {
        "base": lambda w, r: old.uct_search(*args(w, r)),
        "unbounded": lambda w, r: uct.uct_search(*args(w, r), 0),
        "default bound": lambda w, r: uct.uct_search(*args(w, r), MAX_SEARCH_BYTES),
    }
    for f in searches.values():  # compiled
        f(rows[:100], reach[:100])
    seconds: dict[str, list[float]] = {k: [] for k in searches}
    outs: dict[str, Any] = {}
    for _ in range(runs):
        for k, f in searches.items():
            c0 = time.process_time()
            outs[k] = f(rows, reach)
            seconds[k].append(time.process_time() - c0)
    tried = outs["base"][7] > 0  # (an untried action's Q is never written)

    def same(x: Any, y: Any) -> bool:
        return all(
            np.array_equal(p[tried], q[tried]) if i in (8, 12) else np.array_equal(p, q)
            for i, (p, q) in enumerate(zip(x[:16], y[:16], strict=True))
        )

    return {
        "budget": budget,
        "runs": runs,
        "cpu_seconds": {k: [round(x, 3) for x in v] for k, v in seconds.items()},
        "median_rollouts_per_cpu_s": {k: round(budget / statistics.median(v)) for k, v in seconds.items()},
        "arrays_identical_to_base": {k: same(outs["base"], outs[k]) for k in searches if k != "base"},
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("mode", choices=("memory", "ab"))
    ap.add_argument(
        "--map", default=str(EXAMPLES_DIR / "test00_20_T.graph"), help="CTP map (start 1, goal N)"
    )
    ap.add_argument("--budget", type=int, default=100_000, help="rollouts per search")
    ap.add_argument("--bound", type=int, default=MAX_SEARCH_BYTES, help="max_search_bytes (memory; 0: none)")
    ap.add_argument("--base", type=Path, help="an unpacked git archive of the code to compare (ab)")
    ap.add_argument("--runs", type=int, default=7, help="searches of each kind, alternately (ab)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    g = UGraph(parse_ctp(Path(args.map).read_text()))
    if args.mode == "memory":
        out = memory(g, args.budget, args.bound, args.seed)
    else:
        if args.base is None:
            ap.error("ab needs --base")
        out = ab(g, args.budget, args.base, args.runs, args.seed)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
