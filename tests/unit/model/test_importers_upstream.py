"""The importers on real upstream files (tests/data/upstream, see SOURCE.md there).

Route costs are compared on every ordered vertex pair with a reference written here from Nav2's
documentation of its default scoring (nav2_route README: the DistanceScorer "will score the L2
norm between the poses of the nodes constituting the edge", divided by the edge's
``speed_limit`` metadata when given; an edge with ``overridable: false`` keeps the file's
``cost``; the DynamicEdgesScorer adds nothing for a static file), applied to the raw GeoJSON
with ``json`` and searched with a Dijkstra of its own.  Nothing of the importer is used.
"""

from __future__ import annotations

import heapq
import json
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from planner_svc.errors import MapError, Problem
from planner_svc.model import UGraph, load_map, nav2, rmf
from planner_svc.model.mapfile import loads_map
from tests.paths import DATA

UP = DATA / "upstream"
NAV2_FILES = sorted((UP / "nav2").glob("*.geojson"))
RMF_FILES = sorted((UP / "rmf").glob("*.yaml"))

INF = math.inf


def dijkstra(adj: dict[str, list[tuple[str, float]]], src: str) -> dict[str, float]:
    dist = {src: 0.0}
    heap = [(0.0, src)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist.get(u, INF):
            continue
        for v, w in adj.get(u, []):
            if d + w < dist.get(v, INF):
                dist[v] = d + w
                heapq.heappush(heap, (d + w, v))
    return dist


def nav2_reference(doc: dict[str, Any]) -> dict[str, list[tuple[str, float]]]:
    """Directed adjacency with Nav2's default scores, from the raw file."""
    pos = {}
    for f in doc["features"]:
        if f["geometry"]["type"] == "Point":
            x, y = f["geometry"]["coordinates"][:2]
            pos[str(f["properties"]["id"])] = (x, y)
    adj: dict[str, list[tuple[str, float]]] = {k: [] for k in pos}
    for f in doc["features"]:
        if f["geometry"]["type"] not in ("LineString", "MultiLineString"):
            continue
        p = f["properties"]
        a, b = str(p["startid"]), str(p["endid"])
        if p.get("overridable", True) is False:
            cost = float(p["cost"])
        else:
            speed = p.get("metadata", {}).get("speed_limit", 1.0)
            (xa, ya), (xb, yb) = pos[a], pos[b]
            cost = math.sqrt((xb - xa) ** 2 + (yb - ya) ** 2) / speed
        adj[a].append((b, cost))
    return adj


def graph_adjacency(g: UGraph) -> dict[str, list[tuple[str, float]]]:
    """Every connection of the compiled map usable from each vertex (switches as if open)."""
    adj: dict[str, list[tuple[str, float]]] = {v: [] for v in g.vertex_ids}
    for i, out in enumerate(g.certain_out):
        adj[g.vertex_ids[i]] += [(g.vertex_ids[w], c) for w, c in out]
    for i, sout in enumerate(g.switch_out):
        adj[g.vertex_ids[i]] += [(g.vertex_ids[w], c) for w, c, _ in sout]
    return adj


@pytest.mark.parametrize("path", NAV2_FILES, ids=lambda p: p.name)
def test_nav2_route_costs_equal_nav2_default_scoring_on_every_pair(path: Path) -> None:
    warnings: list[Problem] = []
    g = UGraph(nav2.load(path, warnings=warnings))
    ref = nav2_reference(json.loads(path.read_text()))
    ours = graph_adjacency(g)
    assert set(ref) == set(g.vertex_ids)
    pairs = differ = 0
    for src in g.vertex_ids:
        want, got = dijkstra(ref, src), dijkstra(ours, src)
        for dst in g.vertex_ids:
            pairs += 1
            w, o = want.get(dst, INF), got.get(dst, INF)
            # Nav2 computes in float32 (hypotf): agreement to 1e-6 relative is equality here
            if not (w == o or math.isclose(w, o, rel_tol=1e-6)):
                differ += 1
    assert pairs == len(g.vertex_ids) ** 2 and differ == 0


def test_nav2_upstream_warnings_are_the_files_own_quirks() -> None:
    w: list[Problem] = []
    nav2.load(UP / "nav2" / "aws_graph.geojson", warnings=w)
    assert [(p.path, "to itself: dropped" in p.message) for p in w] == [("$.features[112]", True)]
    w = []
    spec = nav2.load(UP / "nav2" / "depot_graph.geojson", warnings=w)
    assert sum("used again" in p.message and "Nav2 loads both" in p.message for p in w) == 6
    file_ids = [i for c in spec.edges if c.origin for i in c.origin.ids + c.origin.back]
    assert len(file_ids) == 78  # every file edge is kept, repeated ids included


def test_nav2_sample_graph_keeps_the_fixed_cost_door() -> None:
    spec = nav2.load(UP / "nav2" / "sample_graph.geojson")
    (door,) = spec.switches
    # edge 9: overridable false, cost 10, an open_door operation with door_id 54
    assert (door.source, door.target, door.weight, door.directed, door.p_open) == ("0", "1", 10.0, True, 0.9)
    assert door.origin is not None and door.origin.door == "54" and door.origin.ids == ["9"]


def rmf_reference_time(doc: dict[str, Any], speed: float = 1.0) -> dict[tuple[str, str], float]:
    """Lane traversal times as the fleet adapter's parse_graph defines its events (4 s door open,
    4 s door close, lift entry 4 s, lift exit 4 s), at the vehicle's speed; lifts excluded."""
    out: dict[tuple[str, str], float] = {}
    for lname, lv in doc["levels"].items():
        vs = lv.get("vertices") or []
        ids = [v[2].get("name") or f"{lname}:{k}" for k, v in enumerate(vs)]
        for a, b, o in lv.get("lanes") or []:
            d = math.dist(vs[a][:2], vs[b][:2])
            lift_a, lift_b = vs[a][2].get("lift"), vs[b][2].get("lift")
            t = d / speed
            if (lift_b and not lift_a) or (lift_a and not lift_b):
                t += 4.0
            elif o.get("door_name") and not lift_a:
                t += 8.0
            key = (ids[a], ids[b])
            out[key] = min(out.get(key, INF), t)
    return out


@pytest.mark.parametrize("path", RMF_FILES, ids=lambda p: p.name)
def test_rmf_generated_nav_graphs_import_with_fleet_adapter_times(path: Path) -> None:
    doc = yaml.safe_load(path.read_text())
    spec = rmf.load(path)
    g = UGraph(spec)
    ref = rmf_reference_time(doc)
    levels = {v.id: v.level for v in spec.vertices}
    assert all(lv is not None for lv in levels.values())
    got: dict[tuple[str, str], float] = {}
    for c in [*spec.edges, *(c for s in spec.switches for c in s.connections())]:  # (every lane)
        if c.origin is not None and c.origin.lift is not None:
            assert levels[c.source] != levels[c.target] and c.weight == 1.0
            continue
        for a, b in [(c.source, c.target)] + ([] if c.directed else [(c.target, c.source)]):
            got[(a, b)] = min(got.get((a, b), INF), c.weight)
    assert set(got) == set(ref)
    assert all(math.isclose(got[k], ref[k], rel_tol=1e-12) for k in ref)
    doors = {
        ln[2]["door_name"]
        for lv in doc["levels"].values()
        for ln in lv.get("lanes") or []
        if ln[2].get("door_name")
    }
    assert {s.origin.door for s in spec.switches if s.origin} == doors
    assert g.n_vertices == sum(len(lv.get("vertices") or []) for lv in doc["levels"].values())


def test_rmf_clinic_lifts_join_the_two_levels() -> None:
    spec = rmf.load(UP / "rmf" / "clinic_0.yaml")
    lifts = [e for e in spec.edges if e.origin and e.origin.lift]
    assert sorted(e.origin.lift for e in lifts if e.origin) == ["lift_1", "lift_25"]
    by_id = {v.id: v for v in spec.vertices}
    for e in lifts:
        a, b = by_id[e.source], by_id[e.target]
        assert (a.level, b.level) == ("L1", "L2") and (a.x, a.y) == (b.x, b.y)


def test_rmf_hotel_door_on_two_lane_pairs_is_one_switch() -> None:
    """Door ``L1_door5`` is crossed by two lane pairs in the generated file: ONE switch, whose
    connections are exactly the door's lanes (read here from the YAML itself, as vertex pairs)."""
    doc = yaml.safe_load((UP / "rmf" / "hotel_1.yaml").read_text())
    door_lanes = set()
    for level, lv in doc["levels"].items():
        verts = lv.get("vertices") or []
        name = [(v[2] if len(v) > 2 else {}).get("name") or f"{level}:{k}" for k, v in enumerate(verts)]
        for ln in lv.get("lanes") or []:
            if (ln[2] or {}).get("door_name") == "L1_door5":
                door_lanes.add((name[ln[0]], name[ln[1]]))
    assert len(door_lanes) == 4
    w: list[Problem] = []
    spec = rmf.load(UP / "rmf" / "hotel_1.yaml", warnings=w)
    (five,) = [s for s in spec.switches if s.origin and s.origin.door == "L1_door5"]
    assert five.id == "L1_door5" and len(five.lanes) == 1 and w == []
    walked = {(a, b) for c in five.connections() for a, b in [(c.source, c.target), (c.target, c.source)]}
    assert walked == door_lanes and not any(c.directed for c in five.connections())
    refs = [r for c in five.connections() if c.origin for r in (*c.origin.ids, *c.origin.back)]
    assert len(set(refs)) == 4  # the four lane indices a LaneRequest names


def test_neighbouring_formats_say_what_they_are(tmp_path: Path) -> None:
    building = tmp_path / "office.building.yaml"
    building.write_text(
        yaml.safe_dump(
            {
                "name": "office",
                "coordinate_system": "reference_image",
                "levels": {"L1": {"elevation": 0, "vertices": [], "lanes": []}},
            }
        )
    )
    with pytest.raises(MapError) as info:
        load_map(building)
    assert len(info.value.problems) == 1 and "building_map_generator nav" in info.value.problems[0].message
    site = json.dumps(
        {
            "type": "FeatureCollection",
            "site_name": "x",
            "features": [
                {
                    "type": "Feature",
                    "feature_type": "rmf_vertex",
                    "geometry": {"type": "Point", "coordinates": [1, 2]},
                    "properties": {},
                }
            ],
        }
    )
    for fmt in ("json", "geojson"):
        with pytest.raises(MapError) as info:
            loads_map(site, fmt)
        assert len(info.value.problems) == 1 and "Open-RMF site GeoJSON" in info.value.problems[0].message


def test_sidecar_sets_the_doors_and_the_command_line_wins(tmp_path: Path) -> None:
    src = UP / "rmf" / "office_0.yaml"
    m = tmp_path / "office.yaml"
    m.write_bytes(src.read_bytes())
    (tmp_path / "office.planner-svc.yaml").write_text(
        "door_p_open: 0.3\np_open: {coe_door: 0.6}\nvehicle_speed: 0.5\n"
    )
    g = load_map(m)
    assert {s.id: s.p_open for s in g.switches} == {"hardware_door": 0.3, "coe_door": 0.6}
    g2 = load_map(m, overrides={"door_p_open": 0.8})
    assert {s.id: s.p_open for s in g2.switches} == {"hardware_door": 0.8, "coe_door": 0.6}
    (tmp_path / "office.planner-svc.yaml").write_text("door_p_open: 3\nwhat: 1\n")
    with pytest.raises(MapError) as info:
        load_map(m)
    assert [p.path for p in info.value.problems] == ["$.door_p_open", "$.what"]
