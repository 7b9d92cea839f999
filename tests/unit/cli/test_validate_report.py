"""``planner-svc validate`` reports connections, switches, lanes and what was joined.

Expected values are counted here from the raw upstream files (YAML / GeoJSON parsed directly),
not from the importers."""

from __future__ import annotations

import json
import re
from collections import defaultdict

import pytest
import yaml

from planner_svc.cli import main
from tests.paths import DATA

UP = DATA / "upstream"


def _validate(path: str, capsys: pytest.CaptureFixture[str]) -> list[str]:
    assert main(["validate", path]) == 0
    return capsys.readouterr().out.splitlines()


def test_rmf_doors_on_several_lanes_and_lifts(capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("hotel_1.yaml", "clinic_0.yaml", "office_0.yaml", "campus_0.yaml"):
        doc = yaml.safe_load((UP / "rmf" / name).read_text())
        lanes = [ln for lv in doc["levels"].values() for ln in lv.get("lanes", [])]
        # per door: its distinct undirected vertex pairs (a lane and its reverse are one)
        pairs: dict[str, set[frozenset[int]]] = defaultdict(set)
        for a, b, opts in lanes:
            if opts.get("door_name"):
                pairs[opts["door_name"]].add(frozenset((a, b)))
        out = _validate(str(UP / "rmf" / name), capsys)
        text = "\n".join(out)
        several = sorted(d for d, p in pairs.items() if len(p) > 1)
        m = re.search(r"switches: (\d+), (\d+) of them on several lanes \((\d+) lanes in all\)", text)
        assert m, text
        assert (int(m[1]), int(m[2]), int(m[3])) == (
            len(pairs),
            len(several),
            sum(len(p) for p in pairs.values()),
        )
        for d in several:
            assert f"joined: door {d}: one switch on {len(pairs[d])} lanes" in text
        shown = re.search(r"joined: (\d+) connections of the file", text)
        assert shown and int(shown[1]) == len(lanes)
        lifts = {
            v[2]["lift"]
            for lv in doc["levels"].values()
            for v in lv["vertices"]
            if len(v) > 2 and isinstance(v[2], dict) and v[2].get("lift")
        }
        for lift in lifts:
            assert f"joined: lift {lift}:" in text


def test_hotel_has_a_door_on_two_lanes(capsys: pytest.CaptureFixture[str]) -> None:
    text = "\n".join(_validate(str(UP / "rmf" / "hotel_1.yaml"), capsys))
    assert "joined: door L1_door5: one switch on 2 lanes" in text  # (the case the issue names)


def test_nav2_one_way_and_paired_edges(capsys: pytest.CaptureFixture[str]) -> None:
    path = UP / "nav2" / "warehouse_graph.geojson"
    feats = json.loads(path.read_text())["features"]
    edges = [f["properties"] for f in feats if f["geometry"]["type"] in ("LineString", "MultiLineString")]
    arcs = {(e["startid"], e["endid"]) for e in edges}
    paired = {frozenset(a) for a in arcs if (a[1], a[0]) in arcs}
    one_way = {a for a in arcs if (a[1], a[0]) not in arcs}
    text = "\n".join(_validate(str(path), capsys))
    m = re.search(r"connections: (\d+) \((\d+) certain, .*; (\d+) one-way\)", text)
    assert m, text
    assert int(m[1]) == len(paired) + len(one_way)
    assert int(m[3]) == len(one_way)
    assert f"joined: {len(edges)} connections of the file into {len(paired) + len(one_way)}" in text
    assert f"({len(paired)} opposite pairs made one undirected connection" in text
