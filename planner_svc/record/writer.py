"""The recorder: every engine event and output, in the engine's order, to MCAP files.

A :class:`Recorder` is the ``recorder(event, outputs)`` callable of
:class:`~planner_svc.bus.service.PlannerService` (called under the engine lock, after
``engine.apply`` and *before* any output is dispatched), and of anything else that drives an
engine.  The layout of what it writes is :mod:`planner_svc.record.format`.

Flush policy and what a crash loses
-----------------------------------
An event is *answered* when one of its outputs leaves the process (a reply, a plan update, a
knowledge publication).  With ``flush_every = N`` (default 1) the recorder flushes after every
N-th answered event: it writes what it has buffered to the operating system (one ``write``),
so it survives the process being killed (SIGKILL, a crash), and with ``fsync`` also a power
loss.  Because the service calls the recorder before it dispatches, with N = 1 **nothing that
was answered is ever lost**: a kill can lose only events whose answers had not left yet (and
events that answered nothing, such as a planning job that finished unused, until the next
answered event flushes them).  With N > 1 at most N - 1 answered events are lost; N = 0
flushes only every :data:`MAX_PENDING` events (and at the end of a file).  With N != 1 the
events are not even encoded on the answers' path: the recorder keeps a reference (events and
outputs are immutable) and encodes them at the flush, so the answers that do not flush pay
almost nothing, and the flushing one pays for the batch.

The cost of N = 1: the answered event's records are encoded, packed and written with one
system call, about 3-4 us on the engine lock in a tight loop and 7 us inside the running
service (:mod:`.mcapwrite` explains why the file is written unchunked while it is live);
``benchmarks/bench_record.py`` measures it against the latency of an answer.  ``fsync`` adds
a disk sync per flush (milliseconds on most disks).

Finished files are compacted
----------------------------
When a file is finished (rotation, :meth:`Recorder.close`), it gets its summary, and then,
with ``compact`` (the default), it is rewritten by the official ``mcap`` writer in
``chunk_size`` chunks compressed with ``compression``, with chunk and message indexes, and
renamed into place (:func:`planner_svc.record.recover.compact`): indexed readers (Foxglove,
``@mcap/core``) then seek in it, and with zstd it is about an eighth of the size.  With
``scene`` (the default) the file carries the Foxglove scene channel (:mod:`.scene`), which
the compaction copies.

The live scene
--------------
With ``scene``, the recorder draws the scene *as it records*: each event is applied to a
:class:`~planner_svc.record.scene.SceneBuilder` and the ``SceneUpdate`` of what it changed (and,
at a segment's first event, the full state) is written to :data:`~.scene.SCENE_TOPIC` just
**before** the event's own record, in the same write.  So a file cut anywhere (its writer
killed) holds a scene message for every complete event, and ``planner-replay recover`` keeps
exactly the scene messages whose event is complete; a running ``serve --record`` or
``trial --record`` shows the fleet in Foxglove as it goes.  The scene is a pure function of
the events and outputs (nothing of it feeds back into a decision), and ``planner-replay
check`` derives it again and compares it byte for byte.  Its cost, on the engine lock with
flush policy 1: an agent's update is rendered and encoded per answer
(``benchmarks/bench_record.py`` measures it beside the recorder without a scene); with other
policies it is drawn at the flush, off the answers' path.  A rotated file is
compacted on a background thread; :meth:`Recorder.close` compacts the last one and waits for
the others.  A file whose writer was killed has no summary: the reader streams it
(:mod:`.reader`), and ``planner-replay recover`` turns it into a compacted, indexed file.

Rotation
--------
After an event, the file is finished and the next event starts a new *segment* when the file
has reached ``max_bytes`` or its events span ``max_seconds`` of event time (the events'
``time_ns``, not the wall clock).  An event and its outputs are never split across files.
Files are ``DIR/PREFIX-RUNID_SEGMENT.mcap``; the segments of one run share its ``run_id``
and continue its sequence numbers, and the reader joins them into one recording.

Failures
--------
The recorder never raises into the service.  If writing fails (disk full, a closed stream),
it logs an error, stops recording, and keeps the message in :attr:`Recorder.failed`; the
service keeps serving.  Events seen after that are counted in :attr:`Recorder.lost`.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import math
import os
import platform
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO

import msgspec

from planner_svc import __version__
from planner_svc.errors import InvalidRequest, PlannerError
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.messages import (
    PROTOCOL,
    Event,
    Logged,
    MapLoaded,
    Output,
    SendKnowledge,
    SendReply,
    SendUpdate,
)
from planner_svc.model.spec import MAP_ENCODER
from planner_svc.record.format import (
    CANONICAL,
    EVENT_SCHEMA,
    EVENTS_TOPIC,
    FILE_SUFFIX,
    FORMAT,
    MAP_METADATA,
    MESSAGE_ENCODING,
    NS_PER_SEC,
    OUTPUT_SCHEMA,
    OUTPUTS_TOPIC,
    RUN_METADATA,
    SCHEMA_ENCODING,
    EventRecord,
    OutputRecord,
    canonical_config,
    config_sha256,
    json_text,
    record_schema,
)
from planner_svc.record.lock import lock
from planner_svc.record.mcapwrite import McapWriter
from planner_svc.record.scene import SCENE_SCHEMA, SCENE_TOPIC, SceneBuilder, scene_schema_bytes

log = logging.getLogger("planner_svc.record")

COMPRESSIONS = ("zstd", "lz4", "none")
LIBRARY = f"planner-svc/{__version__}"
_VISIBLE = frozenset((SendReply, SendUpdate, SendKnowledge))
MIB = 1 << 20
MAX_PENDING = 1024
"""Events deferred at most (flush policies other than 1): then they are encoded and written."""
NEVER = 1 << 63
"""A rotation threshold that is never reached (no rotation by that measure)."""


@dataclass(frozen=True, slots=True)
class RecordOptions:
    """How a :class:`Recorder` writes (module doc: flush policy, rotation).

    ``max_bytes`` 0 and ``max_seconds`` 0 turn that rotation off.  ``compact``: rewrite each
    finished file in ``chunk_size`` chunks with ``compression`` (``zstd``, ``lz4`` or
    ``none``) and indexes; with ``scene`` write the Foxglove scene channel as it records
    (:mod:`.scene`, module doc: the live scene).  ``prefix`` starts every file name.
    """

    max_bytes: int = 64 * MIB
    max_seconds: float = 0.0
    flush_every: int = 1
    fsync: bool = False
    compression: str = "zstd"
    chunk_size: int = 1 * MIB
    compact: bool = True
    prefix: str = "planner"
    scene: bool = True

    def check(self) -> RecordOptions:
        """``self``; raises :class:`InvalidRequest` for a value that cannot work."""
        if not math.isfinite(self.max_seconds):
            raise InvalidRequest(f"recording: max_seconds must be a finite number, not {self.max_seconds}")
        if self.max_bytes < 0 or self.max_seconds < 0 or self.flush_every < 0 or self.chunk_size < 1:
            raise InvalidRequest(
                "recording: max_bytes, max_seconds and flush_every must be >= 0, chunk_size >= 1"
            )
        if self.compression not in COMPRESSIONS:
            raise InvalidRequest(
                f"recording: unknown compression {self.compression!r}; one of {sorted(COMPRESSIONS)}"
            )
        if not self.prefix or "/" in self.prefix or "_" in self.prefix:
            raise InvalidRequest(f"recording: bad file prefix {self.prefix!r} (no '/' or '_')")
        return self


def map_digest(event: MapLoaded) -> str:
    """The sha256 of a map as the engine computes it (``UGraph.digest``)."""
    return hashlib.sha256(MAP_ENCODER.encode(event.spec)).hexdigest()


class Recorder:
    """Record events and outputs into ``directory`` (module doc).  ``config`` is the engine's
    configuration (recorded in every segment); ``seeds`` go into the ``run`` metadata.

    Call the recorder with ``(event, outputs)`` after each ``engine.apply``; :meth:`close`
    finishes the last file (idempotent).  Raises :class:`InvalidRequest` for bad options and
    ``OSError`` if ``directory`` cannot be created; never raises from ``__call__``.
    """

    def __init__(
        self,
        directory: str | Path | None,
        config: EngineConfig,
        *,
        options: RecordOptions | None = None,
        seeds: Mapping[str, int | str] | None = None,
        service_id: str | None = None,
        run_id: str | None = None,
        wall_clock: Callable[[], float] = time.time,
        stream: IO[bytes] | None = None,
    ) -> None:
        self.options = (options or RecordOptions()).check()
        self.directory = None if directory is None else Path(directory)
        if (self.directory is None) == (stream is None):
            raise InvalidRequest("a recorder writes into a directory or into one stream")
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
        self._stream_sink = stream
        self.config = config
        self.config_json = canonical_config(config).decode()
        self.seeds = dict(seeds or {})
        self.service_id = service_id
        created = wall_clock()
        self.created_utc = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(created))
        self.run_id = (
            run_id or f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime(created))}-{os.urandom(3).hex()}"
        )
        self.paths: list[Path] = []
        self.events = 0
        self.outputs = 0
        self.lost = 0
        self.failed: str | None = None
        self._maps: dict[str, str] = {}
        self._lock = threading.Lock()
        self._closed = False
        self._writer: McapWriter | None = None
        self._file: IO[bytes] | None = None
        self._segment = -1
        self._channels = (0, 0)
        self._last_time = 0
        self._rotate_time = NEVER  # (the thresholds of the current segment: _open_segment)
        self._rotate_bytes = NEVER
        self._unflushed = 0
        self._pending: list[tuple[int, Event, list[Output], int, int]] = []
        self._compactions: list[threading.Thread] = []
        self.compacted: list[Path] = []
        self._schemas = (record_schema(EventRecord), record_schema(OutputRecord))
        self._scene: SceneBuilder | None = SceneBuilder() if self.options.scene else None
        """The live scene's state (module doc); ``None``: no scene is drawn."""
        self._scene_channel = 0
        self._scene_seq = 0
        self._scene_first = False

    def continue_at(
        self,
        *,
        segment: int,
        events: int,
        outputs: int,
        last_time: int,
        maps: Mapping[str, str],
        scene: SceneBuilder | None = None,
    ) -> None:
        """Continue a recorded run instead of starting one (:mod:`.resume`; give the run's
        ``run_id`` to the constructor): the next event opens segment ``segment + 1``, and
        event and output numbers go on after ``events`` and ``outputs``, log times from
        ``last_time``.  Only before the first event (raises :class:`InvalidRequest`)."""
        with self._lock:
            if self._writer is not None or self.paths or self.events or self._stream_sink is not None:
                raise InvalidRequest(
                    "a recorder continues a run only into a directory, before its first event"
                )
            self._segment = segment
            self.events = events
            self.outputs = outputs
            self._last_time = last_time
            self._maps = dict(maps)
            # (None: the run's scene state is unknown: draw no scene rather than a wrong one)
            self._scene = scene.copy() if scene is not None and self.options.scene else None

    # ------------------------------------------------------------------ recording

    takes_answers = True
    """The service may pass the replies' JSON as a third argument (:meth:`__call__`)."""

    def __call__(
        self, event: Event, outputs: list[Output], answers: Sequence[bytes | None] | None = None
    ) -> None:
        """Record ``event`` and its ``outputs``.  ``answers``: beside each output (same
        length), for a :class:`SendReply` the JSON of its answer as the caller sends it,
        encoded already with :data:`~planner_svc.record.format.CANONICAL` (recorded as it is,
        not encoded again), else ``None``."""
        with self._lock:
            if self._closed or self.failed is not None:
                self.lost += 1
                return
            before = self.events
            try:
                self._record(event, outputs, answers)
            except (OSError, ValueError) as exc:  # ValueError: a write to a closed file
                self._fail(exc)
                self.lost += self.events == before  # (an event that failed at its flush is counted)

    def _record(self, event: Event, outputs: list[Output], answers: Sequence[bytes | None] | None) -> None:
        """Record one event (on the engine lock: kept lean; ``bench_record.py`` measures it)."""
        t = event.time_ns if event.time_ns > self._last_time else self._last_time
        w = self._writer
        if w is None:
            self._open_segment(t)
            w = self._writer
            assert w is not None
        self._last_time = t
        visible = False
        for o in outputs:
            if type(o) in _VISIBLE:
                visible = True
                break
        seq = self.events + 1
        oseq = self.outputs + 1
        every = self.options.flush_every
        if every != 1:  # encoded at the next flush, off the answers' path (module doc)
            self._pending.append((t, event, outputs, seq, oseq))
            self.events = seq
            self.outputs += len(outputs)
            self._unflushed += visible
            if (every and self._unflushed >= every) or len(self._pending) >= MAX_PENDING:
                self._flush()
        else:
            ev, data = self._encode(event, outputs, seq, oseq, answers)
            if self._scene is not None:
                self._draw(w, t, event, outputs)
            if visible and type(event) is not MapLoaded:  # answered: one write, before it leaves
                w.add_event(t, event.time_ns, self._channels, (seq, oseq), ev, data, flush=True)
                if self.options.fsync:
                    assert self._file is not None
                    os.fsync(self._file.fileno())
            else:
                w.add_event(t, event.time_ns, self._channels, (seq, oseq), ev, data)
                if type(event) is MapLoaded:
                    self._map_loaded(w, event, outputs, seq)
                if visible or w.buffered >= self.options.chunk_size:
                    self._flush()
            self.events = seq  # (counted once handed to the writer and, when due, flushed)
            self.outputs += len(outputs)
        if not self._pending and self._should_rotate(t):
            self._close_segment()

    @staticmethod
    def _encode(
        event: Event,
        outputs: list[Output],
        seq: int,
        oseq: int,
        answers: Sequence[bytes | None] | None = None,
    ) -> tuple[bytes, list[bytes]]:
        """The envelopes' JSON, built around the canonical bytes of each record: exactly what
        msgspec writes for :class:`EventRecord` and :class:`OutputRecord` (a test checks it),
        with less work.  A reply whose answer is given in ``answers`` is framed around those bytes
        (:class:`SendReply`'s fields in order: its tag, ``rid``, ``agent``, ``answer``)."""
        encode = CANONICAL.encode
        time = b'"time":{"sec":%d,"nsec":%d}}' % divmod(event.time_ns, NS_PER_SEC)  # (format @2)
        data = []
        for i, o in enumerate(outputs):
            if answers is not None and type(o) is SendReply and (a := answers[i]) is not None:
                body = b'{"type":"reply","rid":%d,"agent":%b,"answer":%b}' % (o.rid, encode(o.agent), a)
            else:
                body = encode(o)
            data.append(b'{"seq":%d,"event":%d,"index":%d,"output":%b,%b' % (oseq + i, seq, i, body, time))
        return b'{"seq":%d,"outputs":%d,"event":%b,%b' % (seq, len(outputs), encode(event), time), data

    def _drain(self) -> None:
        """Encode the deferred events into the writer (policies other than flush_every 1)."""
        w = self._writer
        assert w is not None
        pending, self._pending = self._pending, []
        try:
            for t, event, outputs, seq, oseq in pending:
                ev, data = self._encode(event, outputs, seq, oseq)
                if self._scene is not None:
                    self._draw(w, t, event, outputs)
                w.add_event(t, event.time_ns, self._channels, (seq, oseq), ev, data)
                if type(event) is MapLoaded:
                    self._map_loaded(w, event, outputs, seq)
        except BaseException:
            self.events -= len(pending)  # (none of them reached the file: counted as lost)
            self.lost += len(pending)
            raise

    def _draw(self, w: McapWriter, t: int, event: Event, outputs: list[Output]) -> None:
        """Buffer the scene messages of one event (before its record: module doc)."""
        b = self._scene
        assert b is not None
        if self._scene_first:
            self._scene_first = False
            ids = b.entity_ids()
            if ids:
                self._scene_seq += 1
                w.add_message(self._scene_channel, t, t, self._scene_seq & 0xFFFFFFFF, b.render(ids, t))
        changed = b.apply(event, outputs)
        if changed:
            self._scene_seq += 1
            w.add_message(self._scene_channel, t, t, self._scene_seq & 0xFFFFFFFF, b.render(changed, t))

    def _map_loaded(self, w: McapWriter, event: MapLoaded, outputs: list[Output], seq: int) -> None:
        if not any(isinstance(o, Logged) and o.code == "map_loaded" for o in outputs):
            return  # refused, or reloaded unchanged
        digest = map_digest(event)
        self._maps[event.map] = digest
        meta = {"map": event.map, "sha256": digest, "event": str(seq)}
        if event.spec.name is not None:
            meta["name"] = event.spec.name
        if event.spec.version is not None:
            meta["version"] = event.spec.version
        w.add_metadata(MAP_METADATA, meta)

    def _should_rotate(self, t: int) -> bool:
        w = self._writer
        return t >= self._rotate_time or (w is not None and w.size >= self._rotate_bytes)

    def _flush(self) -> None:
        assert self._writer is not None and self._file is not None
        if self._pending:
            self._drain()
        self._writer.flush()
        if self.options.fsync:
            os.fsync(self._file.fileno())
        self._unflushed = 0

    # ------------------------------------------------------------------ segments

    def _open_segment(self, t: int) -> None:
        self._segment += 1
        if self._stream_sink is not None:
            if self._segment > 0:
                raise ValueError("a stream recorder writes one segment only")
            f = self._stream_sink
        else:
            assert self.directory is not None
            path = self.directory / f"{self.options.prefix}-{self.run_id}_{self._segment:04d}{FILE_SUFFIX}"
            f = open(path, "xb", buffering=0)  # noqa: SIM115 (closed by _close_segment); a flush = 1 write
            lock(f, path)  # held until the file is closed: recover and compact refuse it meanwhile
            self.paths.append(path)
        self._file = f
        w = McapWriter(f)
        w.start(profile="", library=LIBRARY)
        w.add_metadata(RUN_METADATA, self.run_metadata())
        ev_schema = w.register_schema(EVENT_SCHEMA, SCHEMA_ENCODING, self._schemas[0])
        out_schema = w.register_schema(OUTPUT_SCHEMA, SCHEMA_ENCODING, self._schemas[1])
        meta = {"format": FORMAT}
        self._channels = (
            w.register_channel(EVENTS_TOPIC, MESSAGE_ENCODING, ev_schema, meta),
            w.register_channel(OUTPUTS_TOPIC, MESSAGE_ENCODING, out_schema, meta),
        )
        if self._scene is not None:
            scene_schema = w.register_schema(SCENE_SCHEMA, SCHEMA_ENCODING, scene_schema_bytes())
            self._scene_channel = w.register_channel(
                SCENE_TOPIC, MESSAGE_ENCODING, scene_schema, {"derived": "1", "start": "state"}
            )
            self._scene_seq = 0
            self._scene_first = True
        w.flush()  # the header, run metadata, schemas and channels are on disk before any event
        self._writer = w
        o = self.options
        rotates = self._stream_sink is None
        self._rotate_time = t + math.ceil(o.max_seconds * 1e9) if rotates and o.max_seconds else NEVER
        self._rotate_bytes = o.max_bytes if rotates and o.max_bytes else NEVER
        self._unflushed = 0

    def run_metadata(self) -> dict[str, str]:
        """The ``run`` record of the next segment (:mod:`.format` lists the keys)."""
        meta = {
            "format": FORMAT,
            "software": __version__,
            "protocol": PROTOCOL,
            "run_id": self.run_id,
            "segment": str(max(self._segment, 0)),
            "first_event": str(self.events + 1),
            "engine_config": self.config_json,
            "engine_config_sha256": config_sha256(self.config_json),
            "seeds": json_text(self.seeds),
            "maps": json_text(self._maps),
            "python": platform.python_version(),
            "msgspec": msgspec.__version__,
            "writer": LIBRARY,
            "created_utc": self.created_utc,
            "recorder": json_text(asdict(self.options)),
        }
        if self.service_id is not None:
            meta["service_id"] = self.service_id
        return meta

    def _close_segment(self, wait: bool = False) -> None:
        if self._pending and self._writer is not None:
            self._drain()
        w, f = self._writer, self._file
        self._writer = None
        self._file = None
        if w is None or f is None:
            return
        w.finish()
        if self.options.fsync:
            os.fsync(f.fileno())
        if self._stream_sink is not None:
            return
        f.close()
        if self.options.compact:
            path = self.paths[-1]
            if wait:
                self._compact(path)
            else:
                t = threading.Thread(target=self._compact, args=(path,), name="planner-record-compact")
                t.start()
                self._compactions.append(t)

    def _compact(self, path: Path) -> None:
        """Compact a finished file in place; on failure it stays as it is (valid, unindexed)."""
        from planner_svc.record.recover import compact  # (recover reads with .reader)

        o = self.options
        try:  # (the live scene, if any, is copied; none is derived here)
            compact(path, compression=o.compression, chunk_size=o.chunk_size, scene_channel=False)
            self.compacted.append(path)
        except (OSError, PlannerError) as exc:
            log.warning("could not compact %s (it stays valid, unindexed): %s", path, exc)

    def _fail(self, exc: BaseException) -> None:
        self.failed = f"{type(exc).__name__}: {exc}"
        log.error("recording stopped (the service keeps serving): %s", self.failed)
        f, self._writer, self._file = self._file, None, None
        if f is not None and self._stream_sink is None:
            with contextlib.suppress(OSError, ValueError):
                f.close()

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Finish the current file (summary, then compaction) and wait for the compaction of
        earlier ones; idempotent, never raises."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._close_segment(wait=True)
            except (OSError, ValueError) as exc:
                self._fail(exc)
        for t in self._compactions:
            t.join()
        self._compactions = []

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def describe(self) -> str:
        """One line for logs: where, and the policy."""
        o = self.options
        where = str(self.directory) if self.directory is not None else "a stream"
        rot = []
        if o.max_bytes:
            rot.append(f"{o.max_bytes / MIB:g} MiB")
        if o.max_seconds:
            rot.append(f"{o.max_seconds:g} s")
        flush = "before every answer" if o.flush_every == 1 else f"every {o.flush_every} answered events"
        if o.flush_every == 0:
            flush = f"when {o.chunk_size / MIB:g} MiB are buffered"
        done = f"compacted with {o.compression}" if o.compact else "not compacted"
        return (
            f"recording to {where} (run {self.run_id}; flush {flush}{', fsync' if o.fsync else ''};"
            f" rotate at {' or '.join(rot) or 'never'}; finished files {done})"
        )
