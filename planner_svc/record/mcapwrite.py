"""The live writer: an append-only MCAP file in which a flush is one ``write`` system call.

Why not ``mcap.writer.Writer`` while the service runs: the recorder flushes before every
answer leaves the service (:mod:`.writer`), under the engine lock, so everything it does there
is added to every answer.  A flush of the official writer closes a chunk: Python record
objects, a fresh zstd context, message indexes, several writes, 25-60 us per answer; a
hand-built chunk with its indexes still costs 10 us or more inside the service, which is most
of the 10 % of a loopback round trip (about 100 us) that recording may cost.  Messages written
as plain records need none of it: the flush of an answered event packs its messages (one
``struct`` call each) and writes them at once: the whole recorder call is about 3-4 us in a
tight loop, about 7 us inside the running service.

So a live file is an *unchunked* MCAP file (https://mcap.dev/spec): header; metadata, schema,
channel and message records in the data section, each appended when it happens; and, from
:meth:`McapWriter.finish`, data end, a summary (schemas, channels, statistics, metadata
indexes; no chunk indexes, as there are no chunks) with summary offsets, the footer with its
summary CRC, and the closing magic.  Every MCAP reader can stream such a file, and a file cut
anywhere (its writer killed) reads up to the last whole record.  Indexed readers want chunks:
the recorder *compacts* each finished file (:func:`planner_svc.record.recover.compact`: the
official writer, 1 MiB zstd chunks with indexes, about an eighth of the size).  Tests read this
writer's files with the official Python readers and with ``@mcap/core`` (TypeScript).
"""

from __future__ import annotations

import struct
import zlib
from typing import IO

MAGIC = b"\x89MCAP0\r\n"

_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = (
    0x0B,
    0x0C,
    0x0D,
    0x0E,
    0x0F,
)

_MSG = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log time, publish time
_STATS = struct.Struct("<QHIIIIQQ")


def _str(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _map(m: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in m.items())
    return struct.pack("<I", len(body)) + body


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


class McapWriter:
    """Write an unchunked MCAP file to ``stream`` (binary; unbuffered is best: each
    :meth:`flush` is then one system call).  :meth:`start`, then schemas, channels, messages
    and metadata in any order (a channel before its messages), :meth:`flush` whenever the data
    must reach the stream, :meth:`finish` at the end.  Records are buffered in memory until a
    flush.  Not thread-safe; raises ``OSError`` from the stream."""

    def __init__(self, stream: IO[bytes]) -> None:
        self._stream = stream
        self.position = 0
        self._parts: list[bytes] = []
        self._buffered = 0
        self._schemas: list[bytes] = []
        self._channels: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}
        self._n_messages = 0
        self._start_time = 0
        self._end_time = 0
        self._crc = 0  # of every byte written: the data section CRC

    @property
    def size(self) -> int:
        """Bytes in the file once the buffer is written."""
        return self.position + self._buffered

    @property
    def buffered(self) -> int:
        """Bytes waiting for a flush."""
        return self._buffered

    def _add(self, rec: bytes) -> None:
        self._parts.append(rec)
        self._buffered += len(rec)

    def start(self, profile: str = "", library: str = "") -> None:
        self._add(MAGIC + _record(_OP_HEADER, _str(profile) + _str(library)))

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        rec = _record(_OP_METADATA, _str(name) + _map(metadata))
        index = struct.pack("<QQ", self.size, len(rec)) + _str(name)
        self._metadata_indexes.append(_record(_OP_METADATA_INDEX, index))
        self._add(rec)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        body = struct.pack("<H", sid) + _str(name) + _str(encoding) + struct.pack("<I", len(data)) + data
        rec = _record(_OP_SCHEMA, body)
        self._schemas.append(rec)
        self._add(rec)
        return sid

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]
    ) -> int:
        cid = len(self._channels) + 1
        body = struct.pack("<HH", cid, schema_id) + _str(topic) + _str(message_encoding) + _map(metadata)
        rec = _record(_OP_CHANNEL, body)
        self._channels.append(rec)
        self._counts[cid] = 0
        self._add(rec)
        return cid

    def add_messages(self, log_time: int, publish_time: int, messages: list[tuple[int, int, bytes]]) -> None:
        """Append ``(channel, sequence, data)`` messages that share their times (an event and
        its outputs), in order."""
        if self._n_messages == 0 or log_time < self._start_time:
            self._start_time = log_time
        if log_time > self._end_time:
            self._end_time = log_time
        pack = _MSG.pack
        parts = self._parts
        counts = self._counts
        n = 0
        for ch, seq, data in messages:
            parts.append(pack(_OP_MESSAGE, 22 + len(data), ch, seq, log_time, publish_time))
            parts.append(data)
            n += 31 + len(data)
            counts[ch] += 1
        self._buffered += n
        self._n_messages += len(messages)

    def add_event(
        self,
        log_time: int,
        publish_time: int,
        channels: tuple[int, int],
        sequences: tuple[int, int],
        event: bytes,
        outputs: list[bytes],
        flush: bool = False,
    ) -> None:
        """Append the recorder's one shape, an event and its outputs, that share their times:
        ``event`` on ``channels[0]`` with sequence ``sequences[0]``, then each of ``outputs``
        on ``channels[1]`` with sequences from ``sequences[1]`` (mod 2^32).  With ``flush``,
        then :meth:`flush`: when nothing else is buffered (the recorder's path with its default
        flush policy, on the engine lock before every answer) that is one ``write`` of just
        these records, so it is kept lean."""
        pack = _MSG.pack
        ev_ch, out_ch = channels
        seq, oseq = sequences
        parts = [pack(_OP_MESSAGE, 22 + len(event), ev_ch, seq & 0xFFFFFFFF, log_time, publish_time), event]
        for data in outputs:
            parts.append(pack(_OP_MESSAGE, 22 + len(data), out_ch, oseq & 0xFFFFFFFF, log_time, publish_time))
            parts.append(data)
            oseq += 1
        if self._n_messages == 0 or log_time < self._start_time:
            self._start_time = log_time
        if log_time > self._end_time:
            self._end_time = log_time
        self._n_messages += 1 + len(outputs)
        counts = self._counts
        counts[ev_ch] += 1
        counts[out_ch] += len(outputs)
        if flush and not self._parts:
            self._write(b"".join(parts))
            return
        self._parts.extend(parts)
        self._buffered += sum(map(len, parts))
        if flush:
            self.flush()

    def add_message(
        self, channel_id: int, log_time: int, publish_time: int, sequence: int, data: bytes
    ) -> None:
        self.add_messages(log_time, publish_time, [(channel_id, sequence, data)])

    def flush(self) -> None:
        """Write the buffer to the stream (one ``write``), then flush the stream."""
        if self._parts:
            data = b"".join(self._parts)
            self._parts = []
            self._buffered = 0
            self._write(data)
        self._stream.flush()

    def _write(self, data: bytes) -> None:
        n = self._stream.write(data)
        if n != len(data):  # a short write (a raw stream may do that): write the rest
            view = memoryview(data)[n or 0 :]
            while view:
                m = self._stream.write(view)
                if m is None:  # a non-blocking raw stream: not ours to handle
                    raise OSError("the recording stream would block")
                view = view[m:]
        self.position += len(data)
        self._crc = zlib.crc32(data, self._crc)

    def finish(self) -> None:
        """Write the data end (with the data section's CRC), the summary and the footer in one
        ``write``, and flush: a file with a data end record but no footer is then damaged, never
        a writer killed between two writes (the reader relies on it, :mod:`.mcapread`)."""
        self.flush()
        data_end = _record(_OP_DATA_END, struct.pack("<I", self._crc))
        summary_start = self.position + len(data_end)
        counts = b"".join(struct.pack("<HQ", cid, n) for cid, n in sorted(self._counts.items()))
        stats = _STATS.pack(
            self._n_messages,
            len(self._schemas),
            len(self._channels),
            0,  # attachments
            len(self._metadata_indexes),
            0,  # chunks
            self._start_time,
            self._end_time,
        )
        groups = [
            (_OP_SCHEMA, b"".join(self._schemas)),
            (_OP_CHANNEL, b"".join(self._channels)),
            (_OP_STATISTICS, _record(_OP_STATISTICS, stats + struct.pack("<I", len(counts)) + counts)),
            (_OP_METADATA_INDEX, b"".join(self._metadata_indexes)),
        ]
        summary = b""
        offsets = b""
        for op, data in groups:
            if data:
                at = summary_start + len(summary)
                offsets += _record(_OP_SUMMARY_OFFSET, struct.pack("<BQQ", op, at, len(data)))
                summary += data
        summary_offset_start = summary_start + len(summary)
        summary += offsets
        footer_head = struct.pack("<BQQQ", _OP_FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        crc = zlib.crc32(summary + footer_head)
        self._write(data_end + summary + footer_head + struct.pack("<I", crc) + MAGIC)
        self._stream.flush()
