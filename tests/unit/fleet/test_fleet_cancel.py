"""The cancel contract (issue 15): ``Engine.wanted`` and ``PlanFinished(cancelled=True)``.

A job the engine no longer wants (its task ended, was replaced, or a newer job superseded it)
may be stopped by its runner; the engine then drops it without running or caching it, and a
replay of the recorded events does the same (it never runs the job)."""

from __future__ import annotations

from pathlib import Path

import pytest
from planner_replay.check import check

from planner_svc.fleet.driver import SyncDriver, output_bytes, replay
from planner_svc.fleet.jobs import PlanJob
from planner_svc.messages import (
    EVENT_DECODER,
    AssignTask,
    CancelTask,
    ErrorReply,
    Logged,
    NextAction,
    PlanDone,
    PlanFinished,
    SendReply,
    TaskAssigned,
    encode,
)
from planner_svc.model import load_map
from planner_svc.record import open_recordings
from tests.paths import EXAMPLES
from tests.unit.record.test_record_writer import record

OFFICE = load_map(EXAMPLES / "office.json")


def office() -> SyncDriver:
    d = SyncDriver(auto_plan=False)
    d.load("office", OFFICE.spec)
    return d


class RunCounter:
    """Counts the plan jobs run (wraps :meth:`PlanJob.run`)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.ran: list[int] = []
        real = PlanJob.run

        def run(job: PlanJob, stop: object = None) -> object:
            self.ran.append(job.job)
            return real(job)

        monkeypatch.setattr(PlanJob, "run", run)


def cancelled_run() -> tuple[SyncDriver, int]:
    """Agent a's first job is superseded by a new assignment, then reported cancelled; b's plan
    runs normally; a's second plan runs."""
    d = office()
    d.request("a", AssignTask("office", "lobby", "lab"))
    (first,) = d.jobs
    assert d.engine.wanted(first)
    d.request("b", AssignTask("office", "storage", "workshop"))
    d.request("a", AssignTask("office", "hall_e", "yard"))  # supersedes a's first task
    assert not d.engine.wanted(first)
    d.cancel(first)
    while d.jobs:
        d.finish()
    return d, first


def test_a_job_is_wanted_until_its_task_moves_on() -> None:
    d = office()
    d.request("a", AssignTask("office", "lobby", "lab"))
    (job,) = d.jobs
    assert d.engine.wanted(job) and not d.engine.wanted(job + 1)
    d.request("a", CancelTask())
    assert not d.engine.wanted(job)
    d.finish()
    assert not d.engine.wanted(job)  # (finished: not running)


def test_a_cancelled_job_is_neither_run_nor_cached(monkeypatch: pytest.MonkeyPatch) -> None:
    counter = RunCounter(monkeypatch)
    d = office()
    d.request("a", AssignTask("office", "lobby", "lab"))
    rid = d.last_rid
    (job,) = d.jobs
    d.request("a", CancelTask())
    outs = d.cancel(job)
    assert counter.ran == [] and len(d.engine.cache) == 0 and job not in d.engine.jobs
    (done,) = outs
    assert isinstance(done, PlanDone) and not done.used and done.job == job
    assert done.note is not None and done.note.startswith("cancelled")
    assert done.summary.status == "failed" and done.summary.error == "cancelled"
    waiting = d.answer(rid)  # the waiting assign was answered by the cancel
    assert isinstance(waiting, ErrorReply) and waiting.code == "no_active_task"
    # the same task again: nothing was cached, so a new job runs
    d.request("a", AssignTask("office", "lobby", "lab"))
    assert len(d.jobs) == 1


def test_a_cancelled_report_for_a_wanted_job_is_a_caller_bug_and_the_job_runs() -> None:
    d = office()
    a = d.request("a", AssignTask("office", "lobby", "lab"))
    assert a is None
    rid = d.last_rid
    (job,) = d.jobs
    outs = d.cancel(job)  # the job is still wanted
    logs = [o for o in outs if isinstance(o, Logged)]
    assert logs and logs[0].code == "internal" and "still wanted" in logs[0].message
    assert isinstance(d.answer(rid), TaskAssigned)  # the agent got its plan all the same
    assert [o.used for o in outs if isinstance(o, PlanDone)] == [True]


def test_a_cancelled_outcome_without_the_flag_does_not_fit() -> None:
    from planner_svc.errors import Cancelled

    d = office()
    d.request("a", AssignTask("office", "lobby", "lab"))
    rid = d.last_rid
    (job,) = d.jobs
    d.jobs.remove(job)
    outs = d.engine.apply(PlanFinished(d.now(), job), Cancelled("stopped"))
    assert any(isinstance(o, Logged) and o.code == "internal" for o in outs)
    assert any(isinstance(o, SendReply) and o.rid == rid and isinstance(o.answer, TaskAssigned) for o in outs)


def test_the_flag_is_omitted_when_false_so_old_recordings_stay_identical() -> None:
    assert encode(PlanFinished(5, 7)) == b'{"type":"plan_finished","time_ns":5,"job":7}'
    data = encode(PlanFinished(5, 7, cancelled=True))
    assert data == b'{"type":"plan_finished","time_ns":5,"job":7,"cancelled":true}'
    assert EVENT_DECODER.decode(data) == PlanFinished(5, 7, True)


def test_replay_reproduces_a_cancelled_job_without_running_it(monkeypatch: pytest.MonkeyPatch) -> None:
    d, first = cancelled_run()
    expected = output_bytes(d.outputs)
    events = [EVENT_DECODER.decode(encode(e)) for e in d.events]
    counter = RunCounter(monkeypatch)
    assert output_bytes(replay(events)) == expected
    assert first not in counter.ran and counter.ran  # the other jobs did run


def test_a_recording_with_a_cancelled_job_replays_byte_for_byte(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    d, first = cancelled_run()
    d.request("b", NextAction("storage", ()))  # (an error or an answer: recorded either way)
    record(d, tmp_path)
    (rec,) = open_recordings([tmp_path])
    counter = RunCounter(monkeypatch)
    report = check(rec)
    assert report.ok, "\n".join(report.lines())
    assert first not in counter.ran
