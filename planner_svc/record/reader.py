"""Read recordings: one file, several, or a directory of rotated segments, as one recording.

Every file is read in one streaming pass in file order by the strict reader of
:mod:`.mcapread` (every CRC, index and framing check the format allows); damage is
:class:`~.errors.RecordingError` naming the file, the record and its byte offset.  Only a file
cut the way a killed live writer leaves it reads as far as the cut: the reader stops there and
says so (:attr:`Segment.problem`, :attr:`Recording.incomplete`) instead of failing.  Records are
grouped into :class:`Entry` values: an event with the raw bytes of its outputs.  A final
event whose outputs were cut off is marked incomplete (its answers cannot have left: the
recorder flushes before the service dispatches).

:func:`open_recordings` groups files by ``run_id`` and orders each run's segments; a missing
segment is :class:`~.errors.RecordingIncomplete`, a duplicate or foreign file
:class:`~.errors.RecordingError`, a newer format :class:`~.errors.RecordingTooNew`.  MCAP and
msgspec errors never escape untranslated.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from planner_svc import __version__
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import Event, Output
from planner_svc.record.errors import RecordingError, RecordingIncomplete, RecordingTooNew
from planner_svc.record.format import (
    EVENT_RECORD_DECODER,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    FILE_SUFFIX,
    MAP_METADATA,
    MESSAGE_ENCODING,
    NS_PER_SEC,
    OUTPUT_SCHEMA,
    OUTPUTS_TOPIC,
    RAW_OUTPUT_DECODER,
    RECOVERED_METADATA,
    RUN_METADATA,
    SCHEMA_ENCODING,
    Time,
    config_from_json,
    parse_format,
)
from planner_svc.record.mcapread import BadRecord, Channel, Header, McapRecords, Message, Metadata, Schema
from planner_svc.record.scene import SCENE_SCHEMA, SCENE_TOPIC

OUTPUT_DECODER = msgspec.json.Decoder(Output)

Progress = Callable[[int], None]
"""Called with the number of bytes read so far (of :attr:`Recording.total_bytes`)."""


@dataclass(frozen=True, slots=True)
class RunInfo:
    """The ``run`` metadata of one segment, checked and parsed (:mod:`.format`)."""

    format: str
    version: int
    software: str
    protocol: str
    run_id: str
    segment: int
    first_event: int
    config: EngineConfig
    config_json: str
    config_sha256: str
    seeds: dict[str, Any]
    maps: dict[str, str]
    raw: dict[str, str]

    @staticmethod
    def parse(meta: dict[str, str], where: str) -> RunInfo:
        software = meta.get("software", "?")
        version = parse_format(meta.get("format"), where, software)
        try:
            seeds = json.loads(meta.get("seeds", "{}"))
            maps = json.loads(meta.get("maps", "{}"))
            segment = int(meta["segment"])
            first = int(meta["first_event"])
            config_json = meta["engine_config"]
            sha = meta["engine_config_sha256"]
            run_id = meta["run_id"]
        except (KeyError, ValueError) as exc:
            raise RecordingError(f"{where}: bad run metadata ({type(exc).__name__}: {exc})") from None
        return RunInfo(
            format=meta["format"],
            version=version,
            software=software,
            protocol=meta.get("protocol", "?"),
            run_id=run_id,
            segment=segment,
            first_event=first,
            config=config_from_json(config_json, sha, where),
            config_json=config_json,
            config_sha256=sha,
            seeds=seeds,
            maps=maps,
            raw=dict(meta),
        )


@dataclass(slots=True)
class Entry:
    """One recorded event (decoded) and its outputs (their exact bytes, in order)."""

    seq: int
    log_time: int
    event: Event
    expected: int
    outputs: list[bytes] = field(default_factory=list)

    @property
    def complete(self) -> bool:
        return len(self.outputs) == self.expected


class Segment:
    """One recording file.  :meth:`open` reads its header and ``run`` metadata; :meth:`entries`
    streams its events; afterwards :attr:`finished`, :attr:`problem`, :attr:`maps` and
    :attr:`recovered` describe what the pass found."""

    def __init__(self, path: Path, run: RunInfo, size: int) -> None:
        self.path = path
        self.run = run
        self.size = size
        self.finished = False
        self.problem: str | None = None
        self.maps: list[dict[str, str]] = []
        self.recovered: dict[str, str] | None = None
        self.header: Header | None = None
        self.events = 0
        self.chunked = False
        """After :meth:`entries`: whether the file is in chunks (compacted, indexed)."""
        self.scene: list[tuple[int, bytes]] = []
        self.scene_channel = False
        """After :meth:`entries`: whether the file has a scene channel (messages or not)."""
        self.scene_start = "state"
        """``state``: the scene starts from the run's state at the file's first event; ``empty``:
        from nothing (a later segment recovered on its own)."""
        """After :meth:`entries`: the file's scene messages (:mod:`.scene`), ``(log_time, JSON)``
        in file order (a derived channel: ``planner-replay check`` compares it)."""

    @staticmethod
    def open(path: str | Path) -> Segment:
        """Raises :class:`RecordingError` (or a subclass) if ``path`` is not a readable recording,
        ``OSError`` if it cannot be opened.  Reads only the header and the ``run`` record (the
        first after the header); :meth:`entries` verifies the rest."""
        p = Path(path)
        size = p.stat().st_size
        stream = McapRecords(p)
        for rec in guarded(stream, str(p)):
            if isinstance(rec, Header):
                continue
            if isinstance(rec, Metadata) and rec.name == RUN_METADATA:
                return Segment(p, RunInfo.parse(dict(rec.metadata), str(p)), size)
            break
        if stream.problem is not None:
            raise RecordingError(f"{p}: {stream.problem}, before its run metadata: not a usable recording")
        raise RecordingError(f"{p}: no run metadata after the header: not a planner-svc recording")

    def entries(self, progress: Progress | None = None, offset: int = 0) -> Iterator[Entry]:
        """The file's events in order (see the module doc); ``progress(offset + bytes read)``.

        Verifies, beside what :mod:`.mcapread` checks: our two channels and their schemas
        (:func:`check_schema`), every event and output against its type, that outputs follow
        their event in order and number, MCAP ``sequence`` and times against the records, and
        times that never go back and are not negative.  Raises :class:`RecordingError`
        naming the file, the record and its byte offset."""
        where = str(self.path)
        topics: dict[int, str] = {}
        schemas: dict[int, Schema] = {}
        current: Entry | None = None
        self.finished = False
        self.problem = None
        self.maps = []
        self.scene = []
        self.scene_channel = False
        self.events = 0
        n = 0
        last_time = -1
        newer = _newer(self.run.software)
        version = self.run.version
        stream = McapRecords(self.path)
        try:
            for rec in guarded(stream, where):
                if isinstance(rec, Message):
                    topic = topics.get(rec.channel_id)
                    if topic == OUTPUTS_TOPIC:
                        out = _decode_output(rec.data, stream, where, newer)
                        if current is None or out.event != current.seq or out.index != len(current.outputs):
                            raise RecordingError(
                                f"{where}: {stream.where()}: output {out.seq} (event {out.event}, index"
                                f" {out.index}) is out of place (corrupt)"
                            )
                        _check_times(rec, out.seq, current, stream, where)
                        _check_time(out.time, current.event.time_ns, out.seq, version, stream, where)
                        current.outputs.append(bytes(out.output))
                        continue
                    if topic == SCENE_TOPIC:
                        self.scene.append((rec.log_time, bytes(rec.data)))
                        continue
                    if topic != EVENTS_TOPIC:
                        continue  # another channel: not ours to replay
                    if current is not None:
                        yield current
                    current = _decode_event(rec, stream, where, newer, version)
                    if current.log_time < last_time:
                        raise RecordingError(
                            f"{where}: {stream.where()}: event {current.seq} goes back in time (log time"
                            f" {current.log_time} after {last_time}) (corrupt)"
                        )
                    last_time = current.log_time
                    _check_times(rec, current.seq, current, stream, where)
                    n += 1
                    self.events = n
                    if progress is not None and n % 512 == 0:
                        progress(offset + stream.position)
                elif isinstance(rec, Channel):
                    if rec.topic in (EVENTS_TOPIC, OUTPUTS_TOPIC):
                        check_schema(rec, schemas.get(rec.schema_id), self.run, f"{where}: {stream.where()}")
                        if rec.topic in topics.values():
                            raise RecordingError(f"{where}: {stream.where()}: a second {rec.topic} channel")
                    elif rec.topic == SCENE_TOPIC:
                        sch = schemas.get(rec.schema_id)
                        if (
                            sch is None
                            or sch.name != SCENE_SCHEMA
                            or rec.message_encoding != MESSAGE_ENCODING
                        ):
                            raise RecordingError(
                                f"{where}: {stream.where()}: channel {SCENE_TOPIC} is not json {SCENE_SCHEMA}"
                            )
                        if rec.topic in topics.values():
                            raise RecordingError(f"{where}: {stream.where()}: a second {rec.topic} channel")
                        self.scene_start = rec.metadata.get("start", "state")
                        self.scene_channel = True
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Metadata):
                    if rec.name == MAP_METADATA:
                        self.maps.append(dict(rec.metadata))
                    elif rec.name == RECOVERED_METADATA:
                        self.recovered = dict(rec.metadata)
                elif isinstance(rec, Header):
                    self.header = rec
        finally:
            self.finished = stream.finished
            self.chunked = bool(stream.chunks)
            if stream.problem is not None:
                self.problem = (
                    f"incomplete: the file ends without its summary ({stream.problem}), as a killed"
                    f" writer leaves it; the events before the cut are readable, the rest of what it"
                    " wrote is lost (planner-replay recover makes it a valid indexed file)"
                )
            if progress is not None:
                progress(offset + stream.position)
        if current is not None:
            yield current


def guarded(stream: McapRecords, where: str) -> Iterator[Any]:
    """``stream``'s records, with its errors translated (:class:`RecordingError`)."""
    try:
        yield from stream
    except BadRecord as exc:
        raise RecordingError(f"{where}: {exc}") from None
    except (struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        raise RecordingError(f"{where}: {stream.where()}: a corrupt record ({exc})") from None


_ENVELOPES = {EVENT_SCHEMA: ("seq", "outputs", "event"), OUTPUT_SCHEMA: ("seq", "event", "index", "output")}
_TIMED = ("time",)
"""The envelope fields that format ``@2`` adds (:mod:`.format`: times JavaScript reads exactly)."""


def check_schema(channel: Channel, schema: Schema | None, run: RunInfo, where: str) -> None:
    """Our channel ``channel`` and its ``schema`` are what this software knows for the file's
    format: the right schema name, ``jsonschema`` with a JSON object schema of the record's
    fields, ``json`` messages and the channel's ``format`` (raises :class:`RecordingError`).
    (Within a format, a schema grows by msgspec's rules; its exact bytes vary by version.)"""
    want = EVENT_SCHEMA if channel.topic == EVENTS_TOPIC else OUTPUT_SCHEMA
    if schema is None or schema.name != want or schema.encoding != SCHEMA_ENCODING:
        got = "no schema" if schema is None else f"schema {schema.name!r} ({schema.encoding})"
        raise RecordingError(f"{where}: channel {channel.topic} has {got}, not {want!r} (jsonschema)")
    if channel.message_encoding != MESSAGE_ENCODING:
        raise RecordingError(f"{where}: channel {channel.topic} is {channel.message_encoding!r}, not json")
    fmt = channel.metadata.get("format")
    if fmt is not None and fmt != run.format:
        raise RecordingError(
            f"{where}: channel {channel.topic} is in format {fmt!r}; the run is {run.format!r}"
        )
    try:
        doc = json.loads(schema.data)
    except (ValueError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{where}: schema {want!r} is not JSON ({exc})") from None
    props = doc.get("properties") if isinstance(doc, dict) else None
    fields = _ENVELOPES[want] + (_TIMED if run.version >= 2 else ())
    if doc.get("type") != "object" or not isinstance(props, dict) or not set(fields) <= set(props):
        raise RecordingError(f"{where}: schema {want!r} is not the {want} schema (fields {fields})")


def _newer(software: str) -> bool:
    """Whether ``software`` (the version that wrote a file) is newer than this one."""

    def key(v: str) -> tuple[int, ...]:
        return tuple(int(x) if x.isdigit() else -1 for x in v.split("+")[0].split("."))

    return key(software) > key(__version__)


def _check_times(rec: Message, seq: int, e: Entry, stream: McapRecords, where: str) -> None:
    if rec.sequence != seq & 0xFFFFFFFF or rec.log_time != e.log_time or rec.publish_time != e.event.time_ns:
        raise RecordingError(
            f"{where}: {stream.where()}: MCAP sequence {rec.sequence}, log time {rec.log_time} and publish"
            f" time {rec.publish_time} do not match record {seq} (corrupt)"
        )


def _check_time(
    time: Time | None, time_ns: int, seq: int, version: int, stream: McapRecords, where: str
) -> None:
    """Format ``@2``: the record's ``{sec, nsec}`` is its event's ``time_ns``; ``@1``: no such field."""
    if version < 2:
        if time is not None:
            raise RecordingError(
                f"{where}: {stream.where()}: record {seq} has a time field, which format @1 has not"
            )
        return
    if time is None or not 0 <= time.nsec < NS_PER_SEC or time.ns != time_ns:
        raise RecordingError(
            f"{where}: {stream.where()}: record {seq} has time {time} but its event's time_ns is {time_ns}"
            " (corrupt)"
        )


def _decode_event(rec: Message, stream: McapRecords, where: str, newer: bool, version: int) -> Entry:
    try:
        r = EVENT_RECORD_DECODER.decode(rec.data)
    except msgspec.DecodeError as exc:
        raise _decode_error(exc, f"{where}: {stream.where()}", "event", newer) from None
    except RecursionError:  # (msgspec recurses: a crafted record nested deep is damage, not a crash)
        raise RecordingError(f"{where}: {stream.where()}: an event nested too deeply (corrupt)") from None
    if r.event.time_ns < 0 or r.outputs < 0 or r.seq < 1:
        raise RecordingError(
            f"{where}: {stream.where()}: event {r.seq} has time {r.event.time_ns} and {r.outputs} outputs"
            " (negative: corrupt)"
        )
    _check_time(r.time, r.event.time_ns, r.seq, version, stream, where)
    return Entry(r.seq, rec.log_time, r.event, r.outputs)


def _decode_output(data: bytes, stream: McapRecords, where: str, newer: bool) -> Any:
    try:
        out = RAW_OUTPUT_DECODER.decode(data)
        OUTPUT_DECODER.decode(out.output)
    except msgspec.DecodeError as exc:
        raise _decode_error(exc, f"{where}: {stream.where()}", "output", newer) from None
    except RecursionError:
        raise RecordingError(f"{where}: {stream.where()}: an output nested too deeply (corrupt)") from None
    return out


def _decode_error(exc: msgspec.DecodeError, where: str, what: str, newer: bool) -> RecordingError:
    """Too new only when a newer planner-svc wrote the file; otherwise the record is damaged."""
    if newer and ("unknown field" in str(exc).lower() or "invalid value" in str(exc).lower()):
        return RecordingTooNew(
            f"{where}: an {what} record this version cannot decode ({exc}); it was probably recorded"
            " by a newer planner-svc: upgrade to replay it"
        )
    return RecordingError(f"{where}: a corrupt {what} record ({exc})")


# --------------------------------------------------------------------------- recordings


class Recording:
    """The segments of one run, in order (:func:`open_recordings` makes them)."""

    def __init__(self, segments: list[Segment]) -> None:
        self.segments = segments
        self.run = segments[0].run
        self.total_bytes = sum(s.size for s in segments)
        self.notes: list[str] = []
        self.incomplete: str | None = None
        """After :meth:`entries`: why the recording ends early (a killed writer), or ``None``."""

    @property
    def label(self) -> str:
        s = self.segments
        return (
            str(s[0].path) if len(s) == 1 else f"{s[0].path.parent}/ (run {self.run.run_id}, {len(s)} files)"
        )

    def entries(self, progress: Progress | None = None) -> Iterator[Entry]:
        """Every event of every segment in order; checks that sequence numbers continue.

        An incomplete event (outputs cut off) can only be the very last: one elsewhere is
        :class:`RecordingError`.  :attr:`notes` collects what the pass noticed."""
        self.notes = []
        self.incomplete = None
        expect = 1
        offset = 0
        pending: Entry | None = None
        for seg in self.segments:
            for e in seg.entries(progress, offset):
                if pending is not None:
                    raise RecordingError(
                        f"{seg.path}: event {pending.seq} has {len(pending.outputs)} of its"
                        f" {pending.expected} outputs, and more events follow (corrupt)"
                    )
                if e.seq != expect:
                    raise RecordingIncomplete(
                        f"{seg.path}: event {e.seq} follows event {expect - 1}: events"
                        f" {expect}..{e.seq - 1} are missing"
                    )
                expect += 1
                if not e.complete:
                    pending = e
                    continue
                yield e
            if seg.problem is not None:
                self.incomplete = (
                    f"{seg.path}: {seg.problem}; {expect - 1 - (pending is not None)} events readable"
                )
                self.notes.append(self.incomplete)
                if seg is not self.segments[-1]:
                    raise RecordingIncomplete(f"{seg.path}: a truncated segment followed by more segments")
            offset += seg.size
        if pending is not None:
            self.notes.append(
                f"event {pending.seq}: only {len(pending.outputs)} of its {pending.expected} outputs were"
                " recorded before the writer stopped (none of them had left the service); not replayed"
            )


def expand(paths: Iterable[str | Path]) -> list[Path]:
    """Files named, and the ``*.mcap`` files of directories named (sorted)."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(x for x in p.iterdir() if x.suffix == FILE_SUFFIX and x.is_file())
            if not found:
                raise RecordingError(f"{p}: no {FILE_SUFFIX} files in this directory")
            out.extend(found)
        else:
            out.append(p)
    return out


def open_recordings(paths: Sequence[str | Path]) -> list[Recording]:
    """The recordings in ``paths`` (files or directories), one per ``run_id``, in the order
    their first file was named; raises :class:`RecordingError` (subclasses: too new, missing
    segments) or ``OSError``."""
    runs: dict[str, list[Segment]] = {}
    for p in expand(paths):
        seg = Segment.open(p)
        runs.setdefault(seg.run.run_id, []).append(seg)
    out = []
    for run_id, segs in runs.items():
        segs.sort(key=lambda s: s.run.segment)
        seen: dict[int, Path] = {}
        for s in segs:
            if s.run.segment in seen:
                raise RecordingError(
                    f"run {run_id}: segment {s.run.segment} twice: {seen[s.run.segment]} and {s.path}"
                )
            seen[s.run.segment] = s.path
        have = [s.run.segment for s in segs]
        missing = sorted(set(range(max(have) + 1)) - set(have))
        if missing:
            raise RecordingIncomplete(
                f"run {run_id}: segment(s) {missing} missing (have {have} in"
                f" {sorted({str(s.path.parent) for s in segs})}); replay needs every segment from 0"
            )
        shas = {s.run.config_sha256 for s in segs}
        if len(shas) != 1:
            raise RecordingError(f"run {run_id}: segments disagree on the engine configuration")
        out.append(Recording(segs))
    return out
