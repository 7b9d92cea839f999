"""What a robot's own stack needs from a plan, and what its events mean for the plan.

Pure functions over a compiled map (:class:`~planner_svc.model.ugraph.UGraph`):

- :func:`route_legs` turns a vertex path (an ``Action``'s ``path``) into legs that name the
  source file's own edge or lane ids and the vertices' poses, so that a Nav2
  ``ComputeAndTrackRoute`` (start and goal node ids, the edge ids to expect) or an Open-RMF
  lane sequence can be formed without looking anything up.  A hop names the connection the
  route uses: the cheapest certain one or switch known open (with no knowledge: any switch).
- :func:`path_edge_ids` and :func:`blocked_edge_ids` give the same for the wire ``Action``
  (``edge_ids``; ``closed_edge_ids`` and ``unknown_edge_ids``: the file ids of the switches
  known closed and of those not yet observed, which a Nav2 client closes with
  ``adjust_edges`` before it sends ``ComputeAndTrackRoute`` from ``path[0]`` to ``path[-1]``,
  so that Nav2 keeps to the leg).  Both are memoised per map digest (and knowledge).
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

import contextlib
import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, NamedTuple

from planner_svc.errors import InvalidRequest
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.spec import Edge, Lane, Switch, Vertex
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


class _Hops(NamedTuple):
    """A map's connections by vertex pair, for naming a path's file edges quickly."""

    pairs: dict[tuple[int, int], tuple[tuple[int, tuple[str, ...]], ...]]
    """``(a, b)`` -> the connections ``a -> b``, cheapest first (certain before a switch, then
    map order): ``(switch index or -1, file ids walked a -> b)``."""
    switch_ids: tuple[tuple[str, ...], ...]
    """Per switch, every file id it stands for (both directions, file order, no repeats)."""
    has_ids: bool
    """Whether any connection names a file id (an imported map)."""


_HOPS: dict[str, _Hops] = {}
_BLOCKED: dict[tuple[str, int, int], tuple[tuple[str, ...], tuple[str, ...]]] = {}
_CACHE = 32  # maps whose tables are kept (a small bounded memo keyed by the map's digest)


def _hops(graph: UGraph) -> _Hops:
    h = _HOPS.get(graph.digest)
    if h is not None:
        return h
    cand: dict[tuple[int, int], list[tuple[float, int, int, int, tuple[str, ...]]]] = {}
    conns: list[tuple[int, Edge | Switch | Lane]] = [(-1, e) for e in graph.spec.edges]
    conns += [(i, c) for i, s in enumerate(graph.spec.switches) for c in s.connections()]
    has_ids = False
    for k, (sw, c) in enumerate(conns):
        kind = 0 if sw < 0 else 1
        a, b = graph.index[c.source], graph.index[c.target]
        o = c.origin
        has_ids = has_ids or bool(o and (o.ids or o.back))
        cand.setdefault((a, b), []).append((c.weight, kind, k, sw, tuple(o.ids) if o else ()))
        if not c.directed:
            cand.setdefault((b, a), []).append((c.weight, kind, k, sw, tuple(o.back) if o else ()))
    pairs = {ab: tuple((x[3], x[4]) for x in sorted(v, key=lambda x: x[:3])) for ab, v in cand.items()}
    switch_ids = tuple(
        tuple(dict.fromkeys(r for c in s.connections() if c.origin for r in (*c.origin.ids, *c.origin.back)))
        for s in graph.spec.switches
    )
    h = _Hops(pairs, switch_ids, has_ids)
    if len(_HOPS) >= _CACHE:
        with contextlib.suppress(KeyError, StopIteration, RuntimeError):  # (another thread evicted)
            _HOPS.pop(next(iter(_HOPS)))
    _HOPS[graph.digest] = h
    return h


def _hop(graph: UGraph, h: _Hops, a: int, b: int, on: int | None) -> tuple[str, ...]:
    """File ids of the connection ``a`` -> ``b`` that a route takes: the cheapest usable one
    (certain, or a switch open in ``on``; with ``on`` None every switch counts as usable)."""
    cands = h.pairs.get((a, b))
    if not cands:
        raise InvalidRequest(
            f"no connection from {graph.vertex_ids[a]!r} to {graph.vertex_ids[b]!r} in the map"
        )
    for sw, ids in cands:
        if sw < 0 or on is None or on >> sw & 1:
            return ids
    return cands[0][1]  # (no usable one: a stale route; name the cheapest)


def route_legs(graph: UGraph, vertex_path: Sequence[str], knowledge: Knowledge | None = None) -> list[Leg]:
    """One :class:`Leg` per hop of ``vertex_path`` (vertex ids, as in an ``Action``).

    A hop names the cheapest connection the route can use: a certain one, or a switch known
    open in ``knowledge`` (with ``knowledge`` None: any switch).  Raises
    :class:`~planner_svc.errors.UnknownVertex` or ``InvalidRequest`` (no connection).
    """
    idx = [graph.vertex(v) for v in vertex_path]
    h = _hops(graph)
    on = None if knowledge is None else knowledge.on
    vs = graph.spec.vertices
    return [Leg(_hop(graph, h, a, b, on), (_pose(vs[a]), _pose(vs[b]))) for a, b in itertools.pairwise(idx)]


def path_edge_ids(graph: UGraph, path: Sequence[int], knowledge: Knowledge) -> tuple[str, ...]:
    """The file edge or lane ids that a route through vertex indices ``path`` walks, in order
    (:func:`route_legs` flattened; empty for a map without file ids).  For ``Action.edge_ids``."""
    h = _hops(graph)
    if not h.has_ids:
        return ()
    on = knowledge.on
    out: list[str] = []
    for a, b in itertools.pairwise(path):
        out.extend(_hop(graph, h, a, b, on))
    return tuple(out)


def blocked_edge_ids(graph: UGraph, knowledge: Knowledge) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The file ids of the switches known closed, and of those whose status is unknown (map
    order), for ``Action.closed_edge_ids`` and ``unknown_edge_ids``: a robot's route planner
    (Nav2 ``adjust_edges``) blocks both so that it keeps to the planned leg."""
    h = _hops(graph)
    if not h.has_ids:
        return (), ()
    key = (graph.digest, knowledge.known, knowledge.on)
    got = _BLOCKED.get(key)
    if got is not None:
        return got
    closed: list[str] = []
    unknown: list[str] = []
    known, on = knowledge.known, knowledge.on
    for i, ids in enumerate(h.switch_ids):
        if not known >> i & 1:
            unknown.extend(ids)
        elif not on >> i & 1:
            closed.extend(ids)
    got = (tuple(dict.fromkeys(closed)), tuple(dict.fromkeys(unknown)))
    if len(_BLOCKED) >= 8 * _CACHE:
        with contextlib.suppress(KeyError, StopIteration, RuntimeError):
            _BLOCKED.pop(next(iter(_BLOCKED)))
    _BLOCKED[key] = got
    return got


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
        for c in s.connections():  # a report on any lane of a switch is a report on the switch
            if c.origin:
                for r in c.origin.ids + c.origin.back:
                    by_ref.setdefault(r, []).append(s.id)
        if s.origin and s.origin.door:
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
