"""``planner-replay info``, ``export`` and ``recover`` on the command line; the progress bar;
field diffs."""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import pytest
from planner_replay import cli
from planner_replay.diff import MISSING, FieldDiff, diff
from planner_replay.export import COLUMNS
from planner_replay.progress import ProgressBar

from planner_svc.messages import Action, AssignTask, Inbound, PlanUpdate, SendReply, SendUpdate, TaskAssigned
from planner_svc.record import Recorder, RecordOptions
from tests.unit.record.test_record_writer import fleet_run, record


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("rec")
    record(fleet_run(), d)
    return d


def _decisions() -> list[Action | TaskAssigned | PlanUpdate]:
    out: list[Action | TaskAssigned | PlanUpdate] = []
    for outs in fleet_run().outputs:
        for o in outs:
            if isinstance(o, SendReply) and isinstance(o.answer, Action | TaskAssigned):
                out.append(o.answer)
            elif isinstance(o, SendUpdate) and isinstance(o.update, PlanUpdate):
                out.append(o.update)
    return out


def test_info_counts_what_the_run_did(recorded: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = fleet_run()
    assert cli.main(["info", str(recorded), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    agents = sorted({e.agent for e in d.events if isinstance(e, Inbound)})
    assert s["agents"] == agents and s["events"] == len(d.events)
    assert s["outputs"] == sum(map(len, d.outputs)) and s["decisions"] == len(_decisions())
    assert s["tasks_assigned"] == sum(
        isinstance(e, Inbound) and isinstance(e.request, AssignTask) for e in d.events
    )
    assert s["events_by_type"]["map_loaded"] == 3 and s["events_by_type"]["plan_finished"] >= 5
    assert s["errors_by_code"].get("unknown_vertex") == 1 and s["errors_by_code"].get("no_active_task") == 1
    assert [m["map"] for m in s["maps"]] == ["office", "figure2"]
    assert s["seeds"] == {"world": 3} and s["format"] == "planner-svc/recording@2"
    assert s["files"][0]["finished"] and s["time"]["first_ns"] <= s["time"]["last_ns"]
    assert cli.main(["info", str(recorded)]) == 0
    text = capsys.readouterr().out
    for word in ("format:", "engine:", "map:        office", "agents:", "decisions:", "finished"):
        assert word in text


def test_export_jsonl_and_csv_have_one_row_per_decision(recorded: Path, tmp_path: Path) -> None:
    want = _decisions()
    out = tmp_path / "d.jsonl"
    assert cli.main(["export", str(recorded), "--format", "jsonl", "-o", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(rows) == len(want)
    for r, w in zip(rows, want, strict=True):
        assert set(r) <= set(COLUMNS)
        if isinstance(w, Action):
            assert (r["type"], r["decision"], r["at"], r["kind"]) == ("action", w.decision, w.at, w.kind)
            assert r.get("path", []) == list(w.path) and r.get("expected_cost") == w.expected_cost
        elif isinstance(w, TaskAssigned):
            assert (r["type"], r["decision"], r["expected_cost"]) == (
                "assigned",
                w.decision,
                w.summary.expected_cost,
            )
        else:
            assert (r["type"], r["via"], r["supersedes"]) == ("plan_update", "update", w.supersedes)
            assert r["decision"] == w.action.decision
    assert [r["event"] for r in rows] == sorted(r["event"] for r in rows)
    out_csv = tmp_path / "d.csv"
    assert cli.main(["export", str(recorded), "--format", "csv", "-o", str(out_csv), "--errors"]) == 0
    with open(out_csv, newline="") as f:
        table = list(csv.DictReader(f))
    assert tuple(table[0].keys()) == COLUMNS
    assert len(table) == len(want) + 2  # and the two error replies
    errors = [r for r in table if r["type"] == "error"]
    assert {r["code"] for r in errors} == {"unknown_vertex", "no_active_task"}
    moves = [r for r in table if r["kind"] == "move"]
    assert moves and all(len(r["path"].split(" ")) >= 2 and r["optimal"] in ("true", "false") for r in moves)


def test_recover_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = fleet_run()
    rec = Recorder(tmp_path / "live", d.engine.config, options=RecordOptions())
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
    killed = tmp_path / "killed"
    killed.mkdir()
    shutil.copyfile(rec.paths[0], killed / rec.paths[0].name)  # as if killed now
    rec.close()
    assert cli.main(["check", str(killed)]) == 0  # a killed file replays as it is
    assert "planner-replay recover makes it a valid indexed file" in capsys.readouterr().out
    assert cli.main(["recover", str(killed)]) == 0
    assert f"recovered {len(d.events)} events" in capsys.readouterr().out
    assert cli.main(["recover", str(killed)]) == 0
    assert "nothing to recover" in capsys.readouterr().out
    assert cli.main(["check", str(killed)]) == 0
    out = capsys.readouterr().out
    assert "OK:" in out and "note:" not in out
    assert cli.main(["recover", str(killed), str(rec.paths[0]), "-o", str(tmp_path / "x.mcap")]) == 2


def test_a_killed_file_checks_with_a_note(tmp_path: Path) -> None:
    d = fleet_run()
    rec = Recorder(tmp_path, d.engine.config, options=RecordOptions())
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
    from planner_replay.check import check

    from planner_svc.record import open_recordings

    (r,) = open_recordings([tmp_path])
    report = check(r)  # the writer is still open: no summary yet
    rec.close()
    assert report.ok and any("recover" in n for n in report.notes)


def test_progress_bar_draws_only_when_asked_or_on_a_terminal() -> None:
    s = io.StringIO()
    bar = ProgressBar(100 << 20, "check x", stream=s, enabled=True)
    bar(50 << 20)
    bar(100 << 20)
    bar.close()
    text = s.getvalue()
    assert "check x [" in text and "50.0%" in text and "100.0%" in text and text.endswith("\n")
    quiet = io.StringIO()
    bar = ProgressBar(100 << 20, "x", stream=quiet)  # not a terminal
    bar(1)
    bar.close()
    assert quiet.getvalue() == ""


def test_diff_names_each_field_that_differs() -> None:
    a = {"type": "reply", "answer": {"path": ["a", "b"], "cost": 1.0, "x": 1}}
    b = {"type": "reply", "answer": {"path": ["a", "c", "d"], "cost": 1, "y": 2}}
    got = diff(a, b)
    assert got == [
        FieldDiff("answer.path[1]", "b", "c"),
        FieldDiff("answer.path[2]", MISSING, "d"),
        FieldDiff("answer.cost", 1.0, 1),  # different bytes: 1.0 vs 1
        FieldDiff("answer.x", 1, MISSING),
        FieldDiff("answer.y", MISSING, 2),
    ]
    assert got[1].describe() == 'answer.path[2]: recorded (absent), replayed "d"'
    assert diff(a, a) == [] and diff(1, "1") == [FieldDiff("", 1, "1")]


def test_compact_on_the_command_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from mcap.reader import make_reader

    d = fleet_run()
    (path,) = record(d, tmp_path, compact=False).paths
    before = path.stat().st_size
    assert cli.main(["compact", "--no-scene", str(tmp_path)]) == 0  # (the same messages: half the size)
    assert "compacted" in capsys.readouterr().out and path.stat().st_size < before / 2
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None and summary.statistics.chunk_count >= 1
    assert not list(tmp_path.glob("*.orig")) and not list(tmp_path.glob("*.rewriting"))
    assert cli.main(["check", str(tmp_path)]) == 0
