"""Who waits for what: the requests of an agent that wait for a planning job.

Theory of operation
-------------------
A request that cannot be answered at once waits in its task's ``pending`` list, in arrival
order, as a :class:`~.records.Pending`: an assignment waiting for the task's first plan, or a
next-action (at the vertex it was sent from) waiting for a plan or a decide job.  Requests wait
while the task is being planned or replanned, or while any job of the task runs.

When the job's result comes (:mod:`.plans`), the waiting requests are taken off the list and
served in order (:meth:`PendingQueue.serve`) until one of them needs a job again: that one and
the rest wait once more, in the same order.  An assignment gets the task and its plan's
summary; a next-action gets the plan's answer where it was asked (:mod:`.decisions`), or the
terminal answer if the task has ended.  A request that can no longer be answered gets its
error, and the others are still served.  A next-action followed by a later one of the same
agent *at another vertex* is superseded (:func:`moved_on`): the agent has moved on, and only
where it stands now is answered with an action (a repeat at the same vertex, a retry, gets the
same answer).

Two other ways out: a plan that failed answers every waiting request from the failure
(:meth:`PendingQueue.fail`), and a task that ends otherwise (cancelled, superseded) refuses them
(:meth:`PendingQueue.refuse`).  Either way nothing is left waiting, and no request is dropped
without an answer (except those sent without a request id, which nobody waits for).
"""

from __future__ import annotations

from planner_svc.errors import PlannerError
from planner_svc.fleet.context import Context
from planner_svc.fleet.decisions import Decisions
from planner_svc.fleet.errors import Superseded
from planner_svc.fleet.records import AgentTask, Pending
from planner_svc.fleet.states import TaskState
from planner_svc.messages import PlanSummary


def moved_on(pending: list[Pending]) -> list[bool]:
    """For each waiting request: is it a next-action followed by one at another vertex?"""
    out = [False] * len(pending)
    later: set[int] = set()
    for i in range(len(pending) - 1, -1, -1):
        p = pending[i]
        if p.kind == "next":
            out[i] = bool(later - {p.at})
            later.add(p.at)
    return out


class PendingQueue:
    """Serves the requests waiting in the tasks' ``pending`` lists (module doc)."""

    __slots__ = ("_ctx", "_decisions")

    def __init__(self, ctx: Context, decisions: Decisions) -> None:
        self._ctx = ctx
        self._decisions = decisions

    def serve(self, task: AgentTask, pending: list[Pending]) -> None:
        """Answer the requests ``pending`` (taken off ``task.pending``) in order, until one of
        them needs a job: it and the rest are put back to wait (module doc)."""
        moved = moved_on(pending)
        for i, p in enumerate(pending):
            if task.job is not None:
                task.pending.extend(pending[i:])
                return
            try:
                if moved[i]:
                    raise Superseded(
                        f"a later request of {task.agent!r} from another vertex replaced this one"
                    )
                self._serve_one(task, p)
            except PlannerError as exc:
                self._ctx.out.error(p.rid, task.agent, exc)

    def _serve_one(self, task: AgentTask, p: Pending) -> None:
        out = self._ctx.out
        decisions = self._decisions
        if p.kind == "assign":
            summary = task.plan.summary if task.plan is not None else task.failure
            assert summary is not None
            out.reply(p.rid, task.agent, decisions.assigned(task, summary))
        elif task.state is TaskState.ACTIVE:
            decisions.answer(task, p.at, p.rid)
        else:
            out.reply(p.rid, task.agent, decisions.terminal(task, p.at))

    def fail(
        self, task: AgentTask, pending: list[Pending], *, error: PlannerError | None, summary: PlanSummary
    ) -> None:
        """Answer the requests ``pending`` of ``task``, whose plan failed (``summary``; ``error``:
        the planner's error, None for a budget outcome): an assignment gets the error, or the
        task and the summary; a next-action gets the terminal answer (``no_plan``)."""
        out = self._ctx.out
        decisions = self._decisions
        for p in pending:
            if p.kind == "assign" and error is not None:
                out.error(p.rid, task.agent, error)
            elif p.kind == "assign":
                out.reply(p.rid, task.agent, decisions.assigned(task, summary))
            else:
                out.reply(p.rid, task.agent, decisions.terminal(task, p.at))

    def refuse(self, task: AgentTask, exc: PlannerError) -> None:
        """Answer every request waiting for ``task`` with ``exc`` (its task ended); none waits after."""
        pending, task.pending = task.pending, []
        for p in pending:
            self._ctx.out.error(p.rid, task.agent, exc)
