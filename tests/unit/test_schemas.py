"""Generated JSON Schemas: up to date, byte-stable, Foxglove-shaped, and in agreement with the loader.

The schemas are checked with ``jsonschema`` (an independent validator) against real documents:
the bundled examples, the fixtures, the importers' output and seeded random maps, and against
invalid maps that our loader rejects too.  ``normalized_schema`` is checked on a small message
type with a tagged union, an ``Optional`` field and enums, against messages encoded by msgspec.
What Foxglove's parser accepts is taken from its source (``parseJsonSchema`` in Foxglove's
``mcap-support``): the hand-written schemas in ``test_foxglove_rules_*`` encode its rules.
"""

from __future__ import annotations

import enum
import json
import subprocess
import sys
from pathlib import Path
from typing import Any, Literal

import jsonschema
import msgspec
import pytest
import yaml

from planner_svc import schemagen
from planner_svc.errors import MapError
from planner_svc.model import MapSpec, nav2, rmf, validate
from planner_svc.model.ctp import parse_ctp
from planner_svc.model.spec import MAP_ENCODER
from tests.randmaps import random_case

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "maps"
MAP_SCHEMA = json.loads((ROOT / "schemas" / "map.schema.json").read_text())
VALIDATOR = jsonschema.Draft202012Validator(MAP_SCHEMA)


def schema_errors(doc: Any) -> list[str]:
    return [e.message for e in VALIDATOR.iter_errors(doc)]


def walk(node: Any) -> Any:
    """Every dict in a JSON tree."""
    if isinstance(node, dict):
        yield node
        for v in node.values():
            yield from walk(v)
    elif isinstance(node, list):
        for v in node:
            yield from walk(v)


# --- the committed files ---------------------------------------------------------------------------


def test_committed_schemas_are_up_to_date(tmp_path: Path) -> None:
    written = schemagen.write_all(tmp_path)
    assert sorted(p.name for p in written) == sorted(f"{n}.schema.json" for n in schemagen.SCHEMAS)
    for p in written:
        committed = ROOT / "schemas" / p.name
        assert committed.is_file(), f"{committed} is missing: run python -m planner_svc.cli.schemas"
        assert committed.read_bytes() == p.read_bytes(), (
            f"{committed} is stale: run python -m planner_svc.cli.schemas"
        )
    assert schemagen.stale(ROOT / "schemas") == []


def test_output_is_byte_stable() -> None:
    text = schemagen.render(MapSpec)
    assert text == schemagen.render(MapSpec)
    assert text.endswith("}\n") and not text.endswith("\n\n")
    assert text == json.dumps(json.loads(text), indent=2, sort_keys=True) + "\n"
    assert text.isascii()


def test_check_mode_of_the_command(tmp_path: Path) -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "planner_svc.cli.schemas", *args]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)

    assert run("--check", "--dir", str(tmp_path)).returncode == 1  # missing
    assert run("--dir", str(tmp_path)).returncode == 0
    assert run("--check", "--dir", str(tmp_path)).returncode == 0
    target = tmp_path / "map.schema.json"
    target.write_text(target.read_text().replace('"type": "number"', '"type": "integer"', 1))
    stale = run("--check", "--dir", str(tmp_path))
    assert stale.returncode == 1 and "map.schema.json" in stale.stderr


def test_the_map_schema_is_a_valid_schema_and_foxglove_shaped() -> None:
    jsonschema.Draft202012Validator.check_schema(MAP_SCHEMA)
    assert MAP_SCHEMA["type"] == "object"
    assert schemagen.foxglove_problems(MAP_SCHEMA) == []
    for node in walk(MAP_SCHEMA):
        assert "$ref" not in node and "$defs" not in node and "anyOf" not in node


# --- documents that must validate ------------------------------------------------------------------


def good_documents() -> list[tuple[str, Any]]:
    docs: list[tuple[str, Any]] = []
    for p in sorted((ROOT / "planner_svc" / "examples").glob("*.json")):
        docs.append((p.name, json.loads(p.read_text())))
    for p in sorted(DATA.glob("*.yaml")) + sorted(DATA.glob("*.json")):
        doc = yaml.safe_load(p.read_text())
        if isinstance(doc, dict) and "vertices" in doc and p.name != "many_problems.json":
            docs.append((p.name, doc))
    # What the importers produce, as a planner-svc map file.
    for name, spec in [
        ("nav2", nav2.load(DATA / "nav2_figure2.geojson")),
        ("rmf", rmf.load(DATA / "rmf_figure2.yaml")),
        ("ctp", parse_ctp((DATA / "ctp" / "test00_5.graph").read_text())),
    ]:
        docs.append((name, json.loads(MAP_ENCODER.encode(spec))))
    return docs


GOOD = good_documents()


def test_there_are_good_documents() -> None:
    names = [n for n, _ in GOOD]
    assert {"figure2.json", "office.json", "office_doors.yaml", "nav2", "rmf", "ctp"} <= set(names)


@pytest.mark.parametrize(("name", "doc"), GOOD, ids=[n for n, _ in GOOD])
def test_good_documents_validate_against_the_schema(name: str, doc: Any) -> None:
    assert schema_errors(doc) == []
    validate(doc, name)


def test_random_maps_accepted_by_the_loader_validate_against_the_schema() -> None:
    for seed in range(60):
        case = random_case(seed)
        assert schema_errors(json.loads(MAP_ENCODER.encode(case.spec))) == [], case.dump()
        assert schema_errors(case.raw) == [], case.dump()


# --- documents that both must reject -------------------------------------------------------------------


def base() -> dict[str, Any]:
    return {
        "vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}],
        "edges": [{"from": "a", "to": "b", "weight": 2}],
        "switches": [{"id": "door", "from": "b", "to": "c", "p_open": 0.5}],
    }


def with_change(path: tuple[Any, ...], value: Any) -> dict[str, Any]:
    doc = base()
    node: Any = doc
    for key in path[:-1]:
        node = node[key]
    if value is DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return doc


DELETE = object()

BOTH_REJECT = {
    "weight zero": (("edges", 0, "weight"), 0),
    "weight negative": (("edges", 0, "weight"), -1.5),
    "switch weight zero": (("switches", 0, "weight"), 0.0),
    "p_open above 1": (("switches", 0, "p_open"), 1.5),
    "p_open below 0": (("switches", 0, "p_open"), -0.01),
    "weight a string": (("edges", 0, "weight"), "2"),
    "weight a boolean": (("edges", 0, "weight"), True),
    "directed a number": (("edges", 0, "directed"), 1),
    "no vertices": (("vertices",), []),
    "vertices missing": (("vertices",), DELETE),
    "vertices an object": (("vertices",), {"a": {}}),
    "vertex not an object": (("vertices", 0), "a"),
    "vertex id empty": (("vertices", 0, "id"), ""),
    "vertex id a number": (("vertices", 0, "id"), 1),
    "edge from empty": (("edges", 0, "from"), ""),
    "edge to missing": (("edges", 0, "to"), DELETE),
    "edge id empty": (("edges", 0, "id"), ""),
    "switch id missing": (("switches", 0, "id"), DELETE),
    "unknown top-level field": (("colour",), "red"),
    "unknown edge field": (("edges", 0, "wieght"), 2),
    "unknown vertex field": (("vertices", 0, "z"), 2),
    "wrong format": (("format",), "planner-svc/map@2"),
    "name a number": (("name",), 5),
}


@pytest.mark.parametrize("case", sorted(BOTH_REJECT))
def test_invalid_maps_are_rejected_by_the_schema_and_the_loader(case: str) -> None:
    path, value = BOTH_REJECT[case]
    doc = with_change(path, value)
    assert schema_errors(base()) == []
    assert schema_errors(doc) != [], case
    with pytest.raises(MapError):
        validate(doc)


@pytest.mark.parametrize(
    "case",
    ["unknown vertex", "duplicate vertex id", "duplicate connection id", "self-loop", "edge also a switch"],
)
def test_rules_beyond_json_schema_are_the_loaders(case: str) -> None:
    """The schema cannot express these (they relate elements); the loader must reject them."""
    doc = base()
    if case == "unknown vertex":
        doc["edges"][0]["to"] = "ghost"
    elif case == "duplicate vertex id":
        doc["vertices"].append({"id": "a"})
    elif case == "duplicate connection id":
        doc["edges"][0]["id"] = "door"
    elif case == "self-loop":
        doc["edges"][0]["to"] = "a"
    else:
        doc["edges"].append({"from": "c", "to": "b"})
    assert schema_errors(doc) == []
    with pytest.raises(MapError):
        validate(doc)


# --- normalized_schema on a message type -------------------------------------------------------------


class Color(enum.Enum):
    RED = "red"
    GREEN = "green"


class Level(enum.IntEnum):
    LOW = 1
    HIGH = 2


class Point(msgspec.Struct, tag="point", frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    x: float
    y: float
    label: str | None = None


class Circle(msgspec.Struct, tag="circle", frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    center: Point
    radius: float


class Shape(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A test message: a tagged union, Optional fields, enums, a tuple, a dict."""

    shape: Point | Circle
    color: Color
    level: Level = Level.LOW
    mode: Literal["fast", "safe"] = "safe"
    note: str | None = None
    anchor: Point | None = None
    pos: tuple[float, float] = (0.0, 0.0)
    tags: list[str] = []
    counts: dict[str, int] = {}


SHAPE_SCHEMA = schemagen.normalized_schema(Shape)
SHAPE_VALIDATOR = jsonschema.Draft202012Validator(SHAPE_SCHEMA)

MESSAGES = [
    Shape(Point(1.0, 2.0), Color.RED),
    Shape(Point(1.0, 2.0, "p"), Color.GREEN, Level.HIGH, "fast", note="hello", tags=["a"], counts={"n": 2}),
    Shape(Circle(Point(0.0, 0.0), 3.0), Color.RED, anchor=Point(5.0, 5.0), pos=(1.5, -2.0)),
]


def test_raw_msgspec_schema_is_not_foxglove_shaped_but_the_normalized_one_is() -> None:
    raw = msgspec.json.schema(Shape)
    assert "$ref" in raw and schemagen.foxglove_problems(raw) != []
    assert schemagen.foxglove_problems(SHAPE_SCHEMA) == []
    jsonschema.Draft202012Validator.check_schema(SHAPE_SCHEMA)
    for node in walk(SHAPE_SCHEMA):
        assert "$ref" not in node and "$defs" not in node and "discriminator" not in node
        for alt in node.get("anyOf", []):
            assert alt.get("type") != "null"
        if "enum" in node:
            assert node["type"] in ("string", "integer")


def test_normalized_fields() -> None:
    props = SHAPE_SCHEMA["properties"]
    assert SHAPE_SCHEMA["type"] == "object"
    assert props["color"]["type"] == "string" and sorted(props["color"]["enum"]) == ["green", "red"]
    assert props["level"]["type"] == "integer" and props["level"]["enum"] == [1, 2]
    assert props["mode"]["type"] == "string"
    assert props["note"] == {"type": "string"}  # Optional[str] collapsed, null default dropped
    assert props["anchor"]["type"] == "object" and props["anchor"]["properties"]["x"] == {"type": "number"}
    assert props["pos"]["items"] == {"type": "number"}
    assert props["counts"]["properties"] == {}
    shape = props["shape"]
    assert shape["type"] == "object" and len(shape["anyOf"]) == 2
    assert set(shape["properties"]) == {"type", "x", "y", "label", "center", "radius"}
    assert shape["properties"]["type"] == {"enum": ["point", "circle"], "type": "string"}


@pytest.mark.parametrize("message", MESSAGES, ids=["point", "full", "circle"])
def test_encoded_messages_validate(message: Shape) -> None:
    encoded = json.loads(msgspec.json.encode(message))
    assert "null" not in json.dumps(encoded)
    assert list(SHAPE_VALIDATOR.iter_errors(encoded)) == []
    assert msgspec.json.decode(msgspec.json.encode(message), type=Shape) == message


@pytest.mark.parametrize(
    "bad",
    [
        {"shape": {"type": "square", "x": 1, "y": 2}, "color": "red"},
        {"shape": {"type": "point", "x": 1, "y": 2, "radius": 3}, "color": "red"},
        {"shape": {"type": "circle", "x": 1, "y": 2}, "color": "red"},
        {"shape": {"type": "point", "x": 1, "y": 2}, "color": "blue"},
        {"shape": {"type": "point", "x": 1, "y": 2}, "color": "red", "level": 3},
        {"shape": {"type": "point", "x": 1, "y": 2}, "color": "red", "pos": [1, 2, 3]},
        {"shape": {"type": "point", "x": 1, "y": 2}, "color": "red", "counts": {"n": "x"}},
        {"color": "red"},
    ],
)
def test_invalid_messages_are_rejected_by_the_schema_and_by_msgspec(bad: dict[str, Any]) -> None:
    assert list(SHAPE_VALIDATOR.iter_errors(bad)) != []
    with pytest.raises(msgspec.ValidationError):
        msgspec.convert(bad, Shape)


def test_collapsed_optional_rejects_null_which_our_encoders_never_write() -> None:
    doc = {"shape": {"type": "point", "x": 1, "y": 2}, "color": "red", "note": None}
    assert list(SHAPE_VALIDATOR.iter_errors(doc)) != []
    assert msgspec.convert(doc, Shape).note is None  # msgspec itself still accepts null
    assert b"null" not in msgspec.json.encode(msgspec.convert(doc, Shape))


def test_a_tagged_union_at_the_root() -> None:
    s = schemagen.normalized_schema(Point | Circle)
    assert s["type"] == "object" and schemagen.foxglove_problems(s) == []
    v = jsonschema.Draft202012Validator(s)
    assert list(v.iter_errors(json.loads(msgspec.json.encode(Circle(Point(1.0, 1.0), 2.0))))) == []
    assert list(v.iter_errors({"type": "point", "x": 1})) != []


class Node(msgspec.Struct):
    children: list[Node] = []


@pytest.mark.parametrize("tp", [Node, list[int], int | str, dict[str, int | str]], ids=str)
def test_types_without_a_foxglove_form_raise(tp: Any) -> None:
    with pytest.raises(ValueError):
        schemagen.normalized_schema(tp)


# --- Foxglove's rules, as its parser applies them ------------------------------------------------------


@pytest.mark.parametrize(
    "schema",
    [
        {"type": "object", "properties": {"a": {"type": "number"}, "b": {"type": "string"}}},
        {"type": "object", "properties": {"a": {"type": "array", "items": {"type": "boolean"}}}},
        {"type": "object", "properties": {"o": {"type": "object", "properties": {"x": {"type": "integer"}}}}},
        {"type": "object", "properties": {"d": {"type": "string", "contentEncoding": "base64"}}},
        {
            "type": "object",
            "properties": {"e": {"oneOf": [{"title": "A", "const": 1}, {"title": "B", "const": 2}]}},
        },
    ],
)
def test_foxglove_rules_accept(schema: dict[str, Any]) -> None:
    assert schemagen.foxglove_problems(schema) == []


@pytest.mark.parametrize(
    "schema",
    [
        {"$ref": "#/$defs/M", "$defs": {"M": {"type": "object", "properties": {}}}},
        {"type": "object"},
        {"type": "object", "properties": {"a": {"anyOf": [{"type": "string"}, {"type": "null"}]}}},
        {"type": "object", "properties": {"a": {"enum": ["x", "y"]}}},
        {"type": "object", "properties": {"a": {"type": ["string", "null"]}}},
        {"type": "object", "properties": {"a": {"type": "null"}}},
        {"type": "object", "properties": {"a": {"type": "array", "items": {}}}},
        {"type": "object", "properties": {"a": {"type": "array", "items": {"type": "array"}}}},
        {"type": "object", "properties": {"a": {"oneOf": [{"const": "x"}]}}},
        {"type": "object", "properties": {"o": {"type": "object", "properties": {"x": {}}}}},
    ],
)
def test_foxglove_rules_reject(schema: dict[str, Any]) -> None:
    assert schemagen.foxglove_problems(schema) != []
