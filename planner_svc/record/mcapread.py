"""A small streaming MCAP reader: the records of a file in order, fast, tolerant of a cut tail.

Why not ``mcap.stream_reader``: it builds a Python object through several small reads per
field, about 5 us per record, and a recording has 5-6 records per event (a chunk per answered
event, its message indexes, the messages), which alone would hold ``planner-replay check``
below its target of 20,000 decisions per second.  This reader maps the file into memory and
unpacks each record with one ``struct`` call per fixed part (MCAP spec, "Records"); it knows
the records a recording uses (header, footer, schema, channel, message, chunk, metadata) and
steps over every other record by its length, as the spec requires.  Files written by
``mcap.writer`` are checked against the official readers in the tests (the Python seeking
reader and the TypeScript ``@mcap/core``).

A truncated file (its writer killed) ends where the first record does not fit in the file, or
where a chunk fails its CRC or does not decompress: :attr:`McapRecords.problem` says which, and
everything before it was yielded.  Chunks are all or nothing.
"""

from __future__ import annotations

import importlib
import mmap
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any, NamedTuple

import zstandard

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_METADATA, OP_DATA_END = 0x0C, 0x0F

_REC = struct.Struct("<BQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_MSG = struct.Struct("<HIQQ")
_CHUNK = struct.Struct("<QQQII")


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
    """A record that does not parse (inside a complete record: the file is corrupt)."""


def _string(buf: Any, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    if end > len(buf):
        raise BadRecord("a string runs past its record")
    return bytes(buf[pos:end]).decode("utf-8"), end


def _map(buf: Any, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    out: dict[str, str] = {}
    while pos < end:
        k, pos = _string(buf, pos)
        v, pos = _string(buf, pos)
        out[k] = v
    return out, end


class McapRecords:
    """Iterate the records of ``path`` (module doc).  After the iteration, :attr:`finished`
    (the footer and closing magic were read) and :attr:`problem` (why reading stopped early,
    ``None`` if it did not) are set; :attr:`position` is how far it got."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.finished = False
        self.problem: str | None = None
        self.position = 0
        self._dctx = zstandard.ZstdDecompressor()

    def __iter__(self) -> Iterator[Record]:
        with open(self.path, "rb") as f:
            size = f.seek(0, 2)
            if size < len(MAGIC):
                raise BadRecord("not an MCAP file (too short)")
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                if buf[: len(MAGIC)] != MAGIC:
                    raise BadRecord("not an MCAP file (no MCAP magic)")
                yield from self._records(buf, len(MAGIC), size, top=True)

    def _records(self, buf: Any, pos: int, end: int, *, top: bool) -> Iterator[Record]:
        rec_unpack = _REC.unpack_from
        msg_unpack = _MSG.unpack_from
        summary = False  # after the data end record: the summary repeats schemas and channels
        while pos < end:
            if pos + 9 > end:
                if top:
                    self._stop(pos, "a record header is cut off")
                    return
                raise BadRecord("a record header is cut off inside a chunk")
            op, length = rec_unpack(buf, pos)
            body = pos + 9
            stop = body + length
            if stop > end:
                if top:
                    self._stop(pos, f"a record (opcode 0x{op:02x}, {length} bytes) is cut off")
                    return
                raise BadRecord("a record runs past its chunk")
            if summary and op != OP_FOOTER:
                pass
            elif op == OP_MESSAGE:
                ch, seq, log_time, pub = msg_unpack(buf, body)
                yield Message(ch, seq, log_time, pub, bytes(buf[body + 22 : stop]))
            elif op == OP_CHUNK:
                try:
                    inner = self._chunk(buf, body, stop)
                except BadRecord as exc:
                    if not top:
                        raise
                    self._stop(pos, str(exc))
                    return
                yield from self._records(inner, 0, len(inner), top=False)
            elif op == OP_SCHEMA:
                (sid,) = _U16.unpack_from(buf, body)
                name, p = _string(buf, body + 2)
                enc, p = _string(buf, p)
                (n,) = _U32.unpack_from(buf, p)
                yield Schema(sid, name, enc, bytes(buf[p + 4 : p + 4 + n]))
            elif op == OP_CHANNEL:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic, p = _string(buf, body + 4)
                enc, p = _string(buf, p)
                meta, p = _map(buf, p)
                yield Channel(cid, sid, topic, enc, meta)
            elif op == OP_METADATA:
                name, p = _string(buf, body)
                meta, p = _map(buf, p)
                yield Metadata(name, meta)
            elif op == OP_HEADER:
                profile, p = _string(buf, body)
                library, p = _string(buf, p)
                yield Header(profile, library)
            elif op == OP_DATA_END:
                summary = True
            elif op == OP_FOOTER:
                (summary_start,) = _U64.unpack_from(buf, body)
                self.position = stop
                if buf[stop : stop + len(MAGIC)] != MAGIC:
                    self._stop(stop, "the closing magic is missing after the footer")
                    return
                self.finished = True
                yield Footer(summary_start)
                return
            pos = stop
            if top:
                self.position = pos
        if top:
            self._stop(pos, "the file ends without a footer")

    def _chunk(self, buf: Any, body: int, stop: int) -> bytes:
        if body + 36 > stop:
            raise BadRecord("a chunk header is cut off")
        _start, _end, usize, crc, clen = _CHUNK.unpack_from(buf, body)
        p = body + 32
        compression = bytes(buf[p : p + clen]).decode("ascii", "replace")
        p += clen
        (n,) = _U64.unpack_from(buf, p)
        p += 8
        if p + n > stop:
            raise BadRecord("a chunk's records run past it")
        data = buf[p : p + n]
        try:
            if compression == "zstd":
                raw = self._dctx.decompress(data, max_output_size=usize)
            elif compression == "lz4":
                lz4frame: Any = importlib.import_module("lz4.frame")  # optional, as in mcap-python
                raw = lz4frame.decompress(data)
            elif compression == "":
                raw = bytes(data)
            else:
                raise BadRecord(f"a chunk compressed with {compression!r}, which this reader cannot read")
        except (zstandard.ZstdError, RuntimeError, ImportError) as exc:
            raise BadRecord(f"a chunk does not decompress ({exc})") from None
        if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
            raise BadRecord("a chunk fails its CRC")
        return raw

    def _stop(self, pos: int, why: str) -> None:
        self.position = pos
        self.problem = f"{why} at byte {pos} of {self.path.stat().st_size}"
