"""Export round trips (Nav2, GeoJSON, Open-RMF), route legs and the robot-event mapping."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import yaml

from planner_svc.cli import main
from planner_svc.errors import InvalidRequest, MapError
from planner_svc.model import UGraph, load_map, nav2, rmf
from planner_svc.model.export import to_geojson, to_rmf
from planner_svc.model.importopts import ImportOptions
from planner_svc.model.robots import DoorState, EdgesChanged, LaneRequest, Pose, route_legs, switch_reports
from planner_svc.model.spec import MapSpec
from tests.paths import DATA

UP = DATA / "upstream"
MAPS = [
    DATA / "maps" / "nav2_figure2.geojson",
    UP / "nav2" / "warehouse_graph.geojson",
    UP / "nav2" / "depot_graph.geojson",
    UP / "rmf" / "office_0.yaml",
    UP / "rmf" / "clinic_0.yaml",
    UP / "rmf" / "hotel_1.yaml",
    UP / "rmf" / "campus_0.yaml",
]


def structure(spec: MapSpec, rename: dict[str, str] | None = None) -> list[tuple[Any, ...]]:
    """Every usable direction of every connection: (from, to, weight, p_open or None), sorted."""
    r = rename or {}
    out = []
    for c in [*spec.edges, *spec.switches]:
        p = getattr(c, "p_open", None)
        for a, b in [(c.source, c.target)] + ([] if c.directed else [(c.target, c.source)]):
            out.append((r.get(a, a), r.get(b, b), round(c.weight, 9), p))
    return sorted(out, key=repr)


@pytest.mark.parametrize("path", MAPS, ids=lambda p: p.name)
def test_geojson_and_nav2_exports_round_trip(path: Path) -> None:
    spec = load_map(path).spec
    back = nav2.parse_geojson(json.loads(json.dumps(to_geojson(spec, nav2=False))))
    assert [v.id for v in back.vertices] == [v.id for v in spec.vertices]
    assert structure(back) == structure(spec)
    doc = to_geojson(spec, nav2=True)
    nodes = [f for f in doc["features"] if f["geometry"]["type"] == "Point"]
    assert all(isinstance(f["properties"]["id"], int) and f["properties"]["id"] >= 0 for f in nodes)
    back = nav2.parse_geojson(doc)
    rename = {
        str(f["properties"]["id"]): f["properties"]
        .get("metadata", {})
        .get("planner_id", str(f["properties"]["id"]))
        for f in nodes
    }
    assert structure(back, rename) == structure(spec)


@pytest.mark.parametrize("path", MAPS, ids=lambda p: p.name)
def test_rmf_export_round_trips_with_the_same_options(path: Path) -> None:
    spec = load_map(path).spec
    # Nav2 maps: fast enough for every weight, and doors without Open-RMF's event times
    opts = ImportOptions(vehicle_speed=100.0, door_open_s=0.0, door_close_s=0.0)
    if path.suffix == ".yaml":
        opts = ImportOptions()
    doc = to_rmf(spec, opts)
    back = rmf.parse_nav_graph(yaml.safe_load(yaml.safe_dump(doc)), options=opts)
    assert [v.id for v in back.vertices] == [v.id for v in spec.vertices] or path.suffix != ".yaml"
    assert {v.id for v in back.vertices} == {v.id for v in spec.vertices}
    assert structure(back) == structure(spec)


def test_rmf_export_refuses_what_rmf_cannot_say() -> None:
    spec = load_map(DATA / "maps" / "nav2_figure2.geojson").spec  # A-B costs 9 over sqrt(58) m
    with pytest.raises(MapError) as info:
        to_rmf(spec, ImportOptions(vehicle_speed=0.5))
    assert any("faster than the vehicle" in p.message for p in info.value.problems)


def test_export_statuses_and_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "o.geojson"
    src = str(UP / "rmf" / "office_0.yaml")
    assert main(["export", src, "--to", "nav2", "-o", str(out), "--status", "coe_door=closed"]) == 0
    doc = json.loads(out.read_text())
    md = [
        f["properties"]["metadata"]
        for f in doc["features"]
        if "p_open" in f["properties"].get("metadata", {})
    ]
    assert {m["planner_connection"]: m.get("status") for m in md} == {
        "hardware_door": None,
        "coe_door": "closed",
    }
    assert main(["validate", str(out)]) == 0
    assert main(["export", src, "--to", "nav2", "-o", str(out), "--status", "nope=open"]) == 2
    assert "error [invalid_request]" in capsys.readouterr().err
    assert main(["export", src, "--to", "rmf", "-o", str(tmp_path / "x.yaml"), "--door-p-open", "0.3"]) == 0
    assert {s.p_open for s in load_map(tmp_path / "x.yaml").switches} == {0.3}


def test_plan_and_validate_take_import_options(capsys: pytest.CaptureFixture[str]) -> None:
    src = str(UP / "rmf" / "office_0.yaml")
    assert main(["validate", src, "--import-option", "door_p_open=2"]) == 2
    assert "door_p_open must be in [0, 1]" in capsys.readouterr().err
    assert main(["validate", str(UP / "nav2" / "aws_graph.geojson")]) == 0
    assert "warning:" in capsys.readouterr().err


def test_route_legs_name_the_file_edges_and_poses() -> None:
    g = load_map(DATA / "maps" / "nav2_figure2.geojson")
    legs = route_legs(g, ["0", "2", "3", "1"])
    assert [leg.edge_ids for leg in legs] == [("12",), ("14",), ("16",)]
    assert legs[0].poses == (Pose(0.0, 0.0, None), Pose(0.0, 2.0, None))
    back = route_legs(g, ["1", "3", "2"])  # the reverse directions: the reverse file edges
    assert [leg.edge_ids for leg in back] == [("17",), ("15",)]
    with pytest.raises(InvalidRequest):
        route_legs(g, ["0", "3"])


def test_rmf_legs_carry_levels_and_lane_indices() -> None:
    g = UGraph(rmf.load(UP / "rmf" / "clinic_0.yaml"))
    lift = next(e for e in g.spec.edges if e.origin and e.origin.lift)
    (leg,) = route_legs(g, [lift.source, lift.target])
    assert leg.poses[0] is not None and leg.poses[1] is not None
    assert (leg.poses[0].level, leg.poses[1].level) == ("L1", "L2") and len(leg.edge_ids) == 1


def test_robot_events_become_switch_reports() -> None:
    g = UGraph(rmf.load(UP / "rmf" / "hotel_1.yaml"))
    assert switch_reports(g, DoorState("L1_door5", 2)) == [("L1_door5", True)]  # one door, one switch
    assert switch_reports(g, DoorState("L1_door5", 3)) == [("L1_door5", False)]
    five = g.spec.switches[g.switch_index("L1_door5")]
    for c in five.connections():  # a report on any lane of the door is a report on the door
        assert c.origin is not None
        for lane in (*c.origin.ids, *c.origin.back):
            assert switch_reports(g, LaneRequest(close_lanes=(int(lane),))) == [("L1_door5", False)]
    assert switch_reports(g, DoorState("L1_door5", 0)) == []  # closed: it opens on request
    s = g.spec.switches[0]
    assert s.origin is not None
    lane = int(s.origin.ids[0])
    assert switch_reports(g, LaneRequest(close_lanes=(lane,))) == [(s.id, False)]
    with pytest.raises(InvalidRequest):
        switch_reports(g, DoorState("nope", 2))
    n = load_map(UP / "nav2" / "sample_graph.geojson")
    certain = next(e for e in n.spec.edges if e.origin).origin
    assert certain is not None
    opened = (certain.ids[0],)  # a certain edge: no report
    assert switch_reports(n, EdgesChanged(closed=("9",), opened=opened)) == [(n.spec.switches[0].id, False)]
    with pytest.raises(InvalidRequest):
        switch_reports(n, EdgesChanged(closed=("999",)))
    assert math.isfinite(n.switches[0].weight)
