"""An agent that drives a Nav2 robot with planner-svc: the mapping of issue 18, item 2, in use.

Each answer of the service becomes the two calls a Nav2 client makes, and what the robot's
stack reports becomes switch observations (``planner_svc.model.robots``):

1. ``Action.closed_edge_ids`` + ``Action.unknown_edge_ids`` -> the route server's
   ``adjust_edges`` (``DynamicEdges``: close those, reopen every other door edge), so that Nav2
   never routes through a door nobody has seen;
2. ``ComputeAndTrackRoute`` from node ``path[0]`` to ``path[-1]`` (Nav2 node ids are the
   vertex ids of the move);
3. arrived there, the door edges the robot sees at its node (open or blocked, as Nav2's
   ``adjust_edges`` or its tracker's blocked edges would say) -> ``switch_reports`` -> the
   observations of the next ``next`` request.

No ROS here: ``RouteServer`` stands in for Nav2's route server and the robot. It reads the
GeoJSON itself, as plain JSON (node and edge features, each edge's ``cost`` or node-to-node
length, a door's ``open_door`` operation), independently of planner-svc's importer, keeps the
true state of every door (the *world*) and refuses to drive through a closed one.

Run (an embedded service on a free loopback port, multicast scouting off)::

    python examples/nav2_agent.py                          # the office map, exported to Nav2
    python examples/nav2_agent.py --map FILE.geojson --from A --to B --closed DOOR_ID

``tests/integration/test_nav2_agent.py`` runs it in every world of a map and checks that the
mean cost the robot drove is the cost the service announced.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.bus.service import PlannerService
from planner_svc.client import PlannerClient, wait_for_service
from planner_svc.messages import SwitchObs
from planner_svc.model import load_map
from planner_svc.model.robots import EdgesChanged, switch_reports
from planner_svc.model.ugraph import UGraph

HERE = Path(__file__).resolve().parent
OFFICE = HERE.parent / "planner_svc" / "examples" / "office.json"


@dataclass
class NavEdge:
    id: str
    start: str
    end: str
    cost: float
    door: str | None


@dataclass
class RouteServer:
    """Nav2's route server and the robot, on the file's own nodes and edges (module doc)."""

    nodes: dict[str, tuple[float, float]]
    edges: list[NavEdge]
    world: Mapping[str, bool]
    """door id -> open: the truth, which only the robot's sensors see."""
    closed: set[str] = field(default_factory=set)
    driven: float = 0.0
    log: list[str] = field(default_factory=list)

    @classmethod
    def from_geojson(cls, path: Path, world: Mapping[str, bool]) -> RouteServer:
        features = json.loads(path.read_text())["features"]
        nodes = {
            str(f["properties"]["id"]): tuple(f["geometry"]["coordinates"][:2])
            for f in features
            if f["geometry"]["type"] == "Point"
        }
        edges = []
        for f in features:
            p = f["properties"]
            if "startid" not in p:
                continue
            a, b = str(p["startid"]), str(p["endid"])
            meta = p.get("metadata") or {}
            cost = p.get("cost")
            if cost is None or p.get("overridable", True) is not False:  # Nav2's DistanceScorer
                cost = math.dist(nodes[a], nodes[b]) / float(meta.get("speed_limit", 1.0))
            door = None  # a door: an open_door operation, or the p_open that planner-svc reads
            for op in _operations(p):
                if op.get("type") == "open_door":
                    door = str(op.get("door_id", p["id"]))
            if door is None and "p_open" in meta:
                door = str(meta.get("planner_connection") or "-".join(sorted((a, b))))
            edges.append(NavEdge(str(p["id"]), a, b, float(cost), door))
        return cls(nodes, edges, dict(world))

    # --- the route server's services ----------------------------------------------------------

    def adjust_edges(self, closed: Iterable[str], opened: Iterable[str]) -> None:
        self.closed |= set(closed)
        self.closed -= set(opened)

    def compute_and_track_route(self, start: str, goal: str) -> tuple[str, float]:
        """Drive the cheapest route ``start`` -> ``goal`` over the edges not closed; the node
        reached and the cost driven.  A closed door on the way stops the robot before it."""
        route = self._route(start, goal)
        if route is None:
            raise RuntimeError(f"no route {start} -> {goal} with edges {sorted(self.closed)} closed")
        at, cost = start, 0.0
        for e in route:
            if e.door is not None and not self.world[e.door]:
                self.log.append(f"  blocked at {at}: door edge {e.id} is closed")
                break
            at, cost = e.end, cost + e.cost
        self.driven += cost
        return at, cost

    # --- the robot's sensors ------------------------------------------------------------------

    def doors_seen(self, node: str) -> EdgesChanged:
        """The door edges at ``node`` as the robot sees them (open, or blocked)."""
        here = [e for e in self.edges if e.door is not None and node in (e.start, e.end)]
        return EdgesChanged(
            closed=tuple(e.id for e in here if not self.world[e.door or ""]),
            opened=tuple(e.id for e in here if self.world[e.door or ""]),
        )

    def _route(self, start: str, goal: str) -> list[NavEdge] | None:
        out: dict[str, list[NavEdge]] = {}
        for e in self.edges:
            if e.id not in self.closed:
                out.setdefault(e.start, []).append(e)
        best = {start: 0.0}
        prev: dict[str, NavEdge] = {}
        heap = [(0.0, start)]
        while heap:
            d, u = heapq.heappop(heap)
            if u == goal:
                path = []
                while u != start:
                    path.append(prev[u])
                    u = prev[u].start
                return path[::-1]
            if d > best[u]:
                continue
            for e in out.get(u, []):
                nd = d + e.cost
                if nd < best.get(e.end, math.inf):
                    best[e.end], prev[e.end] = nd, e
                    heapq.heappush(heap, (nd, e.end))
        return None


def _operations(props: dict[str, object]) -> list[dict[str, object]]:
    ops = props.get("operations")
    if isinstance(ops, dict):
        return [o for o in ops.values() if isinstance(o, dict)]
    return []


def drive(
    client: PlannerClient, graph: UGraph, nav2: RouteServer, map_id: str, start: str, goal: str
) -> tuple[list[str], float]:
    """One task, from ``start`` to ``goal``, through Nav2 (module doc): what was done, line by
    line, and the expected cost announced at assign."""
    lines = []
    door_edges = [e.id for e in nav2.edges if e.door is not None]

    def seen(node: str) -> tuple[SwitchObs, ...]:
        return tuple(SwitchObs(s, o) for s, o in switch_reports(graph, nav2.doors_seen(node)))

    summary = client.assign(map_id, start, goal)
    lines.append(f"assigned: expected cost {summary.summary.expected_cost:.2f} (before seeing anything)")
    at, obs = start, seen(start)
    for _ in range(10 * len(nav2.nodes) + 10):
        a = client.next_action(at, obs)
        if a.kind != "move":
            lines.append(f"at {at}: {a.kind}")
            announced = summary.summary.expected_cost
            return lines, math.inf if announced is None else announced
        blocked = set(a.closed_edge_ids) | set(a.unknown_edge_ids)
        nav2.adjust_edges(closed=blocked, opened=[e for e in door_edges if e not in blocked])
        at, cost = nav2.compute_and_track_route(a.path[0], a.path[-1])
        obs = seen(at)
        lines.append(
            f"adjust_edges(closed={sorted(blocked)}); ComputeAndTrackRoute({a.path[0]} -> "
            f"{a.path[-1]}): drove {cost:g}; sees {[(o.switch, o.open) for o in obs]}"
        )
    raise RuntimeError("the task did not end")


def office_as_nav2(folder: Path) -> Path:
    """The bundled office map written as a Nav2 route graph (``planner-svc export``)."""
    out = folder / "office.geojson"
    cmd = [sys.executable, "-m", "planner_svc", "export", str(OFFICE), "--to", "nav2", "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


@dataclass
class Drive:
    lines: list[str]
    announced: float
    """The expected cost the service announced at assign (before the robot saw anything)."""
    driven: float


def run(map_path: Path, start: str, goal: str, worlds: Iterable[Mapping[str, bool]]) -> list[Drive]:
    """An embedded service on a free loopback port; for each world a robot (its own copy of the
    map, so that what one robot learns is not another world's) driving through ``RouteServer``."""
    graph = load_map(map_path)
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    service_session = zenoh.open(make_config(mode="peer", listen=[endpoint]))
    agent_session = None
    svc = None
    out = []
    try:
        svc = PlannerService(service_session, prefix="nav2demo", workers=1).start()
        agent_session = zenoh.open(make_config(mode="client", connect=[endpoint]))
        wait_for_service(agent_session, prefix="nav2demo", timeout=120)
        for i, world in enumerate(worlds):
            nav2 = RouteServer.from_geojson(map_path, world)
            svc.load_map(f"site{i}", graph.spec)
            with PlannerClient(agent_session, f"robot{i}", prefix="nav2demo", timeout=120) as client:
                lines, announced = drive(client, graph, nav2, f"site{i}", start, goal)
            out.append(Drive(lines + nav2.log, announced, nav2.driven))
        return out
    finally:
        if svc is not None:
            svc.close()
        if agent_session is not None:
            close_session(agent_session)
        close_session(service_session)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", type=Path, help="a Nav2 route graph (default: the office map as Nav2)")
    ap.add_argument("--from", dest="start", help="start node id (default: the office's lobby, 0)")
    ap.add_argument("--to", dest="goal", help="goal node id (default: the office's lab, 5)")
    ap.add_argument("--closed", action="append", default=[], help="a door id that is closed (repeatable)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.map or office_as_nav2(Path(tmp))
        doors = {e.door for e in RouteServer.from_geojson(path, {}).edges if e.door is not None}
        world = {d: d not in args.closed for d in sorted(doors)}
        start = args.start or ("0" if args.map is None else "")
        goal = args.goal or ("5" if args.map is None else "")
        if not start or not goal:
            ap.error("--from and --to are needed with --map")
        print(f"map {path.name}: doors {world} (the world; the planner knows only p_open)")
        (d,) = run(path, start, goal, [world])
    print("\n".join(d.lines))
    print(f"driven: {d.driven:g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
