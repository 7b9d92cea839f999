"""Algorithm A1 as a plain memoised recursion: the baseline the exact planner is measured against.

Every configuration reachable through any action is evaluated (no bounds, no pruning), exactly
as the paper's Algorithm A1 does; the values equal those of
:class:`~planner_svc.planning.exact.ExactPlanner`.  Kept for the benchmark's side-by-side ratio
and as a second exact implementation in tests; not registered as a service planner.
"""

from __future__ import annotations

import math

from planner_svc.errors import InvalidRequest
from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.planning.base import (
    BudgetExceeded,
    CancelFlag,
    Decision,
    Plan,
    PlanOutcome,
    Task,
    check_stop,
    outcome_list,
    require_observed,
    start_outcomes,
)
from planner_svc.planning.keygraph import INF, KeyGraph

REL_TOL = 1e-9

# Action codes in the memo: COMMIT walks to the goal, STOP is a bad terminal, k >= 0 explores key k.
COMMIT = -1
STOP = -2


def _better(a: float, b: float) -> bool:
    """``a`` is better than ``b`` by more than the tie tolerance."""
    if b == INF:
        return a < INF
    return a < b - REL_TOL * max(1.0, abs(b))


class _Budget(Exception):
    pass


class DPSolver:
    """Memoised optimal values for one task.  Not thread-safe; pure (no clock, no I/O)."""

    def __init__(self, task: Task, budget: int | None = None) -> None:
        self.task = task
        self.graph = task.graph
        self.kg = KeyGraph(task.graph, task.start, task.goal)
        self.all_mask = (1 << task.graph.n_switches) - 1
        self.budget = budget
        self.stop: CancelFlag | None = None
        self.expanded = 0
        # (pos_key, known, on) -> (value, p_success, action)
        self.memo: dict[tuple[int, int, int], tuple[float, float, int]] = {}

    def value(self, pos: int, known: int, on: int) -> tuple[float, float, int]:
        """``(V, P(success), action)`` of the controlled configuration at key ``pos``."""
        key = (pos, known, on)
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        if self.budget is not None and self.expanded >= self.budget:
            raise _Budget
        check_stop(self.stop, "dp")
        self.expanded += 1
        kg = self.kg
        goal = kg.goal
        opt_usable = self.all_mask & ~(known & ~on)
        d_opt = kg.shortest(pos, opt_usable)[0][goal]
        if d_opt == INF:
            result = (0.0, 0.0, STOP)
        else:
            d_free = kg.shortest(pos, on)[0][goal]
            if d_free <= d_opt * (1.0 + REL_TOL):
                result = (d_free, 1.0, COMMIT)  # a good terminal
            else:
                d_pess = kg.shortest(pos, on, known)[0]  # actions never pass unknown switches
                dg = d_pess[goal]
                best = (dg, 1.0, COMMIT) if dg < INF else (INF, 0.0, STOP)
                for u in range(kg.n):
                    du = d_pess[u]
                    unknown = kg.incident[u] & ~known
                    if du == INF or not unknown or u == pos:
                        continue
                    if not _better(du, best[0]):
                        continue  # even a free continuation could not beat the best so far
                    ev = 0.0
                    ps = 0.0
                    for q, k in outcome_list(self.graph, unknown, Knowledge(known, on)):
                        v, p, _ = self.value(u, k.known, k.on)
                        ev += q * v
                        ps += q * p
                    if _better(du + ev, best[0]):
                        best = (du + ev, ps, u)
                result = best
        self.memo[key] = result
        return result

    def decision(self, pos: int, known: int, on: int) -> Decision:
        """The :class:`Decision` at key ``pos`` with paths expanded to map vertices."""
        kg = self.kg
        v, p, act = self.value(pos, known, on)
        here = kg.keys[pos]
        if act == STOP:
            return Decision("unreachable", (here,), 0.0, v, p)
        if act == COMMIT and pos == kg.goal:
            return Decision("arrived", (here,), 0.0, 0.0, 1.0)
        d_opt = kg.shortest(pos, self.all_mask & ~(known & ~on))[0][kg.goal]
        terminal = act == COMMIT and kg.shortest(pos, on)[0][kg.goal] <= d_opt * (1.0 + REL_TOL)
        dist, pred = kg.shortest(pos, on, None if terminal else known)
        target = kg.goal if act == COMMIT else act
        path, _ = kg.expand(pred, pos, target)
        return Decision("goal" if act == COMMIT else "explore", tuple(path), dist[target], v, p)


class DPPolicy:
    """The optimal policy of a solved task; answers any configuration (solving on demand)."""

    def __init__(self, solver: DPSolver) -> None:
        self.solver = solver

    def decide(self, config: Config) -> Decision:
        s = self.solver
        require_observed(s.graph, config)
        pos = s.kg.key_of.get(config.pos)
        if pos is None:
            raise InvalidRequest(f"{s.graph.vertex_ids[config.pos]!r} is not a decision point of this plan")
        return s.decision(pos, config.known, config.on)


class DPPlanner:
    """Optimal plans for objective A (expected cost until the goal is reached or proven unreachable)."""

    name = "dp"

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """Plan within ``budget`` configurations expanded; ``Cancelled`` once ``stop`` is set."""
        solver = DPSolver(task, budget)
        solver.stop = stop
        ev = 0.0
        ps = 0.0
        try:
            for q, k in start_outcomes(task.graph, task.start, task.knowledge):
                v, p, _ = solver.value(solver.kg.start, k.known, k.on)
                ev += q * v
                ps += q * p
        except _Budget:
            return BudgetExceeded(task, self.name, budget or 0, solver.expanded)
        if not math.isfinite(ev):
            raise AssertionError("objective A is always finite")
        solver.budget = None  # the plan is proven; later on-demand answers are not budgeted
        solver.stop = None
        return Plan(task, DPPolicy(solver), ev, ps, self.name, True, solver.expanded)
