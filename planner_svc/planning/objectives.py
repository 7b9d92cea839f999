"""Exact planners for the paper's other criteria: worst-case cost and arriving within a cost limit.

Both search the same configurations and actions as the exact planner (commit to the pessimistic
path, or walk the pessimistic shortest path to a key vertex with unknown switches and observe
there), by memoised recursion on the key graph, so they are for small instances (budgets count
expanded configurations).  Only outcomes of positive probability are considered.

- ``worst``: minimise the **worst-case cost** (minimax over switch outcomes) until the goal is
  reached or proven unreachable (a bad terminal costs 0, as in objective A).
  ``worst-solvable``: the worst case over worlds in which the goal is reachable from the start
  (outcomes that leave no such world are not the adversary's to choose).
- ``within``: maximise the **probability of reaching the goal at total cost <= limit**.  The
  decision depends on the cost spent so far, so the policy's ``decide(config, spent=0.0)`` takes
  it (``history_dependent`` is True).  Where no action can still succeed within the limit the
  policy follows the objective-A optimum (so it still gets there as cheaply as possible).

Every plan is an :class:`ObjectivePlan`: ``value`` is the criterion's optimum (a cost for
``worst``, a probability for ``within``); ``expected_cost`` and ``p_success`` are the policy's
exact objective-A value and success probability (so plans for different criteria compare on
one scale); ``objective`` names the criterion; ``optimal`` is True for that criterion.
Decisions report the same objective-A figures; ``policy.value(config)`` gives the criterion's.

Ties: commit first, then the lowest key vertex, within ``1e-9`` relative.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner_svc.errors import InvalidRequest
from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.planning.base import (
    BudgetExceeded,
    CancelFlag,
    Decision,
    Plan,
    PlanOutcome,
    Policy,
    Task,
    check_stop,
    outcome_list,
    require_observed,
    start_outcomes,
)
from planner_svc.planning.keygraph import INF, KeyGraph

REL_TOL = 1e-9
COMMIT = -1
STOP = -2
GIVE_UP = -3  # within: no chance left; follow the objective-A optimum
OBJECTIVES = ("worst", "worst-solvable", "within")


@dataclass(frozen=True, slots=True)
class ObjectivePlan(Plan):
    """A plan for another criterion; ``value`` is its optimum (see the module docstring)."""

    value: float = math.nan
    limit: float | None = None


class _Budget(Exception):
    pass


class _Solver:
    """Shared state: key graph, masks, distances, budget."""

    def __init__(self, task: Task, budget: int | None) -> None:
        self.task = task
        self.graph = task.graph
        self.kg = KeyGraph(task.graph, task.start, task.goal)
        self.all_mask = (1 << task.graph.n_switches) - 1
        self.possible = sum(1 << s.index for s in task.graph.switches if s.p_open > 0.0)
        self.budget = budget
        self.expanded = 0
        self.stop: CancelFlag | None = None
        self._dist: dict[tuple[int, int, int], tuple[list[float], list[float]]] = {}

    def tick(self) -> None:
        if self.budget is not None and self.expanded >= self.budget:
            raise _Budget
        check_stop(self.stop, "objective search")
        self.expanded += 1

    def dists(self, pos: int, known: int, on: int) -> tuple[list[float], list[float]]:
        """Optimistic and pessimistic distances from key ``pos``."""
        key = (pos, known, on)
        hit = self._dist.get(key)
        if hit is None:
            opt = self.kg.shortest(pos, self.all_mask & ~(known & ~on))[0]
            pess = self.kg.shortest(pos, on)[0]
            hit = (opt, pess)
            self._dist[key] = hit
        return hit

    def solvable(self, known: int, on: int) -> bool:
        """Some positive-probability world consistent with the knowledge connects start and goal."""
        usable = on | (self.possible & ~known)
        return self.kg.shortest(self.kg.start, usable)[0][self.kg.goal] < INF

    def frontier(self, pos: int, known: int, pess: list[float]) -> list[int]:
        kg = self.kg
        return [u for u in range(kg.n) if u != pos and pess[u] < INF and kg.incident[u] & ~known]

    def decision(self, pos: int, on: int, act: int, expected: float, p_success: float) -> Decision:
        kg = self.kg
        here = kg.keys[pos]
        if act == STOP:
            return Decision("unreachable", (here,), 0.0, 0.0, 0.0)
        if act == COMMIT and pos == kg.goal:
            return Decision("arrived", (here,), 0.0, 0.0, 1.0)
        dist, pred = kg.shortest(pos, on)
        target = kg.goal if act == COMMIT else act
        path, _ = kg.expand(pred, pos, target)
        return Decision(
            "goal" if act == COMMIT else "explore", tuple(path), dist[target], expected, p_success
        )

    def key(self, config: Config) -> int:
        require_observed(self.graph, config)
        pos = self.kg.key_of.get(config.pos)
        if pos is None:
            raise InvalidRequest(
                f"{self.graph.vertex_ids[config.pos]!r} is not a decision point of this plan"
            )
        return pos


def _better(a: float, b: float) -> bool:
    if b == INF:
        return a < INF
    return a < b - REL_TOL * max(1.0, abs(b))


# ---- worst case ----------------------------------------------------------------------------------


class MinimaxSolver(_Solver):
    def __init__(self, task: Task, budget: int | None, solvable_only: bool) -> None:
        super().__init__(task, budget)
        self.solvable_only = solvable_only
        self.memo: dict[tuple[int, int, int], tuple[float, int]] = {}
        self.memo_a: dict[tuple[int, int, int], tuple[float, float]] = {}

    def outcomes(self, mask: int, known: int, on: int) -> list[Knowledge]:
        ks = [k for _, k in outcome_list(self.graph, mask, Knowledge(known, on))]
        if self.solvable_only:
            kept = [k for k in ks if self.solvable(k.known, k.on)]
            return kept or ks
        return ks

    def value(self, pos: int, known: int, on: int) -> tuple[float, int]:
        """``(worst-case cost, action)`` of the controlled configuration at key ``pos``."""
        key = (pos, known, on)
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        self.tick()
        kg = self.kg
        opt, pess = self.dists(pos, known, on)
        dg = pess[kg.goal]
        if opt[kg.goal] == INF:
            result = (0.0, STOP)
        elif dg <= opt[kg.goal] * (1.0 + REL_TOL):
            result = (dg, COMMIT)
        else:
            best = (dg, COMMIT) if dg < INF else (INF, STOP)
            for u in self.frontier(pos, known, pess):
                if not _better(pess[u], best[0]):
                    continue
                worst = 0.0
                for k in self.outcomes(kg.incident[u] & ~known, known, on):
                    worst = max(worst, self.value(u, k.known, k.on)[0])
                    if not _better(pess[u] + worst, best[0]):
                        break
                if _better(pess[u] + worst, best[0]):
                    best = (pess[u] + worst, u)
            result = best
        self.memo[key] = result
        return result

    def value_a(self, pos: int, known: int, on: int) -> tuple[float, float]:
        """Objective A and P(success) of this policy from the configuration (exact)."""
        key = (pos, known, on)
        hit = self.memo_a.get(key)
        if hit is not None:
            return hit
        _, act = self.value(pos, known, on)
        kg = self.kg
        if act == STOP:
            r = (0.0, 0.0)
        elif act == COMMIT:
            r = (self.dists(pos, known, on)[1][kg.goal], 1.0)
        else:
            du = self.dists(pos, known, on)[1][act]
            ev = ps = 0.0
            for q, k in outcome_list(self.graph, kg.incident[act] & ~known, Knowledge(known, on)):
                v, p = self.value_a(act, k.known, k.on)
                ev += q * v
                ps += q * p
            r = (du + ev, ps)
        self.memo_a[key] = r
        return r


class MinimaxPolicy:
    history_dependent = False

    def __init__(self, solver: MinimaxSolver) -> None:
        self.solver = solver

    def value(self, config: Config) -> float:
        s = self.solver
        return s.value(s.key(config), config.known, config.on)[0]

    def decide(self, config: Config) -> Decision:
        s = self.solver
        pos = s.key(config)
        _, act = s.value(pos, config.known, config.on)
        ev, ps = s.value_a(pos, config.known, config.on)
        return s.decision(pos, config.on, act, ev, ps)


class MinimaxPlanner:
    """Minimise the worst-case cost (``solvable_only``: over solvable worlds)."""

    def __init__(self, solvable_only: bool = False) -> None:
        self.solvable_only = solvable_only
        self.name = "exact-worst-solvable" if solvable_only else "exact-worst"

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """Plan within ``budget`` configurations expanded; ``Cancelled`` once ``stop`` is set."""
        s = MinimaxSolver(task, budget, self.solvable_only)
        s.stop = stop
        try:
            outs = [k for _, k in start_outcomes(task.graph, task.start, task.knowledge)]
            if self.solvable_only:
                outs = [k for k in outs if s.solvable(k.known, k.on)] or outs
            worst = max(s.value(s.kg.start, k.known, k.on)[0] for k in outs)
            ev = ps = 0.0
            for q, k in start_outcomes(task.graph, task.start, task.knowledge):
                v, p = s.value_a(s.kg.start, k.known, k.on)
                ev += q * v
                ps += q * p
        except _Budget:
            return BudgetExceeded(task, self.name, budget or 0, s.expanded)
        s.budget = None
        s.stop = None  # later on-demand answers belong to no job
        objective = "worst-solvable" if self.solvable_only else "worst"
        return ObjectivePlan(
            task, MinimaxPolicy(s), ev, ps, self.name, True, s.expanded, objective, value=worst
        )


# ---- probability of arriving within a cost limit -------------------------------------------------


class WithinSolver(_Solver):
    def __init__(self, task: Task, budget: int | None, limit: float) -> None:
        super().__init__(task, budget)
        self.limit = limit
        self.memo: dict[tuple[int, int, int, float], tuple[float, int]] = {}
        self.memo_a: dict[tuple[int, int, int, float], tuple[float, float]] = {}
        self._fallback: Policy | None = None

    def value(self, pos: int, known: int, on: int, rest: float) -> tuple[float, int]:
        """``(max P(goal reached at cost <= rest), action)`` at key ``pos``."""
        key = (pos, known, on, rest)
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        self.tick()
        kg = self.kg
        opt, pess = self.dists(pos, known, on)
        dg = pess[kg.goal]
        slack = REL_TOL * max(1.0, abs(rest))
        if pos == kg.goal:
            result = (1.0, COMMIT)
        elif opt[kg.goal] == INF:
            result = (0.0, STOP)
        elif dg <= rest + slack:
            result = (1.0, COMMIT)
        elif opt[kg.goal] > rest + slack or dg <= opt[kg.goal] * (1.0 + REL_TOL):
            result = (0.0, GIVE_UP)
        else:
            best = (0.0, GIVE_UP)
            for u in self.frontier(pos, known, pess):
                if pess[u] > rest + slack:
                    continue
                p = 0.0
                for q, k in outcome_list(self.graph, kg.incident[u] & ~known, Knowledge(known, on)):
                    p += q * self.value(u, k.known, k.on, rest - pess[u])[0]
                if p > best[0] + 1e-12:
                    best = (p, u)
            result = best
        self.memo[key] = result
        return result

    def fallback(self) -> Policy:
        if self._fallback is None:
            from planner_svc.planning.exact import ExactPlanner

            rest = None if self.budget is None else max(1, self.budget - self.expanded)
            task = Task(self.task.graph, self.task.start, self.task.goal)
            out = ExactPlanner("A").plan(task, rest, stop=self.stop)
            self.expanded += out.states_expanded  # one budget for both searches
            if not isinstance(out, Plan):
                raise _Budget
            self._fallback = out.policy
        return self._fallback

    def value_a(self, pos: int, known: int, on: int, rest: float) -> tuple[float, float]:
        key = (pos, known, on, rest)
        hit = self.memo_a.get(key)
        if hit is not None:
            return hit
        _, act = self.value(pos, known, on, rest)
        kg = self.kg
        if act == STOP:
            r = (0.0, 0.0)
        elif act == COMMIT:
            r = (self.dists(pos, known, on)[1][kg.goal], 1.0)
        elif act == GIVE_UP:
            d = self.fallback().decide(Config(kg.keys[pos], known, on))
            r = (d.expected_cost, d.p_success)
        else:
            du = self.dists(pos, known, on)[1][act]
            ev = ps = 0.0
            for q, k in outcome_list(self.graph, kg.incident[act] & ~known, Knowledge(known, on)):
                v, p = self.value_a(act, k.known, k.on, rest - du)
                ev += q * v
                ps += q * p
            r = (du + ev, ps)
        self.memo_a[key] = r
        return r


class WithinPolicy:
    """Decisions depend on the cost already spent: ``decide(config, spent)``."""

    history_dependent = True

    def __init__(self, solver: WithinSolver) -> None:
        self.solver = solver

    def value(self, config: Config, spent: float = 0.0) -> float:
        s = self.solver
        return s.value(s.key(config), config.known, config.on, s.limit - spent)[0]

    def decide(self, config: Config, spent: float = 0.0) -> Decision:
        s = self.solver
        pos = s.key(config)
        rest = s.limit - spent
        _, act = s.value(pos, config.known, config.on, rest)
        if act == GIVE_UP:
            return s.fallback().decide(config)
        ev, ps = s.value_a(pos, config.known, config.on, rest)
        return s.decision(pos, config.on, act, ev, ps)


class WithinPlanner:
    """Maximise P(reaching the goal at total cost <= ``limit``)."""

    name = "exact-within"

    def __init__(self, limit: float) -> None:
        if (
            isinstance(limit, bool)
            or not isinstance(limit, int | float)
            or not math.isfinite(limit)
            or limit < 0
        ):
            raise InvalidRequest(f"limit must be a finite number >= 0, got {limit!r}")
        self.limit = float(limit)

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """Plan within ``budget`` configurations expanded; ``Cancelled`` once ``stop`` is set."""
        s = WithinSolver(task, budget, self.limit)
        s.stop = stop
        try:
            p = ev = ps = 0.0
            for q, k in start_outcomes(task.graph, task.start, task.knowledge):
                p += q * s.value(s.kg.start, k.known, k.on, self.limit)[0]
                v, pk = s.value_a(s.kg.start, k.known, k.on, self.limit)
                ev += q * v
                ps += q * pk
        except _Budget:
            return BudgetExceeded(task, self.name, budget or 0, s.expanded)
        s.budget = None
        s.stop = None
        return ObjectivePlan(
            task, WithinPolicy(s), ev, ps, self.name, True, s.expanded, "within", value=p, limit=self.limit
        )


def objective_planner(objective: str, limit: float | None) -> MinimaxPlanner | WithinPlanner:
    """The exact planner for ``objective`` (``worst``, ``worst-solvable``, ``within`` + ``limit``)."""
    if objective == "within":
        if limit is None:
            raise InvalidRequest("objective 'within' needs a cost limit (limit=...)")
        return WithinPlanner(limit)
    if limit is not None:
        raise InvalidRequest("limit applies only to objective 'within'")
    if objective == "worst":
        return MinimaxPlanner(False)
    if objective == "worst-solvable":
        return MinimaxPlanner(True)
    raise InvalidRequest(f"objective must be 'expected' or one of {list(OBJECTIVES)}, got {objective!r}")
