"""Jobs that expire in the queue (issue 15): ``PlanFinished(waited_ms=..., max_wait_ms=...)``.

The service applies it for a job somebody waits for that had not started within
``serve --max-queue-wait``; the engine never runs it, answers the waiting requests
``limit_exceeded`` naming ``max_queue_wait`` with both values, ends the task of a plan job and
keeps the task of a decide job.  Expected values come from the event's own fields and from the
same run without the expiry."""

from __future__ import annotations

from pathlib import Path

import pytest
from planner_replay.check import check

from planner_svc.errors import InternalError
from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.messages import (
    EVENT_DECODER,
    Action,
    AssignTask,
    ErrorReply,
    Logged,
    NextAction,
    PlanDone,
    PlanFinished,
    SwitchObs,
    TaskAssigned,
    encode,
)
from planner_svc.record import open_recordings
from tests.unit.fleet.test_fleet_cancel import RunCounter, office
from tests.unit.record.test_record_writer import record


def expire(d: SyncDriver, job: int, waited_ms: int = 20_001, max_wait_ms: int = 20_000) -> list[object]:
    d.jobs.remove(job)
    return d._apply(PlanFinished(d.now(), job, waited_ms=waited_ms, max_wait_ms=max_wait_ms))


def test_an_expired_assign_is_refused_with_the_bound_and_the_task_ends(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    counter = RunCounter(monkeypatch)
    d = office()
    d.request("a", AssignTask("office", "lobby", "lab"))
    rid = d.last_rid
    (job,) = d.jobs
    outs = expire(d, job, 23_456, 20_000)
    assert counter.ran == [] and job not in d.engine.jobs and len(d.engine.cache) == 0
    err = d.answer(rid)
    assert isinstance(err, ErrorReply) and err.code == "limit_exceeded"
    assert err.message == (
        "max_queue_wait exceeded (milliseconds a planning job waited to start): 23456 > 20000"
    )
    (done,) = [o for o in outs if isinstance(o, PlanDone)]
    assert not done.used and done.note is not None and done.note.startswith("expired")
    assert d.engine.tasks["a"].state.value == "cancelled"
    nxt = d.request("a", NextAction("lobby", ()))
    assert isinstance(nxt, ErrorReply) and nxt.code == "no_active_task"
    # the agent assigns again and is planned as if nothing had happened
    d.request("a", AssignTask("office", "lobby", "lab"))
    again = d.last_rid
    d.finish()
    assert isinstance(d.answer(again), TaskAssigned)


def test_an_expired_decide_job_refuses_its_request_and_the_task_goes_on() -> None:
    d = office()
    d.request("a", AssignTask("office", "lobby", "lab", planner="ucto:rollouts=8"))
    d.finish()
    obs = (SwitchObs("yard-gate", True),)
    assert d.request("a", NextAction("lobby", obs)) is None  # a decide job for the answer
    rid = d.last_rid
    (job,) = d.jobs
    assert d.engine.jobs[job].kind == "decide"
    expire(d, job)
    err = d.answer(rid)
    assert isinstance(err, ErrorReply) and err.code == "limit_exceeded" and "max_queue_wait" in err.message
    assert d.engine.tasks["a"].state.value == "active"
    # asked again, the agent gets the decision it would have got (the same as a fresh run's)
    assert d.request("a", NextAction("lobby", obs)) is None
    d.finish()
    got = d.answer(d.last_rid)
    ref = office()
    ref.request("a", AssignTask("office", "lobby", "lab", planner="ucto:rollouts=8"))
    ref.finish()
    ref.request("a", NextAction("lobby", obs))
    ref.finish()
    want = ref.answer(ref.last_rid)
    assert isinstance(got, Action) and isinstance(want, Action)
    assert (got.kind, got.path, got.expected_cost) == (want.kind, want.path, want.expected_cost)


@pytest.mark.parametrize(("waited", "bound"), [(20_000, 20_000), (5, 0), (10, 20)])
def test_an_expiry_no_bound_explains_is_an_internal_error(waited: int, bound: int) -> None:
    d = office()
    d.request("a", AssignTask("office", "lobby", "lab"))
    (job,) = d.jobs
    outs = d.engine.apply(PlanFinished(d.now(), job, waited_ms=waited, max_wait_ms=bound))
    (log,) = [o for o in outs if isinstance(o, Logged)]
    assert log.code == InternalError.code and "no bound explains" in log.message
    assert job in d.engine.jobs and d.engine.tasks["a"].state.value != "cancelled"  # nothing changed


def test_old_encodings_are_unchanged_and_the_fields_round_trip() -> None:
    assert encode(PlanFinished(5, 7)) == b'{"type":"plan_finished","time_ns":5,"job":7}'
    ev = PlanFinished(5, 7, waited_ms=21_000, max_wait_ms=20_000)
    assert EVENT_DECODER.decode(encode(ev)) == ev


def test_an_expiry_replays_byte_for_byte_without_running_the_job(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d = office()
    d.request("a", AssignTask("office", "lobby", "lab"))
    (job,) = d.jobs
    d.request("b", AssignTask("office", "storage", "workshop"))
    expire(d, job)
    while d.jobs:
        d.finish()
    expected = output_bytes(d.outputs)
    events = [EVENT_DECODER.decode(encode(e)) for e in d.events]
    counter = RunCounter(monkeypatch)
    assert output_bytes(replay(events)) == expected
    assert job not in counter.ran and counter.ran
    record(d, tmp_path)
    (rec,) = open_recordings([tmp_path])
    report = check(rec)
    assert report.ok, "\n".join(report.lines())
