"""The lean decoders (``planner_svc/model/leandecode.py``) change time and memory, never a result.

Every document here is decoded twice: as loaded (the lean decoder first) and with the lean
decoders switched off (the exact decoders of ``mapcheck``, the code before issue 15 item 6).
The documents must be equal, with equal types (``1`` stays an int, ``1.0`` a float); maps
loaded from files must give byte-identical map specs; malformed documents the same errors.
The byte scan :func:`~planner_svc.model.limits.json_scan` is checked against a reference
written here (a character-by-character reading of JSON strings and brackets).
"""

from __future__ import annotations

import json
import random
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import yaml

from planner_svc.errors import LimitExceeded, MapError
from planner_svc.model import leandecode, mapcheck
from planner_svc.model.export import to_geojson
from planner_svc.model.importopts import ImportOptions
from planner_svc.model.limits import MapLimits, json_scan
from planner_svc.model.mapfile import load_map, loads_map
from planner_svc.model.spec import MAP_ENCODER
from tests.paths import DATA, EXAMPLES
from tests.randmaps import random_map

UPSTREAM = DATA / "upstream"


@contextmanager
def exact_only() -> Iterator[None]:
    """The lean decoders switched off: ``decode_document`` runs its exact decoders."""
    mp = pytest.MonkeyPatch()
    mp.setattr(mapcheck, "decode_json", lambda data, members: leandecode.DECLINED)
    mp.setattr(mapcheck, "decode_collection", lambda data, members, key: leandecode.DECLINED)
    mp.setattr(mapcheck, "decode_yaml", lambda text, loader: leandecode.DECLINED)
    try:
        yield
    finally:
        mp.undo()


def typed(doc: Any) -> Any:
    """``doc`` with the type of every scalar made visible (``1 == 1.0 == True`` in Python)."""
    if isinstance(doc, dict):
        return {"dict": [(typed(k), typed(v)) for k, v in doc.items()]}
    if isinstance(doc, list):
        return {"list": [typed(v) for v in doc]}
    return (type(doc).__name__, repr(doc))


def both(data: bytes, suffix: str) -> tuple[Any, Any]:
    """``(lean result, exact result)``: the document, or the error's class and problems."""

    def run() -> Any:
        try:
            return typed(mapcheck.decode_document(data, suffix, "doc"))
        except (MapError, LimitExceeded) as exc:
            return type(exc).__name__, str(exc), [(p.path, p.message) for p in getattr(exc, "problems", [])]

    lean = run()
    with exact_only():
        exact = run()
    return lean, exact


def map_files() -> list[Path]:
    files = sorted(EXAMPLES.glob("*.json")) + sorted(EXAMPLES.glob("*.graph"))
    files += sorted((UPSTREAM / "nav2").glob("*.geojson")) + sorted((UPSTREAM / "rmf").glob("*.yaml"))
    return files + sorted((DATA / "maps").glob("*.*")) if (DATA / "maps").is_dir() else files


@pytest.mark.parametrize("path", map_files(), ids=lambda p: p.name)
def test_every_bundled_and_upstream_map_loads_to_the_same_spec(path: Path) -> None:
    def load() -> Any:
        try:
            return MAP_ENCODER.encode(load_map(path).spec)
        except (MapError, LimitExceeded) as exc:
            return str(exc)

    lean = load()
    with exact_only():
        assert load() == lean


def random_documents(seed: int) -> Iterator[dict[str, Any]]:
    rng = random.Random(seed)
    for _ in range(30):
        doc, _, _ = random_map(rng)
        doc["name"] = rng.choice(["m", "é ü", "a:b", 'q"uote', "back\\slash", "\u2603"])
        for v in doc["vertices"]:
            if rng.random() < 0.5:
                v["x"], v["y"] = rng.choice([0, 1, -2, 10**20]), rng.uniform(-1e9, 1e9)
        yield doc


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_random_maps_decode_the_same_in_json_and_yaml(seed: int) -> None:
    for doc in random_documents(seed):
        for data, suffix in (
            (json.dumps(doc).encode(), ".json"),
            (json.dumps(doc, indent=1, ensure_ascii=False).encode(), ".json"),
            (yaml.safe_dump(doc, allow_unicode=True).encode(), ".yaml"),
            (yaml.safe_dump(doc, default_flow_style=True).encode(), ".yaml"),
            (yaml.safe_dump(doc, default_flow_style=None, sort_keys=False).encode(), ".yaml"),
        ):
            lean, exact = both(data, suffix)
            assert lean == exact, (seed, suffix, data[:200])
            assert "dict" in lean  # a document, not an error


def _edit_nav2(doc: dict[str, Any], rng: random.Random) -> None:
    """One random change to a Nav2 route graph: most make a problem or a warning."""
    feats = doc["features"]
    if not feats:
        return
    f = rng.choice(feats)
    props = f.get("properties") if isinstance(f, dict) else None
    edge = isinstance(props, dict) and "startid" in props
    what = rng.randrange(24)
    if what == 0:
        rng.shuffle(feats)  # edges before their nodes
    elif what == 1:
        feats.insert(rng.randrange(len(feats) + 1), rng.choice([7, "x", None, [], {}]))
    elif what == 2 and isinstance(f, dict):
        f["geometry"] = rng.choice([None, {}, {"type": 3}, {"type": "Polygon", "coordinates": []}])
    elif what == 3 and isinstance(f, dict):
        f["properties"] = rng.choice([None, [], "p"])
    elif what == 4 and isinstance(props, dict):
        props["id"] = rng.choice([-1, "7", "", 1.5, True, None, props.get("id"), 10**30])
    elif what == 5 and isinstance(props, dict) and edge:
        props[rng.choice(["startid", "endid"])] = rng.choice([10**6, "q", None, props.get("endid")])
    elif what == 6 and isinstance(props, dict) and edge:
        props.pop(rng.choice(["startid", "endid", "cost", "overridable", "id"]), None)
    elif what == 7 and isinstance(props, dict) and edge:
        props["cost"] = rng.choice([0, -1, 2, 2.5, "c", None, 1e308])
    elif what == 8 and isinstance(props, dict) and edge:
        props["overridable"] = rng.choice([True, "no", 0, None])
    elif what == 9 and isinstance(props, dict) and edge:
        props["metadata"] = rng.choice(
            [
                [],
                {"p_open": rng.choice([0.5, 1.5, -0.1, "p", 1, 0])},
                {"speed_limit": rng.choice([2, 0.5, 0, "s"])},
            ]
        )
    elif what == 10 and isinstance(props, dict) and edge:
        props["operations"] = rng.choice(
            [
                {"open_door": {"type": "open_door", "trigger": "ON_ENTER", "metadata": {"door_id": "d1"}}},
                [{"type": "open_door", "trigger": "ON_EXIT"}],
                {"x": {"type": 3}},
                "ops",
            ]
        )
    elif what == 11 and isinstance(props, dict):
        props["frame"] = rng.choice(["odom", "lab", 5, ""])
    elif what == 12 and isinstance(f, dict) and isinstance(f.get("geometry"), dict):
        f["geometry"]["coordinates"] = rng.choice([[1.0], [1, 2, 3], ["a", 1], [float("inf"), 0], None])
    elif what == 13 and isinstance(props, dict) and edge:
        props["endid"] = props.get("startid")  # a self-loop
    elif what == 14:
        feats.append(json.loads(json.dumps(f)))  # a duplicate node or edge id
    elif what == 15 and isinstance(props, dict):
        props["name"] = rng.choice(["n", 3, "é"])
    elif what == 16:
        doc["name"] = rng.choice([1, "g", None])
    elif what == 17:
        doc["features"] = [g for g in feats if not (isinstance(g, dict) and "startid" in str(g))]
    elif what == 18:
        doc["features"] = [g for g in feats if isinstance(g, dict) and "startid" in str(g)]
    elif what == 19 and isinstance(f, dict):
        f["geometry"] = {"type": "MultiLineString", "coordinates": [[[0, 0], [1, 1]]]}
    elif what == 20:
        feats.append({"type": "Feature", "feature_type": "rmf_vertex", "properties": {}, "geometry": None})
    elif what == 21 and isinstance(props, dict) and edge:
        props["cost"], props["overridable"] = 1e308, False  # weights too large together
    elif what == 22:
        doc["extra"] = {"k": [1, 2]}
    elif what == 23 and isinstance(props, dict) and edge:
        props["metadata"] = {"p_open": 0.5, "speed_limit": 1.0}


def nav2_documents(seed: int, count: int = 40) -> Iterator[dict[str, Any]]:
    """Random Nav2 route graphs (from :func:`random_map`), most with a few random edits."""
    rng = random.Random(seed)
    for _ in range(count):
        doc, _, _ = random_map(rng)
        for v in doc["vertices"]:
            v["x"], v["y"] = float(rng.randint(-3, 3)), rng.choice([0.0, 1.5, -2.0])
            if rng.random() < 0.1:
                v["level"] = rng.choice(["map", "odom", "lab"])
        try:
            nav = to_geojson(mapcheck.validate(doc), nav2=rng.random() < 0.8)
        except MapError:
            continue
        for _ in range(rng.choice([0, 1, 1, 2, 3, 6])):
            _edit_nav2(nav, rng)
        yield nav


def nav2_outcome(data: bytes, fmt: str = "geojson") -> Any:
    """The spec (its JSON), warnings and errors of loading ``data`` as a Nav2 route graph."""
    warnings: list[Any] = []
    opts = ImportOptions(frames=(("odom", (1.0, 2.0, 0.5)),))
    try:
        spec = MAP_ENCODER.encode(loads_map(data, fmt, "g", opts, warnings).spec)
    except (MapError, LimitExceeded) as exc:
        spec = (type(exc).__name__, str(exc), [(p.path, p.message) for p in getattr(exc, "problems", [])])
    return spec, [(w.path, w.message) for w in warnings]


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_random_nav2_graphs_import_the_same_read_lazily(seed: int) -> None:
    """The features of a Nav2 route graph read one at a time (``decode_collection``) give the
    spec, warnings and errors of the whole document decoded at once."""
    kinds = set()
    for doc in nav2_documents(seed):
        for data in (json.dumps(doc).encode(), json.dumps(doc, indent=1, ensure_ascii=False).encode()):
            lean = nav2_outcome(data)
            with exact_only():
                exact = nav2_outcome(data)
            assert lean == exact, data[:300]
            kinds.add(type(lean[0]).__name__)
    assert kinds == {"bytes", "tuple"}  # both maps and errors were compared


MALFORMED_JSON = [
    b'{"vertices": [{"id": "a", "id": "b"}]}',  # a key given twice
    b'{"a": 1, "b": {"c": 2, "c": 3}, "a": 4}',
    b'{"a": [1e400]}',  # json.loads: infinity
    b'{"a": NaN}',
    b'{"a": "\\ud800"}',  # a lone surrogate
    b'{"\\udc00": 1}',
    b'\xef\xbb\xbf{"a": 1}',  # a BOM
    b'{"a": 1,}',
    b'{"a": "\xff"}',
    b'{"a": 1} x',
    b"[" + b"7" * 5000 + b"]",
    b"[" + b"7" * 4300 + b", -" + b"7" * 4300 + b"]",  # json.loads: ints at its digit limit
    b"[1e309, -1e309, 1e-400, 4.9e-324]",  # json.loads: infinity; both: 0.0 and the subnormal
    b'{"a:b": "c:d", "e\\":": 1}',  # colons and quotes inside strings
    b"",
    b"[" * 65 + b"]" * 65,  # one level over max_json_depth
    b"[" * 64 + b"]" * 64,
]

MALFORMED_YAML = [
    b"a: 1\na: 2\n",  # a key given twice, with its line
    b"a: &x [1, 2]\nb: *x\n",  # an anchor
    b"base: {x: 1}\nv:\n  <<: {y: 2}\n  z: 3\n",  # a merge key without an anchor
    b"a: !!binary aGVsbG8=\n",
    b"a: !!python/object:os.system x\n",
    b"a: !custom x\n",
    b"--- 1\n--- 2\n",
    b"a: [1, 2\n",
    b"? [1, 2]\n: x\n",  # a collection as a key
    b"a: *undefined\n",
    b"",
    b"---\n...\n",
    b"a: =\n",
    b"a: 2001-12-14t21:59:43.10-05:00\nb: 0x1F\nc: 1_000\nd: .inf\ne: ~\nf: yes\ng: 0o17\nh: 1:30\n",
    b"a: '1'\nb: \"2.5\"\nc: !!str 3\nd: !!float 4\ne: ! 5\n",
    b"a: 2001-13-45\n",  # a bad timestamp
    b"\xef\xbb\xbfa: 1\n",
    b"a:\n  - b: 1\n    b: 2\n",
    b"a: " + b"7" * 5000 + b"\n",  # over Python's digit limit for int()
    b"a: " + b"7" * 4300 + b"\nb: !!float 1e400\nc: 1e400\n",
    b"[" * 1001 + b"]" * 1001,  # over libyaml's nesting limit
    b"a:\n" + b"".join(b"  " * i + b"b:\n" for i in range(1, 1001)),
]


@pytest.mark.parametrize("data", MALFORMED_JSON, ids=lambda d: repr(d[:30]))
def test_odd_json_gives_the_same_document_or_the_same_error(data: bytes) -> None:
    lean, exact = both(data, ".json")
    assert lean == exact


MALFORMED_GEOJSON = [
    b'{"type": "FeatureCollection", "features": [{"a": 1, "a": 2}]}',
    b'{"type": "FeatureCollection", "type": "FeatureCollection", "features": []}',
    b'{"type": "FeatureCollection", "features": [], "features": [1]}',
    b'{"type": "FeatureCollection", "features": {"a": 1}}',
    b'{"type": "FeatureCollection", "features": "x"}',
    b'{"type": "FeatureCollection"}',
    b'{"type": "FeatureCollection", "features": [1e400]}',
    b'{"type": "FeatureCollection", "features": [NaN]}',
    b'{"type": "FeatureCollection", "features": [{"x": "\\ud800"}]}',
    b'{"type": "FeatureCollection", "features": [1,]}',
    b'{"type": "FeatureCollection", "features": ["\xff"]}',
    b'{"type": "FeatureCollection", "features": [1]} x',
    b'\xef\xbb\xbf{"type": "FeatureCollection", "features": [7]}',
    b'[{"type": "FeatureCollection", "features": [7]}]',
    b'{"type": "FeatureCollection", "features": [' + b"[" * 70 + b"]" * 70 + b"]}",
    b'{"type": "FeatureCollection", "site_name": "s", "features": [{"feature_type": "rmf_lane"}]}',
    b"",
]


@pytest.mark.parametrize("data", MALFORMED_GEOJSON, ids=lambda d: repr(d[:60]))
def test_odd_geojson_gives_the_same_document_or_the_same_error(data: bytes) -> None:
    def run() -> Any:
        try:
            doc = mapcheck.decode_document(data, ".json", "doc", lazy="features")
        except (MapError, LimitExceeded) as exc:
            return type(exc).__name__, str(exc), [(p.path, p.message) for p in getattr(exc, "problems", [])]
        if isinstance(doc, dict) and isinstance(doc.get("features"), leandecode.LazyItems):
            doc = {**doc, "features": list(doc["features"])}
        return typed(doc)

    lean = run()
    with exact_only():
        assert run() == lean
    lean_map = nav2_outcome(data)
    with exact_only():
        assert nav2_outcome(data) == lean_map


@pytest.mark.parametrize("data", MALFORMED_YAML, ids=lambda d: repr(d[:30]))
def test_odd_yaml_gives_the_same_document_or_the_same_error(data: bytes) -> None:
    lean, exact = both(data, ".yaml")
    assert lean == exact


def test_the_lean_decoders_decline_what_only_the_exact_ones_report() -> None:
    """The fallbacks are taken (else the tests above would compare the lean decoder with itself
    only for documents that it accepts)."""
    loader = mapcheck._yaml_loader()
    assert leandecode.decode_yaml("a: 1\na: 2\n", loader) is leandecode.DECLINED
    assert leandecode.decode_yaml("a: &x 1\nb: *x\n", loader) is leandecode.DECLINED
    assert leandecode.decode_yaml("v: {<<: {y: 2}}\n", loader) is leandecode.DECLINED
    assert leandecode.decode_yaml("a: [1, {b: x}]\n", loader) == {"a": [1, {"b": "x"}]}
    data = b'{"a": 1, "a": 2}'
    assert leandecode.decode_json(data, json_scan(data)[1]) is leandecode.DECLINED
    data = b'{"a": 1, "b": [2, {"c": "d:e"}]}'
    assert leandecode.decode_json(data, json_scan(data)[1]) == {"a": 1, "b": [2, {"c": "d:e"}]}
    data = b'{"a": 1, "b": [2, {"c": "d:e"}], "c": {}}'
    doc = leandecode.decode_collection(data, json_scan(data)[1], "b")
    assert isinstance(doc["b"], leandecode.LazyItems) and list(doc["b"]) == [2, {"c": "d:e"}]
    assert list(doc["b"]) == [2, {"c": "d:e"}]  # again: a lazy sequence can be read many times
    assert (doc["a"], doc["c"]) == (1, {})
    for data in (b'{"b": [{"c": 1, "c": 2}]}', b'{"b": [], "b": []}', b'{"b": {}}', b"[1]", b'{"b": [1,]}'):
        assert leandecode.decode_collection(data, json_scan(data)[1], "b") is leandecode.DECLINED


def reference_scan(data: bytes) -> tuple[int, int]:
    """Depth and member count, one character at a time: a backslash and the character after
    it are skipped (inside a string, an escape; outside, invalid JSON either way)."""
    depth = best = members = 0
    inside = escaped = False
    for ch in data.decode("latin-1"):
        if escaped:
            escaped = False
        elif ch == "\\":
            escaped = True
        elif inside:
            if ch == '"':
                inside = False
        elif ch == '"':
            inside = True
        elif ch in "[{":
            depth += 1
            best = max(best, depth)
        elif ch in "]}":
            depth -= 1
        elif ch == ":":
            members += 1
    return best, members


@pytest.mark.parametrize("small_scan", [1 << 16, -1], ids=["python-loop", "numpy-chunks"])
def test_json_scan_agrees_with_a_character_by_character_reading(
    small_scan: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    import planner_svc.model.limits as limits

    monkeypatch.setattr(limits, "_SMALL_SCAN", small_scan)  # (both of json_scan's loops)
    rng = random.Random(15)
    alphabet = '[]{}":,\\ab'
    for n in range(3000):
        text = "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 40)))
        data = text.encode()
        assert json_scan(data) == reference_scan(data), (n, data)
    for doc in random_documents(4):
        data = json.dumps(doc).encode()
        assert json_scan(data) == reference_scan(data)


def test_json_scan_carries_its_state_across_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner_svc.model.limits as limits

    monkeypatch.setattr(limits, "_CHUNK", 3)
    monkeypatch.setattr(limits, "_SMALL_SCAN", -1)  # (the numpy loop even for short data)
    rng = random.Random(16)
    for _ in range(500):
        data = "".join(rng.choice('[]{}":,\\a') for _ in range(rng.randint(0, 30))).encode()
        assert json_scan(data) == reference_scan(data)


def test_the_depth_limit_still_refuses_before_decoding() -> None:
    with pytest.raises(LimitExceeded, match="max_json_depth"):
        mapcheck.decode_document(b"[" * 10 + b"]" * 10, ".json", "doc", MapLimits(max_json_depth=9))
