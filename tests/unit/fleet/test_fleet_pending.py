"""The pending-request queue on its own (:mod:`planner_svc.fleet.pending`), and the outbox's
one rule (a reply to a request without an id is dropped).

The queue is driven with a stand-in for :class:`~planner_svc.fleet.decisions.Decisions` that
records what it was asked and answers with fixed records, so each expected output below is
written out by hand from the queue's contract (module doc of :mod:`.pending`), not computed by
the engine.
"""

from __future__ import annotations

from typing import cast

from planner_svc.errors import PlannerError
from planner_svc.fleet.context import Context
from planner_svc.fleet.decisions import Decisions
from planner_svc.fleet.errors import NoActiveTask, ObservationsMissing
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.outbox import Outbox
from planner_svc.fleet.pending import PendingQueue, moved_on
from planner_svc.fleet.records import AgentTask, Pending
from planner_svc.fleet.states import TaskState
from planner_svc.messages import (
    Action,
    ErrorReply,
    KnowledgeUpdate,
    Logged,
    Notice,
    PlanSummary,
    SendKnowledge,
    SendReply,
    SendUpdate,
    TaskAssigned,
)

SUMMARY = PlanSummary(plan=1, planner="exact", status="solved", origin="a", knowledge_version=0)


def _action(at: int, kind: str = "move") -> Action:
    return Action("r", 1, 100 + at, kind, f"v{at}", "active", 1, "exact", "m", 0)  # type: ignore[arg-type]


ASSIGNED = TaskAssigned(
    agent="r",
    task=1,
    decision=99,
    state="active",
    map="m",
    map_digest="d",
    knowledge_version=0,
    summary=SUMMARY,
)


class FakeDecisions:
    """Answers like :class:`Decisions` with fixed records; ``job_at``: a vertex whose answer
    starts a job (the task then waits again); ``fail_at``: a vertex whose answer raises."""

    def __init__(self, ctx: Context, *, job_at: int = -1, fail_at: int = -1) -> None:
        self.ctx = ctx
        self.job_at = job_at
        self.fail_at = fail_at
        self.asked: list[tuple[str, int]] = []

    def answer(self, task: AgentTask, at: int, rid: int | None) -> None:
        self.asked.append(("answer", at))
        if at == self.fail_at:
            raise ObservationsMissing("forgotten")
        if at == self.job_at:
            task.job = 7
            return
        self.ctx.out.reply(rid, task.agent, _action(at))

    def terminal(self, task: AgentTask, at: int) -> Action:
        self.asked.append(("terminal", at))
        return _action(at, "no_plan")

    def assigned(self, task: AgentTask, summary: PlanSummary) -> TaskAssigned:
        self.asked.append(("assigned", -1))
        return ASSIGNED


def _setup(**fake: int) -> tuple[Context, FakeDecisions, PendingQueue, AgentTask]:
    ctx = Context(EngineConfig())
    dec = FakeDecisions(ctx, **fake)
    queue = PendingQueue(ctx, cast(Decisions, dec))
    task = AgentTask(
        agent="r",
        task_id=1,
        map_id="m",
        start=0,
        goal=9,
        planner="exact",
        seed=0,
        budget=10,
        share=True,
        state=TaskState.ACTIVE,
        pos=0,
    )
    return ctx, dec, queue, task


def _nexts(*ats: int) -> list[Pending]:
    return [Pending(10 + i, "next", at) for i, at in enumerate(ats)]


# ------------------------------------------------------------------ moved_on


def test_moved_on_marks_a_next_action_followed_by_one_at_another_vertex() -> None:
    assert moved_on([]) == []
    assert moved_on(_nexts(1, 2)) == [True, False]
    assert moved_on(_nexts(1, 1)) == [False, False]  # a retry where it stands: not moved on
    assert moved_on(_nexts(1, 2, 1)) == [True, True, False]  # it came back: only the last is live
    # An assignment is never superseded, and does not count as a later position.
    waiting = [Pending(1, "assign", 0), *_nexts(1, 2, 1)]
    assert moved_on(waiting) == [False, True, True, False]
    assert moved_on([Pending(1, "next", 3), Pending(2, "assign", 5)]) == [False, False]


# ------------------------------------------------------------------ serve


def test_serve_answers_in_order_and_supersedes_the_request_the_agent_moved_on_from() -> None:
    ctx, dec, queue, task = _setup()
    task.failure = SUMMARY  # (the assignment is answered with the task's outcome)
    queue.serve(task, [Pending(1, "assign", 0), *_nexts(4, 5)])
    msg = "a later request of 'r' from another vertex replaced this one"
    assert ctx.out.take() == [
        SendReply(1, "r", ASSIGNED),
        SendReply(10, "r", ErrorReply("superseded", msg, "r")),
        SendReply(11, "r", _action(5)),
    ]
    assert dec.asked == [("assigned", -1), ("answer", 5)]  # (4 is superseded: never asked)


def test_serve_stops_at_a_request_that_needs_a_job_and_the_rest_waits_in_order() -> None:
    ctx, dec, queue, task = _setup(job_at=2)
    waiting = _nexts(2, 2, 2)  # a request and two retries at the same vertex
    queue.serve(task, waiting)
    assert dec.asked == [("answer", 2)]
    assert task.pending == waiting[1:]
    assert ctx.out.take() == []


def test_an_error_answers_its_request_and_the_next_one_is_still_served() -> None:
    ctx, dec, queue, task = _setup(fail_at=3)
    queue.serve(task, [Pending(20, "next", 3), Pending(21, "next", 3)])
    err = ErrorReply("observations_missing", "forgotten", "r")
    assert ctx.out.take() == [SendReply(20, "r", err), SendReply(21, "r", err)]
    assert dec.asked == [("answer", 3), ("answer", 3)]


def test_a_terminal_task_answers_next_actions_with_its_terminal_answer() -> None:
    ctx, _, queue, task = _setup()
    task.state = TaskState.ARRIVED
    queue.serve(task, [Pending(30, "next", 9)])
    assert ctx.out.take() == [SendReply(30, "r", _action(9, "no_plan"))]


# ------------------------------------------------------------------ fail, refuse


def test_fail_answers_every_waiting_request_from_the_failure() -> None:
    ctx, dec, queue, task = _setup()
    waiting = [Pending(1, "assign", 0), Pending(2, "next", 4), Pending(None, "next", 5)]
    queue.fail(task, waiting, error=None, summary=SUMMARY)
    assert ctx.out.take() == [SendReply(1, "r", ASSIGNED), SendReply(2, "r", _action(4, "no_plan"))]
    assert dec.asked == [("assigned", -1), ("terminal", 4), ("terminal", 5)]  # (5: asked, not sent)
    queue.fail(task, [Pending(3, "assign", 0)], error=PlannerError("no luck"), summary=SUMMARY)
    assert ctx.out.take() == [SendReply(3, "r", ErrorReply("error", "no luck", "r"))]


def test_refuse_answers_every_waiting_request_and_leaves_none_waiting() -> None:
    ctx, dec, queue, task = _setup()
    task.pending = [Pending(1, "assign", 0), Pending(None, "next", 2), Pending(3, "next", 4)]
    queue.refuse(task, NoActiveTask("task 1 was cancelled"))
    err = ErrorReply("no_active_task", "task 1 was cancelled", "r")
    assert ctx.out.take() == [SendReply(1, "r", err), SendReply(3, "r", err)]
    assert task.pending == [] and dec.asked == []


# ------------------------------------------------------------------ the outbox


def test_the_outbox_builds_the_records_in_order_and_drops_replies_nobody_waits_for() -> None:
    out = Outbox()
    exc = NoActiveTask("gone")
    out.reply(None, "r", ASSIGNED)
    out.error(None, "r", exc)
    out.reply(5, "r", ASSIGNED)
    out.error(6, "r", exc)
    out.notice("r", "knowledge_conflict", "m")
    out.knowledge(KnowledgeUpdate("m", 3, (), ("s1",)))
    out.log("map_loaded", "x")
    assert len(out) == 5
    assert out.take() == [
        SendReply(5, "r", ASSIGNED),
        SendReply(6, "r", ErrorReply("no_active_task", "gone", "r")),
        SendUpdate("r", Notice("knowledge_conflict", "m", "r")),
        SendKnowledge(KnowledgeUpdate("m", 3, (), ("s1",))),
        Logged("map_loaded", "x"),
    ]
    assert out.take() == [] and len(out) == 0
