"""The command line on bad input: a clean ``error [code]: ...`` on stderr, a non-zero exit, no traceback.

Every case runs the real command (``python -m planner_svc.cli``) in a subprocess, on a file
written by the test, and checks that stderr names the offending element and its path.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from tests.paths import EXAMPLES
from tests.paths import MAPS as DATA

FIGURE2 = EXAMPLES / "figure2.json"


def cli(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "planner_svc.cli", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False, cwd=cwd)


def assert_clean_error(r: subprocess.CompletedProcess[str], code: str, *needles: str) -> None:
    assert r.returncode != 0, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith(f"error [{code}]: "), r.stderr
    for n in needles:
        assert n in r.stderr, r.stderr


V = '"vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}]'

BAD_FILES = {
    "unknown_vertex.json": (
        f'{{{V}, "edges": [{{"from": "a", "to": "ghost"}}]}}',
        ["$.edges[0].to", "'ghost'"],
    ),
    "duplicate_vertex.json": ('{"vertices": [{"id": "a"}, {"id": "a"}]}', ["$.vertices[1].id", "'a'"]),
    "duplicate_connection.yaml": (
        "vertices: [{id: a}, {id: b}, {id: c}]\n"
        "edges: [{id: x, from: a, to: b}]\nswitches: [{id: x, from: b, to: c}]\n",
        ["$.switches[0].id", "'x'"],
    ),
    "bad_weight.json": (
        f'{{{V}, "edges": [{{"id": "ab", "from": "a", "to": "b", "weight": 0}}]}}',
        ["$.edges[0].weight", "'ab'"],
    ),
    "bad_p_open.yaml": (
        "vertices: [{id: a}, {id: b}]\nswitches: [{id: door, from: a, to: b, p_open: .nan}]\n",
        ["$.switches[0].p_open", "'door'", "nan"],
    ),
    "edge_and_switch.json": (
        f'{{{V}, "edges": [{{"from": "a", "to": "b"}}],'
        ' "switches": [{"id": "d", "from": "b", "to": "a"}]}',
        ["$.switches[0]", "'d'", "also an edge"],
    ),
    "self_loop.json": (
        f'{{{V}, "edges": [{{"id": "loop", "from": "c", "to": "c"}}]}}',
        ["$.edges[0]", "'loop'"],
    ),
    "empty.json": ('{"vertices": []}', ["$.vertices", "no vertices"]),
    "wrong_type.json": ('{"vertices": {"id": "a"}}', ["$.vertices", "expected an array"]),
    "unknown_field.json": (
        f'{{{V}, "edges": [{{"from": "a", "to": "b", "cost": 2}}]}}',
        ["$.edges[0].cost", "'cost'"],
    ),
    "syntax.json": ('{"vertices": [{"id": "a"},]}', ["not valid JSON", "line 1"]),
    "syntax.yaml": ("vertices: [{id: a}\nedges: []\n", ["not valid YAML", "line"]),
    "binary.json": ("\udcff\udcfe{", ["not valid JSON", "not UTF-8"]),
    "bad_nav2.geojson": (
        '{"type": "FeatureCollection", "features": [{"type": "Feature", "geometry": {"type": "Point",'
        ' "coordinates": [0, 0]}, "properties": {"id": 1}}, {"type": "Feature", "geometry": {"type":'
        ' "LineString"}, "properties": {"id": 2, "startid": 1, "endid": 7}}]}',
        ["$.features[1].properties.endid", "unknown node 7"],
    ),
    "bad.graph": ("p 2 1\ne 1 3 0.5 4\n", ["line 2", "vertex '3'"]),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_bad_map_file(name: str, tmp_path: Path) -> None:
    text, needles = BAD_FILES[name]
    path = tmp_path / name
    path.write_bytes(text.encode("utf-8", errors="surrogateescape"))
    r = cli("validate", path)
    assert_clean_error(r, "map_invalid", str(path), *needles)
    assert r.stdout == ""


def test_many_problems_are_all_printed() -> None:
    r = cli("plan", DATA / "many_problems.json", "--from", "a", "--to", "c")
    assert_clean_error(r, "map_invalid", "11 problems", "$.colour", "$.edges[0].to", "$.switches[0].p_open")
    assert r.stderr.count("\n  $") == 11


def test_a_good_file_validates() -> None:  # the control: the same command succeeds on a good map
    r = cli("validate", FIGURE2)
    assert r.returncode == 0 and r.stderr == "" and "ok (4 vertices" in r.stdout


def test_unknown_start_vertex() -> None:
    r = cli("plan", FIGURE2, "--from", "Nowhere", "--to", "B")
    assert_clean_error(r, "unknown_vertex", "'Nowhere'")


def test_unknown_goal_vertex() -> None:
    r = cli("plan", FIGURE2, "--from", "A", "--to", "Z9", "--json")
    assert_clean_error(r, "unknown_vertex", "'Z9'")
    assert r.stdout == ""


def test_missing_file(tmp_path: Path) -> None:
    r = cli("plan", tmp_path / "absent.json", "--from", "A", "--to", "B")
    assert_clean_error(r, "io", "absent.json")


def test_a_directory_instead_of_a_file(tmp_path: Path) -> None:
    r = cli("validate", tmp_path)
    assert r.returncode != 0 and "Traceback" not in r.stderr and r.stderr.startswith("error [")


def test_plan_default_budget_is_the_sampling_planners_own() -> None:
    """Without ``--budget`` a sampling planner works to its own ``samples`` per decision (before:
    the exact planners' 2,000,000 configurations were read as 2,000,000 worlds: hop did 32
    million rollouts, 49 s, on test00_8); ``--budget`` still sets it."""
    import json

    from planner_svc.planning.registry import counts_worlds
    from planner_svc.planning.rollout import PLAN_DECISIONS

    ctp8 = EXAMPLES / "test00_8.graph"
    own = json.loads(cli("plan", ctp8, "--planner", "hop:samples=64", "--json").stdout)
    given = json.loads(cli("plan", ctp8, "--planner", "hop:samples=64", "--budget", "32", "--json").stdout)
    assert 0 < own["states_expanded"] <= 64 * PLAN_DECISIONS, own
    assert 0 < given["states_expanded"] <= 32 * PLAN_DECISIONS, given
    assert counts_worlds("ucto:rollouts=10") and not counts_worlds("exact") and not counts_worlds("auto")
