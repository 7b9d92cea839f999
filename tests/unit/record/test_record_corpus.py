"""A generated corpus of damaged recordings: every variant is exit 0 with every event, exit 0
``INCOMPLETE`` with exactly the events before a killed writer's cut, or exit 2 with one typed
line; never a traceback, never a silently shorter result (issue 17, item 2).

Variants: a bit flipped in the opcode, the length and the body of every top-level record, and
truncations inside and at the start of every record, of an unchunked finished file (as live),
a compacted file in several chunks and a rotated recording's segments; truncations of a live
file at every record (a killed writer); foreign and future files; invalid UTF-8 and a renamed
key inside a record.  The PyPI ``mcap`` reader, with its CRC checks, is the independent
reader: whenever it finds a finished variant damaged, ours must refuse it too.
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from planner_replay.cli import main

from planner_svc.record.format import FORMAT
from tests.unit.record.test_record_writer import fleet_run, record

ERROR_LINE = re.compile(r"^error \[[a-z_]+\]: \S.*$")
EVENTS = len(fleet_run().events)


def records(data: bytes) -> Iterator[tuple[int, int, int]]:
    """The top-level records of an MCAP file: (offset, opcode, end), by their framing only."""
    pos = 8
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        end = pos + 9 + n
        yield pos, op, end
        if op == 0x02:
            return
        pos = end


def verdict(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["check", "--no-progress", str(path)])
    out, err = capsys.readouterr()
    return code, out, err


def assert_honest(
    path: Path, capsys: pytest.CaptureFixture[str], readable: int | None = None, cut: bool = False
) -> int:
    """Exit 0 with every event (or, ``readable`` given, INCOMPLETE with that many; ``cut``:
    INCOMPLETE with fewer), or exit 2 with one typed error line that names the file.  Returns
    the exit code."""
    code, out, err = verdict(path, capsys)
    assert "Traceback" not in out + err
    if code == 2:
        lines = err.strip().splitlines()
        assert len(lines) == 1 and ERROR_LINE.match(lines[0]), err
        assert path.name in lines[0] or "segment" in lines[0], err
        assert "OK:" not in out
        return code
    assert code == 0, out + err
    if cut and "INCOMPLETE" in out:
        n = int(re.search(r"INCOMPLETE: (\d+) events", out).group(1))  # type: ignore[union-attr]
        assert n < EVENTS and "OK:" not in out, out
    elif readable is None:
        assert f"OK: {EVENTS} events" in out, out
    else:
        assert f"INCOMPLETE: {readable} events" in out, out
    return code


def independent_says_damaged(path: Path) -> bool:
    """The PyPI ``mcap`` reader (seeking, CRCs validated) on ``path``."""
    try:
        with open(path, "rb") as f:
            r = make_reader(f, validate_crcs=True)
            r.get_summary()
            for _ in r.iter_messages(log_time_order=False):
                pass
            for _ in r.iter_metadata():
                pass
    except (McapError, ValueError, struct.error, KeyError, UnicodeDecodeError, IndexError, EOFError) as exc:
        return bool(exc) or True
    return False


def variants(data: bytes, most: int = 25) -> Iterator[tuple[str, bytes]]:
    """Flips and a cut at every record kind: every record of the first and last ten (header,
    metadata, schemas, channels; data end, summary, footer), about ``most`` in between."""
    recs = list(records(data))
    middle = recs[10:-10]
    step = max(1, len(middle) // most)
    for pos, op, end in [*recs[:10], *middle[::step], *recs[-10:]]:
        for what, at in (("opcode", pos), ("length", pos + 1), ("body", (pos + 9 + end) // 2)):
            if at < end:
                b = bytearray(data)
                b[at] ^= 0x10 if what != "length" else 0x01
                yield f"flip {what} of opcode 0x{op:02x} at {pos}", bytes(b)
        yield f"cut inside opcode 0x{op:02x} at {pos}", data[: (pos + end) // 2]


@pytest.mark.parametrize("kind", ["unchunked", "compacted", "rotated"])
def test_every_damaged_finished_file_is_refused_or_whole(
    kind: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = fleet_run()
    options: dict[str, dict[str, Any]] = {
        "unchunked": {"compact": False},
        "compacted": {"chunk_size": 8192},
        "rotated": {"max_bytes": 30_000, "chunk_size": 8192},
    }
    rec = record(d, tmp_path / "rec", **options[kind])
    assert assert_honest(tmp_path / "rec", capsys) == 0
    target = rec.paths[len(rec.paths) // 2]
    data = target.read_bytes()
    tried = 0
    for name, damaged in variants(data):
        target.write_bytes(damaged)
        # an unchunked file cut in its data section is byte for byte what a killed live writer
        # leaves (the last segment only: a cut segment followed by more is refused)
        as_killed = name.startswith("cut") and kind == "unchunked"
        code = assert_honest(tmp_path / "rec", capsys, cut=as_killed)
        if code != 2 and not as_killed and independent_says_damaged(target):
            pytest.fail(f"{kind}, {name}: the mcap reader finds damage, planner-replay says OK")
        if name.startswith("flip"):  # a CRC, a framing check or a record check sees every flip
            assert code == 2, f"{kind}, {name}: not refused"
        tried += 1
    target.write_bytes(data)
    assert tried > 50


def test_every_cut_of_a_live_file_reads_exactly_the_events_before_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """As a killed writer leaves it: the events whose outputs are all before the cut, counted
    here from the file's own framing and JSON."""
    d = fleet_run()
    rec = record(d, tmp_path / "rec", compact=False)
    path = rec.paths[0]
    data = path.read_bytes()
    channel_of: dict[int, str] = {}
    ends: list[int] = []  # the byte where each event's last output ends
    pending = 0
    for pos, op, end in records(data):
        if op == 0x04:
            cid = struct.unpack_from("<H", data, pos + 9)[0]
            (n,) = struct.unpack_from("<I", data, pos + 13)
            channel_of[cid] = data[pos + 17 : pos + 17 + n].decode()
        elif op == 0x05:
            (cid,) = struct.unpack_from("<H", data, pos + 9)
            doc = json.loads(data[pos + 9 + 22 : end])
            if channel_of[cid] == "/planner/events":
                pending = doc["outputs"]
                ends.append(end)
            elif channel_of[cid] == "/planner/outputs":  # (the live scene is not an event's)
                pending -= 1
                ends[-1] = end
            assert pending >= 0
        elif op == 0x0F:
            break
    assert len(ends) == EVENTS
    cuts = sorted({(p + e) // 2 for p, _, e in records(data)} | {p for p, _, _ in records(data)})
    data_end = max(p for p, op, _ in records(data) if op == 0x0F)
    tried = 0
    for n in cuts:
        if n < 600 or n > data_end:
            continue
        path.write_bytes(data[:n])
        assert_honest(path, capsys, readable=sum(1 for e in ends if e <= n))
        tried += 1
    assert tried > 100


def test_foreign_future_and_mangled_records(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = fleet_run()
    rec = record(d, tmp_path / "rec", compact=False)
    data = rec.paths[0].read_bytes()
    bad = tmp_path / "bad.mcap"

    def refused(blob: bytes, code: str) -> None:
        bad.write_bytes(blob)
        c, _out, err = verdict(bad, capsys)
        assert c == 2 and err.startswith(f"error [{code}]: ") and len(err.strip().splitlines()) == 1, err

    refused(b"PK\x03\x04 a zip file, not a recording", "recording_invalid")
    fmt = FORMAT.encode()
    assert fmt in data
    refused(data.replace(fmt, b"planner-svc/recording@9", 1), "recording_too_new")
    refused(data.replace(fmt, b"planner-svc/recording@0", 1), "recording_invalid")
    refused(data.replace(fmt, b"rosbag2/recording@2", 1), "recording_invalid")
    # (these change bytes but not lengths: the data CRC of a finished file refuses them; the
    # live file, cut before its summary, has no CRC, and the record's own check refuses them)
    i = data.index(b'"agent":"a"')
    cut = data.rfind(b"\x05", 0, len(data) - 2000)  # a live file without its summary
    # format @2: a {sec, nsec} that is not the event's time_ns, or a time field in an @1 file
    j = data.index(b'"time":{"sec":') + len(b'"time":{"sec":')
    k = data.index(b'"nsec":', j) + len(b'"nsec":')
    digit = b"%d" % ((int(data[j : j + 1]) + 1) % 10)
    blobs = (
        data[:i] + b'"agenu":"a"' + data[i + 11 :],
        data[: i + 9] + b"\xff" + data[i + 10 :],
        data[:j] + digit + data[j + 1 :],
        data[:k] + b"-" + data[k + 1 :],
        data.replace(fmt, b"planner-svc/recording@1"),
    )
    for blob in blobs:
        refused(blob, "recording_invalid")
        for cmd in ("check", "info", "export"):
            bad.write_bytes(blob[:cut])
            c = main([cmd, "--no-progress", str(bad)] if cmd != "export" else [cmd, str(bad)])
            _out, err = capsys.readouterr()
            assert c == 2 and err.startswith("error [recording_invalid]: ") and "byte" in err, (cmd, err)


def test_a_file_cut_in_its_summary_is_called_what_it_is(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """An unchunked finished file cut after its data end record (inside the summary) is refused
    as a finished file cut short, and not described as a chunked (compacted) one."""
    rec = record(fleet_run(), tmp_path / "rec", compact=False)
    (target,) = rec.paths
    data = target.read_bytes()
    (data_end,) = [(pos, end) for pos, op, end in records(data) if op == 0x0F]
    target.write_bytes(data[: data_end[1] + 5])  # into the first record of the summary
    code, _out, err = verdict(target, capsys)
    assert code == 2 and "cut after its data section ended" in err and "chunked" not in err, err
