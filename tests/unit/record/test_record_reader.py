"""Reading recordings: cut files, foreign or newer files, missing segments, and our streaming
MCAP reader against the official ``mcap`` Python reader."""

from __future__ import annotations

import io
import json
import struct
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import NonSeekingReader
from mcap.writer import CompressionType, Writer

from planner_svc.record import Recorder, RecordingError, RecordingIncomplete, RecordingTooNew, open_recordings
from planner_svc.record.format import (
    CANONICAL,
    EVENT_SCHEMA,
    FORMAT_VERSION,
    OUTPUT_SCHEMA,
    EventRecord,
    OutputRecord,
    Time,
    record_schema,
)
from planner_svc.record.mcapread import McapRecords, Message
from planner_svc.record.reader import Segment
from tests.unit.record.test_record_writer import fleet_run, record


def _run_meta(**over: str) -> dict[str, str]:
    d = fleet_run()
    meta = Recorder(None, d.engine.config, stream=io.BytesIO(), run_id="r1").run_metadata()
    meta.update(over)
    return meta


def craft(
    path: Path, meta: dict[str, str] | None, events: list[tuple[bytes, list[bytes]]], finish: bool = True
) -> Path:
    """A file written with the official writer: ``run`` metadata ``meta`` (none: no run record)
    and ``events`` (envelope bytes of each event and of its outputs)."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, use_chunking=finish)  # unfinished: as live
        w.start()
        if meta is not None:
            w.add_metadata("run", meta)
        s1 = w.register_schema(EVENT_SCHEMA, "jsonschema", record_schema(EventRecord))
        s2 = w.register_schema(OUTPUT_SCHEMA, "jsonschema", record_schema(OutputRecord))
        c1 = w.register_channel("/planner/events", "json", s1)
        c2 = w.register_channel("/planner/outputs", "json", s2)
        for ev, outs in events:  # MCAP sequence and times as the format has them
            doc = json.loads(ev)
            t = doc["event"]["time_ns"]
            w.add_message(c1, log_time=t, data=ev, publish_time=t, sequence=doc["seq"])
            for o in outs:
                w.add_message(c2, log_time=t, data=o, publish_time=t, sequence=json.loads(o)["seq"])
        if finish:
            w.finish()
        else:
            w.flush()
    return path


def _envelopes(n: int, version: int = FORMAT_VERSION) -> list[tuple[bytes, list[bytes]]]:
    """The first ``n`` events of the fleet run as format ``version`` writes them (``@2``: with
    the event's time as ``{sec, nsec}``)."""
    d = fleet_run()
    out = []
    k = 0
    for i, (ev, outs) in enumerate(zip(d.events[:n], d.outputs[:n], strict=True)):
        t = Time.of(ev.time_ns) if version >= 2 else None
        rec = [CANONICAL.encode(OutputRecord(k + j + 1, i + 1, j, o, t)) for j, o in enumerate(outs)]
        k += len(outs)
        out.append((CANONICAL.encode(EventRecord(i + 1, len(outs), ev, t)), rec))
    return out


def test_format_1_without_times_reads_and_format_2_needs_its_times(tmp_path: Path) -> None:
    """``@1`` envelopes have no ``time``; ``@2`` ones must carry the event's exact time."""
    old = _run_meta(format="planner-svc/recording@1")
    (r,) = open_recordings([craft(tmp_path / "v1.mcap", old, _envelopes(6, version=1))])
    assert r.run.version == 1 and len(list(r.entries())) == 6
    (r,) = open_recordings([craft(tmp_path / "v2.mcap", _run_meta(), _envelopes(6))])
    assert r.run.version == 2 and [e.event for e in r.entries()] == fleet_run().events[:6]
    for name, meta, env in (
        ("v2-untimed", _run_meta(), _envelopes(6, version=1)),
        ("v1-timed", old, _envelopes(6)),
    ):
        (r,) = open_recordings([craft(tmp_path / f"{name}.mcap", meta, env)])
        with pytest.raises(RecordingError, match="time"):
            list(r.entries())
    ev, outs = _envelopes(1)[0]
    doc = json.loads(ev)
    doc["time"]["nsec"] += 1  # one nanosecond off its event's time_ns
    (r,) = open_recordings([craft(tmp_path / "off.mcap", _run_meta(), [(json.dumps(doc).encode(), outs)])])
    with pytest.raises(RecordingError, match="corrupt"):
        list(r.entries())


def test_a_file_cut_anywhere_reads_as_a_prefix_of_complete_events(tmp_path: Path) -> None:
    """Every cut of a recording (as if the writer was killed while writing that byte) reads
    without an exception, yields complete events that are a prefix of the run, and says that
    the file is not finished."""
    d = fleet_run()
    rec = record(d, tmp_path / "full", compact=False)  # as the live file is written
    data = rec.paths[0].read_bytes()
    expected = [[CANONICAL.encode(o) for o in outs] for outs in d.outputs]
    cut = tmp_path / "cut.mcap"
    seen_counts = set()
    header_end = 200  # below this the run metadata itself is cut: not a recording (yet)
    step = max(1, (len(data) - header_end) // 300) | 1  # about 300 cuts, odd: they fall everywhere
    # the footer (the last 37 bytes: record header, summary start, ...) says where the summary
    # starts; the 13-byte data end record is just before it, written in one write with it
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - 20)
    data_end = summary_start - 13
    assert data[data_end] == 0x0F
    refused = 0
    for n in [*range(header_end, len(data) - 1, step), data_end, data_end + 1, len(data) - 1]:
        cut.write_bytes(data[:n])
        try:
            seg = Segment.open(cut)
        except RecordingError:
            assert n < 2_000, n  # only while the run metadata itself is cut
            continue
        if n > data_end:  # the data end record was written: a finished file cut short, not a kill
            with pytest.raises(RecordingError, match=r"data end record|cut off|after the data end"):
                list(seg.entries())
            refused += 1
            continue
        got = list(seg.entries())
        assert all(e.complete for e in got[:-1])  # only the last can be cut off mid-event
        got = [e for e in got if e.complete]
        assert [e.outputs for e in got] == expected[: len(got)]
        assert not seg.finished and seg.problem is not None and "recover" in seg.problem
        seen_counts.add(len(got))
    assert len(seen_counts) > len(d.events) // 2  # the cuts fell all over the file
    assert max(seen_counts) == len(d.events)  # a cut just before the data end loses no event
    assert refused >= 2


def test_a_compacted_file_cut_anywhere_is_refused_not_read_short(tmp_path: Path) -> None:
    """A compacted file is written whole and renamed into place: cut short, it is damaged (the
    issue's "OK: 0 events" for a compacted file truncated inside a chunk)."""
    d = fleet_run()
    rec = record(d, tmp_path / "full", chunk_size=4096)  # compacted in small chunks
    data = rec.paths[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    tried = 0
    for n in range(2_000, len(data), max(1, len(data) // 150) | 1):
        cut.write_bytes(data[:n])
        with pytest.raises(RecordingError) as info:
            list(Segment.open(cut).entries())
        assert str(cut) in str(info.value) and "byte" in str(info.value)
        tried += 1
    assert tried > 100


def test_an_event_cut_off_after_some_of_its_outputs_is_set_aside(tmp_path: Path) -> None:
    env = _envelopes(len(fleet_run().events))
    i = next(i for i, (_, outs) in enumerate(env) if i > 2 and len(outs) >= 2)
    ev, outs = env[i]
    env = [*env[:i], (ev, outs[:1])]
    (r,) = open_recordings([craft(tmp_path / "x.mcap", _run_meta(), env, finish=False)])
    got = list(r.entries())
    assert len(got) == i
    assert any(f"event {i + 1}: only 1 of its {len(outs)} outputs" in n for n in r.notes)


def test_files_that_are_not_recordings_or_are_too_new(tmp_path: Path) -> None:
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, this is not an mcap file at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        open_recordings([junk])
    with pytest.raises(RecordingError, match="no run metadata"):
        open_recordings([craft(tmp_path / "plain.mcap", None, [])])
    with pytest.raises(RecordingError, match="not a planner-svc recording"):
        open_recordings([craft(tmp_path / "other.mcap", _run_meta(format="rosbag@3"), [])])
    with pytest.raises(RecordingTooNew) as too_new:
        open_recordings(
            [craft(tmp_path / "new.mcap", _run_meta(format="planner-svc/recording@3", software="9.0"), [])]
        )
    assert "planner-svc/recording@3 by planner-svc 9.0" in str(too_new.value) and "upgrade" in str(
        too_new.value
    )
    cfg = json.loads(_run_meta()["engine_config"])
    cfg["quantum_mode"] = True
    text = json.dumps(cfg, sort_keys=True, separators=(",", ":"))
    from planner_svc.record.format import config_sha256

    meta = _run_meta(engine_config=text, engine_config_sha256=config_sha256(text))
    with pytest.raises(RecordingTooNew, match="field this version does not know"):
        open_recordings([craft(tmp_path / "cfg.mcap", meta, [])])
    with pytest.raises(RecordingError, match="does not match its sha256"):
        open_recordings([craft(tmp_path / "sha.mcap", _run_meta(engine_config_sha256="0" * 64), [])])
    # an event with a field this version does not know (a newer writer)
    ev, outs = _envelopes(1)[0]
    doc = json.loads(ev)
    doc["event"]["spec"]["colour"] = "blue"
    newer = _run_meta(software="99.0.0")
    (r,) = open_recordings([craft(tmp_path / "field.mcap", newer, [(json.dumps(doc).encode(), outs)])])
    with pytest.raises(RecordingTooNew, match="newer planner-svc"):
        list(r.entries())
    # ... the same from this version's own writer is damage (a renamed key), not "too new"
    (r,) = open_recordings([craft(tmp_path / "key.mcap", _run_meta(), [(json.dumps(doc).encode(), outs)])])
    with pytest.raises(RecordingError, match="corrupt event record") as info:
        list(r.entries())
    assert type(info.value) is RecordingError and "key.mcap" in str(info.value) and "byte" in str(info.value)
    with pytest.raises(OSError):
        open_recordings([tmp_path / "missing.mcap"])


def test_an_old_file_without_new_optional_fields_still_reads(tmp_path: Path) -> None:
    """Fields with defaults may be missing (what an older writer wrote): they take defaults."""
    meta = _run_meta()
    del meta["seeds"], meta["maps"], meta["python"], meta["recorder"]
    cfg = json.loads(meta["engine_config"])
    del cfg["inline_decisions"]  # as if written before this option existed
    text = json.dumps(cfg, sort_keys=True, separators=(",", ":"))
    from planner_svc.record.format import config_sha256

    meta.update(engine_config=text, engine_config_sha256=config_sha256(text))
    (r,) = open_recordings([craft(tmp_path / "old.mcap", meta, _envelopes(4))])
    assert r.run.config.inline_decisions == ("exact",) and r.run.seeds == {}
    assert len(list(r.entries())) == 4


def test_segments_are_joined_and_a_missing_one_is_named(tmp_path: Path) -> None:
    d = fleet_run()
    rec = record(d, tmp_path, max_bytes=2_000)
    (r,) = open_recordings(list(reversed(rec.paths)))  # any order of files
    assert [s.run.segment for s in r.segments] == list(range(len(rec.paths)))
    rec.paths[1].unlink()
    with pytest.raises(RecordingIncomplete, match=r"segment\(s\) \[1\] missing"):
        open_recordings([tmp_path])
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match=r"no \.mcap files"):
        open_recordings([tmp_path / "empty"])


def test_two_runs_in_one_directory_are_two_recordings(tmp_path: Path) -> None:
    d = fleet_run()
    record(d, tmp_path)
    record(d, tmp_path)
    recs = open_recordings([tmp_path])
    assert len(recs) == 2 and recs[0].run.run_id != recs[1].run.run_id


def _official(path: Path) -> list[tuple[int, int, int, int, bytes]]:
    with open(path, "rb") as f:
        return [
            (m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
            for _, _, m in NonSeekingReader(f).iter_messages(log_time_order=False)
        ]


@pytest.mark.parametrize(
    "opts",
    [
        {},
        {"compact": False},
        {"compression": "lz4", "flush_every": 0, "chunk_size": 2048},
        {"compression": "none", "flush_every": 0, "chunk_size": 1 << 20},
    ],
)
def test_our_streaming_reader_agrees_with_the_official_reader(tmp_path: Path, opts: dict[str, Any]) -> None:
    rec = record(fleet_run(), tmp_path, **opts)
    (path,) = rec.paths
    stream = McapRecords(path)
    ours = [
        (m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
        for m in stream
        if isinstance(m, Message)
    ]
    assert stream.finished and stream.problem is None
    assert ours == _official(path)


def test_our_streaming_reader_reads_unchunked_files(tmp_path: Path) -> None:
    path = tmp_path / "flat.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        cid = w.register_channel("/x", "json", 0)
        for i in range(5):
            w.add_message(cid, log_time=i, data=b'{"i":%d}' % i, publish_time=i, sequence=i)
        w.finish()
    ours = [
        (m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
        for m in McapRecords(path)
        if isinstance(m, Message)
    ]
    assert ours == _official(path)


def test_a_record_nested_too_deeply_is_damage_not_a_crash() -> None:
    """msgspec recurses into an output's raw JSON: 100k levels were a RecursionError (issue 15)."""
    from planner_svc.record import reader

    class _Stream:
        def where(self) -> str:
            return "chunk 1"

    deep = b'{"output":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    with pytest.raises(RecordingError, match="nested too deeply"):
        reader._decode_output(deep, _Stream(), "x.mcap", False)  # type: ignore[arg-type]
