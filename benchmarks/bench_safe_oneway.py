"""The approximate planners under objectives A and safe on random maps with traps: a table.

Maps: the ``tests.randmaps`` cases (seeds ``0..N-1``, default 400) on which an agent can strand
itself (``tests.reference.trap_free`` False).  Every planner plans each map under both
objectives, and its policy is evaluated exactly, world by world (``tests.reference``).  The
reference is the brute force of ``tests/unit/planning/test_planner_contract_oneway.py`` (best P(success)
over single-edge policies that may stop anywhere).

Columns, per planner and objective (one run, side by side): mean realised P(success); the mean
shortfall to the best P(success); on how many maps it attains the best (within 1e-9) and how
many it falls below the optimistic policy's P(success); the mean and worst gap between the
announced and the realised P(success); the mean realised objective-A cost; total planning time
(plan only, not evaluation; process time, indicative).

Run from the repository root::

    python benchmarks/bench_safe_oneway.py [N]
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner_svc.planning.base import Plan, Task
from planner_svc.planning.registry import get_planner
from tests.randmaps import random_case
from tests.reference import evaluate_policy, trap_free
from tests.unit.planning.test_planner_contract_oneway import best_safe_value

PLANNERS: dict[str, tuple[str, dict[str, Any]]] = {
    "optimistic": ("optimistic", {"samples": 16, "plan_samples": 4000}),
    "hop": ("hop", {"samples": 64, "enumerate_up_to": 12}),
    "oro": ("oro", {"samples": 64, "enumerate_up_to": 12}),
    "oro-sampled": ("oro", {"samples": 64}),
    "ucto": ("ucto", {"rollouts": 3000}),
    "ucto-mean": ("ucto", {"rollouts": 3000, "backup": "mean", "widen": 0.0, "c_explore": 1.0}),
}
TOL = 1e-9


def main(n: int) -> None:
    cases = [c for c in map(random_case, range(n)) if not trap_free(c.graph, c.start, c.goal)]
    best = {c.seed: best_safe_value(c.graph, c.start, c.goal)[0] for c in cases}
    base: dict[int, float] = {}
    rows: list[list[str]] = []
    for objective in ("A", "safe"):
        for label, (name, options) in PLANNERS.items():
            ps: list[float] = []
            short: list[float] = []
            gaps: list[float] = []
            costs: list[float] = []
            at_best = 0
            below_base = 0
            spent = 0.0
            for c in cases:
                t0 = time.process_time()
                plan = get_planner(name, objective=objective, **options).plan(Task(c.graph, c.start, c.goal))
                spent += time.process_time() - t0
                assert isinstance(plan, Plan)
                ev = evaluate_policy(plan)
                if label == "optimistic" and objective == "A":
                    base[c.seed] = ev.p_success
                ps.append(ev.p_success)
                short.append(best[c.seed] - ev.p_success)
                at_best += best[c.seed] - ev.p_success <= TOL
                below_base += ev.p_success < base[c.seed] - TOL
                gaps.append(abs(plan.p_success - ev.p_success))
                costs.append(ev.expected_cost)
            rows.append(
                [
                    label,
                    objective,
                    f"{statistics.fmean(ps):.4f}",
                    f"{statistics.fmean(short):.4f}",
                    f"{at_best}/{len(cases)}",
                    f"{below_base}",
                    f"{statistics.fmean(gaps):.4f}",
                    f"{max(gaps):.4f}",
                    f"{statistics.fmean(costs):.3f}",
                    f"{spent:.1f}",
                ]
            )
    head = [
        "planner",
        "obj",
        "P real",
        "P short",
        "at best",
        "<base",
        "|dP| mean",
        "|dP| max",
        "cost",
        "plan s",
    ]
    print(f"{len(cases)} random maps with traps (seeds 0..{n - 1}); best P(success) mean "
          f"{statistics.fmean(best.values()):.4f}")  # fmt: skip
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    for r in [head, *rows]:
        print("  ".join(x.rjust(w) for x, w in zip(r, widths, strict=True)))


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 400)
