"""When a result still fits: pure checks the engine makes on plans, decisions and reachability.

- :func:`outcome_fits`: could a job's result be that job's (a decision at its configuration, a
  plan outcome for its task)?  A result that does not fit is a bug of the caller.
- :func:`can_reach`: the vertices from which the goal can still be reached under some
  knowledge; an ``unreachable`` update ends a task only if none of the vertices the agent may be
  at is in it (module doc of :mod:`.engine`).
- :func:`arrival`: the one decision at a goal vertex.
"""

from __future__ import annotations

import functools

from planner_svc.errors import Cancelled, PlannerError
from planner_svc.fleet.jobs import JobResult, PlanJob
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import Decision


@functools.lru_cache(maxsize=4096)
def arrival(at: int) -> Decision:
    """The decision at the goal ``at`` (one per goal vertex, shared: a Decision is immutable)."""
    return Decision("arrived", (at,), 0.0, 0.0, 1.0)


def outcome_fits(job: PlanJob, outcome: JobResult) -> bool:
    """Could ``outcome`` be ``job``'s?  (A decision at its configuration, or a plan outcome for
    its task; an error fits either, except :class:`Cancelled`: a stopped job is reported with
    ``PlanFinished(cancelled=True)`` and no outcome, so that replay does not run it either.)"""
    if isinstance(outcome, Cancelled):
        return False
    if isinstance(outcome, PlannerError):
        return True
    if job.kind == "decide":
        return isinstance(outcome, Decision) and job.config is not None and outcome.path[0] == job.config.pos
    return not isinstance(outcome, Decision) and outcome.task == job.task


def can_reach(g: UGraph, goal: int, k: Knowledge, possible_only: bool = False) -> set[int]:
    """The vertices from which ``goal`` can be reached if every unknown switch is open (with
    ``possible_only``, the safe objective's reading: every unknown switch with ``p_open`` > 0)."""
    into: list[list[int]] = [[] for _ in range(g.n_vertices)]
    for u in range(g.n_vertices):
        for w, _ in g.certain_out[u]:
            into[w].append(u)
        for w, _, s in g.switch_out[u]:
            impossible = possible_only and g.switches[s].p_open == 0.0
            if k.on >> s & 1 or not (k.known >> s & 1 or impossible):
                into[w].append(u)
    seen = {goal}
    todo = [goal]
    while todo:
        for u in into[todo.pop()]:
            if u not in seen:
                seen.add(u)
                todo.append(u)
    return seen
