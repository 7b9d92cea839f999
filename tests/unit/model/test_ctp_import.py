"""The CTP importer (``p N M`` / ``e U V P COST``): public instances, certain edges, bad lines.

Expected values are read off the instance text by the test itself (a plain ``split``), never
from the importer.  Two public instances are copied under ``tests/data/maps/ctp``; the whole
public set (``../shared/benchmarks/ctp`` beside the repository, or ``$PLANNER_SVC_CTP_DIR``) is
checked too when it is present.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from planner_svc.errors import MapError
from planner_svc.model import load_map, loads_map
from planner_svc.model.ctp import parse_ctp
from tests.paths import CTP_DIR, DATA

COPIED = sorted((DATA / "maps" / "ctp").glob("*.graph"))
PUBLIC = CTP_DIR


def check_instance(path: Path) -> None:
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    (header,) = [ln for ln in lines if ln[0] == "p"]
    n, m = int(header[1]), int(header[2])
    rows = [ln for ln in lines if ln[0] == "e"]
    assert len(rows) == m
    g = load_map(path)
    assert g.vertex_ids == tuple(str(i) for i in range(1, n + 1))
    assert g.vertex_ids[0] == "1" and g.vertex_ids[-1] == str(n)  # start 1, goal N
    want_switches = [(f"{u}-{v}", u, v, float(p), float(c)) for _, u, v, p, c in rows if float(p) != 1.0]
    want_edges = [(u, v, float(c)) for _, u, v, p, c in rows if float(p) == 1.0]
    got_switches = [(s.id, s.source, s.target, s.p_open, s.weight) for s in g.spec.switches]
    assert got_switches == want_switches
    assert [(e.source, e.target, e.weight) for e in g.spec.edges] == want_edges
    assert not any(s.directed for s in g.spec.switches)


@pytest.mark.parametrize("path", COPIED, ids=lambda p: p.name)
def test_copied_public_instances_load(path: Path) -> None:
    check_instance(path)


def test_copied_instances_are_there() -> None:
    assert [p.name for p in COPIED] == ["test00_20_T.graph", "test00_5.graph"]


def test_every_public_instance_loads() -> None:
    files = sorted(PUBLIC.glob("*.graph")) if PUBLIC.is_dir() else []
    if not files:
        pytest.skip(f"the public CTP instances are not at {PUBLIC} (set PLANNER_SVC_CTP_DIR)")
    assert len(files) >= 150
    for path in files:
        check_instance(path)


def test_p_equal_to_one_is_a_certain_edge() -> None:
    spec = parse_ctp("p 3 3\ne 1 2 1 4\ne 2 3 1.0 5\ne 1 3 0.999 20\n")
    assert [(e.id, e.source, e.target, e.weight, e.directed) for e in spec.edges] == [
        ("1-2", "1", "2", 4.0, False),
        ("2-3", "2", "3", 5.0, False),
    ]
    assert [(s.id, s.p_open, s.weight) for s in spec.switches] == [("1-3", 0.999, 20.0)]


def test_p_zero_is_a_switch_that_is_never_open() -> None:
    spec = parse_ctp("p 2 1\ne 1 2 0 3\n")
    assert [(s.id, s.p_open) for s in spec.switches] == [("1-2", 0.0)]


def test_comments_and_blank_lines() -> None:
    text = "c a comment line\n# another\n\np 3 2   # three vertices\nc\ne 1 2 0.5 3  # a door\n\ne 2 3 1 1\n"
    spec = parse_ctp(text)
    assert [v.id for v in spec.vertices] == ["1", "2", "3"]
    assert [s.id for s in spec.switches] == ["1-2"] and [e.id for e in spec.edges] == ["2-3"]


def test_loads_map_ctp_gives_start_1_and_goal_n() -> None:
    g = loads_map("p 4 3\ne 1 2 0.5 1\ne 2 3 0.5 1\ne 3 4 1 1\n", "ctp")
    assert g.vertex("1") == 0 and g.vertex("4") == g.n_vertices - 1


def ctp_problems(text: str) -> list[tuple[str, str]]:
    with pytest.raises(MapError) as info:
        parse_ctp(text, source="t.graph")
    return [(p.path, p.message) for p in info.value.problems]


@pytest.mark.parametrize(
    ("text", "path", "needle"),
    [
        ("p 2 2\ne 1 2 0.5 3\n", "line 1", "declares 2 edges, the file has 1"),
        ("p 3 1\ne 1 2 0.5 3\ne 2 3 0.5 3\n", "line 1", "declares 1 edges, the file has 2"),
        ("e 1 2 0.5 3\n", "line 1", "missing 'p N M' header"),
        ("p 2 1\np 2 1\ne 1 2 0.5 3\n", "line 2", "a second 'p' line (the first is line 1)"),
        ("p 2\ne 1 2 0.5 3\n", "line 1", "expected 'p N M'"),
        ("p ² 1\n", "line 1", "expected 'p N M'"),
        ("p 0 0\n", "line 1", "no vertices"),
        ("p 2 1\n\ne 1 2 0.5\n", "line 3", "expected 'e U V P COST'"),
        ("p 2 1\ne 1 2 0.5 3 9\n", "line 2", "expected 'e U V P COST'"),
        ("p 2 1\ne 1 2 high 3\n", "line 2", "P must be a number in [0, 1], got 'high'"),
        ("p 2 1\ne 1 2 1.5 3\n", "line 2", "P must be a number in [0, 1], got '1.5'"),
        ("p 2 1\ne 1 2 nan 3\n", "line 2", "P must be a number"),
        ("p 2 1\ne 1 2 0.5 0\n", "line 2", "COST must be a finite number > 0, got '0'"),
        ("p 2 1\ne 1 2 0.5 -3\n", "line 2", "COST must be a finite number > 0"),
        ("p 2 1\ne 1 2 0.5 inf\n", "line 2", "COST must be a finite number > 0, got 'inf'"),
        ("p 2 1\ne 1 2 0.5 1e999\n", "line 2", "COST must be a finite number > 0"),
        ("p 2 1\ne 1 2 0.5 1_0\n", "line 2", "COST must be a finite number > 0, got '1_0'"),
        ("p 2 1\ne 1 3 0.5 3\n", "line 2", "vertex '3' is not an integer in 1..2"),
        ("p 2 1\ne 0 2 0.5 3\n", "line 2", "vertex '0' is not an integer in 1..2"),
        ("p 2 1\ne a 2 0.5 3\n", "line 2", "vertex 'a' is not an integer"),
        ("p 2 1\ne 2 2 0.5 3\n", "line 2", "connects vertex 2 to itself"),
        ("p 2 1\nx 1 2\n", "line 2", "unknown line type 'x'"),
    ],
)
def test_malformed_input_names_the_line(text: str, path: str, needle: str) -> None:
    found = ctp_problems(text)
    assert any(p == path and needle in m for p, m in found), found


def test_an_edge_given_twice_in_either_orientation() -> None:
    found = ctp_problems("p 3 3\ne 1 2 0.5 3\ne 2 3 0.5 3\ne 2 1 0.5 3\n")
    assert found == [("line 4", "edge 2-1 is given twice (first at line 2)")]


def test_every_bad_line_is_reported_with_its_number() -> None:
    text = "c header below\np 3 4\ne 1 2 0.5 3\ne 1 4 0.5 3\ne 2 3 2 3\nq\ne 3 1 0.5 0\n"
    found = ctp_problems(text)
    assert [p for p, _ in found] == ["line 6", "line 4", "line 5", "line 7"]
    assert "vertex '4'" in found[1][1] and "got '2'" in found[2][1] and "got '0'" in found[3][1]


def test_the_source_is_named_in_the_error() -> None:
    with pytest.raises(MapError) as info:
        parse_ctp("p 2 1\ne 1 2 2 3\n", source="maps/bad.graph")
    assert info.value.message.startswith("maps/bad.graph: 1 problem")
