"""Importers for real map formats: Nav2 route-server GeoJSON and Open-RMF nav graphs.

Both fixtures have the shape of Qi & Poole's Figure 2 (A-B certain, A-C certain, a door C-D,
D-B certain), whose optimum is known in closed form (``semantics.md``)::

    min(d1, d2 + p (d4 + d3) + (1 - p) (d2 + d1))

with d1 = A-B, d2 = A-C, d3 = D-B, d4 = C-D.  The distances come from the fixtures'
coordinates (3-4-5 triangles), so the expected values are computed here independently of the
importers and of the planner.
"""

from __future__ import annotations

import copy
import json
import math
from typing import Any

import pytest
import yaml

from planner_svc.errors import InvalidRequest, MapError, Problem
from planner_svc.model import Config, UGraph, load_map, nav2, rmf
from planner_svc.model.importopts import ImportOptions
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.exact import ExactPlanner
from tests.paths import MAPS as DATA

NAV2 = DATA / "nav2_figure2.geojson"
RMF = DATA / "rmf_figure2.yaml"


def figure2(d1: float, d2: float, d3: float, d4: float, p: float) -> float:
    return min(d1, d2 + p * (d4 + d3) + (1 - p) * (d2 + d1))


def solve(g: UGraph, start: str, goal: str) -> Plan:
    out = ExactPlanner().plan(Task.by_ids(g, start, goal), None)
    assert isinstance(out, Plan)
    return out


def problems(err: pytest.ExceptionInfo[MapError]) -> list[tuple[str, str]]:
    return [(p.path, p.message) for p in err.value.problems]


# --- Nav2 -----------------------------------------------------------------------------------------


def test_nav2_fixture_structure() -> None:
    spec = nav2.load(NAV2)
    assert spec.name == "figure2-nav2"
    assert [(v.id, v.name, v.x, v.y) for v in spec.vertices] == [
        ("0", "A", 0.0, 0.0),
        ("1", "B", 3.0, 7.0),
        ("2", "C", 0.0, 2.0),
        ("3", "D", 3.0, 6.0),
    ]
    # Reverse pairs with equal cost became undirected; ids are those of the first edge.
    assert [(e.id, e.source, e.target, e.weight, e.directed) for e in spec.edges] == [
        ("10", "0", "1", 9.0, False),  # overridable false: the file's cost, not the length sqrt(58)
        ("12", "0", "2", 2.0, False),  # node to node (13's cost 0 is Nav2's "no cost")
        ("16", "3", "1", 1.0, False),  # no cost: straight line between the nodes
    ]
    assert [(e.origin.ids, e.origin.back) for e in spec.edges if e.origin] == [
        (["10"], ["11"]),
        (["12"], ["13"]),
        (["16"], ["17"]),
    ]
    assert [(s.id, s.source, s.target, s.p_open, s.weight, s.directed) for s in spec.switches] == [
        ("14", "2", "3", 0.9, 5.0, False)
    ]


def test_nav2_plan_matches_figure2() -> None:
    g = load_map(NAV2)
    plan = solve(g, "0", "1")
    assert plan.expected_cost == pytest.approx(figure2(9.0, 2.0, 1.0, 5.0, 0.9), abs=1e-9)
    assert plan.expected_cost == pytest.approx(8.5, abs=1e-9)
    assert plan.p_success == pytest.approx(1.0)
    d = plan.policy.decide(Config(g.index["0"], 0, 0))
    assert d.kind == "explore" and [g.vertex_ids[i] for i in d.path] == ["0", "2"]


def nav2_doc() -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(NAV2.read_text())
    return doc


def nav2_problems(doc: Any) -> list[tuple[str, str]]:
    with pytest.raises(MapError) as info:
        nav2.parse_geojson(doc, "g.geojson")
    return problems(info)


def test_nav2_edges_are_directed_unless_a_reverse_pair() -> None:
    doc = nav2_doc()
    doc["features"] = [f for f in doc["features"] if f["properties"].get("id") not in (11, 15)]
    spec = nav2.parse_geojson(doc)
    assert [(e.id, e.directed) for e in spec.edges] == [("10", True), ("12", False), ("16", False)]
    assert [(s.id, s.source, s.target, s.directed) for s in spec.switches] == [("14", "2", "3", True)]


def test_nav2_uncertain_reverse_edges_that_disagree_are_an_error() -> None:
    doc = nav2_doc()
    doc["features"][9]["properties"]["metadata"]["p_open"] = 0.5  # edge 15, the reverse of 14
    found = nav2_problems(doc)
    assert len(found) == 1 and found[0][0] == "$.features[9]"
    assert "door edges 14 and 15" in found[0][1] and "p_open (0.9 vs 0.5)" in found[0][1]


@pytest.mark.parametrize(
    ("index", "change", "path", "needle"),
    [
        (4, {"startid": 99}, "$.features[4].properties.startid", "unknown node 99"),
        (4, {"endid": None}, "$.features[4].properties.endid", "edge 10: endid"),
        (1, {"id": 0}, "$.features[1].properties.id", "duplicate node id 0 (first at $.features[0])"),
        (1, {"id": True}, "$.features[1].properties.id", "node id must be an unsigned integer"),
        (1, {"id": -1}, "$.features[1].properties.id", "node id must be an unsigned integer"),
        (4, {"overridable": False, "cost": None}, "$.features[4].properties.cost", "overridable is false"),
        (6, {"overridable": False}, "$.features[6].properties.cost", "NoValidGraph"),
        (6, {"overridable": "no"}, "$.features[6].properties.overridable", "true or false"),
        (6, {"metadata": {"speed_limit": 0.0}}, "$.features[6].properties.metadata.speed_limit", "> 0"),
        (6, {"operations": {"x": {"type": "open_door"}}}, "$.features[6].properties.operations.x", "trigger"),
        (4, {"cost": -2}, "$.features[4].properties.cost", "edge 10: cost must be a finite number >= 0"),
        (4, {"cost": "9"}, "$.features[4].properties.cost", "cost must be a finite number"),
        (8, {"metadata": {"p_open": 1.2}}, "$.features[8].properties.metadata.p_open", "edge 14: p_open"),
        (8, {"metadata": {"p_open": True}}, "$.features[8].properties.metadata.p_open", "edge 14: p_open"),
        (8, {"metadata": [1]}, "$.features[8].properties.metadata", "metadata must be an object"),
    ],
)
def test_nav2_bad_properties_are_reported_at_their_path(
    index: int, change: dict[str, Any], path: str, needle: str
) -> None:
    doc = nav2_doc()
    doc["features"][index]["properties"].update(change)
    found = nav2_problems(doc)
    assert any(p == path and needle in m for p, m in found), found


def test_nav2_bad_node_coordinates() -> None:
    doc = nav2_doc()
    doc["features"][2]["geometry"]["coordinates"] = [0.0]
    found = nav2_problems(doc)
    assert found == [("$.features[2].geometry.coordinates", "node 2: expected [x, y] of finite numbers")]


def test_nav2_self_loop_is_dropped_with_a_warning() -> None:
    doc = nav2_doc()
    doc["features"][10]["properties"].update({"endid": 3, "cost": 1.0})  # edge 16: 3 -> 3
    warnings: list[Problem] = []
    spec = nav2.parse_geojson(doc, warnings=warnings)
    assert [w.path for w in warnings] == ["$.features[10]"] and "to itself: dropped" in warnings[0].message
    assert ("1", "3", True) in {(e.source, e.target, e.directed) for e in spec.edges}  # 17, now one way
    assert all(e.source != e.target for e in spec.edges)


def test_nav2_repeated_edge_id_is_kept_with_a_warning() -> None:
    doc = nav2_doc()
    doc["features"][10]["properties"]["id"] = 10  # edge 16 (3 -> 1) gets the id of edge 10
    warnings: list[Problem] = []
    spec = nav2.parse_geojson(doc, warnings=warnings)
    assert any(w.path == "$.features[10].properties.id" and "used again" in w.message for w in warnings)
    assert [e.id for e in spec.edges] == ["10", "12", "10#2"]
    assert spec.edges[2].origin is not None and spec.edges[2].origin.ids == ["10"]


def test_nav2_certain_and_uncertain_edge_in_the_same_direction_clash() -> None:
    doc = nav2_doc()
    extra = copy.deepcopy(doc["features"][6])  # edge 12: 0 -> 2, certain
    extra["properties"].update({"id": 40, "metadata": {"p_open": 0.3}})
    doc["features"].append(extra)
    found = nav2_problems(doc)
    assert len(found) == 1 and found[0][0] == f"$.features[{len(doc['features']) - 1}]", found
    assert "is also an edge" in found[0][1]


def test_nav2_edge_without_cost_or_length() -> None:
    doc = nav2_doc()
    doc["features"][3]["geometry"]["coordinates"] = [0.0, 2.0]  # D on top of C
    found = nav2_problems(doc)
    assert any(p == "$.features[8]" and "same position, so Nav2 scores it 0" in m for p, m in found), found


def test_nav2_a_cost_of_an_overridable_edge_is_ignored_as_by_nav2() -> None:
    doc = nav2_doc()
    doc["features"][6]["properties"]["cost"] = 7.0  # edge 12, overridable by default
    doc["features"][7]["properties"]["cost"] = 7.0
    warnings: list[Problem] = []
    spec = nav2.parse_geojson(doc, warnings=warnings)
    assert {e.id: e.weight for e in spec.edges}["12"] == 2.0
    assert sum("is ignored, as Nav2 ignores it" in w.message for w in warnings) == 2


def test_nav2_speed_limit_divides_the_distance() -> None:
    doc = nav2_doc()
    for i in (6, 7):  # edges 12 and 13 (A-C, length 2)
        doc["features"][i]["properties"]["metadata"] = {"speed_limit": 0.5}
    spec = nav2.parse_geojson(doc)
    assert {e.id: e.weight for e in spec.edges}["12"] == 4.0


def test_nav2_computed_length_needs_one_frame_or_a_transform() -> None:
    doc = nav2_doc()
    doc["features"][3]["properties"]["frame"] = "other"  # D
    found = nav2_problems(doc)
    assert found and all("frames 'map' and 'other'" in m or "'other' and 'map'" in m for _, m in found)
    # With the frame's pose in the route frame, D moves and the lengths follow.
    opts = ImportOptions().updated({"frames": {"other": [1.0, 0.0, math.pi / 2]}})
    spec = nav2.parse_geojson(doc, options=opts)
    d = spec.vertices[3]
    assert (d.x, d.y, d.level) == (pytest.approx(1.0 - 6.0), pytest.approx(3.0), None)


@pytest.mark.parametrize(
    ("doc", "path"),
    [
        ({"type": "Feature"}, "$"),
        ({"type": "FeatureCollection", "features": {}}, "$.features"),
        ({"type": "FeatureCollection", "features": []}, "$.features"),
        ({"type": "FeatureCollection", "features": [3]}, "$.features[0]"),
        ({"type": "FeatureCollection", "features": [{"type": "Feature"}]}, "$.features[0].geometry"),
    ],
)
def test_nav2_malformed_collections(doc: Any, path: str) -> None:
    assert nav2_problems(doc)[0][0] == path


def test_nav2_loads_accepts_text() -> None:
    assert nav2.loads(NAV2.read_text()).switches[0].id == "14"


# --- Open-RMF ------------------------------------------------------------------------------------


NO_EVENTS = ImportOptions(door_open_s=0, door_close_s=0, lift_enter_s=0, lift_exit_s=0, lift_move_s=10.0)
"""Open-RMF's event times set to 0 (and its lift to 10 s), so that the fixture is Figure 2 again."""


def test_rmf_fixture_structure() -> None:
    spec = rmf.load(RMF, NO_EVENTS)
    assert spec.name == "figure2-rmf"
    assert [v.id for v in spec.vertices] == ["A", "B", "C", "D", "D2", "E", "L2:2"]
    assert spec.vertices[-1].name is None and spec.vertices[0].name == "A"
    edges = [(e.source, e.target, e.weight, e.directed) for e in spec.edges]
    assert edges == [
        ("A", "B", pytest.approx(math.hypot(3, 7) / 0.5), False),
        ("A", "C", 2.0, False),
        ("D", "B", 1.0, False),  # speed_limit 0 means "no limit": the default speed 1
        ("D2", "E", 2.0, True),
        ("E", "L2:2", 2.0, True),
        ("D", "D2", 10.0, False),  # the lift
    ]
    assert [(s.id, s.source, s.target, s.p_open, s.weight, s.directed) for s in spec.switches] == [
        ("lab_door", "C", "D", rmf.DEFAULT_DOOR_P_OPEN, 5.0, False)
    ]
    assert [v.level for v in spec.vertices] == ["L1"] * 4 + ["L2"] * 3
    # the fleet adapter's lane indices: L1's eight lanes, L2's two, then the lift's two
    assert [(c.origin.ids, c.origin.back) for c in [*spec.edges, *spec.switches] if c.origin] == [
        (["0"], ["1"]),
        (["2"], ["3"]),
        (["6"], ["7"]),
        (["8"], []),
        (["9"], []),
        (["10"], ["11"]),
        (["4"], ["5"]),
    ]


def test_rmf_event_times_as_the_fleet_adapter() -> None:
    spec = rmf.load(RMF)  # defaults: door open 4 s + close 4 s, lift enter 4 s, exit 4 s, move 1 s
    weights = {(e.source, e.target): e.weight for e in spec.edges}
    # the door lane C-D ends in lift waypoint D: the fleet adapter gives it the lift's event only
    assert spec.switches[0].weight == 5.0 + 4.0 and weights[("D", "D2")] == 1.0
    assert weights[("D", "B")] == 1.0 + 4.0 and weights[("A", "C")] == 2.0


@pytest.mark.parametrize("p", [rmf.DEFAULT_DOOR_P_OPEN, 0.5, 0.2])
def test_rmf_plan_matches_figure2(p: float) -> None:
    g = UGraph(rmf.load(RMF, NO_EVENTS.updated({"door_p_open": p})))
    plan = solve(g, "A", "B")
    want = figure2(math.hypot(3, 7) / 0.5, 2.0, 1.0, 5.0, p)
    assert plan.expected_cost == pytest.approx(want, abs=1e-9)
    assert plan.p_success == pytest.approx(1.0)


def test_rmf_speed_and_lift_options() -> None:
    spec = rmf.load(RMF, NO_EVENTS.updated({"vehicle_speed": 2.0, "lift_move_s": 3.0}))
    weights = {(e.source, e.target): e.weight for e in spec.edges}
    assert weights[("A", "C")] == 1.0 and weights[("D", "D2")] == 3.0
    assert weights[("A", "B")] == pytest.approx(math.hypot(3, 7) / 0.5)  # its own speed limit wins
    assert spec.switches[0].weight == 2.5
    slow = rmf.load(RMF, NO_EVENTS.updated({"vehicle_speed": 0.25}))  # a limit never raises the speed
    assert {(e.source, e.target): e.weight for e in slow.edges}[("A", "B")] == pytest.approx(
        math.hypot(3, 7) / 0.25
    )
    accel = rmf.load(RMF, NO_EVENTS.updated({"vehicle_accel": 0.5}))  # trapezoid: d/v + v/a, or 2 sqrt(d/a)
    aw = {(e.source, e.target): e.weight for e in accel.edges}
    assert aw[("A", "C")] == pytest.approx(2.0 / 1.0 + 1.0 / 0.5) and aw[("D", "B")] == pytest.approx(
        2 * math.sqrt(1.0 / 0.5)
    )


def rmf_doc() -> dict[str, Any]:
    doc: dict[str, Any] = yaml.safe_load(RMF.read_text())
    return doc


def rmf_problems(doc: Any) -> list[tuple[str, str]]:
    with pytest.raises(MapError) as info:
        rmf.parse_nav_graph(doc, "nav.yaml", options=NO_EVENTS)
    return problems(info)


def test_rmf_lane_p_open_overrides_the_argument() -> None:
    doc = rmf_doc()
    for k in (4, 5):
        doc["levels"]["L1"]["lanes"][k][2]["p_open"] = 0.25
    spec = rmf.parse_nav_graph(doc, options=ImportOptions(door_p_open=0.7, p_open=(("lab_door", 0.6),)))
    assert [(s.id, s.p_open) for s in spec.switches] == [("lab_door", 0.25)]


def test_rmf_one_way_door_is_a_directed_switch() -> None:
    doc = rmf_doc()
    del doc["levels"]["L1"]["lanes"][5]
    spec = rmf.parse_nav_graph(doc)
    assert [(s.id, s.source, s.target, s.directed) for s in spec.switches] == [("lab_door", "C", "D", True)]


def test_rmf_sidecar_prior_beats_the_default_and_loses_to_the_lane() -> None:
    spec = rmf.parse_nav_graph(rmf_doc(), options=ImportOptions(door_p_open=0.7, p_open=(("lab_door", 0.6),)))
    assert [(s.id, s.p_open) for s in spec.switches] == [("lab_door", 0.6)]


def test_rmf_door_lanes_that_disagree_on_p_open_are_a_problem() -> None:
    doc = rmf_doc()
    doc["levels"]["L1"]["lanes"][5][2]["p_open"] = 0.5  # the reverse lane now disagrees
    assert rmf_problems(doc) == [
        (
            "$.levels.L1.lanes[5]",
            "door 'lab_door' has p_open 0.5 here and 0.9 at $.levels.L1.lanes[4]: one door has one prior",
        )
    ]


def test_rmf_door_on_two_lane_pairs_is_one_switch() -> None:
    """One door crossed by the lanes C<->D and D<->A (valid in RMF) is ONE switch: the first pair
    is its own connection, the second one of its ``lanes``; the lane indices (4, 5 and the two
    appended lanes, 8 and 9) stay with the connection that walks them."""
    doc = rmf_doc()
    doc["levels"]["L1"]["lanes"] += [[3, 0, {"door_name": "lab_door"}], [0, 3, {"door_name": "lab_door"}]]
    warnings: list[Problem] = []
    spec = rmf.parse_nav_graph(doc, options=NO_EVENTS, warnings=warnings)
    assert warnings == []
    (s,) = spec.switches
    assert (s.id, s.source, s.target, s.directed, s.p_open) == ("lab_door", "C", "D", False, 0.9)
    assert s.origin is not None and (s.origin.ids, s.origin.back, s.origin.door) == (["4"], ["5"], "lab_door")
    (lane,) = s.lanes
    assert (lane.source, lane.target, lane.directed) == ("D", "A", False)
    assert lane.origin is not None and (lane.origin.ids, lane.origin.back) == (["8"], ["9"])
    assert lane.weight == pytest.approx(math.dist((3.0, 6.0), (0.0, 0.0)) / ImportOptions().vehicle_speed)
    g = UGraph(spec)
    (info,) = g.switches
    assert [g.vertex_ids[v] for v in info.ends] == ["C", "D", "A"]  # observed at every end


@pytest.mark.parametrize(
    ("edit", "path", "needle"),
    [
        (lambda d: d["levels"]["L1"]["lanes"].append([0, 9]), "$.levels.L1.lanes[8][1]", "no vertex 9"),
        (lambda d: d["levels"]["L1"]["lanes"].append([2, 2]), "$.levels.L1.lanes[8]", "to itself"),
        (lambda d: d["levels"]["L1"]["lanes"].append(["a", 1]), "$.levels.L1.lanes[8]", "vertex indices"),
        (lambda d: d["levels"]["L1"]["lanes"].append([True, 1]), "$.levels.L1.lanes[8]", "vertex indices"),
        (
            lambda d: d["levels"]["L1"]["lanes"][0][2].update(speed_limit=-1),
            "$.levels.L1.lanes[0][2].speed_limit",
            ">= 0",
        ),
        (
            lambda d: d["levels"]["L1"]["lanes"][4][2].update(door_name=3),
            "$.levels.L1.lanes[4][2].door_name",
            "non-empty",
        ),
        (
            lambda d: d["levels"]["L1"]["lanes"][4][2].update(p_open=2),
            "$.levels.L1.lanes[4][2].p_open",
            "[0, 1]",
        ),
        (lambda d: d["levels"]["L1"]["lanes"][0].append({}), "$.levels.L1.lanes[0][2]", "options object"),
        (
            lambda d: d["levels"]["L1"]["lanes"][0][2].update(p_open=0.5),
            "$.levels.L1.lanes[0][2].p_open",
            "door_name",
        ),
        (
            lambda d: d["levels"]["L2"]["vertices"][1][2].update(name="A"),
            "$.levels.L2.vertices[1][2].name",
            "duplicate vertex name 'A' (first at $.levels.L1.vertices[0])",
        ),
        (lambda d: d["levels"]["L2"]["vertices"].append([1.0]), "$.levels.L2.vertices[3]", "expected [x, y"),
        (
            lambda d: d["levels"]["L2"]["vertices"].append([1.0, float("nan")]),
            "$.levels.L2.vertices[3]",
            "finite numbers",
        ),
        (
            lambda d: d["levels"]["L2"]["vertices"][1][2].update(name=5),
            "$.levels.L2.vertices[1][2].name",
            "must be a string",
        ),
        (
            lambda d: d["levels"]["L1"]["vertices"][2].__setitem__(slice(0, 2), [0.0, 0.0]),
            "$.levels.L1.lanes[2]",
            "has length 0",
        ),
        (
            lambda d: d["levels"]["L2"]["vertices"][0].__setitem__(slice(0, 2), [3.0, 6.5]),
            "$.levels.L2.vertices[0]",
            "lift 'lift_a': its waypoints are 0.500 m apart",
        ),
        (lambda d: d["levels"].update(L3=[1]), "$.levels.L3", "expected an object"),
        (lambda d: d["levels"]["L2"].update(lanes={}), "$.levels.L2.lanes", "expected an array"),
    ],
)
def test_rmf_problems_are_reported_at_their_path(edit: Any, path: str, needle: str) -> None:
    doc = rmf_doc()
    edit(doc)
    found = rmf_problems(doc)
    assert any(p == path and needle in m for p, m in found), found


def test_rmf_duplicate_generated_id_is_reported_at_the_vertex() -> None:
    doc = rmf_doc()
    doc["levels"]["L1"]["vertices"][2][2]["name"] = "L2:2"  # the id of L2's unnamed vertex
    found = rmf_problems(doc)
    assert found == [
        ("$.levels.L2.vertices[2]", "duplicate vertex id 'L2:2' (first at $.levels.L1.vertices[2])")
    ]


@pytest.mark.parametrize(
    ("doc", "path"),
    [([], "$"), ({}, "$.levels"), ({"levels": [1]}, "$.levels"), ({"levels": {}}, "$.levels")],
)
def test_rmf_malformed_documents(doc: Any, path: str) -> None:
    assert rmf_problems(doc)[0][0] == path


@pytest.mark.parametrize(
    "options",
    [
        {"door_p_open": 1.5},
        {"door_p_open": float("nan")},
        {"vehicle_speed": 0},
        {"lift_move_s": -1},
        {"p_open": {"d": 2}},
        {"frames": {"f": [1, 2]}},
        {"no_such": 1},
    ],
)
def test_bad_import_options(options: dict[str, Any]) -> None:
    with pytest.raises(InvalidRequest):
        ImportOptions().updated(options)


def test_rmf_from_json_text() -> None:
    spec = rmf.loads(json.dumps(rmf_doc()))
    assert spec.switches[0].id == "lab_door"
