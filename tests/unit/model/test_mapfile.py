"""Map-file validation: every problem kind is reported, at its JSON path, naming the element.

Each test builds a small document by hand, so the expected path and element are read off the
document itself.  ``many_problems.json`` checks that one file with many problems lists all of
them in one :class:`MapError`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from planner_svc.errors import InvalidRequest, MapError
from planner_svc.model import load_map, loads_map, validate
from planner_svc.model.mapfile import decode_document, load_spec
from tests.paths import EXAMPLES
from tests.paths import MAPS as DATA


def two(**extra: Any) -> dict[str, Any]:
    """A map with vertices ``a``, ``b``, ``c`` plus ``extra`` top-level fields."""
    return {"vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}], **extra}


def problems_of(doc: Any) -> list[tuple[str, str]]:
    with pytest.raises(MapError) as info:
        validate(doc, "test-map")
    assert info.value.code == "map_invalid"
    return [(p.path, p.message) for p in info.value.problems]


def assert_one(doc: Any, path: str, *needles: str) -> str:
    """The document has exactly one problem, at ``path``, whose message contains ``needles``."""
    found = problems_of(doc)
    assert len(found) == 1, found
    assert found[0][0] == path, found
    for n in needles:
        assert n in found[0][1], found
    return found[0][1]


def yaml_problems(text: str) -> list[tuple[str, str]]:
    with pytest.raises(MapError) as info:
        loads_map(text, "yaml")
    return [(p.path, p.message) for p in info.value.problems]


# --- references and ids -------------------------------------------------------------------------


def test_unknown_vertex_in_an_edge() -> None:
    assert_one(two(edges=[{"from": "a", "to": "ghost"}]), "$.edges[0].to", "unknown vertex 'ghost'", "edge")


def test_unknown_vertex_in_a_switch() -> None:
    doc = two(switches=[{"id": "door", "from": "nowhere", "to": "b"}])
    assert_one(doc, "$.switches[0].from", "unknown vertex 'nowhere'", "switch 'door'")


def test_duplicate_vertex_id() -> None:
    doc = {"vertices": [{"id": "a"}, {"id": "b"}, {"id": "a"}]}
    assert_one(doc, "$.vertices[2].id", "duplicate vertex id 'a'", "$.vertices[0]")


def test_duplicate_vertex_id_is_found_even_if_the_element_is_malformed() -> None:
    found = problems_of({"vertices": [{"id": "a"}, {"id": "a", "x": "left"}]})
    assert [p for p, _ in found] == ["$.vertices[1].x", "$.vertices[1].id"]


def test_duplicate_connection_id_edge_and_switch_share_one_namespace() -> None:
    doc = two(edges=[{"id": "x", "from": "a", "to": "b"}], switches=[{"id": "x", "from": "b", "to": "c"}])
    assert_one(doc, "$.switches[0].id", "switch 'x'", "duplicate connection id", "$.edges[0]")


def test_duplicate_connection_id_between_edges() -> None:
    doc = two(edges=[{"id": "x", "from": "a", "to": "b"}, {"id": "x", "from": "b", "to": "c"}])
    assert_one(doc, "$.edges[1].id", "edge 'x'", "duplicate connection id", "$.edges[0]")


@pytest.mark.parametrize("key", ["edges", "switches"])
def test_self_loop(key: str) -> None:
    doc = two(**{key: [{"id": "loop", "from": "b", "to": "b"}]})
    assert_one(doc, f"${'.' + key}[0]", "'loop'", "connects vertex 'b' to itself")


def test_empty_id_is_rejected() -> None:
    assert_one({"vertices": [{"id": ""}]}, "$.vertices[0].id", "must not be empty")
    assert_one(two(edges=[{"id": "", "from": "a", "to": "b"}]), "$.edges[0].id", "must not be empty")


# --- values ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("weight", [0, 0.0, -1, -0.5])
def test_weight_must_be_positive(weight: float) -> None:
    doc = two(edges=[{"id": "ab", "from": "a", "to": "b", "weight": weight}])
    assert_one(doc, "$.edges[0].weight", "edge 'ab'", "weight must be finite and > 0", str(float(weight)))


@pytest.mark.parametrize(
    ("text", "shown"), [(".inf", "inf"), ("-.inf", "-inf"), (".nan", "nan"), (".NaN", "nan")]
)
def test_weight_must_be_finite_yaml(text: str, shown: str) -> None:
    found = yaml_problems(
        f"vertices: [{{id: a}}, {{id: b}}]\nswitches: [{{id: d, from: a, to: b, weight: {text}}}]\n"
    )
    assert len(found) == 1, found
    assert found[0][0] == "$.switches[0].weight"
    assert "switch 'd'" in found[0][1] and f"got {shown}" in found[0][1]


def test_weight_overflowing_json_is_infinite() -> None:
    with pytest.raises(MapError) as info:
        loads_map(
            '{"vertices": [{"id": "a"}, {"id": "b"}], "edges": [{"from": "a", "to": "b", "weight": 1e999}]}'
        )
    assert [p.path for p in info.value.problems] == ["$.edges[0].weight"]
    assert "got inf" in info.value.problems[0].message


@pytest.mark.parametrize("p", [-0.1, 1.5, 2])
def test_p_open_outside_0_1(p: float) -> None:
    doc = two(switches=[{"id": "door", "from": "a", "to": "b", "p_open": p}])
    assert_one(doc, "$.switches[0].p_open", "switch 'door'", "p_open must be in [0, 1]", repr(float(p)))


def test_p_open_nan_yaml() -> None:
    found = yaml_problems(
        "vertices: [{id: a}, {id: b}]\nswitches: [{id: door, from: a, to: b, p_open: .nan}]\n"
    )
    assert found == [("$.switches[0].p_open", "switch 'door': p_open must be in [0, 1], got nan")]


@pytest.mark.parametrize("p", [0, 0.0, 1, 1.0])
def test_p_open_bounds_are_allowed(p: float) -> None:
    spec = validate(two(switches=[{"id": "door", "from": "a", "to": "b", "p_open": p}]))
    assert spec.switches[0].p_open == float(p)


def test_coordinates_must_be_finite() -> None:
    found = yaml_problems("vertices: [{id: a, x: .inf, y: 2}]\n")
    assert found == [("$.vertices[0].x", "vertex 'a': coordinate inf is not finite")]


# --- an edge that is also a switch (direction-aware) ---------------------------------------------


@pytest.mark.parametrize(
    ("edge", "switch", "clash"),
    [
        ({"from": "a", "to": "b"}, {"from": "a", "to": "b"}, True),
        ({"from": "a", "to": "b"}, {"from": "b", "to": "a"}, True),
        ({"from": "a", "to": "b", "directed": True}, {"from": "a", "to": "b"}, True),
        ({"from": "a", "to": "b", "directed": True}, {"from": "b", "to": "a"}, True),
        ({"from": "a", "to": "b"}, {"from": "b", "to": "a", "directed": True}, True),
        ({"from": "a", "to": "b", "directed": True}, {"from": "a", "to": "b", "directed": True}, True),
        ({"from": "a", "to": "b", "directed": True}, {"from": "b", "to": "a", "directed": True}, False),
        ({"from": "a", "to": "b"}, {"from": "b", "to": "c"}, False),
    ],
)
def test_edge_that_is_also_a_switch(edge: dict[str, Any], switch: dict[str, Any], clash: bool) -> None:
    doc = two(edges=[edge], switches=[{"id": "door", **switch}])
    if clash:
        assert_one(doc, "$.switches[0]", "switch 'door'", "is also an edge ($.edges[0])")
    else:
        spec = validate(doc)
        assert len(spec.edges) == 1 and len(spec.switches) == 1


def test_parallel_edges_and_parallel_switches_are_allowed() -> None:
    doc = two(
        edges=[{"from": "a", "to": "b", "weight": 1}, {"from": "b", "to": "a", "weight": 2}],
        switches=[{"id": "d1", "from": "b", "to": "c"}, {"id": "d2", "from": "c", "to": "b"}],
    )
    spec = validate(doc)
    assert [e.weight for e in spec.edges] == [1.0, 2.0]
    assert [s.id for s in spec.switches] == ["d1", "d2"]


# --- an empty map ------------------------------------------------------------------------------


@pytest.mark.parametrize("doc", [{}, {"vertices": []}, {"vertices": [], "edges": []}])
def test_empty_map(doc: dict[str, Any]) -> None:
    assert_one(doc, "$.vertices", "no vertices")


# --- types, fields and shape -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("edge", "path", "needle"),
    [
        ({"from": "a", "to": "b", "weight": "2"}, "$.edges[0].weight", "Expected `float`, got `str`"),
        ({"from": "a", "to": "b", "weight": True}, "$.edges[0].weight", "Expected `float`, got `bool`"),
        ({"from": "a", "to": "b", "directed": 1}, "$.edges[0].directed", "Expected `bool`, got `int`"),
        ({"from": "a", "to": "b", "directed": "yes"}, "$.edges[0].directed", "Expected `bool`, got `str`"),
        ({"from": "a", "to": 2}, "$.edges[0].to", "Expected `str`, got `int`"),
        ({"from": "a", "to": "b", "id": ["x"]}, "$.edges[0].id", "got `array`"),
    ],
)
def test_wrong_types_in_an_edge(edge: dict[str, Any], path: str, needle: str) -> None:
    assert_one(two(edges=[edge]), path, needle, "edge")


def test_a_boolean_is_not_a_probability() -> None:
    doc = two(switches=[{"id": "door", "from": "a", "to": "b", "p_open": True}])
    assert_one(doc, "$.switches[0].p_open", "switch 'door'", "got `bool`")


def test_numbers_and_booleans_as_vertex_ids_in_yaml_say_quote_it() -> None:
    found = yaml_problems("vertices: [{id: 1}, {id: yes}, {id: 2024-01-02}, {id: '3'}]\n")
    assert [p for p, _ in found] == ["$.vertices[0].id", "$.vertices[1].id", "$.vertices[2].id"]
    assert all("(quote it)" in m for _, m in found), found


def test_every_bad_field_of_one_element_is_reported() -> None:
    found = problems_of(two(edges=[{"from": "a", "to": "b", "weight": "x", "directed": "no", "colour": 1}]))
    assert sorted(p for p, _ in found) == ["$.edges[0].colour", "$.edges[0].directed", "$.edges[0].weight"]


@pytest.mark.parametrize(
    ("vertices", "got"), [({"a": {}}, "object"), ("a b c", "string"), (None, "null"), (3, "number")]
)
def test_vertex_list_that_is_not_a_list(vertices: Any, got: str) -> None:
    assert_one({"vertices": vertices}, "$.vertices", "expected an array", f"got {got}")


@pytest.mark.parametrize("key", ["edges", "switches"])
def test_connection_list_that_is_not_a_list(key: str) -> None:
    assert_one(two(**{key: {"from": "a"}}), f"$.{key}", "expected an array", "got object")


def test_element_that_is_not_an_object() -> None:
    assert_one({"vertices": [{"id": "a"}, "b"]}, "$.vertices[1]", "expected an object, got string")


def test_document_that_is_not_an_object() -> None:
    assert_one([{"id": "a"}], "$", "must be an object, got array")


def test_unknown_top_level_field() -> None:
    assert_one(two(colour="red"), "$.colour", "unknown field 'colour'")


def test_unknown_field_in_an_element_names_it() -> None:
    doc = two(switches=[{"id": "door", "from": "a", "to": "b", "p": 0.5}])
    assert_one(doc, "$.switches[0].p", "switch 'door'", "unknown field 'p'")


def test_unknown_field_with_an_odd_name_gets_a_bracket_path() -> None:
    assert_one(two(**{"my field": 1}), '$["my field"]', "unknown field")


def test_missing_required_fields() -> None:
    found = problems_of(two(edges=[{"from": "a"}], switches=[{"from": "a", "to": "b"}]))
    assert found == [
        ("$.edges[0].to", "edge: missing required field"),
        ("$.switches[0].id", "switch 'a'-'b': missing required field"),
    ]


def test_name_version_and_format_are_checked() -> None:
    found = problems_of(two(name=3, version=["1"], format="other/map@9"))
    assert [p for p, _ in found] == ["$.format", "$.name", "$.version"]
    assert "'other/map@9'" in found[0][1]


# --- malformed documents ------------------------------------------------------------------------


def test_malformed_json_reports_line_and_column() -> None:
    with pytest.raises(MapError) as info:
        loads_map('{\n  "vertices": [\n    {"id": "a"}\n    {"id": "b"}\n  ]\n}\n')
    (p,) = info.value.problems
    assert p.path == "$" and "not valid JSON" in p.message and "line 4 column 5" in p.message


def test_malformed_yaml_reports_the_line() -> None:
    found = yaml_problems("vertices:\n  - {id: a\n  - {id: b}\n")
    assert len(found) == 1 and found[0][0] == "$"
    assert "not valid YAML" in found[0][1] and "line 3" in found[0][1]


@pytest.mark.parametrize("word", ["NaN", "Infinity", "-Infinity"])
def test_json_has_no_nan_or_infinity(word: str) -> None:
    with pytest.raises(MapError) as info:
        loads_map(
            '{"vertices": [{"id": "a"}, {"id": "b"}], "edges": [{"from": "a", "to": "b", "weight": '
            + word
            + "}]}"
        )
    assert info.value.problems[0].path == "$" and word.lstrip("-") in info.value.problems[0].message


def test_duplicate_keys_in_json() -> None:
    with pytest.raises(MapError) as info:
        loads_map('{"vertices": [{"id": "a", "id": "b"}], "name": "x", "name": "y"}')
    assert [p.path for p in info.value.problems] == ["$.name", "$.vertices[0].id"]
    assert "'name' given twice" in info.value.problems[0].message


def test_duplicate_keys_in_yaml_give_the_line() -> None:
    found = yaml_problems("vertices:\n  - id: a\n    x: 1\n    x: 2\n")
    assert found == [("$.vertices[0].x", "key 'x' given twice (line 4): the last value would win")]


def test_yaml_merge_keys_are_not_duplicates() -> None:
    text = (
        "vertices: [{id: a}, {id: b}, {id: c}]\n"
        "edges:\n"
        "  - &e {from: a, to: b, weight: 2, directed: true}\n"
        "  - {<<: *e, to: c, directed: false}\n"
    )
    spec = load_spec(text, "yaml")
    assert [(e.source, e.target, e.weight, e.directed) for e in spec.edges] == [
        ("a", "b", 2.0, True),
        ("a", "c", 2.0, False),
    ]


def test_text_that_is_not_utf8() -> None:
    with pytest.raises(MapError) as info:
        decode_document(b'{"vertices": "\xff"}', ".json", "x")
    assert "not UTF-8" in info.value.problems[0].message


def test_empty_yaml_document() -> None:
    assert yaml_problems("") == [("$", "a map must be an object, got null")]


# --- a file with many problems -------------------------------------------------------------------


def test_many_problems_are_all_listed_in_one_error() -> None:
    with pytest.raises(MapError) as info:
        load_map(DATA / "many_problems.json")
    err = info.value
    got = [(p.path, p.message) for p in err.problems]
    expected_paths = [
        "$.colour",
        "$.vertices[1].x",
        "$.edges[3].weight",
        "$.switches[1].directed",
        "$.vertices[2].id",
        "$.edges[3].id",
        "$.edges[0].to",
        "$.edges[1].weight",
        "$.edges[2]",
        "$.switches[0].p_open",
        "$.switches[0]",
    ]
    assert [p for p, _ in got] == expected_paths
    assert str(DATA / "many_problems.json") in err.message and "11 problems" in err.message
    for path, message in got:
        assert f"{path}: {message}" in err.message
    assert "'ghost'" in dict(got)["$.edges[0].to"]
    assert "switch 's1'" in dict(got)["$.switches[0]"]


# --- good maps and dispatch ---------------------------------------------------------------------------


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.json")), ids=lambda p: p.name)
def test_bundled_examples_load(path: Path) -> None:
    raw = json.loads(path.read_text())
    g = load_map(path)
    assert g.vertex_ids == tuple(v["id"] for v in raw["vertices"])
    assert g.n_switches == len(raw.get("switches", []))


def test_yaml_map_fixture_loads() -> None:
    g = load_map(DATA / "office_doors.yaml")
    assert g.vertex_ids == ("lobby", "hall", "lab", "stairs")
    assert [(s.id, s.p_open, s.weight, s.directed) for s in g.switches] == [("lab-door", 0.75, 3.0, False)]
    assert [(e.source, e.target, e.directed) for e in g.spec.edges][-1] == ("stairs", "lab", True)
    assert g.spec.vertices[0].name == "Lobby" and g.spec.vertices[0].x == 0.0


def test_load_map_dispatches_on_suffix_and_content(tmp_path: Path) -> None:
    nav2 = (DATA / "nav2_figure2.geojson").read_bytes()
    (tmp_path / "g.json").write_bytes(nav2)  # a FeatureCollection in a .json file
    rmf = (DATA / "rmf_figure2.yaml").read_bytes()
    (tmp_path / "nav.yml").write_bytes(rmf)
    assert load_map(DATA / "nav2_figure2.geojson").vertex_ids == ("0", "1", "2", "3")
    assert load_map(tmp_path / "g.json").vertex_ids == ("0", "1", "2", "3")
    assert load_map(DATA / "rmf_figure2.yaml").vertex_ids[:4] == ("A", "B", "C", "D")
    assert load_map(tmp_path / "nav.yml").vertex_ids[:4] == ("A", "B", "C", "D")
    assert loads_map(nav2, "geojson").digest == load_map(tmp_path / "g.json").digest
    assert loads_map(rmf, "rmf").digest == load_map(DATA / "rmf_figure2.yaml").digest


def test_unknown_format_is_an_invalid_request() -> None:
    with pytest.raises(InvalidRequest):
        loads_map("{}", "xml")


def test_load_map_of_a_missing_file_raises_oserror(tmp_path: Path) -> None:
    with pytest.raises(OSError):
        load_map(tmp_path / "absent.json")
