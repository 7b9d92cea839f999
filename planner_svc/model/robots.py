"""What a robot's own stack needs from a plan, and what its events mean for the plan.

Pure functions over a compiled map (:class:`~planner_svc.model.ugraph.UGraph`):

- :func:`route_legs` turns a vertex path (an ``Action``'s ``path``) into legs that name the
  source file's own edge or lane ids and the vertices' poses, so that a Nav2
  ``ComputeAndTrackRoute`` (start and goal node ids, the edge ids to expect) or an Open-RMF
  lane sequence can be formed without looking anything up.
- :func:`switch_reports` maps an event of the robot's stack to switch reports (``SwitchReport
  {switch, open}``):

  ===================================================  ==========================================
  event                                                reports
  ===================================================  ==========================================
  Nav2 ``adjust_edges`` (``DynamicEdges``):             each switch that a closed edge id belongs
  ``closed_edges``, ``opened_edges``                   to: closed; an opened edge's: open
  Nav2 route tracking: ``rerouted`` / a blocked edge   the blocked edge's switch: closed
  (collision monitor, ``REROUTE_REQUIRED`` ids)
  Open-RMF ``DoorState`` ``MODE_OPEN`` (2)             every switch of that door: open
  Open-RMF ``DoorState`` ``MODE_OFFLINE`` (3)          every switch of that door: closed (it will
                                                       not open on request)
  Open-RMF ``DoorState`` CLOSED (0), MOVING (1),       nothing: an automated door that is closed
  UNKNOWN (4)                                          opens on request; it is not blocked
  Open-RMF ``LaneRequest`` ``close_lanes`` /           the switch of each lane index: closed /
  ``open_lanes``                                       open
  ===================================================  ==========================================

  An edge or lane of a certain connection gives no report (planner-svc treats it as always
  open; a closure of one is a map change); an id that is not in the map is an error.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

from planner_svc.errors import InvalidRequest
from planner_svc.model.spec import Edge, Switch, Vertex
from planner_svc.model.ugraph import UGraph


class Pose(NamedTuple):
    """A vertex's position in the source file's frame, and its level or frame if it has one."""

    x: float
    y: float
    level: str | None


class Leg(NamedTuple):
    """One hop of a path: the file's edge/lane ids walked, and the poses of its two ends."""

    edge_ids: tuple[str, ...]
    poses: tuple[Pose | None, Pose | None]


def _pose(v: Vertex) -> Pose | None:
    return None if v.x is None or v.y is None else Pose(v.x, v.y, v.level)


def _hop(graph: UGraph, a: str, b: str) -> tuple[str, ...]:
    """File ids of the cheapest connection ``a`` -> ``b`` (certain before a switch, then map order)."""
    best: tuple[float, int, int, tuple[str, ...]] | None = None
    conns: list[Edge | Switch] = [*graph.spec.edges, *graph.spec.switches]
    for k, c in enumerate(conns):
        kind = 0 if isinstance(c, Edge) else 1
        if (c.source, c.target) == (a, b):
            ids = tuple(c.origin.ids) if c.origin else ()
        elif not c.directed and (c.target, c.source) == (a, b):
            ids = tuple(c.origin.back) if c.origin else ()
        else:
            continue
        key = (c.weight, kind, k, ids)
        if best is None or key[:3] < best[:3]:
            best = key
    if best is None:
        raise InvalidRequest(f"no connection from {a!r} to {b!r} in the map")
    return best[3]


def route_legs(graph: UGraph, vertex_path: Sequence[str]) -> list[Leg]:
    """One :class:`Leg` per hop of ``vertex_path`` (vertex ids, as in an ``Action``).

    Raises :class:`~planner_svc.errors.UnknownVertex` or ``InvalidRequest`` (no connection).
    """
    for v in vertex_path:
        graph.vertex(v)
    by_id = {v.id: v for v in graph.spec.vertices}
    return [
        Leg(_hop(graph, a, b), (_pose(by_id[a]), _pose(by_id[b]))) for a, b in itertools.pairwise(vertex_path)
    ]


@dataclass(frozen=True, slots=True)
class EdgesChanged:
    """Nav2 ``DynamicEdges`` request, or its route tracker's blocked edges (``opened`` empty)."""

    closed: tuple[str, ...] = ()
    opened: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class DoorState:
    """Open-RMF ``rmf_door_msgs/DoorState``: ``door_name`` and ``current_mode.value``."""

    door: str
    mode: int


@dataclass(frozen=True, slots=True)
class LaneRequest:
    """Open-RMF ``rmf_fleet_msgs/LaneRequest``: lane indices to open and to close."""

    open_lanes: tuple[int, ...] = ()
    close_lanes: tuple[int, ...] = ()


DOOR_OPEN, DOOR_OFFLINE = 2, 3
Event = EdgesChanged | DoorState | LaneRequest


def switch_reports(graph: UGraph, event: Event) -> list[tuple[str, bool]]:
    """``(switch id, open)`` for an event of the robot's stack, in map order; see the table above.

    Raises :class:`~planner_svc.errors.InvalidRequest` for an edge, lane or door not in the map.
    """
    by_ref: dict[str, list[str]] = {}
    by_door: dict[str, list[str]] = {}
    certain: set[str] = set()
    for e in graph.spec.edges:
        if e.origin:
            certain.update(e.origin.ids + e.origin.back)
    for s in graph.spec.switches:
        if s.origin:
            for r in s.origin.ids + s.origin.back:
                by_ref.setdefault(r, []).append(s.id)
            if s.origin.door:
                by_door.setdefault(s.origin.door, []).append(s.id)
    out: dict[str, bool] = {}

    def refs(ids: Sequence[str], status: bool, what: Literal["edge", "lane"]) -> None:
        for r in ids:
            if r not in by_ref and r not in certain:
                raise InvalidRequest(f"unknown {what} {r!r}: not in the map's source file")
            for sid in by_ref.get(r, []):
                out[sid] = status

    if isinstance(event, EdgesChanged):
        refs(event.opened, True, "edge")
        refs(event.closed, False, "edge")
    elif isinstance(event, LaneRequest):
        refs([str(i) for i in event.open_lanes], True, "lane")
        refs([str(i) for i in event.close_lanes], False, "lane")
    else:
        if event.door not in by_door:
            raise InvalidRequest(f"unknown door {event.door!r}: no switch of the map is that door")
        if event.mode in (DOOR_OPEN, DOOR_OFFLINE):
            for sid in by_door[event.door]:
                out[sid] = event.mode == DOOR_OPEN
    order = {s.id: i for i, s in enumerate(graph.spec.switches)}
    return sorted(out.items(), key=lambda kv: order[kv[0]])
