"""Inputs that cannot bomb a parser (issue 15, item 6): every reproducer of the issue's "bad
input" paragraph, as a typed error from the library and ``error [code]`` with exit 2 from the
command line, found before the parser builds (or recurses into) what the input asks for.

The command-line cases run in a subprocess with a memory limit and a timeout, so that a parser
that still allocates or expands what it is told fails the test instead of the machine.
"""

from __future__ import annotations

import json
import random
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import msgspec
import pytest

from planner_svc import messages as m
from planner_svc.errors import LimitExceeded, MalformedMessage, MapError
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits, json_depth
from planner_svc.model.mapcheck import decode_document, validate
from planner_svc.model.mapfile import load_map, load_spec, loads_map
from tests.paths import EXAMPLES

FIGURE2 = EXAMPLES / "figure2.json"
DEEP = 100_000


def _limit_memory() -> None:  # pragma: no cover - runs in the child
    cap = 3 << 30
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))


def cli(*args: str | Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "planner_svc.cli", *map(str, args)]
    return subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, check=False, preexec_fn=_limit_memory
    )


def assert_refused(r: subprocess.CompletedProcess[str], code: str, *needles: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    assert r.stderr.startswith(f"error [{code}]: "), r.stderr[-2000:]
    for n in needles:
        assert n in r.stderr, r.stderr[-2000:]


def nested(depth: int) -> bytes:
    return b"[" * depth + b"]" * depth


# --------------------------------------------------------------------------- bus payloads


@pytest.mark.parametrize(
    ("decoder", "payload", "recurses"),
    [
        (m.TASK_DECODER, b'{"map":' + nested(DEEP) + b',"type":"assign"}', True),  # the tag comes last
        (
            m.REPLICA_DECODER,
            b'{"type":"replica_entry","event":{"agent":' + nested(DEEP) + b',"type":"inbound"}}',
            True,
        ),
        (m.REPLICA_ANSWER_DECODER, b'{"entries":' + nested(DEEP) + b',"type":"replica_log"}', True),
        (
            m.TASK_DECODER,
            b'{"type":"assign","map":"x","start":"a","goal":"b","zz":' + nested(DEEP) + b"}",
            False,
        ),
        (m.NEXT_DECODER, b'{"type":"next","at":' + nested(DEEP) + b"}", False),
    ],
)
def test_a_payload_nested_100k_deep_is_refused_before_msgspec_recurses(
    decoder: Any, payload: bytes, recurses: bool
) -> None:
    if recurses:  # what the bare decoder does (the reproducer): no reply, a traceback
        with pytest.raises(RecursionError):
            decoder.decode(payload)
    roomy = DEFAULT_LIMITS.updated(max_payload_bytes=1 << 20)  # (the depth bound, not the size, here)
    with pytest.raises(LimitExceeded) as info:
        m.decode(decoder, payload, "request", roomy)
    outer = payload[: payload.index(b"[")].count(b"{")  # the objects around the nested arrays
    assert info.value.limit == "max_json_depth" and info.value.value == DEEP + outer
    assert info.value.code == "limit_exceeded" and "max_json_depth" in info.value.message


def test_a_request_over_max_payload_bytes_is_refused_and_a_replica_entry_is_not() -> None:
    big = b'{"type":"next","at":"' + b"a" * (DEFAULT_LIMITS.max_payload_bytes) + b'"}'
    with pytest.raises(LimitExceeded) as info:
        m.decode(m.NEXT_DECODER, big, "next")
    assert info.value.limit == "max_payload_bytes" and info.value.value == len(big)
    with pytest.raises(MalformedMessage):  # decoded (and refused for its content), not for its size
        m.decode(m.REPLICA_DECODER, big, "log entry")
    small = MapLimits(max_payload_bytes=10)
    with pytest.raises(LimitExceeded):
        m.decode(m.NEXT_DECODER, b'{"type":"next","at":"lobby"}', "next", small)


def test_depth_within_the_bound_still_decodes_and_errors_stay_malformed() -> None:
    ok = m.decode(
        m.NEXT_DECODER, b'{"type":"next","at":"a","observations":[{"switch":"s","open":true}]}', "x"
    )
    assert ok.at == "a" and ok.observations[0].switch == "s"
    deep_string = b'{"type":"next","at":"' + b"[" * 1000 + b'"}'  # brackets in a string are not depth
    with pytest.raises(MalformedMessage):  # too long a name, not too deep
        m.decode(m.NEXT_DECODER, deep_string, "x")
    with pytest.raises(MalformedMessage):
        m.decode(m.NEXT_DECODER, b'{"type":"next","at":' + nested(60) + b"}", "x")


def _true_depth(obj: Any) -> int:
    if isinstance(obj, list):
        return 1 + max((_true_depth(v) for v in obj), default=0)
    if isinstance(obj, dict):
        return 1 + max((_true_depth(v) for v in obj.values()), default=0)
    return 0


def _random_doc(rng: random.Random, depth: int) -> Any:
    r = rng.random()
    if depth > 8 or r < 0.3:
        return rng.choice(['a"[{\\', "]}", "\\u005b", 1, 2.5, None, True, '\\"[', "plain"])
    if r < 0.65:
        return [_random_doc(rng, depth + 1) for _ in range(rng.randrange(4))]
    return {
        rng.choice(["k", "[", '"{', "\\"]) + str(i): _random_doc(rng, depth + 1)
        for i in range(rng.randrange(4))
    }


def test_the_byte_scan_agrees_with_the_depth_of_the_decoded_document() -> None:
    seed = 15
    rng = random.Random(seed)
    for _ in range(400):
        doc = _random_doc(rng, 0)
        data = json.dumps(doc, indent=rng.choice([None, 1])).encode()
        assert json_depth(data) == _true_depth(json.loads(data)), (seed, data)


# --------------------------------------------------------------------------- map files


def billion_laughs(levels: int = 9, with_duplicate: bool = True) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    lines.append("vertices: [{id: a}]")
    if with_duplicate:
        lines.append("vertices: [{id: b}]")
    return "\n".join(lines) + "\n"


def test_a_yaml_alias_bomb_is_refused_in_linear_time(tmp_path: Path) -> None:
    text = billion_laughs()
    assert len(text) < 700  # the file was 693 bytes
    with pytest.raises(LimitExceeded) as info:
        decode_document(text.encode(), ".yaml", "bomb.yaml")
    assert info.value.limit == "max_yaml_aliases" and info.value.value > 10**9
    f = tmp_path / "bomb.yaml"
    f.write_text(text)
    for cmd in (
        ["validate", f],
        ["plan", f, "--from", "a", "--to", "a"],
        ["serve", "--map", f, "--no-record"],
    ):
        assert_refused(cli(*cmd, timeout=30), "limit_exceeded", "max_yaml_aliases")


def test_yaml_aliases_within_the_bound_load_and_zero_allows_none() -> None:
    text = (
        b"vertices: [{id: a}, {id: b}, {id: c}]\n"
        b"edges: [{from: a, to: b, weight: &w 2}, {from: b, to: c, weight: *w}]\n"
    )
    spec = load_spec(text, "yaml")
    assert [e.weight for e in spec.edges] == [2, 2]
    with pytest.raises(LimitExceeded):
        load_spec(text, "yaml", limits=MapLimits(max_yaml_aliases=0))
    with pytest.raises(MapError, match="recursive alias"):
        decode_document(b"a: &a [*a]\n", ".yaml", "r.yaml")


def test_a_yaml_file_with_anchors_is_bounded_in_depth() -> None:
    text = b"x: &x 1\ny: *x\nz: " + b"[" * 80 + b"]" * 80 + b"\n"
    with pytest.raises(LimitExceeded) as info:
        decode_document(text, ".yaml", "deep.yaml")
    assert info.value.limit == "max_json_depth"


def test_a_json_map_nested_100k_deep_is_refused_by_the_byte_scan() -> None:
    with pytest.raises(LimitExceeded) as info:
        load_spec(b'{"vertices":' + nested(DEEP) + b"}", "json")
    assert info.value.limit == "max_json_depth"


def test_a_ctp_header_of_ten_million_vertices_is_refused_before_allocation(tmp_path: Path) -> None:
    f = tmp_path / "big.graph"
    f.write_text("p 10000000 0\n")
    assert f.stat().st_size == 13
    with pytest.raises(LimitExceeded) as info:
        load_map(f)
    assert (info.value.limit, info.value.value) == ("max_map_vertices", 10_000_000)
    assert_refused(cli("validate", f), "limit_exceeded", "max_map_vertices", "10000000 > 1000000")
    with pytest.raises(LimitExceeded) as info:
        loads_map("p 3 99\n", "ctp", limits=MapLimits(max_map_connections=10))
    assert info.value.limit == "max_map_connections"


def test_ctp_numbers_of_thousands_of_digits_are_problems_not_tracebacks(tmp_path: Path) -> None:
    f = tmp_path / "digits.graph"
    f.write_text("p 2 1\ne 1 " + "9" * 5000 + " 1 1\n")
    with pytest.raises(MapError) as info:
        load_map(f)
    assert info.value.problems[0].path == "line 2" and "5000 characters" in info.value.problems[0].message
    assert len(info.value.message) < 500
    assert_refused(cli("validate", f), "map_invalid", "line 2")
    with pytest.raises(LimitExceeded):
        loads_map("p " + "9" * 5000 + " 0\n", "ctp")


def rmf_alias_bomb(per_level: int = 1000, levels: int = 1000) -> str:
    row = ", ".join(f"[{i}, 0]" for i in range(per_level))
    lines = ["levels:", f"  L0: &lv {{vertices: [{row}], lanes: []}}"]
    lines += [f"  L{k}: *lv" for k in range(1, levels)]
    return "\n".join(lines) + "\n"


def test_an_rmf_file_of_40_kb_that_expands_to_a_million_vertices_is_refused(tmp_path: Path) -> None:
    text = rmf_alias_bomb()
    assert len(text) < 40_000
    f = tmp_path / "nav.yaml"
    f.write_text(text)
    with pytest.raises(LimitExceeded) as info:
        load_map(f, fmt="rmf")
    assert info.value.limit == "max_yaml_aliases"
    assert_refused(cli("validate", f, "--format", "rmf", timeout=30), "limit_exceeded", "max_yaml_aliases")
    # without aliases, the vertex count is checked before the importer builds anything
    plain = "levels:\n" + "".join(
        f"  L{k}: {{vertices: [[0, 0], [1, 0]], lanes: [[0, 1]]}}\n" for k in range(6)
    )
    with pytest.raises(LimitExceeded) as info:
        load_spec(plain, "rmf", limits=MapLimits(max_map_vertices=10))
    assert (info.value.limit, info.value.value) == ("max_map_vertices", 12)
    assert len(load_spec(plain, "rmf").vertices) == 12


def test_nav2_and_planner_maps_are_counted_before_they_are_built() -> None:
    pts = [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [i, 0]}, "properties": {"id": i}}
        for i in range(5)
    ]
    doc = json.dumps({"type": "FeatureCollection", "features": pts})
    with pytest.raises(LimitExceeded) as info:
        load_spec(doc, "geojson", limits=MapLimits(max_map_vertices=4))
    assert (info.value.limit, info.value.value) == ("max_map_vertices", 5)
    spec = {"vertices": [{"id": "a"}, {"id": "b"}], "edges": [{"from": "a", "to": "b"}] * 3}
    with pytest.raises(LimitExceeded) as info:
        validate(spec, limits=MapLimits(max_map_connections=2))
    assert (info.value.limit, info.value.value) == ("max_map_connections", 3)


def test_a_file_over_max_map_bytes_is_refused_before_it_is_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    f = tmp_path / "m.json"
    f.write_bytes(FIGURE2.read_bytes())

    def no_read(self: Path) -> bytes:
        raise AssertionError("read")

    monkeypatch.setattr(Path, "read_bytes", no_read)
    with pytest.raises(LimitExceeded) as info:
        load_map(f, limits=MapLimits(max_map_bytes=100))
    assert (info.value.limit, info.value.value) == ("max_map_bytes", f.stat().st_size)


def test_the_cli_flags_set_the_limits() -> None:
    r = cli("validate", FIGURE2, "--max-map-vertices", "3")
    assert_refused(r, "limit_exceeded", "max_map_vertices", "4 > 3")
    assert cli("validate", FIGURE2, "--max-map-vertices", "4").returncode == 0


def test_weights_whose_sum_overflows_are_refused_not_planned_as_unreachable(tmp_path: Path) -> None:
    doc = {
        "vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}],
        "edges": [
            {"from": "a", "to": "b", "weight": 1.797e308},
            {"from": "b", "to": "c", "weight": 1.797e308},
        ],
    }
    assert float("inf") == 1.797e308 + 1.797e308  # the path a-b-c would cost inf
    with pytest.raises(MapError, match="weights are too large"):
        validate(doc)
    f = tmp_path / "huge.json"
    f.write_text(json.dumps(doc))
    assert_refused(cli("plan", f, "--from", "a", "--to", "c"), "map_invalid", "weights are too large")
    # one switch: at most two transitions, so twice the sum must be finite too
    doc2 = {
        "vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}],
        "edges": [{"from": "a", "to": "b", "weight": 1e308}],
        "switches": [{"id": "s", "from": "b", "to": "c", "weight": 1.0}],
    }
    with pytest.raises(MapError, match="weights are too large"):
        validate(doc2)
    doc2["edges"][0]["weight"] = 1e307  # type: ignore[index]
    assert validate(doc2).edges[0].weight == 1e307


def test_a_lone_surrogate_anywhere_in_a_json_map_is_a_problem(tmp_path: Path) -> None:
    f = tmp_path / "s.json"
    f.write_text('{"vertices": [{"id": "a"}], "name": "\\ud800", "version": "\\ud83d\\ude00"}')
    with pytest.raises(MapError) as info:
        load_map(f)
    assert [p.path for p in info.value.problems] == ["$.name"]  # a pair is a character
    assert_refused(cli("validate", f), "map_invalid", "$.name", "surrogate")
    g = tmp_path / "v.json"
    g.write_text('{"vertices": [{"id": "a\\udc00"}, {"id": "b"}]}')
    assert_refused(cli("validate", g), "map_invalid", "$.vertices[0].id")
    with pytest.raises(msgspec.DecodeError):  # the bus refuses them already (msgspec)
        m.NEXT_DECODER.decode(b'{"type":"next","at":"\\ud800"}')


def test_limits_are_validated() -> None:
    from planner_svc.errors import InvalidRequest

    with pytest.raises(InvalidRequest):
        MapLimits(max_map_vertices=0)
    with pytest.raises(InvalidRequest):
        MapLimits(max_json_depth=-1)
    assert MapLimits(max_yaml_aliases=0).max_yaml_aliases == 0
    assert DEFAULT_LIMITS.updated(max_map_vertices=5, max_map_bytes=None).max_map_vertices == 5


def test_the_lift_spread_is_the_exact_diameter_without_all_pairs() -> None:
    import math

    from planner_svc.model.rmf import diameter

    seed = 15
    rng = random.Random(seed)
    for t in range(600):
        n = rng.randrange(1, 25)
        if t % 3 == 0:
            pts = [(rng.random(), rng.random()) for _ in range(n)]
        elif t % 3 == 1:  # duplicates and collinear points
            pts = [(float(rng.randrange(3)), float(rng.randrange(3))) for _ in range(n)]
        else:  # every point on the hull
            pts = [(math.cos(a), math.sin(a)) for a in (rng.random() * 6.3 for _ in range(n))]
        brute = max(math.dist(p, q) for p in pts for q in pts)
        assert diameter(pts) == pytest.approx(brute, rel=1e-12, abs=1e-15), (seed, pts)
