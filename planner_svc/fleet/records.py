"""What the engine keeps per map and per agent, and small pure helpers over them.

These records are the engine's private state (the wire forms are in
:mod:`planner_svc.messages`); they live here so that the engine's pieces hold only the logic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import msgspec

from planner_svc.errors import InternalError
from planner_svc.fleet.jobs import Objective
from planner_svc.fleet.knowledge import SharedKnowledge
from planner_svc.fleet.states import TaskState
from planner_svc.messages import PlanSummary, VertexPose, check_name
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import Decision, DecisionKind, Plan

REL_TOL = 1e-9
MEMO_LIMIT = 256
"""Decisions remembered per plan (configuration -> decision and path costs)."""
Memo = dict[tuple[int, int, int], tuple[Decision, tuple[float, ...]]]
UnreachableReason = Literal["unreachable_from_start", "stranded_by_move"]
"""Why a task's goal became unreachable (engine semantics 2; :mod:`.decisions`)."""
UpdateReason = Literal["route_changed", "cost_changed", "no_plan"]
"""Why a :class:`~planner_svc.messages.PlanUpdate` was published."""


@dataclass(slots=True)
class MapEntry:
    """A loaded map: its graph, the fleet's knowledge of it, switch ids to indices."""

    map_id: str
    graph: UGraph
    knowledge: SharedKnowledge
    switch_of: dict[str, int]
    trap_free: bool = True  # no agent can strand itself (planning.exact.trap_free)
    poses: tuple[VertexPose, ...] | None = None  # every vertex's pose, or None (fleet.answers.vertex_poses)


@dataclass(slots=True)
class PlanRec:
    """The plan an agent follows: made from ``origin``; ``accounted`` is the mask of switches
    whose status it has accounted for (module doc of :mod:`.engine`); ``memo`` its decisions;
    ``key`` the plan cache key of its outcome.  When the task ends the engine *releases* the
    plan (``held`` None, memo emptied): an ended task answers from its summary only, and the
    plan's memory can be freed."""

    plan_id: int
    held: Plan | None
    origin: int
    accounted: int
    summary: PlanSummary
    memo: Memo
    key: tuple[object, ...] | None = None

    @property
    def plan(self) -> Plan:
        """The plan itself (an :class:`InternalError` once released: a bug)."""
        if self.held is None:
            raise InternalError(f"plan {self.plan_id} was released (its task ended)")
        return self.held


class Route(msgspec.Struct, frozen=True):
    """The last route an agent was given (it starts at the agent's last reported vertex).
    (Route and Pending are msgspec Structs, not frozen dataclasses, because one or two are
    made for every answer: a Struct is made in a tenth of the time.)"""

    decision: int
    kind: DecisionKind
    path: tuple[int, ...]
    cum: tuple[float, ...]  # cumulative cost along path
    expected: float
    p_success: float
    plan_id: int


PendingKind = Literal["assign", "next"]
"""A waiting assign request, or a waiting next-action request."""


class Pending(msgspec.Struct, frozen=True):
    """A request waiting for a job: ``kind`` ``assign`` or ``next`` (at vertex ``at``)."""

    rid: int | None
    kind: PendingKind
    at: int


@dataclass(slots=True)
class AgentTask:
    """One agent's task: its state, position, plan, route and waiting requests."""

    agent: str
    task_id: int
    map_id: str
    start: int
    goal: int
    planner: str
    seed: int
    budget: int
    share: bool
    state: TaskState
    pos: int
    objective: Objective = "safe"
    unreachable_reason: UnreachableReason | None = None  # why the goal became unreachable (semantics 2)
    own: Knowledge = field(default_factory=Knowledge)
    plan: PlanRec | None = None
    failure: PlanSummary | None = None
    route: Route | None = None
    point: int = -1
    allowed: set[int] = field(default_factory=set)
    job: int | None = None
    pending: list[Pending] = field(default_factory=list)
    decisions: int = 0
    replans: int = 0
    last_ns: int = 0  # the time of the agent's last request (identity lifecycle)
    ended_ns: int = 0  # when the task ended (if it has)


def obs_masks(obs: list[tuple[int, bool]]) -> tuple[int, int]:
    """The switches of ``obs`` and those of them seen open, as bit masks."""
    mask = on = 0
    for s, is_open in obs:
        mask |= 1 << s
        if is_open:
            on |= 1 << s
    return mask, on


def with_masks(k: Knowledge, mask: int, on: int) -> Knowledge:
    """``k`` with the statuses of the switches in ``mask`` set to ``on``'s bits (:func:`obs_masks`)."""
    return Knowledge(k.known | mask, (k.on & ~mask) | on)


def with_obs(k: Knowledge, obs: list[tuple[int, bool]]) -> Knowledge:
    """``k`` with the statuses ``(switch, open)`` of ``obs`` applied (one per switch)."""
    return with_masks(k, *obs_masks(obs))


def path_costs(g: UGraph, d: Decision, k: Knowledge) -> tuple[float, ...]:
    """Cumulative costs along ``d.path``, checked against the planner's ``d.cost``."""
    cum = [0.0]
    for u, v in zip(d.path, d.path[1:], strict=False):
        cum.append(cum[-1] + hop(g, u, v, k))
    if not math.isclose(cum[-1], d.cost, rel_tol=REL_TOL, abs_tol=REL_TOL):
        raise InternalError(f"decision path cost {cum[-1]} differs from the planner's {d.cost}")
    return tuple(cum)


def hop(g: UGraph, u: int, v: int, k: Knowledge) -> float:
    """The cheapest connection from ``u`` to ``v`` that ``k`` knows to be usable."""
    best = math.inf
    for w, c in g.certain_out[u]:
        if w == v and c < best:
            best = c
    for w, c, s in g.switch_out[u]:
        if w == v and k.on >> s & 1 and c < best:
            best = c
    if best == math.inf:
        raise InternalError(
            f"a planned path uses {g.vertex_ids[u]!r} -> {g.vertex_ids[v]!r}, not known usable"
        )
    return best


__all__ = [
    "AgentTask",
    "MapEntry",
    "Objective",
    "Pending",
    "PendingKind",
    "PlanRec",
    "Route",
    "UnreachableReason",
    "UpdateReason",
    "check_name",
    "hop",
    "obs_masks",
    "path_costs",
    "with_masks",
    "with_obs",
]
