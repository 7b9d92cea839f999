"""Recordings kept as test data (``tests/data/recordings``), made by the code of their format's
time: every later version must still read them with the same verdict (format versioning).

- ``format1-compacted.mcap``: ``planner-svc/recording@1``, finished and compacted (the
  office and Figure 2 fleet run of ``tests.unit.record.test_record_writer.fleet_run``).
- ``format1-killed.mcap``: the same run's live file, copied while its writer was still open
  after 25 events (as a SIGKILL leaves it): the events flushed before the copy are readable.
- ``format2-compacted.mcap``, ``format2-killed.mcap``: the same for ``planner-svc/recording@2``
  (the envelopes carry ``time`` as ``{sec, nsec}``).
"""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from planner_replay.cli import main

from tests.paths import RECORDINGS as DATA


def _events(path: Path, seeking: bool) -> int:
    """Event messages, counted by the PyPI ``mcap`` reader (CRCs checked)."""
    n = 0
    with open(path, "rb") as f:
        if seeking:
            for _, channel, _ in make_reader(f, validate_crcs=True).iter_messages():
                n += channel.topic == "/planner/events"
            return n
        topics = {}
        try:
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message):
                    n += topics[r.channel_id] == "/planner/events"
        except McapError:
            pass  # the killed file ends mid-way
    return n


@pytest.mark.parametrize("version", [1, 2])
def test_compacted_files_of_every_format_still_check_ok(
    version: int, capsys: pytest.CaptureFixture[str]
) -> None:
    path = DATA / f"format{version}-compacted.mcap"
    assert main(["check", "--no-progress", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"format planner-svc/recording@{version}" in out
    assert f"OK: {_events(path, seeking=True)} events" in out


@pytest.mark.parametrize("version", [1, 2])
def test_killed_files_of_every_format_still_read_incomplete(
    version: int, capsys: pytest.CaptureFixture[str]
) -> None:
    path = DATA / f"format{version}-killed.mcap"
    assert main(["check", "--no-progress", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"INCOMPLETE: {_events(path, seeking=False)} events" in out and "OK:" not in out
