"""A recording with :class:`Refused` events (requests refused at a scheduling bound, issue 15):
``planner-replay check`` replays them byte for byte and notices a forged one, ``info`` counts
them, and a resume continues request ids after the largest refused one."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from planner_svc.fleet.driver import SyncDriver
from planner_svc.messages import AssignTask, Event, Inbound, NextAction, Refused
from planner_svc.model import load_map
from planner_svc.record import Recorder, RecordOptions, open_recordings
from planner_svc.record.resume import resume
from replay.check import check
from replay.info import summarize
from tests.paths import EXAMPLES

OFFICE = load_map(EXAMPLES / "office.json")


def _run() -> SyncDriver:
    d = SyncDriver()
    d.load("office", OFFICE.spec)
    d.request("a", AssignTask("office", "lobby", "lab"))
    d.apply(
        Refused(
            d.now(),
            "b",
            AssignTask("office", "lobby", "lab"),
            "max_queued_jobs",
            257,
            256,
            "jobs waiting",
            50,
        )
    )
    d.apply(
        Refused(
            d.now(), "a", NextAction("lobby"), "max_jobs_per_agent", 5, 4, "planning jobs of agent 'a'", 51
        )
    )
    d.request("c", AssignTask("office", "lobby", "lab"))
    return d


def _record(d: SyncDriver, directory: Path, events: Sequence[Event] | None = None) -> None:
    rec = Recorder(directory, d.engine.config, options=RecordOptions())
    for ev, outs in zip(events or d.events, d.outputs, strict=True):
        rec(ev, outs)
    rec.close()


def test_refusals_replay_and_are_counted_and_resume_continues_after_them(tmp_path: Path) -> None:
    d = _run()
    _record(d, tmp_path / "r")
    (rec,) = open_recordings([tmp_path / "r"])
    report = check(rec)
    assert report.ok, "\n".join(report.lines())
    events = summarize(rec)["events_by_type"]
    assert events["refused:max_queued_jobs"] == 1 and events["refused:max_jobs_per_agent"] == 1
    inbound = max(ev.rid or 0 for ev in d.events if isinstance(ev, Inbound))
    assert inbound < 50
    assert resume(tmp_path / "r").max_rid == 51


def test_a_forged_refusal_is_a_mismatch(tmp_path: Path) -> None:
    """A recorded refusal whose event says another bound than its reply does not replay."""
    d = _run()
    events = [
        Refused(ev.time_ns, ev.agent, ev.request, ev.limit, ev.value, ev.bound - 1, ev.what, ev.rid)
        if isinstance(ev, Refused) and ev.limit == "max_queued_jobs"
        else ev
        for ev in d.events
    ]
    _record(d, tmp_path / "f", events)
    (rec,) = open_recordings([tmp_path / "f"])
    report = check(rec)
    assert not report.ok
    assert any("refused at max_queued_jobs" in line for line in report.lines()), report.lines()
