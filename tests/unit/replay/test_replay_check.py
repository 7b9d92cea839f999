"""``planner-replay check``: clean replays (also in other processes and hash seeds), altered
recordings caught and named, exit codes and error messages."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from planner_replay import cli
from planner_replay.check import check

from planner_svc.record import open_recordings
from tests.paths import ROOT
from tests.unit.record.test_record_writer import fleet_run, record

DROP: dict[str, object] = {}
"""Returned by an ``alter`` function: leave this message out."""


def rewrite(
    src: Path, dst: Path, alter: Callable[[str, dict[str, object]], dict[str, object] | None]
) -> None:
    """Copy ``src`` to ``dst`` record by record (official reader and writer); ``alter(topic,
    doc)`` may return a changed message document, or :data:`DROP`."""
    with open(src, "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        summary = r.get_summary()
        assert summary is not None
        metadata = [(m.name, dict(m.metadata)) for m in r.iter_metadata()]
        messages = list(r.iter_messages(log_time_order=False))
    with open(dst, "wb") as out:
        w = Writer(out)
        w.start(header.profile, header.library)
        for name, meta in metadata:
            w.add_metadata(name, meta)
        sids = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in summary.schemas.values()}
        cids = {
            c.id: w.register_channel(c.topic, c.message_encoding, sids[c.schema_id], dict(c.metadata))
            for c in summary.channels.values()
        }
        for _, channel, m in messages:
            data = m.data
            changed = alter(channel.topic, json.loads(data))
            if changed is DROP:
                continue
            if changed is not None:
                data = json.dumps(changed, separators=(",", ":")).encode()
            w.add_message(cids[channel.id], m.log_time, data, m.publish_time, m.sequence)
        w.finish()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    record(fleet_run(), d, max_bytes=8_000)  # rotated: several files, one recording
    return d


def test_the_recorded_run_replays_byte_for_byte(recorded: Path) -> None:
    (rec,) = open_recordings([recorded])
    assert len(rec.segments) >= 3
    report = check(rec)
    d = fleet_run()
    assert report.ok, "\n".join(report.lines())
    assert report.events == len(d.events) and report.outputs == sum(map(len, d.outputs))
    assert report.decisions >= 12
    assert "OK" in report.lines()[-1] and "identical byte for byte" in report.lines()[-1]


def _alter_one_decision(tmp_path: Path, recorded: Path) -> tuple[Path, int, float]:
    """A copy of the recording with one decision's expected cost changed."""
    out = tmp_path / "altered"
    out.mkdir()
    target: dict[str, object] = {}

    def alter(topic: str, doc: dict[str, object]) -> dict[str, object] | None:
        o = doc.get("output")
        if topic.endswith("outputs") and isinstance(o, dict) and not target:
            a = o.get("answer")
            if o["type"] == "reply" and isinstance(a, dict) and a["type"] == "action" and a["kind"] == "move":
                target.update(decision=a["decision"], was=a["expected_cost"])
                a["expected_cost"] = float(a["expected_cost"]) + 1.0  # type: ignore[arg-type]
                return doc
        return None

    for p in sorted(recorded.glob("*.mcap")):
        rewrite(p, out / p.name, alter)
    assert target
    return out, int(target["decision"]), float(target["was"])  # type: ignore[call-overload]


def test_an_altered_decision_is_caught_and_named(tmp_path: Path, recorded: Path) -> None:
    out, decision, was = _alter_one_decision(tmp_path, recorded)
    (rec,) = open_recordings([out])
    report = check(rec)
    assert not report.ok and report.mismatched_events == 1
    (m,) = report.mismatches
    assert m.kind == "changed" and f"decision {decision} (answer to" in m.output
    (fd,) = m.diffs
    assert fd.path == "answer.expected_cost" and fd.recorded == was + 1.0 and fd.replayed == was
    text = "\n".join(report.lines())
    assert (
        f"decision {decision}" in text
        and f"answer.expected_cost: recorded {was + 1.0}, replayed {was}" in text
    )
    assert "MISMATCH: 1 of" in text and "FAILED" in text


def test_an_output_the_recording_lacks_is_named(tmp_path: Path, recorded: Path) -> None:
    """An event recorded with its last output left out: the replay produces one output more."""
    out = tmp_path / "dropped"
    out.mkdir()
    state: dict[str, int] = {}

    def alter(topic: str, doc: dict[str, object]) -> dict[str, object] | None:
        if topic.endswith("events") and not state and doc["outputs"] == 3:
            state.update(event=int(doc["seq"]), last=2)  # type: ignore[call-overload]
            doc["outputs"] = 2
            return doc
        if topic.endswith("outputs") and doc["event"] == state.get("event") and doc["index"] == 2:
            return DROP
        return None

    for p in sorted(recorded.glob("*.mcap")):
        rewrite(p, out / p.name, alter)
    (rec,) = open_recordings([out])
    report = check(rec)
    assert report.mismatched_events == 1
    (m,) = report.mismatches
    assert m.seq == state["event"] and m.index == 2 and m.kind == "extra"
    assert "was produced by the replay but not recorded" in "\n".join(m.lines())


def test_an_event_whose_outputs_do_not_match_its_count_is_corrupt(tmp_path: Path, recorded: Path) -> None:
    out = tmp_path / "corrupt"
    out.mkdir()
    state: dict[str, int] = {}

    def alter(topic: str, doc: dict[str, object]) -> dict[str, object] | None:
        if topic.endswith("events") and not state and doc["outputs"] == 3:
            state["event"] = int(doc["seq"])  # type: ignore[call-overload]
            doc["outputs"] = 2  # but all three outputs follow
            return doc
        return None

    for p in sorted(recorded.glob("*.mcap")):
        rewrite(p, out / p.name, alter)
    (rec,) = open_recordings([out])
    from planner_svc.record import RecordingError

    with pytest.raises(RecordingError, match="corrupt"):
        check(rec)


def _cli(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "planner_replay", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
        check=False,
    )


def test_replay_in_other_processes_under_other_hash_seeds(tmp_path: Path, recorded: Path) -> None:
    for seed in ("0", "1", "4242"):
        p = _cli("check", str(recorded), "--no-progress", env=dict(os.environ, PYTHONHASHSEED=seed))
        assert p.returncode == 0, (seed, p.stdout, p.stderr)
        assert "OK:" in p.stdout and "identical byte for byte" in p.stdout
    out, decision, _ = _alter_one_decision(tmp_path, recorded)
    p = _cli("check", str(out), env=dict(os.environ, PYTHONHASHSEED="7"))
    assert p.returncode == 1 and f"decision {decision}" in p.stdout and "answer.expected_cost" in p.stdout


def test_cli_exit_codes_and_messages(
    tmp_path: Path, recorded: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["check", str(recorded), "--no-progress"]) == 0
    assert "OK:" in capsys.readouterr().out
    assert cli.main(["check", str(tmp_path / "nope.mcap")]) == 2
    assert "error [io]" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not mcap")
    assert cli.main(["info", str(junk)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error [recording_invalid]:") and "not an MCAP file" in err
    files = sorted(recorded.glob("*.mcap"))
    partial = tmp_path / "partial"
    partial.mkdir()
    for p in files[1:]:
        (partial / p.name).write_bytes(p.read_bytes())
    assert cli.main(["check", str(partial)]) == 2
    assert "error [recording_incomplete]" in capsys.readouterr().err
