"""Rewrite recordings: make a killed writer's file a valid indexed one; compact finished files.

:func:`recover` streams the damaged file (:mod:`.reader`: every whole record), and writes a
new file with the same header, metadata records, schemas and channels, and every message of
every *complete* event (an event whose outputs were cut off is dropped: none of its answers
had left the service), then the summary and index.  A metadata record ``recovered`` says what
was done: ``source``, ``events``, ``dropped``, ``problem``.  The new file is written next to
the target and renamed into place only when complete; in place, the damaged original is kept
as ``FILE.mcap.orig`` (not a ``.mcap`` file: a directory scan skips it).

The new file is written by the official ``mcap`` Python writer, in chunks (1 MiB, zstd by
default) with chunk and message indexes.  :func:`compact` is the same pass over a finished
file: the recorder writes live files unchunked (:mod:`.mcapwrite`) and compacts each one
when it is finished, so that indexed readers can seek in it.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import msgspec
from mcap.exceptions import McapError
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from planner_svc.messages import Event, Output
from planner_svc.record.errors import RecordingError
from planner_svc.record.format import (
    EVENT_RECORD_DECODER,
    EVENTS_TOPIC,
    FILE_SUFFIX,
    MAP_METADATA,
    MESSAGE_ENCODING,
    OUTPUTS_TOPIC,
    RECOVERED_METADATA,
    SCHEMA_ENCODING,
)
from planner_svc.record.lock import lock
from planner_svc.record.mcapread import Channel, Footer, Header, McapRecords, Message, Metadata, Schema
from planner_svc.record.reader import OUTPUT_DECODER, Segment, guarded
from planner_svc.record.scene import (
    SCENE_SCHEMA,
    SCENE_TOPIC,
    SceneBuilder,
    scene_messages,
    scene_schema_bytes,
)


@dataclass(frozen=True, slots=True)
class RecoverReport:
    """What :func:`recover` did.  ``written`` None: the file was finished already."""

    source: Path
    written: Path | None
    events: int
    messages: int
    dropped: int
    problem: str | None
    backup: Path | None = None
    size_before: int = 0
    size_after: int = 0
    scene_end: SceneBuilder | None = None
    """The scene state after the file's last event, if its scene was drawn (:mod:`.scene`)."""

    def describe(self) -> str:
        if self.written is None:
            return f"{self.source}: a finished recording ({self.events} events): nothing to recover"
        sizes = f"{self.size_before:,} -> {self.size_after:,} bytes"
        if self.problem is None:
            return f"{self.source}: compacted {self.events} events ({sizes}) -> {self.written}"
        drop = f"; dropped {self.dropped} message(s) of an event cut off mid-way" if self.dropped else ""
        kept = f" (the damaged file is kept as {self.backup})" if self.backup else ""
        return (
            f"{self.source}: recovered {self.events} events ({self.messages} messages){drop}"
            f" -> {self.written}, {sizes}{kept}"
        )


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


def compact(
    path: str | Path,
    *,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    scene: SceneBuilder | None = None,
    scene_channel: bool = True,
) -> RecoverReport:
    """Rewrite the recording ``path`` in place in ``chunk_size`` chunks compressed with
    ``compression``, with indexes (what the recorder does with every finished file); ``scene``:
    the scene state at the start of the file (:mod:`.scene`; the recorder passes it)."""
    return recover(
        path,
        compact=True,
        compression=compression,
        chunk_size=chunk_size,
        scene=scene,
        scene_channel=scene_channel,
    )


def recover(
    source: str | Path,
    target: str | Path | None = None,
    *,
    compact: bool = False,
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    scene: SceneBuilder | None = None,
    scene_channel: bool = True,
) -> RecoverReport:
    """Recover ``source`` into ``target`` (default: in place, a damaged original kept as
    ``.orig``), written in ``chunk_size`` chunks with ``compression`` and indexes.

    A finished, compacted file is left alone unless ``compact``: then it is rewritten too; a
    finished file that is not in chunks yet (its writer was killed before it compacted it) is
    compacted.  Raises :class:`RecordingBusy` if a live process holds the file's lock (it
    still writes or compacts it), :class:`RecordingError` if ``source`` is not a recording
    or is damaged (``OSError`` for I/O).

    The new file has a scene channel (:mod:`.scene`): the source's, copied, if it has one;
    else derived from its complete events, starting from ``scene`` (the state at the start of
    the file; default: nothing, right for a run's first segment; a later segment recovered on
    its own shows what its own events load and say); none with ``scene_channel`` False."""
    src = Path(source)
    with open(src, "rb") as held:
        lock(held, src)  # until the rewrite is renamed into place: nobody else rewrites it
        return _recover(src, target, compact, compression, chunk_size, scene, scene_channel)


def _recover(
    src: Path,
    target: str | Path | None,
    compact: bool,
    compression: str,
    chunk_size: int,
    scene: SceneBuilder | None = None,
    scene_channel: bool = True,
) -> RecoverReport:
    seg = Segment.open(src)
    where = str(src)
    # pass 1: which events are complete (their outputs all present), and the scene they draw
    complete: set[int] = set()
    counted = [0]

    def drawn() -> Iterator[tuple[int, Event, list[Output]]]:
        for e in seg.entries():
            counted[0] += 1
            if e.complete:
                complete.add(e.seq)
                if scene_channel:
                    try:
                        outs = [OUTPUT_DECODER.decode(o) for o in e.outputs]
                    except msgspec.DecodeError:  # (a newer writer's output: not drawn)
                        continue
                    yield e.log_time, e.event, outs

    scene_messages_: list[tuple[int, bytes]] = []
    scene_end = None
    end = scene.copy() if scene is not None else SceneBuilder()
    # (streamed: only the scene's bytes are kept; ``end`` becomes the state after the file)
    derived = scene_messages(drawn(), end)
    events = counted[0]
    if seg.finished and seg.problem is None and seg.chunked and not compact:
        return RecoverReport(src, None, events, 0, 0, None)
    if scene_channel:
        if not seg.scene and not seg.scene_channel:  # (a live scene is copied: .writer)
            scene_messages_ = derived
        if scene is not None or seg.run.segment == 0:  # (else: not the run's true state)
            scene_end = end
    dst = Path(target) if target is not None else src
    tmp = dst.with_name(dst.name + TEMP_SUFFIX)
    messages = dropped = 0
    with open(tmp, "wb") as out:
        lock(out, tmp)  # (a stale temporary is one nobody holds: remove_stale_temporaries)
        w: Writer | None = None
        topics: dict[int, str] = {}
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        current = 0
        held: list[Message] = []
        try:
            for rec in guarded(McapRecords(src), where):
                if isinstance(rec, Header):
                    kind = _COMPRESSION[compression]
                    w = Writer(out, chunk_size=chunk_size, compression=kind, enable_data_crcs=True)
                    w.start(profile=rec.profile, library=_library(rec.library))
                    continue
                if w is None:
                    raise RecordingError(f"{where}: no MCAP header")
                if isinstance(rec, Metadata):
                    meta = dict(rec.metadata)
                    if rec.name != MAP_METADATA or _int(meta.get("event")) in complete:
                        w.add_metadata(rec.name, meta)
                elif isinstance(rec, Schema):
                    if rec.id not in schema_ids:
                        schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channel_ids:
                    topics[rec.id] = rec.topic
                    channel_ids[rec.id] = w.register_channel(
                        rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), dict(rec.metadata)
                    )
                elif isinstance(rec, Message):
                    topic = topics.get(rec.channel_id)
                    if topic == SCENE_TOPIC:  # (already drawn: copied as it is, with its event)
                        held.append(rec)
                        continue
                    if topic == EVENTS_TOPIC:
                        current = EVENT_RECORD_DECODER.decode(rec.data).seq
                        # a live scene message is written just before its event's record
                        # (.writer): kept if that event is complete, else dropped with it
                        for m in held:
                            if current in complete:
                                w.add_message(
                                    channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence
                                )
                                messages += 1
                            else:
                                dropped += 1
                        held = []
                    keep = topic not in (EVENTS_TOPIC, OUTPUTS_TOPIC) or current in complete
                    if not keep:
                        dropped += 1
                        continue
                    w.add_message(
                        channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence
                    )
                    messages += 1
                elif isinstance(rec, Footer):
                    break
            if w is None:
                raise RecordingError(f"{where}: no MCAP header")
            # scene messages after the last event: in a finished file, the ones a compaction
            # derived (appended at the end); in a cut live file, those of an event it lost
            for m in held:
                if seg.finished and seg.problem is None:
                    w.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
                    messages += 1
                else:
                    dropped += 1
            if scene_messages_:
                sid = w.register_schema(SCENE_SCHEMA, SCHEMA_ENCODING, scene_schema_bytes())
                start = "state" if scene is not None or seg.run.segment == 0 else "empty"
                cid = w.register_channel(SCENE_TOPIC, MESSAGE_ENCODING, sid, {"derived": "1", "start": start})
                for i, (t, data) in enumerate(scene_messages_, 1):
                    w.add_message(cid, t, data, t, i & 0xFFFFFFFF)
                    messages += 1
            if not seg.finished or seg.problem is not None:
                w.add_metadata(
                    RECOVERED_METADATA,
                    {
                        "source": src.name,
                        "events": str(len(complete)),
                        "dropped": str(dropped),
                        "problem": seg.problem or "",
                    },
                )
            w.finish()  # type: ignore[no-untyped-call]
            out.flush()
            os.fsync(out.fileno())
        except (McapError, ValueError, KeyError) as exc:  # KeyError: an unknown compression
            tmp.unlink(missing_ok=True)
            raise RecordingError(f"{where}: cannot rewrite it ({type(exc).__name__}: {exc})") from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    backup = None
    before = src.stat().st_size
    if dst == src and seg.problem is not None:
        backup = src.with_name(src.name + ".orig")
        os.replace(src, backup)
    os.replace(tmp, dst)
    after = dst.stat().st_size
    return RecoverReport(
        src, dst, len(complete), messages, dropped, seg.problem, backup, before, after, scene_end
    )


TEMP_SUFFIX = ".rewriting"
"""The suffix of a rewrite's temporary file (``FILE.mcap.rewriting``, renamed into place)."""


def remove_stale_temporaries(directory: str | Path) -> list[Path]:
    """Remove the rewrite temporaries in ``directory`` that no live process holds (left by a
    process killed while it compacted); returns them.  Raises :class:`RecordingBusy` for one
    that is held (a compaction is running)."""
    removed = []
    for p in sorted(Path(directory).glob(f"*{FILE_SUFFIX}{TEMP_SUFFIX}")):
        with open(p, "rb") as f:
            lock(f, p)
            p.unlink()
        removed.append(p)
    return removed


def _library(library: str) -> str:
    """The header's library, naming the writer of the compacted file once."""
    mark = f" + {LIBRARY_IDENTIFIER}"
    return library if library.endswith(mark) else library + mark


def _int(text: str | None) -> int:
    try:
        return int(text or "")
    except ValueError:
        return -1
