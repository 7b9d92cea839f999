"""Resume (:mod:`planner_svc.record.resume`): the engine rebuilt from a killed writer's
recording is the engine that acted on those events, the unfinished jobs are the ones whose
``StartPlan`` has no ``PlanFinished``, and the continued recording is one run."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from planner_svc.errors import InvalidRequest
from planner_svc.fleet.engine import Engine
from planner_svc.messages import Inbound, PlanFinished, SendKnowledge, SendReply, SendUpdate, StartPlan
from planner_svc.record import Recorder, RecordingError, RecordOptions, open_recordings
from planner_svc.record.errors import RecordingBusy
from planner_svc.record.format import CANONICAL
from planner_svc.record.resume import has_recording, resume
from replay.check import check
from tests.unit.record.test_record_writer import fleet_run, record


def _killed_at(n: int, tmp_path: Path) -> Path:
    """The fleet run's live file as a SIGKILL after ``n`` events leaves it, alone in a directory."""
    d = fleet_run()
    rec = Recorder(tmp_path / "live", d.engine.config, options=RecordOptions())
    for ev, outs in list(zip(d.events, d.outputs, strict=True))[:n]:
        rec(ev, outs)
    (path,) = rec.paths
    killed = tmp_path / "killed"
    killed.mkdir()
    shutil.copyfile(path, killed / path.name)  # no summary, no footer
    rec.close()
    return killed


def test_the_rebuilt_engine_is_the_one_that_saw_the_events(tmp_path: Path) -> None:
    d = fleet_run()

    def pending(n: int) -> set[int]:
        started = {o.job for outs in d.outputs[:n] for o in outs if isinstance(o, StartPlan)}
        return started - {ev.job for ev in d.events[:n] if isinstance(ev, PlanFinished)}

    def answered(i: int) -> bool:  # (flushed before its answer left: on disk at a kill)
        return any(isinstance(o, SendReply | SendUpdate | SendKnowledge) for o in d.outputs[i])

    first = next(i for i, ev in enumerate(d.events) if isinstance(ev, PlanFinished))
    n = next(i + 1 for i in range(first, len(d.events)) if answered(i) and len(pending(i + 1)) >= 2)
    directory = _killed_at(n, tmp_path)
    point = resume(directory)
    ref = Engine(d.engine.config)
    for ev in d.events[:n]:
        ref.apply(ev)
    assert point.events == n and point.outputs == sum(map(len, d.outputs[:n]))
    assert point.last_time == d.events[n - 1].time_ns and point.segment == 0
    assert CANONICAL.encode(point.engine.status()) == CANONICAL.encode(ref.status())
    for m in ("office", "figure2"):
        assert point.engine.knowledge_snapshot(m) == ref.knowledge_snapshot(m)
    assert point.pending_jobs == tuple(sorted(pending(n)))
    assert point.recovered is not None and point.recovered.problem is not None
    (seg,) = open_recordings([directory])[0].segments
    list(seg.entries())
    assert seg.finished and seg.chunked  # recovered: finished and indexed
    rid = max(ev.rid or 0 for ev in d.events[:n] if isinstance(ev, Inbound))
    assert point.max_rid == rid


def test_the_continued_recording_is_one_run_that_replays(tmp_path: Path) -> None:
    d = fleet_run()
    n = len(d.events) // 2
    directory = _killed_at(n, tmp_path)
    point = resume(directory)
    rec = Recorder(directory, point.engine.config, run_id=point.run.run_id)
    rec.continue_at(
        segment=point.segment,
        events=point.events,
        outputs=point.outputs,
        last_time=point.last_time,
        maps=point.maps,
    )
    for ev, outs in list(zip(d.events, d.outputs, strict=True))[n:]:
        rec(ev, outs)
    rec.close()
    (r,) = open_recordings([directory])
    assert [s.run.segment for s in r.segments] == [0, 1]
    assert r.segments[1].run.first_event == n + 1
    assert [e.event for e in r.entries()] == d.events
    report = check(r)
    assert report.ok and report.events == len(d.events), "\n".join(report.lines())
    with pytest.raises(InvalidRequest, match="before its first event"):
        rec.continue_at(segment=0, events=0, outputs=0, last_time=0, maps={})


def test_what_cannot_be_resumed_is_refused(tmp_path: Path) -> None:
    d = fleet_run()
    assert not has_recording(tmp_path / "nothing")
    two = tmp_path / "two"
    record(d, two)
    record(d, two)
    with pytest.raises(RecordingError, match="2 recorded runs"):
        resume(two)
    live = Recorder(tmp_path / "live", d.engine.config)
    live(d.events[0], d.outputs[0])
    try:
        with pytest.raises(RecordingBusy):
            resume(tmp_path / "live")
    finally:
        live.close()
    (path,) = record(d, tmp_path / "bad").paths
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(RecordingError) as info:
        resume(tmp_path / "bad")
    assert type(info.value) is RecordingError and str(path) in str(info.value)


def test_serve_resume_refuses_before_it_opens_a_session(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from planner_svc.cli.serve import serve_main

    monkeypatch.delenv("PLANNER_SVC_RECORD", raising=False)
    listen = ["--listen", "tcp/127.0.0.1:1"]  # (never opened: every case is refused before)

    def refused(*argv: str) -> str:
        assert serve_main([*listen, *argv]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error [") and len(err.strip().splitlines()) == 1, err
        return err

    assert "needs a recording" in refused("--resume")
    assert "needs a recording" in refused("--record", str(tmp_path), "--no-record", "--resume")
    d = fleet_run()
    record(d, tmp_path / "rec")
    err = refused("--record", str(tmp_path / "rec"), "--resume", "--budget", "7")
    assert err.startswith("error [invalid_request]") and "same options" in err
    (tmp_path / "two").mkdir()
    for p in (tmp_path / "rec").iterdir():
        shutil.copyfile(p, tmp_path / "two" / p.name)
    record(d, tmp_path / "two")
    assert refused("--record", str(tmp_path / "two"), "--resume").startswith("error [recording_invalid]")
