"""Checks the planner contract tests share, independent of the planners under test."""

from __future__ import annotations

from typing import Any

from planner_svc.model.knowledge import Config
from tests.reference import INF, Net


class Recorder:
    """Wraps a policy and keeps every ``(config, decision)`` the evaluator asks for."""

    def __init__(self, policy: Any) -> None:
        self.policy = policy
        self.seen: list[tuple[Config, Any]] = []

    def decide(self, config: Config) -> Any:
        d = self.policy.decide(config)
        self.seen.append((config, d))
        return d


def walked_past_unseen(goal: int, config: Config, decision: Any, net: Net) -> int | None:
    """The first vertex strictly inside ``decision.path`` where a switch unknown at ``config`` is
    observed, unless nothing observed there can matter: a ``goal`` walk from a good terminal (the
    pessimistic distance to the goal equals the optimistic one, so no observation can shorten the
    walk, and none can lengthen it); else ``None``.

    Independent of the planners: distances come from :class:`tests.reference.Net`."""
    path = tuple(decision.path)
    inner = path[1:-1]
    hit = next((v for v in inner if net.observe[v] & ~config.known), None)
    if hit is None:
        return None
    if decision.kind == "goal":
        d_pess = net.dist_to(goal, config.on)[config.pos]
        d_opt = net.dist_to(goal, net.optimistic(config.known, config.on))[config.pos]
        if d_pess < INF and d_pess <= d_opt * (1.0 + 1e-9):
            return None
    return hit


ANNOUNCE_SIGMAS = 5.0
"""A sampled announcement must lie within this many of its own standard errors of the truth."""
ANNOUNCE_SLACK = 0.1
"""... plus this fraction of the true value (and of P(success)): a standard error estimated from
a few dozen episodes is itself rough, and is 0 when every sampled episode cost the same while a
world the sample missed costs more (seen with 16 episodes: 17-19 % off at 0 standard error)."""


def check_announcement(plan: Any, true_cost: float, true_p: float, where: str) -> None:
    """The plan's announced expected cost and P(success) against the world-by-world evaluation:
    equal (1e-9) for an exact estimator (``exact``, ``... exact over N worlds``), else
    within ``ANNOUNCE_SIGMAS`` standard errors plus ``ANNOUNCE_SLACK`` of the true value."""
    what = f"{where}: announced {plan.expected_cost} (se {plan.std_error}) P {plan.p_success}"
    what += f" (se {plan.p_std_error}) by {plan.estimator!r}; true {true_cost} P {true_p}"
    if plan.estimator == "exact" or " exact over " in plan.estimator:
        assert plan.std_error == 0.0 and plan.p_std_error == 0.0, what
        assert abs(plan.expected_cost - true_cost) <= 1e-9 * max(1.0, true_cost), what
        assert abs(plan.p_success - true_p) <= 1e-9, what
        return
    assert abs(plan.expected_cost - true_cost) <= ANNOUNCE_SIGMAS * plan.std_error + ANNOUNCE_SLACK * max(
        1.0, true_cost
    ), what
    assert abs(plan.p_success - true_p) <= ANNOUNCE_SIGMAS * plan.p_std_error + ANNOUNCE_SLACK, what
