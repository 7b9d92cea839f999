"""The exact planner: Qi & Poole's Algorithm A1 as a memoised recursion over configurations.

Theory of operation
-------------------
A *controlled configuration* is a position whose incident switches are all known, plus the
knowledge ``(known, on)``.  Its value ``V`` (objective A) is:

- ``0`` if the goal is unreachable in the optimistic graph (a *bad terminal*: stop, proven);
- ``SD_pess(pos, goal)`` if that equals ``SD_opt(pos, goal)`` (a *good terminal*);
- otherwise the minimum over the actions of ``cost + E[V(next)]``, where the actions are
  *commit* (walk the pessimistic shortest path to the goal: cost ``SD_pess``, if finite) and
  *explore u* for every key vertex ``u`` with unknown incident switches that the pessimistic
  graph reaches: walk there (cost ``SD_pess(pos, u)``), observe, and continue from each
  outcome with its probability.

Every explore action reveals at least one switch, so the recursion is a DAG of depth at most
the number of switches (the paper's observation that nature transitions always lead to new
states).  Exploring only *at the end* of a shortest path loses nothing: a path that passes a
vertex with unknown switches costs the same as stopping there first and continuing, and the
continuation may use what was seen (the paper's generic transitions stop at the first such
vertex; the optimum is the same).  The initial configuration may be uncontrolled: its value is
the expectation over the start's switches.

Distances come from the :class:`~planner_svc.planning.keygraph.KeyGraph`, so the work per
configuration depends on the number of key vertices, not on the map's size.

Tie-breaking (documented contract): among actions whose values differ by at most
``1e-9 * max(1, |value|)`` the planner prefers *commit*, then the explore action towards the
lowest map-order vertex.  Outcomes are enumerated in a fixed order, so values and decisions are
bit-for-bit reproducible for any ``PYTHONHASHSEED``.
"""

from __future__ import annotations

import math

from planner_svc.errors import InvalidRequest
from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.planning.base import (
    BudgetExceeded,
    Decision,
    Plan,
    PlanOutcome,
    Task,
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


class ExactSolver:
    """Memoised optimal values for one task.  Not thread-safe; pure (no clock, no I/O)."""

    def __init__(self, task: Task, budget: int | None = None) -> None:
        self.task = task
        self.graph = task.graph
        self.kg = KeyGraph(task.graph, task.start, task.goal)
        self.all_mask = (1 << task.graph.n_switches) - 1
        self.budget = budget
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
        self.expanded += 1
        kg = self.kg
        goal = kg.goal
        opt_usable = self.all_mask & ~(known & ~on)
        d_opt = kg.shortest(pos, opt_usable)[0][goal]
        if d_opt == INF:
            result = (0.0, 0.0, STOP)
        else:
            d_pess = kg.shortest(pos, on)[0]
            dg = d_pess[goal]
            if dg <= d_opt * (1.0 + REL_TOL):
                result = (dg, 1.0, COMMIT)
            else:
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
        dist, pred = kg.shortest(pos, on)
        target = kg.goal if act == COMMIT else act
        path, _ = kg.expand(pred, pos, target)
        return Decision("goal" if act == COMMIT else "explore", tuple(path), dist[target], v, p)


class ExactPolicy:
    """The optimal policy of a solved task; answers any configuration (solving on demand)."""

    def __init__(self, solver: ExactSolver) -> None:
        self.solver = solver

    def decide(self, config: Config) -> Decision:
        s = self.solver
        require_observed(s.graph, config)
        pos = s.kg.key_of.get(config.pos)
        if pos is None:
            raise InvalidRequest(f"{s.graph.vertex_ids[config.pos]!r} is not a decision point of this plan")
        return s.decision(pos, config.known, config.on)


class ExactPlanner:
    """Optimal plans for objective A (expected cost until the goal is reached or proven unreachable)."""

    name = "exact"

    def plan(self, task: Task, budget: int | None = None) -> PlanOutcome:
        solver = ExactSolver(task, budget)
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
        return Plan(task, ExactPolicy(solver), ev, ps, self.name, True, solver.expanded)
