"""``recover``: a file whose writer was killed becomes a valid indexed file that replays."""

from __future__ import annotations

import shutil
from pathlib import Path

import msgspec
import pytest
from mcap.reader import make_reader
from planner_replay.check import check
from planner_replay.cli import main as replay_main

from planner_svc.fleet.jobs import EngineConfig
from planner_svc.record import (
    Recorder,
    RecordingError,
    RecordOptions,
    Segment,
    compact,
    open_recordings,
    recover,
)
from planner_svc.record.errors import RecordingBusy
from planner_svc.record.format import CANONICAL, OutputRecord, Time, config_from_json
from planner_svc.record.scene import SCENE_TOPIC
from tests.unit.record.test_record_writer import fleet_run, record


def _killed(tmp_path: Path, n_events: int) -> Path:
    """A recording whose writer stopped (never closed) after ``n_events`` events."""
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions())
    for ev, outs in list(zip(d.events, d.outputs, strict=True))[:n_events]:
        rec(ev, outs)
    # as if killed: copy what is on disk now, without closing the writer
    (path,) = rec.paths
    killed = tmp_path / "killed" / path.name
    killed.parent.mkdir()
    shutil.copyfile(path, killed)
    rec.close()
    return killed


def test_recover_in_place_keeps_every_event_and_makes_an_indexed_file(tmp_path: Path) -> None:
    d = fleet_run()
    n = len(d.events) - 5
    killed = _killed(tmp_path, n)
    with open(killed, "rb") as f, pytest.raises(Exception):  # noqa: B017 (any: the seeking reader fails)
        list(make_reader(f).iter_messages())
    report = recover(killed)
    assert report.written == killed and report.events == n and report.dropped == 0
    assert report.backup == killed.with_name(killed.name + ".orig") and report.backup.exists()
    with open(killed, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        assert summary is not None and summary.statistics is not None
        scene = {c.id for c in summary.channels.values() if c.topic == SCENE_TOPIC}
        counts = summary.statistics.channel_message_counts
        assert len(scene) == 1 and counts[next(iter(scene))] > 0  # the recovered file gets a scene
        assert sum(v for k, v in counts.items() if k not in scene) == n + sum(map(len, d.outputs[:n]))
        names = [m.name for m in r.iter_metadata()]
    assert names[0] == "run" and "recovered" in names and names.count("map") == 2
    seg = Segment.open(killed)
    assert len(list(seg.entries())) == n and seg.finished and seg.problem is None
    assert seg.recovered is not None and seg.recovered["events"] == str(n)
    (rec,) = open_recordings([killed.parent])  # the .orig backup is not picked up
    report2 = check(rec)
    assert report2.ok and report2.events == n, report2.lines()
    assert "nothing to recover" in recover(killed).describe()  # idempotent


def test_recover_to_another_file_and_drop_an_event_cut_mid_way(tmp_path: Path) -> None:
    """A live file cut right after an event's first output: that event is incomplete, and
    dropped with its output."""
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions(compact=False))
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
    rec.close()
    (path,) = rec.paths
    i = next(i for i, outs in enumerate(d.outputs) if i > 3 and len(outs) >= 2)
    first = sum(map(len, d.outputs[:i])) + 1  # the output seq of event i+1's first output
    envelope = CANONICAL.encode(OutputRecord(first, i + 1, 0, d.outputs[i][0], Time.of(d.events[i].time_ns)))
    data = path.read_bytes()
    at = data.index(envelope) + len(envelope)  # the end of that message record
    cut = tmp_path / "cut" / path.name
    cut.parent.mkdir()
    cut.write_bytes(data[:at])
    out = tmp_path / "fixed.mcap"
    report = recover(cut, out)
    assert report.written == out and report.events == i and report.dropped == 2  # the event and its output
    assert cut.exists() and not cut.with_name(cut.name + ".orig").exists()
    (r,) = open_recordings([out])
    assert [e.seq for e in r.entries()] == list(range(1, i + 1)) and r.notes == []
    assert check(r).ok


def test_recover_refuses_what_is_not_a_recording(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 10)
    with pytest.raises(RecordingError):
        recover(p)
    assert not list(tmp_path.glob("*.recovering"))


def test_a_live_recording_is_locked_and_cannot_be_split(tmp_path: Path) -> None:
    """The writer holds the file's OS lock: recover and compact refuse it, and nothing is
    renamed (the issue: recover on a live file split it into .orig and a short copy)."""
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions(flush_every=1))
    for ev, outs in zip(d.events[:20], d.outputs[:20], strict=True):
        rec(ev, outs)
    (path,) = rec.paths
    for fn in (recover, compact):
        with pytest.raises(RecordingBusy, match="live process"):
            fn(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    assert replay_main(["recover", str(tmp_path)]) == 2
    for ev, outs in zip(d.events[20:], d.outputs[20:], strict=True):  # it keeps recording
        rec(ev, outs)
    rec.close()
    (r,) = open_recordings([tmp_path])
    assert sum(1 for _ in r.entries()) == len(d.events) and r.incomplete is None


def test_recover_after_a_kill_during_rotation_indexes_every_segment(tmp_path: Path) -> None:
    """Killed while segment 0 waited for its compaction (finished, unchunked, a stale
    temporary beside it) and segment 1 was live: recover leaves both indexed, no temporary."""
    d = fleet_run()
    full = tmp_path / "full"
    rec = record(d, full, max_bytes=30_000, compact=False)
    assert len(rec.paths) >= 2
    first, last = rec.paths[0], rec.paths[-1]
    (full / (first.name + ".rewriting")).write_bytes(first.read_bytes()[:5000])  # killed mid-rewrite
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 2])  # the live one, killed
    assert replay_main(["recover", str(full)]) == 0
    assert not list(full.glob("*.rewriting"))
    (r,) = open_recordings([full])
    n = sum(1 for _ in r.entries())
    assert 0 < n < len(d.events) and r.incomplete is None
    for seg in r.segments:
        assert seg.finished and (seg.chunked or seg.events == 0), seg.path  # (no message: no chunk)
        with open(seg.path, "rb") as f:  # the independent reader finds the index
            summary = make_reader(f).get_summary()
            assert summary is not None and (summary.chunk_indexes or seg.events == 0)


def test_configurations_that_replay_cannot_reproduce_are_refused() -> None:
    cfg = msgspec.json.encode(msgspec.to_builtins(EngineConfig(default_budget=-5)))
    with pytest.raises(RecordingError, match="no service runs"):
        config_from_json(cfg.decode(), None, "x.mcap")
