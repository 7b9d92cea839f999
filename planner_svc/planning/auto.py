"""Automatic selection: the proven optimum when the budget allows it, else the best approximation.

:class:`AutoPlanner` runs the exact planner with a budget of ``exact_budget`` expanded
configurations (``plan``'s ``budget`` argument overrides it).  If it finishes, the answer is the
exact plan (``planner == "exact"``, ``optimal`` True).  Otherwise the fallback planner (UCTO by
default, the best approximate planner on the CTP benchmarks) plans the task with ``rollouts``
(default :data:`FALLBACK_ROLLOUTS`) per decision (clamped by the budget: ``min(rollouts,
budget)``, so no option can make a job exceed it), and its plan is returned (``planner`` names
it, ``optimal`` False).  The answer's ``planner`` field therefore always names the planner that
produced it, never ``auto``.  ``states_expanded`` counts the exact attempt's expansions plus the
fallback's work.

``objective`` (``safe``, the default, or ``A``) goes to both: the exact planner is
``get_planner("exact", objective=objective)`` and the fallback plans for the same objective.
With ``condition="solvable"`` the fallback plans for objective B (worlds where the goal is
reachable); the exact planner optimises ``objective`` regardless.
"""

from __future__ import annotations

import dataclasses

from planner_svc.errors import InvalidRequest
from planner_svc.planning.base import (
    BudgetExceeded,
    CancelFlag,
    Plan,
    Planner,
    PlanOutcome,
    Task,
    check_search_bytes,
)
from planner_svc.planning.exact import ExactPlanner
from planner_svc.planning.hindsight import HindsightPlanner, RolloutPlanner
from planner_svc.planning.optimistic import OptimisticPlanner
from planner_svc.planning.rollout import check_condition, check_objective, check_positive_int, work_cap
from planner_svc.planning.uct import UCTPlanner

FALLBACKS = ("ucto", "oro", "hop", "optimistic")
FALLBACK_ROLLOUTS = 1000
"""The fallback's work per decision, chosen from measurement (README, "Approximate planners"):
guarded UCTO at 1000 rollouts was on no public instance worse than the optimistic policy by 2
standard errors (AAAI-20 and AAAI-50, objective C; on the 10-vertex set, objective A, the exact
attempt answers five of the ten and ``auto`` was worse on none), and 2000-4000 rollouts
measured no better within their noise while taking two to four times as long per decision
(1000: median 0.35 s on the 50-vertex set under load)."""


class AutoPlanner:
    name = "auto"

    def __init__(
        self,
        seed: int = 0,
        exact_budget: int = 200_000,
        fallback: str = "ucto",
        rollouts: int = FALLBACK_ROLLOUTS,
        condition: str = "none",
        objective: str = "safe",
        exact: Planner | None = None,
        max_search_bytes: int = 0,
    ) -> None:
        """``exact``: the exact planner to try first (the registry passes
        ``get_planner("exact", objective=objective)``); ``None`` builds that one here, without
        the registry (which imports this module).  ``max_search_bytes``: the bound on the
        ``ucto`` fallback's search tree (:class:`~planner_svc.planning.uct.UCTPlanner`) and on
        every fallback's sampled worlds (0: none)."""
        if fallback not in FALLBACKS:
            raise InvalidRequest(f"fallback must be one of {list(FALLBACKS)}, got {fallback!r}")
        self.seed = seed
        self.exact_budget = check_positive_int("exact_budget", exact_budget)
        self.fallback = fallback
        self.rollouts = check_positive_int("rollouts", rollouts)
        self.condition = check_condition(condition)
        self.objective = check_objective(objective)
        self.max_search_bytes = check_search_bytes(max_search_bytes)
        if exact is None:  # (what the registry's "exact" is for the objectives checked above)
            exact = ExactPlanner(self.objective)
        self.exact = exact

    def _fallback(self) -> Planner:
        obj = self.objective
        if self.fallback == "ucto":
            return UCTPlanner(
                self.seed,
                self.rollouts,
                condition=self.condition,
                objective=obj,
                max_search_bytes=self.max_search_bytes,
            )
        bound = self.max_search_bytes
        if self.fallback == "oro":
            return RolloutPlanner(
                self.seed, self.rollouts, self.condition, objective=obj, max_search_bytes=bound
            )
        if self.fallback == "hop":
            return HindsightPlanner(
                self.seed, self.rollouts, self.condition, objective=obj, max_search_bytes=bound
            )
        return OptimisticPlanner(self.seed, condition=self.condition, objective=obj, max_search_bytes=bound)

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """The exact plan within ``budget`` (default ``exact_budget``) expansions, else the
        fallback's plan with ``min(rollouts, budget)`` work units per decision (the fallback's
        unit; ``rollouts`` without a budget); ``stop`` goes to both (``Cancelled`` once set)."""
        limit = check_positive_int("budget", budget) if budget is not None else self.exact_budget
        exact = self.exact.plan(task, limit, stop=stop)
        if isinstance(exact, Plan):
            return dataclasses.replace(exact, answered_by=f"exact:budget={limit}")
        assert isinstance(exact, BudgetExceeded)
        planner = self._fallback()
        per = planner.plan_samples if isinstance(planner, OptimisticPlanner) else self.rollouts
        work = work_cap(per, budget)
        unit = {"ucto": "rollouts", "optimistic": "plan_samples"}.get(self.fallback, "samples")
        out = planner.plan(task, work, stop=stop)
        if not isinstance(out, Plan):  # the fallback's own evaluation ran out of work
            return BudgetExceeded(
                task, self.name, limit, exact.states_expanded + out.states_expanded, notes=out.notes
            )
        return Plan(
            out.task,
            out.policy,
            out.expected_cost,
            out.p_success,
            out.planner,
            False,
            exact.states_expanded + out.states_expanded,
            out.objective,
            estimator=out.estimator,
            std_error=out.std_error,
            p_std_error=out.p_std_error,
            answered_by=f"{self.fallback}:{unit}={work}",
        )
