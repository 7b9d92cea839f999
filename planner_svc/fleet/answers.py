"""The wire answers built from the engine's records (pure functions of their arguments)."""

from __future__ import annotations

import contextlib

from planner_svc.errors import InternalError
from planner_svc.fleet.records import AgentTask, MapEntry, Route
from planner_svc.fleet.states import TaskState
from planner_svc.messages import Action, PlanSummary, TaskAssigned, VertexPose
from planner_svc.model.robots import blocked_edge_ids, path_edge_ids
from planner_svc.model.ugraph import UGraph

_POSES: dict[str, tuple[VertexPose, ...] | None] = {}
_POSES_KEPT = 32  # maps whose pose tables are kept (a small memo keyed by the map's digest)


def vertex_poses(g: UGraph) -> tuple[VertexPose, ...] | None:
    """Every vertex's :class:`VertexPose`, in map order, or None if some vertex has no ``x``/``y``."""
    if g.digest in _POSES:
        return _POSES[g.digest]
    vs = g.spec.vertices
    got = (
        tuple(VertexPose(float(v.x), float(v.y), v.level) for v in vs if v.x is not None and v.y is not None)
        if all(v.x is not None and v.y is not None for v in vs)
        else None
    )
    if len(_POSES) >= _POSES_KEPT:
        with contextlib.suppress(KeyError, StopIteration, RuntimeError):  # (another thread evicted)
            _POSES.pop(next(iter(_POSES)))
    _POSES[g.digest] = got
    return got


def action(task: AgentTask, m: MapEntry, r: Route, i: int, poses: bool = False) -> Action:
    """The answer for route ``r`` from its ``i``-th vertex; with ``poses`` a move carries its
    vertices' poses where the map has them.  (Built positionally, in :class:`Action`'s field
    order: a tenth of the time of 18 keywords, on every answer.)"""
    g = m.graph
    plan = task.plan
    path = tuple(map(g.vertex_ids.__getitem__, r.path[i:]))
    kind = r.kind
    moving = kind == "explore" or kind == "goal"
    base = r.cum[i]
    edges: tuple[str, ...] = ()
    closed: tuple[str, ...] = ()
    unknown: tuple[str, ...] = ()
    if moving:  # the file's own ids (imported maps only; empty, hence omitted, otherwise)
        k = m.knowledge.knowledge if task.share else task.own
        edges = path_edge_ids(g, r.path[i:], k)
        if edges:
            closed, unknown = blocked_edge_ids(g, k)
    where: tuple[VertexPose, ...] = ()
    if moving and poses and (table := vertex_poses(g)) is not None:
        where = tuple(map(table.__getitem__, r.path[i:]))
    return Action(
        task.agent,
        task.task_id,
        r.decision,
        "move" if moving else ("arrived" if kind == "arrived" else "unreachable"),
        path[0],
        task.state.value,
        r.plan_id,
        plan.summary.planner if plan else task.planner,
        task.map_id,
        m.knowledge.version,
        path[1] if moving and len(path) > 1 else None,
        path,
        ("explore" if kind == "explore" else "goal") if moving else None,  # purpose
        r.cum[-1] - base,
        r.expected - base,
        r.p_success,
        plan.plan.optimal if plan else False,
        g.spec.version,
        task.unreachable_reason if kind == "unreachable" else None,
        edges,
        closed,
        unknown,
        where,
    )


def terminal_action(task: AgentTask, m: MapEntry, at: int, decision: int) -> Action:
    """The answer in a terminal state (arrived, unreachable, failed), at vertex ``at``."""
    g = m.graph
    failed = task.state is TaskState.FAILED
    f = task.failure if failed else (task.plan.summary if task.plan is not None else None)
    if f is None:
        raise InternalError(f"no plan outcome for {task.agent!r} in state {task.state.value!r}")
    arrived = task.state is TaskState.ARRIVED
    return Action(
        agent=task.agent,
        task=task.task_id,
        decision=decision,
        kind="no_plan" if failed else ("arrived" if arrived else "unreachable"),
        at=g.vertex_ids[at],
        state=task.state.value,
        plan=f.plan,
        planner=f.planner,
        map=task.map_id,
        knowledge_version=m.knowledge.version,
        path=(g.vertex_ids[at],),
        expected_cost=None if failed else 0.0,
        p_success=None if failed else (1.0 if arrived else 0.0),
        optimal=f.optimal,
        map_version=g.spec.version,
        reason=(f.status if f.error is None else f.error)
        if failed
        else (None if arrived else task.unreachable_reason),
    )


def assigned(task: AgentTask, m: MapEntry, summary: PlanSummary, decision: int) -> TaskAssigned:
    """The answer to an assignment: the task and its first plan's summary."""
    return TaskAssigned(
        agent=task.agent,
        task=task.task_id,
        decision=decision,
        state=task.state.value,
        map=task.map_id,
        map_digest=m.graph.digest,
        knowledge_version=m.knowledge.version,
        summary=summary,
        map_version=m.graph.spec.version,
    )
