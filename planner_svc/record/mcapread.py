"""A strict streaming MCAP reader: the records of a file in order, every check the format allows.

Why not ``mcap.stream_reader``: it builds a Python object through several small reads per
field, about 5 us per record, which alone would hold ``planner-replay check`` below its target
of 20,000 decisions per second.  This reader maps the file into memory and unpacks each record
with one ``struct`` call per fixed part (MCAP spec, "Records").

What it verifies (any failure is :class:`BadRecord`, naming the record and its byte offset):

- framing: the magic at both ends, every record inside its section, only the record kinds a
  recording has (a flipped opcode is not "an unknown record to skip", it is damage), strings
  and maps inside their records, the header first;
- chunks: the record's length against the chunk's own fields, decompression, the size and
  CRC of the uncompressed records, only schemas, channels and messages inside, the message
  time range;
- message indexes: every entry points at a message of its channel with its log time, and
  they cover every message of the chunk;
- schemas and channels: one content per id, a channel's schema and a message's channel exist;
- a finished file (footer and closing magic): the data end record, the data section CRC (when
  the writer computed one), the summary CRC, and the summary against the data: schemas and
  channels identical, chunk indexes (offsets, lengths, times, sizes, message index offsets),
  statistics (every count and the time range), metadata indexes, summary offsets.

A file with no footer is *cut*: :attr:`McapRecords.problem` says where, and everything before
it was yielded, only if the damage is what a killed live writer leaves: the live writer
(:mod:`.mcapwrite`) writes no chunks and writes the data end record in the same ``write`` as
the summary and footer, so a cut is a last record that runs past the end of a file that has
neither chunks nor a data end record.  Anything else without a footer (a chunked, compacted
file cut short) is :class:`BadRecord`.
"""

from __future__ import annotations

import importlib
import mmap
import struct
import zlib
from collections.abc import Generator, Iterator
from pathlib import Path
from typing import Any, NamedTuple

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS = 0x07, 0x08, 0x0B
OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0C, 0x0D, 0x0E, 0x0F
NAMES = {
    0x01: "header",
    0x02: "footer",
    0x03: "schema",
    0x04: "channel",
    0x05: "message",
    0x06: "chunk",
    0x07: "message index",
    0x08: "chunk index",
    0x09: "attachment",
    0x0A: "attachment index",
    0x0B: "statistics",
    0x0C: "metadata",
    0x0D: "metadata index",
    0x0E: "summary offset",
    0x0F: "data end",
}
_DATA_OPS = frozenset(
    (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END)
)
_SUMMARY_OPS = frozenset(
    (OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA_INDEX, OP_SUMMARY_OFFSET)
)
_FOOTER_LEN = 9 + 20

_REC = struct.Struct("<BQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG = struct.Struct("<HIQQ")
_CHUNK = struct.Struct("<QQQII")
_FOOTER = struct.Struct("<QQI")
_INDEX_ENTRY = struct.Struct("<QQ")
_STATS = struct.Struct("<QHIIIIQQ")


class Header(NamedTuple):
    profile: str
    library: str


class Schema(NamedTuple):
    id: int
    name: str
    encoding: str
    data: bytes


class Channel(NamedTuple):
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


class Message(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


class Metadata(NamedTuple):
    name: str
    metadata: dict[str, str]


class Footer(NamedTuple):
    summary_start: int


Record = Header | Schema | Channel | Message | Metadata | Footer


class BadRecord(ValueError):
    """Damage: a record that does not parse or does not agree with the rest of the file."""


def _string(buf: Any, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise BadRecord("a string length runs past its record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise BadRecord("a string runs past its record")
    try:
        return bytes(buf[pos:stop]).decode("utf-8"), stop
    except UnicodeDecodeError:
        raise BadRecord("a string is not valid UTF-8") from None


def _bytes(buf: Any, pos: int, end: int) -> tuple[bytes, int]:
    if pos + 4 > end:
        raise BadRecord("a byte array length runs past its record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise BadRecord("a byte array runs past its record")
    return bytes(buf[pos : pos + n]), pos + n


def _map(buf: Any, pos: int, end: int) -> tuple[dict[str, str], int]:
    if pos + 4 > end:
        raise BadRecord("a map length runs past its record")
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise BadRecord("a map runs past its record")
    out: dict[str, str] = {}
    while pos < stop:
        k, pos = _string(buf, pos, stop)
        v, pos = _string(buf, pos, stop)
        if k in out:
            raise BadRecord(f"a map has the key {k!r} twice")
        out[k] = v
    return out, stop


def _exact(pos: int, end: int, what: str) -> None:
    if pos != end:
        raise BadRecord(f"{what}: its fields end at {pos - end:+d} bytes from the record's end")


class _Chunk(NamedTuple):
    offset: int
    length: int
    start: int
    end: int
    compression: str
    compressed: int
    uncompressed: int
    messages: dict[int, tuple[int, int]]  # offset in the chunk -> (channel, log time)


class McapRecords:
    """Iterate the records of ``path`` (module doc).  After the iteration, :attr:`finished`
    (footer and summary read and verified) and :attr:`problem` (where a killed writer's file
    is cut, ``None`` if it is not) are set; :attr:`position` is how far it got.  Raises
    :class:`BadRecord` for damage, ``OSError`` for I/O."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.finished = False
        self.problem: str | None = None
        self.position = 0
        self.record_at = 0  # the byte offset of the record being read (top level)
        self.inner_at: int | None = None  # ... and inside its chunk
        self.chunks = 0  # chunks read
        self._dctx = zstandard.ZstdDecompressor()

    def where(self) -> str:
        """The record being read, for an error message: ``the record at byte N``."""
        if self.inner_at is not None:
            return f"the record at byte {self.inner_at} of the chunk at byte {self.record_at}"
        return f"the record at byte {self.record_at}"

    def __iter__(self) -> Iterator[Record]:
        with open(self.path, "rb") as f:
            size = f.seek(0, 2)
            if size < len(MAGIC):
                raise BadRecord("not an MCAP file (too short)")
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                if buf[: len(MAGIC)] != MAGIC:
                    raise BadRecord("not an MCAP file (no MCAP magic at byte 0)")
                yield from self._file(buf, size)

    # ------------------------------------------------------------------ the whole file

    def _file(self, buf: Any, size: int) -> Iterator[Record]:
        footer = self._footer(buf, size)
        self._schemas: dict[int, bytes] = {}
        self._channels: dict[int, bytes] = {}
        self._channel_schema: dict[int, int] = {}
        self._counts: dict[int, int] = {}
        self._chunks: dict[int, _Chunk] = {}
        self._message_indexes: dict[int, tuple[int, int]] = {}  # offset -> (length, channel)
        self._metadata: dict[int, tuple[int, str]] = {}
        self._times = [0, 0]
        self._messages = 0
        if footer is None:
            yield from self._data(buf, len(MAGIC), size, finished=False)
            return
        pos, summary_start, summary_offset_start = footer
        data_end = summary_start or pos
        if not len(MAGIC) <= data_end <= pos:
            raise BadRecord(f"the footer at byte {pos}: summary start {summary_start} is outside the file")
        yield from self._data(buf, len(MAGIC), data_end, finished=True)
        if summary_start:
            self._summary(buf, summary_start, pos, summary_offset_start)
        elif summary_offset_start:
            raise BadRecord(f"the footer at byte {pos}: summary offsets but no summary")
        self.position = size
        self.finished = True
        yield Footer(summary_start)

    def _footer(self, buf: Any, size: int) -> tuple[int, int, int] | None:
        """The footer's position, summary start and summary offset start, its CRC checked;
        ``None`` when the file does not end with a footer and the magic."""
        pos = size - len(MAGIC) - _FOOTER_LEN
        if pos < len(MAGIC) or buf[size - len(MAGIC) :] != MAGIC:
            return None
        op, length = _REC.unpack_from(buf, pos)
        if op != OP_FOOTER or length != 20:
            return None
        summary_start, summary_offset_start, crc = _FOOTER.unpack_from(buf, pos + 9)
        if crc and summary_start <= pos:
            got = zlib.crc32(buf[summary_start or pos : pos + 9 + 16])
            if got != crc:
                raise BadRecord(
                    f"the summary (bytes {summary_start}..{pos + 25}) fails its CRC"
                    f" (footer at byte {pos}: 0x{crc:08x}, computed 0x{got:08x})"
                )
        return pos, summary_start, summary_offset_start

    # ------------------------------------------------------------------ the data section

    def _data(self, buf: Any, pos: int, end: int, *, finished: bool) -> Iterator[Record]:
        rec_unpack = _REC.unpack_from
        msg_unpack = _MSG.unpack_from
        channels = self._channel_schema
        counts = self._counts
        chunk: _Chunk | None = None  # the last chunk (its message indexes follow it)
        indexed: dict[int, int] = {}  # its messages that an index named: offset -> channel
        seen_end = False
        first = True
        while pos < end:
            self.record_at = pos
            self.inner_at = None
            if pos + 9 > end:
                op = OP_DATA_END if seen_end else buf[pos]
                yield from self._cut(pos, end, finished, "a record header is cut off", op)
                return
            op, length = rec_unpack(buf, pos)
            body = pos + 9
            stop = body + length
            name = NAMES.get(op, f"opcode 0x{op:02x}")
            if stop > end or stop < body:
                cut_op = OP_DATA_END if seen_end else op
                why = f"the {name} record ({length} bytes) is cut off"
                yield from self._cut(pos, end, finished, why, cut_op)
                return
            if first:
                if op != OP_HEADER:
                    raise BadRecord(f"the record at byte {pos} is a {name} record, not the header")
                first = False
                profile, p = _string(buf, body, stop)
                library, p = _string(buf, p, stop)
                _exact(p, stop, f"the header at byte {pos}")
                yield Header(profile, library)
                pos = self.position = stop
                continue
            if op not in _DATA_OPS or seen_end:
                after = " after the data end record" if seen_end else ""
                raise BadRecord(f"an unexpected {name} record at byte {pos}{after} (damaged framing?)")
            if op != OP_MESSAGE_INDEX and chunk is not None:
                self._check_indexed(chunk, indexed)
                chunk = None
            if op == OP_MESSAGE:
                if body + 22 > stop:
                    raise BadRecord(f"the message record at byte {pos} is too short")
                ch, seq, log_time, pub = msg_unpack(buf, body)
                if ch not in channels:
                    raise BadRecord(f"the message at byte {pos} is on channel {ch}, which no record declares")
                counts[ch] += 1
                self._time(log_time)
                yield Message(ch, seq, log_time, pub, bytes(buf[body + 22 : stop]))
            elif op == OP_CHUNK:
                chunk = yield from self._chunk(buf, pos, body, stop)
                indexed = {}
            elif op == OP_MESSAGE_INDEX:
                if chunk is None:
                    raise BadRecord(f"the message index at byte {pos} follows no chunk")
                self._message_index(buf, pos, body, stop, chunk, indexed)
            elif op in (OP_SCHEMA, OP_CHANNEL):
                yield self._schema_or_channel(buf, op, pos, body, stop)
            elif op == OP_METADATA:
                mname, p = _string(buf, body, stop)
                meta, p = _map(buf, p, stop)
                _exact(p, stop, f"the metadata record at byte {pos}")
                self._metadata[pos] = (stop - pos, mname)
                yield Metadata(mname, meta)
            else:  # OP_DATA_END
                if length != 4:
                    raise BadRecord(f"the data end record at byte {pos} has {length} bytes, not 4")
                (crc,) = _U32.unpack_from(buf, body)
                if crc:
                    got = zlib.crc32(buf[:pos])
                    if got != crc:
                        raise BadRecord(
                            f"the data section (bytes 0..{pos}) fails its CRC (data end record at byte"
                            f" {pos}: 0x{crc:08x}, computed 0x{got:08x})"
                        )
                seen_end = True
            pos = self.position = stop
        if chunk is not None:
            self._check_indexed(chunk, indexed)
        self.inner_at = None
        if first:
            yield from self._cut(pos, end, finished, "the file has no header record")
            return
        if finished and not seen_end:
            raise BadRecord(f"the data section ends at byte {end} without a data end record")
        if not finished:
            if seen_end:
                raise BadRecord(f"the file has a data end record but no footer (cut short at byte {end})")
            yield from self._cut(pos, end, finished, "the file ends without a footer")

    def _cut(self, pos: int, end: int, finished: bool, why: str, op: int = OP_MESSAGE) -> Iterator[Record]:
        """A record that runs past the end: a killed live writer's cut, or damage (module doc).
        ``op``: the cut record's opcode (``OP_DATA_END`` when the data end was read already)."""
        if finished:
            raise BadRecord(f"{why} at byte {pos}: it runs past the data section, which ends at byte {end}")
        if op == OP_CHUNK or self._chunks:
            raise BadRecord(
                f"{why} at byte {pos} of {end}: a chunked (compacted) file without its footer is"
                " a finished file cut short, not a killed writer's"
            )
        if op in (OP_MESSAGE_INDEX, OP_DATA_END):
            raise BadRecord(
                f"{why} at byte {pos} of {end}: a file cut after its data section ended (in its"
                " summary) is a finished file cut short, not a killed writer's"
            )
        self.position = pos
        self.problem = f"{why} at byte {pos} of {end}"
        return
        yield  # (a generator)

    def _time(self, log_time: int) -> None:
        t = self._times
        if self._messages == 0:
            t[0] = t[1] = log_time
        else:
            t[0] = min(t[0], log_time)
            t[1] = max(t[1], log_time)
        self._messages += 1

    def _schema_or_channel(self, buf: Any, op: int, pos: int, body: int, stop: int) -> Record:
        raw = bytes(buf[body:stop])
        if op == OP_SCHEMA:
            if body + 2 > stop:
                raise BadRecord(f"the schema record at byte {pos} is too short")
            (sid,) = _U16.unpack_from(buf, body)
            name, p = _string(buf, body + 2, stop)
            enc, p = _string(buf, p, stop)
            data, p = _bytes(buf, p, stop)
            _exact(p, stop, f"the schema record at byte {pos}")
            if sid == 0:
                raise BadRecord(f"the schema record at byte {pos} has id 0 (reserved)")
            if self._schemas.setdefault(sid, raw) != raw:
                raise BadRecord(f"the schema record at byte {pos} redefines schema {sid} differently")
            return Schema(sid, name, enc, data)
        if body + 4 > stop:
            raise BadRecord(f"the channel record at byte {pos} is too short")
        cid, sid = struct.unpack_from("<HH", buf, body)
        topic, p = _string(buf, body + 4, stop)
        enc, p = _string(buf, p, stop)
        meta, p = _map(buf, p, stop)
        _exact(p, stop, f"the channel record at byte {pos}")
        if sid and sid not in self._schemas:
            raise BadRecord(f"the channel record at byte {pos} names schema {sid}, which no record declares")
        if self._channels.setdefault(cid, raw) != raw:
            raise BadRecord(f"the channel record at byte {pos} redefines channel {cid} differently")
        self._channel_schema[cid] = sid
        self._counts.setdefault(cid, 0)
        return Channel(cid, sid, topic, enc, meta)

    def _chunk(self, buf: Any, pos: int, body: int, stop: int) -> Generator[Record, None, _Chunk]:
        where = f"the chunk at byte {pos}"
        if body + 36 > stop:
            raise BadRecord(f"{where}: its header is cut off")
        start, end, usize, crc, clen = _CHUNK.unpack_from(buf, body)
        p = body + 32
        if p + clen + 8 > stop:
            raise BadRecord(f"{where}: its compression name runs past it")
        try:
            compression = bytes(buf[p : p + clen]).decode("ascii")
        except UnicodeDecodeError:
            raise BadRecord(f"{where}: its compression name is not text") from None
        p += clen
        (n,) = _U64.unpack_from(buf, p)
        p += 8
        if p + n != stop:
            raise BadRecord(f"{where}: its records ({n} bytes) do not fill the record ({stop - p} bytes)")
        data = buf[p:stop]
        try:
            if compression == "zstd":
                raw = self._dctx.decompress(data, max_output_size=usize)
            elif compression == "lz4":
                lz4frame: Any = importlib.import_module("lz4.frame")  # optional, as in mcap-python
                raw = lz4frame.decompress(data)
            elif compression == "":
                raw = bytes(data)
            else:
                raise BadRecord(f"{where}: compressed with {compression!r}, which this reader cannot read")
        except (zstandard.ZstdError, RuntimeError, ImportError) as exc:
            raise BadRecord(f"{where}: does not decompress ({exc})") from None
        if len(raw) != usize:
            raise BadRecord(f"{where}: decompresses to {len(raw)} bytes, not {usize}")
        if crc and zlib.crc32(raw) != crc:
            raise BadRecord(f"{where}: fails its CRC")
        messages: dict[int, tuple[int, int]] = {}
        t0 = t1 = None
        q = 0
        rec_unpack = _REC.unpack_from
        while q < usize:
            self.inner_at = q
            if q + 9 > usize:
                raise BadRecord(f"{self.where()}: a record header runs past the chunk")
            op, length = rec_unpack(raw, q)
            b = q + 9
            s = b + length
            if s > usize:
                raise BadRecord(f"{self.where()}: a record runs past the chunk")
            if op == OP_MESSAGE:
                if b + 22 > s:
                    raise BadRecord(f"{self.where()}: a message record is too short")
                ch, seq, log_time, pub = _MSG.unpack_from(raw, b)
                if ch not in self._channel_schema:
                    raise BadRecord(f"{self.where()}: a message on channel {ch}, which no record declares")
                self._counts[ch] += 1
                self._time(log_time)
                t0 = log_time if t0 is None else min(t0, log_time)
                t1 = log_time if t1 is None else max(t1, log_time)
                messages[q] = (ch, log_time)
                yield Message(ch, seq, log_time, pub, raw[b + 22 : s])
            elif op in (OP_SCHEMA, OP_CHANNEL):
                yield self._schema_or_channel(raw, op, q, b, s)
            else:
                name = NAMES.get(op, f"opcode 0x{op:02x}")
                raise BadRecord(f"{self.where()}: a {name} record, which a chunk does not hold")
            q = s
        self.inner_at = None
        if messages and (start, end) != (t0, t1):
            raise BadRecord(f"{where}: its time range {start}..{end} is not its messages' {t0}..{t1}")
        c = _Chunk(pos, stop - pos, start, end, compression, n, usize, messages)
        self._chunks[pos] = c
        self.chunks += 1
        return c

    def _message_index(
        self, buf: Any, pos: int, body: int, stop: int, chunk: _Chunk, indexed: dict[int, int]
    ) -> None:
        where = f"the message index at byte {pos}"
        if body + 6 > stop:
            raise BadRecord(f"{where} is too short")
        (ch,) = _U16.unpack_from(buf, body)
        (n,) = _U32.unpack_from(buf, body + 2)
        p = body + 6
        if p + n != stop or n % 16:
            raise BadRecord(f"{where}: its entries ({n} bytes) do not fill it")
        for i in range(n // 16):
            log_time, off = _INDEX_ENTRY.unpack_from(buf, p + 16 * i)
            if chunk.messages.get(off) != (ch, log_time) or off in indexed:
                raise BadRecord(
                    f"{where}: entry {i} (channel {ch}, log time {log_time}, offset {off}) does not"
                    f" name a message of the chunk at byte {chunk.offset}"
                )
            indexed[off] = ch
        self._message_indexes[pos] = (stop - pos, ch)

    def _check_indexed(self, chunk: _Chunk, indexed: dict[int, int]) -> None:
        if indexed and len(indexed) != len(chunk.messages):
            raise BadRecord(
                f"the chunk at byte {chunk.offset}: its message indexes name {len(indexed)} of its"
                f" {len(chunk.messages)} messages"
            )

    # ------------------------------------------------------------------ the summary

    def _summary(self, buf: Any, pos: int, end: int, offsets_start: int) -> None:
        schemas: dict[int, bytes] = {}
        channels: dict[int, bytes] = {}
        chunk_indexes: set[int] = set()
        groups: dict[int, list[int]] = {}  # opcode -> [first, end] of its records
        offsets: list[tuple[int, int, int, int]] = []
        stats = 0
        statistics = (0, 0, "")
        rec_unpack = _REC.unpack_from
        while pos < end:
            self.record_at = pos
            if pos + 9 > end:
                raise BadRecord(f"the summary record at byte {pos}: its header runs past the summary")
            op, length = rec_unpack(buf, pos)
            body = pos + 9
            stop = body + length
            name = NAMES.get(op, f"opcode 0x{op:02x}")
            if stop > end:
                raise BadRecord(f"the summary's {name} record at byte {pos} runs past the summary")
            if op not in _SUMMARY_OPS:
                raise BadRecord(f"an unexpected {name} record at byte {pos} in the summary")
            if op != OP_SUMMARY_OFFSET:
                g = groups.setdefault(op, [pos, stop])
                if g[1] != pos and g[0] != pos:
                    raise BadRecord(f"the summary's {name} records at byte {pos} are not in one group")
                g[1] = stop
            where = f"the summary's {name} record at byte {pos}"
            raw = bytes(buf[body:stop])
            if op == OP_SCHEMA:
                (sid,) = _U16.unpack_from(buf, body)
                if self._schemas.get(sid, raw) != raw:  # (one in no chunk: a file without messages)
                    raise BadRecord(f"{where}: schema {sid} differs from the data section's")
                schemas[sid] = raw
            elif op == OP_CHANNEL:
                (cid,) = _U16.unpack_from(buf, body)
                if self._channels.get(cid, raw) != raw:
                    raise BadRecord(f"{where}: channel {cid} differs from the data section's")
                channels[cid] = raw
            elif op == OP_CHUNK_INDEX:
                chunk_indexes.add(self._chunk_index(buf, body, stop, where))
            elif op == OP_STATISTICS:
                stats += 1
                statistics = (body, stop, where)
            elif op == OP_METADATA_INDEX:
                if body + 16 > stop:
                    raise BadRecord(f"{where} is too short")
                off, n = struct.unpack_from("<QQ", buf, body)
                mname, p = _string(buf, body + 16, stop)
                _exact(p, stop, where)
                if self._metadata.get(off) != (n, mname):
                    raise BadRecord(f"{where}: no metadata record {mname!r} of {n} bytes at byte {off}")
            else:  # OP_SUMMARY_OFFSET
                if length != 17:
                    raise BadRecord(f"{where} has {length} bytes, not 17")
                gop, gstart, glen = struct.unpack_from("<BQQ", buf, body)
                offsets.append((pos, gop, gstart, glen))
            pos = stop
        if schemas and not set(self._schemas) <= set(schemas):
            raise BadRecord("the summary's schemas are not the data section's")
        if channels and not set(self._channels) <= set(channels):
            raise BadRecord("the summary's channels are not the data section's")
        if chunk_indexes and chunk_indexes != set(self._chunks):
            raise BadRecord(
                f"the summary indexes {len(chunk_indexes)} chunks; the data section has {len(self._chunks)}"
            )
        if stats > 1:
            raise BadRecord("the summary has more than one statistics record")
        if stats:
            n_schemas = len(set(schemas) | set(self._schemas))
            self._statistics(buf, *statistics, n_schemas, len(set(channels) | set(self._channels)))
        for at, gop, gstart, glen in offsets:
            group = groups.get(gop)
            if group is None and glen == 0 and gstart <= end:  # (mcap-python names empty groups too)
                continue
            if group != [gstart, gstart + glen]:
                raise BadRecord(
                    f"the summary offset at byte {at}: the {NAMES.get(gop, hex(gop))} group is not at"
                    f" bytes {gstart}..{gstart + glen}"
                )
        if offsets_start and (not offsets or offsets[0][0] != offsets_start):
            raise BadRecord(f"the footer: summary offsets start at byte {offsets_start}, where none is")
        if offsets and not set(groups) <= {gop for _, gop, _, _ in offsets}:
            raise BadRecord("the summary offsets do not name every group of the summary")

    def _chunk_index(self, buf: Any, body: int, stop: int, where: str) -> int:
        if body + 40 > stop:
            raise BadRecord(f"{where} is too short")
        t0, t1, off, length, n = struct.unpack_from("<QQQQI", buf, body)
        p = body + 36
        if p + n > stop:
            raise BadRecord(f"{where}: its message index offsets run past it")
        entries: dict[int, int] = {}
        for i in range(0, n - n % 10, 10):
            ch, moff = struct.unpack_from("<HQ", buf, p + i)
            entries[ch] = moff
        p += n
        if n % 10 or p + 8 > stop:
            raise BadRecord(f"{where}: malformed message index offsets")
        (milen,) = _U64.unpack_from(buf, p)
        compression, p = _string(buf, p + 8, stop)
        if p + 16 != stop:
            raise BadRecord(f"{where}: its fields do not fill it")
        csize, usize = struct.unpack_from("<QQ", buf, p)
        c = self._chunks.get(off)
        if c is None or (c.length, c.start, c.end, c.compression, c.compressed, c.uncompressed) != (
            length,
            t0,
            t1,
            compression,
            csize,
            usize,
        ):
            raise BadRecord(f"{where}: does not describe the chunk at byte {off}")
        off = int(off)
        total = 0
        for ch, moff in entries.items():
            mi = self._message_indexes.get(moff)
            if mi is None or mi[1] != ch or not c.offset + c.length <= moff:
                raise BadRecord(f"{where}: no message index of channel {ch} at byte {moff}")
            total += mi[0]
        if entries and total != milen:
            raise BadRecord(f"{where}: its message indexes are {total} bytes, not {milen}")
        return off

    def _statistics(
        self, buf: Any, body: int, stop: int, where: str, n_schemas: int, n_channels: int
    ) -> None:
        if body + _STATS.size + 4 > stop:
            raise BadRecord(f"{where} is too short")
        n, schemas, channels, attachments, metadata, chunks, t0, t1 = _STATS.unpack_from(buf, body)
        (m,) = _U32.unpack_from(buf, body + _STATS.size)
        p = body + _STATS.size + 4
        if p + m != stop or m % 10:
            raise BadRecord(f"{where}: its channel counts do not fill it")
        counts = {}
        for i in range(0, m, 10):
            ch, k = struct.unpack_from("<HQ", buf, p + i)
            counts[ch] = k
        times = tuple(self._times) if self._messages else (0, 0)
        want = (self._messages, n_schemas, n_channels, 0, len(self._metadata), len(self._chunks))
        if (n, schemas, channels, attachments, metadata, chunks) != want or (t0, t1) != times:
            raise BadRecord(
                f"{where}: counts {(n, schemas, channels, attachments, metadata, chunks)} and time range"
                f" {t0}..{t1} are not the file's {want} and {times[0]}..{times[1]}"
            )
        have = {ch: k for ch, k in self._counts.items() if k or ch in counts}
        if counts and counts != have:
            raise BadRecord(f"{where}: its per-channel counts {counts} are not the file's {have}")
