"""A move names the robot's own edges: ``Action.edge_ids`` and the blocked ids on upstream Nav2 graphs.

The expected ids come from the upstream file itself, read here as plain JSON (``startid`` and
``endid`` of each edge feature, the ``open_door`` operation of a door), not from the importer.
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

import msgspec
import pytest

from planner_svc.fleet.driver import SyncDriver
from planner_svc.messages import Action, AssignTask, NextAction, SwitchObs, TaskAssigned
from planner_svc.model import load_map
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.robots import blocked_edge_ids, path_edge_ids, route_legs
from tests.paths import DATA, EXAMPLES

NAV2 = DATA / "upstream" / "nav2"


def raw_edges(path: Path) -> dict[str, tuple[str, str, dict[str, Any]]]:
    """Edge id -> (startid, endid, properties), straight from the file's features."""
    out = {}
    for f in json.loads(path.read_text())["features"]:
        p = f["properties"]
        if "startid" in p:
            out[str(p["id"])] = (str(p["startid"]), str(p["endid"]), p)
    return out


def drive(path: Path, start: str, goal: str, *obs: SwitchObs) -> Action:
    d = SyncDriver()
    d.load("m", path)
    assert isinstance(d.request("r", AssignTask("m", start, goal)), TaskAssigned)
    a = d.request("r", NextAction(start, obs))
    assert isinstance(a, Action) and a.kind == "move", a
    return a


@pytest.mark.parametrize(
    ("name", "start", "goal"),
    [("sample_graph", "2", "6"), ("sample_graph", "8", "0"), ("warehouse_graph", "", "")],
)
def test_move_names_the_files_own_edge_ids(name: str, start: str, goal: str) -> None:
    path = NAV2 / f"{name}.geojson"
    raw = raw_edges(path)
    if not start:  # the warehouse: its first and last node, a long route
        g = load_map(path)
        start, goal = g.vertex_ids[0], g.vertex_ids[-1]
    a = drive(path, start, goal)
    assert a.path[0] == start and len(a.path) >= 3
    # one file edge per hop, and it is the file's edge from this vertex to the next
    assert len(a.edge_ids) == len(a.path) - 1
    for (u, v), eid in zip(itertools.pairwise(a.path), a.edge_ids, strict=True):
        assert raw[eid][:2] == (u, v), (eid, u, v)
    assert a.closed_edge_ids == ()


def test_the_unknown_door_and_then_the_closed_door_are_named() -> None:
    path = NAV2 / "sample_graph.geojson"
    doors = sorted(k for k, (_, _, p) in raw_edges(path).items() if "open_door" in p.get("operations", {}))
    assert doors == ["9"]
    a = drive(path, "8", "0")  # not yet seen
    assert (a.unknown_edge_ids, a.closed_edge_ids) == (("9",), ())
    g = load_map(path)
    (sw,) = g.spec.switches
    b = drive(path, "0", "8", SwitchObs(sw.id, False))  # seen closed at its end
    assert (b.unknown_edge_ids, b.closed_edge_ids) == ((), ("9",))


def test_a_known_open_door_is_walked_and_a_closed_one_is_not() -> None:
    path = NAV2 / "sample_graph.geojson"
    g = load_map(path)
    bit = 1 << g.switch_index(g.spec.switches[0].id)
    hop = [g.vertex("0"), g.vertex("1")]
    with pytest.raises(Exception, match="no connection"):  # 0 -> 1 only through the door
        route_legs(g, ["1", "3"])
    assert path_edge_ids(g, hop, Knowledge(bit, bit)) == ("9",)
    assert blocked_edge_ids(g, Knowledge(bit, bit)) == ((), ())
    assert blocked_edge_ids(g, Knowledge(bit, 0)) == (("9",), ())


def test_maps_without_file_ids_send_what_old_clients_know() -> None:
    d = SyncDriver()
    d.load("office", EXAMPLES / "office.json")
    g = load_map(EXAMPLES / "office.json")
    assert isinstance(d.request("r", AssignTask("office", g.vertex_ids[0], g.vertex_ids[-1])), TaskAssigned)
    start = g.vertex_ids[0]
    seen = tuple(
        SwitchObs(s.id, True) for s in g.switches if g.vertex_ids[s.u] == start or g.vertex_ids[s.v] == start
    )
    a = d.request("r", NextAction(start, seen))
    assert isinstance(a, Action) and a.kind == "move"
    wire = msgspec.json.decode(msgspec.json.encode(a))
    assert not {"edge_ids", "closed_edge_ids", "unknown_edge_ids"} & set(wire)


# ---------------------------------------------------------------------------------------------
# poses: a move says where each vertex of its path is (issue 18, item 2)

RMF = DATA / "upstream" / "rmf"


def rmf_poses(path: Path) -> dict[str, tuple[float, float, str]]:
    """Vertex id -> (x, y, level), straight from the nav-graph YAML (names, else ``LEVEL:INDEX``)."""
    import yaml

    out = {}
    for level, lv in yaml.safe_load(path.read_text())["levels"].items():
        for k, item in enumerate(lv.get("vertices") or []):
            name = (item[2] if len(item) > 2 else {}).get("name") or f"{level}:{k}"
            out[name] = (float(item[0]), float(item[1]), level)
    return out


def test_a_move_carries_the_poses_of_its_vertices_on_an_rmf_graph() -> None:
    path = RMF / "office_0.yaml"
    want = rmf_poses(path)
    a = drive(path, "pantry", "supplies")
    assert len(a.poses) == len(a.path) >= 2
    for vid, pose in zip(a.path, a.poses, strict=True):
        x, y, level = want[vid]
        assert pose.level == level
        assert abs(pose.x - x) <= 0.1 and abs(pose.y - y) <= 0.1  # (a lift's waypoints: their mean)


def test_a_move_carries_the_poses_of_its_nodes_on_a_nav2_graph() -> None:
    path = NAV2 / "sample_graph.geojson"
    nodes = {
        str(f["properties"]["id"]): (f["geometry"]["coordinates"], f["properties"].get("frame"))
        for f in json.loads(path.read_text())["features"]
        if f["geometry"]["type"] == "Point"
    }
    a = drive(path, "2", "6")
    assert [(p.x, p.y) for p in a.poses] == [tuple(nodes[v][0]) for v in a.path]
    wire = msgspec.json.decode(msgspec.json.encode(a))
    assert [list(p.values())[:2] for p in wire["poses"]] == [nodes[v][0] for v in a.path]


def test_replays_of_older_recordings_answer_without_poses() -> None:
    from planner_svc.fleet.jobs import EngineConfig
    from planner_svc.record.format import config_from_json

    old = '{"conflict_policy": "first", "objective": "safe", "semantics": 2}'
    assert config_from_json(old, None, "old").action_poses is False
    assert config_from_json('{"action_poses": true, "semantics": 2}', None, "new").action_poses is True
    for poses in (False, True):
        d = SyncDriver(config=EngineConfig(action_poses=poses))
        d.load("m", NAV2 / "sample_graph.geojson")
        assert isinstance(d.request("r", AssignTask("m", "2", "6")), TaskAssigned)
        a = d.request("r", NextAction("2", ()))
        assert isinstance(a, Action) and a.kind == "move"
        assert ("poses" in msgspec.json.decode(msgspec.json.encode(a))) is poses


def test_a_map_without_positions_sends_no_poses() -> None:
    d = SyncDriver()
    d.load("f", EXAMPLES / "figure2.json")
    g = load_map(EXAMPLES / "figure2.json")
    assert any(v.x is None for v in g.spec.vertices)
    assert isinstance(d.request("r", AssignTask("f", "A", "B")), TaskAssigned)
    seen = tuple(SwitchObs(s.id, True) for s in g.switches if "A" in (g.vertex_ids[s.u], g.vertex_ids[s.v]))
    a = d.request("r", NextAction("A", seen))
    assert isinstance(a, Action) and a.kind == "move" and a.poses == ()
