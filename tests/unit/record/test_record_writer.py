"""The recorder: what it writes (read back with the official ``mcap`` Python reader), in which
order, with which metadata; rotation; the flush policy; failures; the commands' options.

:func:`fleet_run` and :func:`record` are shared with the other ``test_record*`` and
``test_replay*`` modules.
"""

from __future__ import annotations

import functools
import io
import json
import os
import random
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from mcap.reader import make_reader

from planner_svc import __version__
from planner_svc.cli import serve as commands
from planner_svc.errors import InvalidRequest
from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.sim import sample_world
from planner_svc.messages import (
    Action,
    AssignTask,
    CancelTask,
    Inbound,
    MapLoaded,
    NextAction,
    PlanFinished,
    PlanUpdate,
    SendReply,
    SendUpdate,
    StartPlan,
    SwitchReport,
)
from planner_svc.model import load_map
from planner_svc.record import Recorder, RecordOptions, open_recordings
from planner_svc.record.format import (
    CANONICAL,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    FORMAT,
    OUTPUT_SCHEMA,
    OUTPUTS_TOPIC,
    canonical_config,
    config_sha256,
)
from planner_svc.record.mcapwrite import McapWriter
from planner_svc.record.reader import Segment
from planner_svc.record.writer import LIBRARY
from planner_svc.schemagen import foxglove_problems
from tests.paths import EXAMPLES, ROOT

OFFICE = load_map(EXAMPLES / "office.json")
FIG2 = load_map(EXAMPLES / "figure2.json")


def _walk_round_robin(d: SyncDriver, world: Any, agents: dict[str, str], max_rounds: int = 60) -> None:
    """Agents take turns, one hop each; plan updates make an agent ask again where it is."""
    at = dict(agents)
    route: dict[str, tuple[str, ...]] = {a: () for a in agents}
    done: set[str] = set()
    for _ in range(max_rounds):
        for a in sorted(set(agents) - done):
            if any(isinstance(u, PlanUpdate) for u in d.updates(a)):
                route[a] = ()
            if not route[a] or at[a] == route[a][-1]:
                ans = d.request(a, NextAction(at[a], world.observe(at[a])))
                assert isinstance(ans, Action), ans
                if ans.kind != "move":
                    done.add(a)
                    continue
                route[a] = ans.path
            nxt = route[a][route[a].index(at[a]) + 1]
            world.hop(at[a], nxt)
            at[a] = nxt
        if done == set(agents):
            return
    raise AssertionError(f"agents {sorted(set(agents) - done)} did not finish")


@functools.cache
def fleet_run(seed: int = 3) -> SyncDriver:
    """A multi-agent run on the office map (shared knowledge, planning jobs finished out of
    order, plan updates caused by other agents' discoveries, a scout's report, an error, a
    cancellation) and one agent on Figure 2.  Cached: treat it as read-only."""
    d = SyncDriver(auto_plan=False)
    d.load("office", OFFICE.spec)
    d.load("figure2", FIG2.spec)
    d.load("office", OFFICE.spec)  # reloaded unchanged: a logged no-op
    world = sample_world(OFFICE, random.Random(seed))
    tasks = {
        "a": ("lobby", "lab"),
        "b": ("storage", "workshop"),
        "c": ("hall_e", "yard"),
        "d": ("workshop", "lobby"),
    }
    for agent, (s, g) in tasks.items():
        d.request(agent, AssignTask("office", s, g))
    d.request("z", AssignTask("office", "lobby", "nowhere"))  # an error reply
    d.request("a", NextAction("lobby", world.observe("lobby")))  # waits for a's plan
    while d.jobs:
        d.finish(d.jobs[-1])  # the last started first
    d.auto_plan = True
    gate = OFFICE.switches[OFFICE.switch_index("yard-gate")]
    d.publish("scout", SwitchReport(gate.id, bool(world.on >> gate.index & 1), map="office", at="yard"))
    _walk_round_robin(d, world, {a: s for a, (s, _) in tasks.items()})
    d.request("f", AssignTask("figure2", "A", "B", seed=7))
    d.request("f", CancelTask("changed my mind"))
    d.request("f", NextAction("A"))  # no active task: an error reply
    return d


def record(
    d: SyncDriver, directory: Path | None = None, stream: io.BytesIO | None = None, **opts: Any
) -> Recorder:
    """Record the run of ``d`` (its events and outputs, in the engine's order) and close."""
    rec = Recorder(
        directory, d.engine.config, options=RecordOptions(**opts), seeds={"world": 3}, stream=stream
    )
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
    rec.close()
    return rec


def test_the_fleet_run_exercises_every_kind_of_event_and_output() -> None:
    d = fleet_run()
    kinds = {type(e.request).__name__ if isinstance(e, Inbound) else type(e).__name__ for e in d.events}
    assert kinds == {"MapLoaded", "AssignTask", "NextAction", "PlanFinished", "SwitchReport", "CancelTask"}
    outs = [o for os in d.outputs for o in os]
    assert any(isinstance(o, SendUpdate) and isinstance(o.update, PlanUpdate) for o in outs)
    assert any(isinstance(o, SendReply) and o.answer.__struct_config__.tag == "error" for o in outs)
    assert sum(isinstance(o, StartPlan) for o in outs) >= 5
    assert len({e.agent for e in d.events if isinstance(e, Inbound)}) >= 6


def test_the_official_reader_sees_run_metadata_schemas_channels_and_every_message(tmp_path: Path) -> None:
    d = fleet_run()
    rec = record(d, tmp_path, scene=False)  # (our two channels; the scene: test_record_scene)
    (path,) = rec.paths
    with open(path, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        assert header.library.startswith(f"{LIBRARY} + mcap-python/")  # compacted by the official writer
        assert f"planner-svc/{__version__}" == LIBRARY
        meta = {m.name: dict(m.metadata) for m in r.iter_metadata() if m.name == "run"}["run"]
        maps = [dict(m.metadata) for m in r.iter_metadata() if m.name == "map"]
        summary = r.get_summary()
        assert summary is not None and summary.statistics is not None
        msgs = list(r.iter_messages(log_time_order=False))
    assert meta["format"] == FORMAT and meta["software"] == __version__ and meta["segment"] == "0"
    assert meta["engine_config"] == canonical_config(d.engine.config).decode()
    assert json.loads(meta["engine_config"])["default_planner"] == "exact"
    assert meta["engine_config_sha256"] == config_sha256(meta["engine_config"])
    assert json.loads(meta["seeds"]) == {"world": 3} and json.loads(meta["maps"]) == {}
    # one map record per map that loaded (not for the unchanged reload), with the engine's digest
    assert [(m["map"], m["sha256"], m["event"]) for m in maps] == [
        ("office", d.engine.graph("office").digest, "1"),
        ("figure2", d.engine.graph("figure2").digest, "2"),
    ]
    schemas = {s.id: s for s in summary.schemas.values()}
    channels = {c.topic: c for c in summary.channels.values()}
    assert {s.name for s in schemas.values()} == {EVENT_SCHEMA, OUTPUT_SCHEMA}
    assert set(channels) == {EVENTS_TOPIC, OUTPUTS_TOPIC}
    validators = {}
    for topic, c in channels.items():
        assert c.message_encoding == "json" and c.metadata == {"format": FORMAT}
        s = schemas[c.schema_id]
        assert s.encoding == "jsonschema"
        doc = json.loads(s.data)
        assert foxglove_problems(doc) == []
        committed = "record_event" if topic == EVENTS_TOPIC else "record_output"
        assert doc == json.loads((ROOT / "schemas" / f"{committed}.schema.json").read_text())
        validators[c.id] = jsonschema.Draft202012Validator(doc)
    n_out = sum(map(len, d.outputs))
    stats = summary.statistics
    assert stats.channel_message_counts == {
        channels[EVENTS_TOPIC].id: len(d.events),
        channels[OUTPUTS_TOPIC].id: n_out,
    }
    # file order = engine order: each event, then its outputs; sequences 1, 2, ... per channel
    expect = []
    for i, (ev, outs) in enumerate(zip(d.events, d.outputs, strict=True)):
        expect.append((EVENTS_TOPIC, {"seq": i + 1, "outputs": len(outs)}, CANONICAL.encode(ev)))
        expect.extend(
            (OUTPUTS_TOPIC, {"event": i + 1, "index": j}, CANONICAL.encode(o)) for j, o in enumerate(outs)
        )
    assert len(msgs) == len(expect)
    seqs: dict[str, list[int]] = {EVENTS_TOPIC: [], OUTPUTS_TOPIC: []}
    last_time = 0
    for (_, channel, m), (topic, fields, payload) in zip(msgs, expect, strict=True):
        assert channel.topic == topic
        doc = json.loads(m.data)
        assert {k: doc[k] for k in fields} == fields
        inner = doc["event" if topic == EVENTS_TOPIC else "output"]
        assert CANONICAL.encode(inner) == payload or json.loads(payload) == inner
        assert doc["seq"] == m.sequence
        seqs[topic].append(m.sequence)
        assert m.log_time >= last_time
        last_time = m.log_time
        errors = list(validators[channel.id].iter_errors(doc))
        assert not errors, (topic, [e.message for e in errors])
    assert seqs[EVENTS_TOPIC] == list(range(1, len(d.events) + 1))
    assert seqs[OUTPUTS_TOPIC] == list(range(1, n_out + 1))


def test_log_time_is_the_event_time_and_never_goes_back() -> None:
    d = fleet_run()
    events = list(d.events)
    times = [1_000, 5_000, 3_000, 9_000]  # the clock stepped back once
    buf = io.BytesIO()
    rec = Recorder(None, d.engine.config, stream=buf)
    for ev, outs, t in zip(events, d.outputs, times, strict=False):
        rec(msgspec_replace(ev, time_ns=t), outs)
    rec.close()
    buf.seek(0)
    got = [
        (m.log_time, m.publish_time)
        for _, c, m in make_reader(buf).iter_messages()
        if c.topic == EVENTS_TOPIC
    ]
    assert got == [(1_000, 1_000), (5_000, 5_000), (5_000, 3_000), (9_000, 9_000)]


def msgspec_replace(ev: Any, **kw: Any) -> Any:
    import msgspec

    return msgspec.structs.replace(ev, **kw)


def test_rotation_by_size_makes_segments_that_read_as_one_recording(tmp_path: Path) -> None:
    d = fleet_run()
    rec = record(d, tmp_path, max_bytes=2_000)
    assert len(rec.paths) >= 4
    assert sorted(rec.compacted) == rec.paths  # rotated ones on a background thread, the last at close
    firsts = []
    for i, p in enumerate(rec.paths):
        assert p.name == f"planner-{rec.run_id}_{i:04d}.mcap"
        with open(p, "rb") as f:
            r = make_reader(f)  # every segment is finished and indexed
            meta = next(dict(m.metadata) for m in r.iter_metadata() if m.name == "run")
            assert r.get_summary() is not None
        assert meta["segment"] == str(i) and meta["run_id"] == rec.run_id
        first = int(meta["first_event"])
        firsts.append(first)
        # the maps loaded before a segment are named in its run metadata
        before = {e.map for e in d.events[: first - 1] if isinstance(e, MapLoaded)}
        assert json.loads(meta["maps"]) == {m: d.engine.graph(m).digest for m in before}
    assert firsts[0] == 1 and firsts == sorted(set(firsts))
    (recording,) = open_recordings([tmp_path])
    entries = list(recording.entries())
    assert [e.seq for e in entries] == list(range(1, len(d.events) + 1))
    assert [e.outputs for e in entries] == [[CANONICAL.encode(o) for o in outs] for outs in d.outputs]
    assert recording.notes == []


def test_rotation_by_event_time(tmp_path: Path) -> None:
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions(max_seconds=1.0, max_bytes=0))
    for i, (ev, outs) in enumerate(zip(d.events, d.outputs, strict=True)):
        rec(msgspec_replace(ev, time_ns=i * 400_000_000), outs)  # 0.4 s apart
    rec.close()
    per_file = []
    for p in rec.paths:
        seg = Segment.open(p)
        per_file.append([e.log_time for e in seg.entries()])
    assert all(ts[-1] - ts[0] >= 1e9 for ts in per_file[:-1])  # rotated once a file spans 1 s
    assert all(ts[-1] - ts[0] < 1.2e9 + 1 for ts in per_file)
    assert sum(map(len, per_file)) == len(d.events) and len(per_file) >= 5


def _events_on_disk(path: Path) -> int:
    return sum(1 for _ in Segment.open(path).entries())


@pytest.mark.parametrize("every", [1, 3, 0])
def test_flush_policy_bounds_what_a_kill_loses(tmp_path: Path, every: int) -> None:
    """While the recorder is open (as if killed now), the file on disk holds every answered
    event (every=1), all but at most 2 answered events (every=3), or nothing (every=0: one
    chunk, written when it fills or at close)."""
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions(flush_every=every))
    answered = 0
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
        if any(isinstance(o, SendReply | SendUpdate) or type(o).__name__ == "SendKnowledge" for o in outs):
            answered += 1
            on_disk = _events_on_disk(rec.paths[0])
            if every == 1:
                assert on_disk == rec.events  # everything, up to this answered event
            elif every == 3:
                answered_on_disk = sum(
                    1
                    for outs2 in d.outputs[:on_disk]
                    if any(
                        isinstance(o, SendReply | SendUpdate) or type(o).__name__ == "SendKnowledge"
                        for o in outs2
                    )
                )
                assert answered - answered_on_disk <= 2
            else:
                assert on_disk == 0
    rec.close()
    assert _events_on_disk(rec.paths[0]) == len(d.events)


def test_fsync_after_every_answered_event(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """With ``fsync`` (and the default flush policy) the file is synced once per answered
    event, each time with that event already in it, and once when it is finished."""
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions(fsync=True, compact=False))
    synced: list[int] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        synced.append(_events_on_disk(rec.paths[0]))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    answered = []
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
        if any(isinstance(o, SendReply | SendUpdate) or type(o).__name__ == "SendKnowledge" for o in outs):
            answered.append(rec.events)
    rec.close()
    assert answered and synced == [*answered, len(d.events)]
    (recording,) = open_recordings([tmp_path])
    expected = [[CANONICAL.encode(o) for o in outs] for outs in d.outputs]
    assert [e.outputs for e in recording.entries()] == expected


class _FailingStream(io.BytesIO):
    def __init__(self, limit: int) -> None:
        super().__init__()
        self.limit = limit

    def write(self, b: Any) -> int:
        if self.tell() + len(b) > self.limit:
            raise OSError(28, "No space left on device")
        return super().write(b)


@pytest.mark.parametrize("every", [1, 10])
def test_a_write_error_stops_recording_but_never_raises(caplog: pytest.LogCaptureFixture, every: int) -> None:
    d = fleet_run()
    whole = io.BytesIO()  # the same run recorded in full: the disk fills half way through it
    full = Recorder(None, d.engine.config, stream=whole, options=RecordOptions(flush_every=every))
    for ev, outs in zip(d.events, d.outputs, strict=True):
        full(ev, outs)
    full.close()
    rec = Recorder(
        None,
        d.engine.config,
        stream=_FailingStream(len(whole.getvalue()) // 2),
        options=RecordOptions(flush_every=every),
    )
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)  # never raises
    rec.close()
    assert rec.failed is not None and "No space left" in rec.failed
    assert 0 < rec.events < len(d.events) and rec.lost == len(d.events) - rec.events
    assert "recording stopped" in caplog.text


def test_options_are_checked(tmp_path: Path) -> None:
    for bad in (
        RecordOptions(compression="brotli"),
        RecordOptions(flush_every=-1),
        RecordOptions(prefix="a_b"),
        RecordOptions(chunk_size=0),
        RecordOptions(max_seconds=float("inf")),  # (0 is "never"; inf used to crash the recorder)
        RecordOptions(max_seconds=float("nan")),
    ):
        with pytest.raises(InvalidRequest):
            bad.check()
    with pytest.raises(InvalidRequest):
        Recorder(tmp_path, fleet_run().engine.config, stream=io.BytesIO())  # both: ambiguous


def test_every_compression_reads_back(tmp_path: Path) -> None:
    d = fleet_run()
    for comp in ("zstd", "lz4", "none"):
        rec = record(d, tmp_path / comp, compression=comp, flush_every=0, chunk_size=4096)
        with open(rec.paths[0], "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and len(summary.chunk_indexes) > 1
        assert {c.compression for c in summary.chunk_indexes} == {"" if comp == "none" else comp}
        (recording,) = open_recordings([tmp_path / comp])
        assert len(list(recording.entries())) == len(d.events) == rec.events


def test_serve_and_demo_recording_options(tmp_path: Path) -> None:
    p = commands.serve_parser()
    env = {commands.RECORD_ENV: str(tmp_path / "env")}
    assert commands.record_dir(p.parse_args([]), {}) is None
    assert commands.record_dir(p.parse_args([]), env) == str(tmp_path / "env")
    assert commands.record_dir(p.parse_args(["--record", "x"]), env) == "x"
    assert commands.record_dir(p.parse_args(["--record", "x", "--no-record"]), env) is None
    args = p.parse_args(
        [
            "--record-max-mb",
            "0.5",
            "--record-max-seconds",
            "60",
            "--record-flush-every",
            "0",
            "--record-fsync",
        ]
    )
    o = commands.record_options(args)
    assert (o.max_bytes, o.max_seconds, o.flush_every, o.fsync, o.compression) == (
        1 << 19,
        60.0,
        0,
        True,
        "zstd",
    )
    for bad in (["--record-flush-every", "-2"], ["--record-max-mb", "inf"], ["--record-max-seconds", "nan"]):
        with pytest.raises(InvalidRequest):
            commands.record_options(p.parse_args(bad))
    rec = commands.make_recorder(
        str(tmp_path / "r"), args, fleet_run().engine.config, seeds={"demo_world": 1}
    )
    assert rec is not None and rec.options == o and rec.seeds == {"demo_world": 1}
    rec.close()
    assert rec.paths == []  # nothing happened: no file
    dp = commands.demo_parser()
    assert commands.record_dir(dp.parse_args([])) is None
    assert commands.demo_main(["--record", str(tmp_path), "--no-service"]) == 2


def test_map_loaded_events_are_recorded_with_their_spec() -> None:
    d = fleet_run()
    loads = [e for e in d.events if isinstance(e, MapLoaded)]
    assert [m.map for m in loads] == ["office", "figure2", "office"]
    assert any(isinstance(e, PlanFinished) for e in d.events)


@pytest.mark.parametrize("flush_each", [False, True])
def test_our_mcap_writer_agrees_with_the_official_readers(flush_each: bool) -> None:
    """Files of :class:`McapWriter` (unchunked, summary without chunk indexes) read the same
    through the official seeking reader (summary, metadata index, topic filter, log-time
    order) and streaming readers; the footer's summary CRC is right."""
    import zlib

    from mcap.reader import NonSeekingReader
    from mcap.stream_reader import StreamReader

    rng = random.Random(f"{flush_each}")
    buf = io.BytesIO()
    w = McapWriter(buf)
    w.start("", "test")
    w.add_metadata("run", {"k": "v", "\u00e9": "\u00fc"})
    s1 = w.register_schema("a", "jsonschema", b'{"type":"object"}')
    c1 = w.register_channel("/a", "json", s1, {"x": "y"})
    c2 = w.register_channel("/b", "json", 0, {})
    sent = []
    t = 0
    for i in range(400):
        t += rng.choice((0, 0, 1, 5, 1000))  # ties, and larger steps
        batch = []
        for j in range(rng.randrange(1, 4)):
            ch = rng.choice((c1, c2))
            data = json.dumps({"i": i, "j": j, "pad": "x" * rng.randrange(0, 300)}).encode()
            batch.append((ch, len(sent) + 1, data))
            sent.append((ch, len(sent) + 1, t, t + 7, data))
        w.add_messages(t, t + 7, batch)
        if flush_each or i % 97 == 0:
            w.flush()
        if i == 200:
            w.add_metadata("map", {"map": "m"})
    w.finish()
    raw = buf.getvalue()
    assert w.size == len(raw)
    buf.seek(0)
    r = make_reader(buf)
    summary = r.get_summary()
    assert summary is not None and summary.statistics is not None
    st = summary.statistics
    n = len(sent)
    assert (st.message_count, st.schema_count, st.channel_count, st.metadata_count, st.chunk_count) == (
        n,
        1,
        2,
        2,
        0,
    )
    assert st.channel_message_counts == {c1: sum(x[0] == c1 for x in sent), c2: sum(x[0] == c2 for x in sent)}
    assert (st.message_start_time, st.message_end_time) == (sent[0][2], sent[-1][2])
    assert {c.topic for c in summary.channels.values()} == {"/a", "/b"} and summary.schemas[s1].name == "a"
    got = [
        (c.id, m.sequence, m.log_time, m.publish_time, m.data)
        for _, c, m in r.iter_messages(log_time_order=False)
    ]
    assert got == sent
    ordered = [(m.log_time, m.sequence) for _, _, m in r.iter_messages(log_time_order=True)]
    assert ordered == sorted(ordered, key=lambda x: x[0]) and len(ordered) == n
    one_topic = [m.sequence for _, _, m in r.iter_messages(topics=["/b"], log_time_order=False)]
    assert one_topic == [seq for ch, seq, *_ in sent if ch == c2]
    assert [dict(m.metadata) for m in r.iter_metadata()] == [{"k": "v", "\u00e9": "\u00fc"}, {"map": "m"}]
    records = list(StreamReader(io.BytesIO(raw), validate_crcs=True).records)
    assert sum(type(x).__name__ == "Message" for x in records) == n
    footer = records[-1]
    assert type(footer).__name__ == "Footer" and footer.summary_crc == zlib.crc32(
        raw[footer.summary_start : len(raw) - 8 - 4]
    )
    assert len(list(NonSeekingReader(io.BytesIO(raw)).iter_messages())) == n


@pytest.mark.parametrize("answers", [False, True], ids=["encoded-here", "answers-given"])
def test_the_fast_envelopes_are_what_msgspec_writes(answers: bool) -> None:
    """The recorder builds the envelopes' JSON around the records' canonical bytes; it must be
    exactly ``CANONICAL.encode(EventRecord(...))`` and ``OutputRecord(...)``, also when the
    service hands it the replies' JSON (``answers``: what it sends, encoded once)."""
    from planner_svc.messages import SendReply
    from planner_svc.record.format import EventRecord, OutputRecord, Time

    d = fleet_run()
    buf = io.BytesIO()
    rec = Recorder(None, d.engine.config, stream=buf, options=RecordOptions(compact=False))
    replies = 0
    for ev, outs in zip(d.events, d.outputs, strict=True):
        given = [CANONICAL.encode(o.answer) if isinstance(o, SendReply) else None for o in outs]
        replies += sum(a is not None for a in given)
        rec(ev, outs, given if answers else None)
    rec.close()
    assert replies >= 10
    buf.seek(0)
    msgs = [  # (the live scene channel is the scene tests' concern)
        (c.topic, m.data)
        for _, c, m in make_reader(buf).iter_messages(
            topics=[EVENTS_TOPIC, OUTPUTS_TOPIC], log_time_order=False
        )
    ]
    want = []
    k = 0
    for i, (ev, outs) in enumerate(zip(d.events, d.outputs, strict=True)):
        t = Time.of(ev.time_ns)  # (format @2: the event's time, JavaScript-exact)
        want.append((EVENTS_TOPIC, CANONICAL.encode(EventRecord(i + 1, len(outs), ev, t))))
        for j, o in enumerate(outs):
            k += 1
            want.append((OUTPUTS_TOPIC, CANONICAL.encode(OutputRecord(k, i + 1, j, o, t))))
    assert msgs == want


def test_finished_files_are_compacted_or_not(tmp_path: Path) -> None:
    d = fleet_run()
    sizes = {}
    for compact in (True, False):  # (no scene: the same messages either way; test_record_scene has it)
        rec = record(d, tmp_path / str(compact), compact=compact, scene=False)
        (path,) = rec.paths
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        assert (summary.statistics.chunk_count > 0) == compact
        assert rec.compacted == ([path] if compact else [])
        sizes[compact] = path.stat().st_size
        (recording,) = open_recordings([path])
        assert len(list(recording.entries())) == len(d.events)
    assert sizes[True] < sizes[False] / 2
