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
