"""Importer for Open-RMF navigation graphs (the fleet adapter's nav-graph YAML).

The files that ``rmf_building_map_tools`` (``building_map_generator nav``) writes, read as the
fleet adapter's ``parse_graph`` reads them (``open-rmf/rmf_ros2`` at 9dedd0f7,
``rmf_fleet_adapter/src/rmf_fleet_adapter/agv/parse_graph.cpp``)::

    building_name: office                 # optional: names the map
    doors: {lab_door: {endpoints: [[x, y], [x, y]], map: L1}}   # read for the door names only
    lifts: {lift_a: {position: [x, y, yaw], dims: [w, d]}}
    levels:
      L1:
        vertices:                         # [x, y, {options}]; the options are optional
          - [0.0, 0.0, {name: lobby}]
          - [3.0, 6.0, {name: lab, lift: lift_a}]
        lanes:                            # [i, j, {options}]: a directed lane from i to j
          - [0, 1, {speed_limit: 0.5}]    # indices into this level's vertices
          - [1, 0, {door_name: lab_door}]

The convention:

- **Vertex ids**: a vertex's non-empty ``name`` (unique in the whole file, as the fleet adapter
  requires); an unnamed vertex is ``LEVEL:INDEX``.  Every vertex keeps its level (``level``) and
  position; the waypoints of one lift are moved to their mean, as the fleet adapter does.
- **Lanes are directed**.  A lane ``i -> j`` and a later lane ``j -> i`` with the same weight,
  door and ``p_open`` form one undirected connection; the map's ``origin.ids`` / ``origin.back``
  keep the fleet adapter's lane indices (global, in its order: levels in file order, a dock lane's
  extra lane before it, the lift lanes last), the numbers a ``LaneRequest`` uses.
- **Weight** = travel time in seconds: length / speed, where the speed is the vehicle's
  (``ImportOptions.vehicle_speed``), lowered by a lane's ``speed_limit`` if it is > 0 (with
  ``vehicle_accel``, the time of a trapezoidal profile), plus the lane's events as the fleet
  adapter times them: a door lane ``door_open_s + door_close_s``; a lane into a lift
  ``lift_enter_s``, out of one ``lift_exit_s``; a ``dock_name`` lane ``dock_s``.
- **Doors** are switches: a lane with a ``door_name`` is open with the lane's own ``p_open``
  option if it has one, else the sidecar's ``p_open`` for the door, else ``door_p_open``.  A door
  on one lane pair is one switch with the door's name as id.  A door on several lane pairs (valid
  in RMF) is one switch too: its first lane pair is the switch's own connection, the others are
  its ``lanes`` (one door, one status: open for all its lanes or closed for all, learnt at an
  end of any of them).  The lanes of one door must agree on ``p_open``.
- **Lifts**: the waypoints with the same ``lift`` option, in file order, are joined by
  undirected certain edges of weight ``lift_move_s`` (the fleet adapter's ``LiftMove`` lanes).
- Not imported: ``is_charger``, ``is_holding_point``, ``is_parking_spot``, ``mutex`` groups,
  ``orientation_constraint`` (a turn-in-place time is not modelled), ``merge_radius``.

:func:`parse_nav_graph` returns a validated :class:`~planner_svc.model.spec.MapSpec` and reports
every problem at its path in the YAML document (``$.levels.L1.lanes[3]``).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from planner_svc.errors import MapError, Problem
from planner_svc.model.importopts import ImportOptions
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits
from planner_svc.model.mapcheck import (
    Arc,
    check_counts,
    connections_document,
    decode_document,
    key_path,
    kind,
    pair_arcs,
    remap_problems,
    validate,
)
from planner_svc.model.spec import MapSpec

DEFAULT_DOOR_P_OPEN = ImportOptions().door_p_open
"""Prior that a door is open when nothing more specific says (an :class:`ImportOptions` field)."""


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _index(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _options(item: list[Any], n: int, path: str, problems: list[Problem]) -> dict[str, Any] | None:
    if len(item) <= n:
        return {}
    opts = item[n]
    if len(item) > n + 1 or not isinstance(opts, dict):
        problems.append(
            Problem(f"{path}[{n}]", f"expected an options object as the last element, got {kind(opts)}")
        )
        return None
    return opts


def travel_time(length: float, speed: float, accel: float | None) -> float:
    """Seconds to drive ``length`` metres at top speed ``speed`` (trapezoidal profile with ``accel``)."""
    if accel is None:
        return length / speed
    if length >= speed * speed / accel:
        return length / speed + speed / accel
    return 2.0 * math.sqrt(length / accel)


def _cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])


def diameter(points: list[tuple[float, float]]) -> float:
    """The largest distance between two of ``points`` (not empty), in O(n log n): the convex
    hull (Andrew's monotone chain), then rotating calipers over its antipodal pairs.  (All
    pairs would take quadratic time: a lift of 10,000 waypoints, a minute.)"""
    pts = sorted(set(points))
    if len(pts) <= 3:
        return max(math.dist(p, q) for p in pts for q in pts)
    lower: list[tuple[float, float]] = []
    upper: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and _cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in reversed(pts):
        while len(upper) >= 2 and _cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    hull = lower[:-1] + upper[:-1]  # counter-clockwise, no collinear points
    h = len(hull)
    if h <= 3:
        return max(math.dist(p, q) for p in hull for q in hull)
    best = 0.0
    j = 1
    for i in range(h):
        a, b = hull[i], hull[(i + 1) % h]
        while abs(_cross(a, b, hull[(j + 1) % h])) > abs(_cross(a, b, hull[j])):
            j = (j + 1) % h
        best = max(best, math.dist(a, hull[j]), math.dist(b, hull[j]))
    return best


def parse_nav_graph(
    doc: Any,
    source: str = "rmf",
    *,
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Convert a decoded Open-RMF nav graph into a validated :class:`MapSpec`.

    Raises :class:`MapError` listing every problem (paths into the nav-graph document); appends
    to ``warnings`` what is accepted but changed.
    """
    opts = options or ImportOptions()
    problems: list[Problem] = []
    if not isinstance(doc, dict):
        raise MapError([Problem("$", f"an Open-RMF nav graph must be an object, got {kind(doc)}")], source)
    levels = doc.get("levels")
    if not isinstance(levels, dict):
        raise MapError([Problem("$.levels", f"expected an object of levels, got {kind(levels)}")], source)

    n_vertices = n_lanes = 0
    for level in levels.values():
        if isinstance(level, dict):
            n_vertices += len(vs) if isinstance(vs := level.get("vertices"), list) else 0
            n_lanes += len(ls) if isinstance(ls := level.get("lanes"), list) else 0
    check_counts(n_vertices, n_lanes, source, limits)  # before anything is built (lift edges: below)

    vertices: list[dict[str, Any]] = []
    origins: dict[str, str] = {}
    named: dict[str, str] = {}
    lifts: dict[str, list[int]] = {}  # lift name -> indices into vertices, in file order
    lift_of: dict[str, str] = {}  # vertex id -> lift
    pending: list[tuple[str, int, int, dict[str, Any], str, int]] = []  # path, a, b, opts, level, lane no.
    lane_no = 0
    for level_key, level in levels.items():
        lname = str(level_key)
        lpath = key_path("$.levels", level_key)
        if not isinstance(level, dict):
            problems.append(Problem(lpath, f"level {lname!r}: expected an object, got {kind(level)}"))
            continue
        raw_vertices = level.get("vertices", [])
        raw_lanes = level.get("lanes", [])
        raw_vertices = [] if raw_vertices is None else raw_vertices
        raw_lanes = [] if raw_lanes is None else raw_lanes
        ids: list[int | None] = []
        if not isinstance(raw_vertices, list):
            problems.append(Problem(f"{lpath}.vertices", f"expected an array, got {kind(raw_vertices)}"))
            raw_vertices = []
        for k, item in enumerate(raw_vertices):
            path = f"{lpath}.vertices[{k}]"
            ids.append(None)
            if not (isinstance(item, list) and len(item) >= 2 and _number(item[0]) and _number(item[1])):
                problems.append(Problem(path, "expected [x, y, {options}] with finite numbers x and y"))
                continue
            vopts = _options(item, 2, path, problems)
            if vopts is None:
                continue
            name = vopts.get("name", "")
            if not isinstance(name, str):
                problems.append(Problem(f"{path}[2].name", f"the name must be a string, got {kind(name)}"))
                continue
            vid = name if name else f"{lname}:{k}"
            if name:
                if name in named:
                    problems.append(
                        Problem(f"{path}[2].name", f"duplicate vertex name {name!r} (first at {named[name]})")
                    )
                    continue
                named[name] = path
            lift = vopts.get("lift", "")
            if isinstance(lift, str) and lift:
                lifts.setdefault(lift, []).append(len(vertices))
                lift_of[vid] = lift
            ids[k] = len(vertices)
            vertex: dict[str, Any] = {"id": vid, "x": float(item[0]), "y": float(item[1]), "level": lname}
            if name:
                vertex["name"] = name
            origins[f"$.vertices[{len(vertices)}]"] = path
            vertices.append(vertex)

        if not isinstance(raw_lanes, list):
            problems.append(Problem(f"{lpath}.lanes", f"expected an array, got {kind(raw_lanes)}"))
            raw_lanes = []
        for k, item in enumerate(raw_lanes):
            path = f"{lpath}.lanes[{k}]"
            if not (isinstance(item, list) and len(item) >= 2 and _index(item[0]) and _index(item[1])):
                problems.append(Problem(path, "expected [i, j, {options}] with vertex indices i and j"))
                lane_no += 1
                continue
            i, j = item[0], item[1]
            ends: list[int | None] = []
            for pos, v in ((0, i), (1, j)):
                if not 0 <= v < len(ids):
                    problems.append(
                        Problem(f"{path}[{pos}]", f"no vertex {v} on level {lname!r} ({len(ids)} vertices)")
                    )
                else:
                    ends.append(ids[v])
            lopts = _options(item, 2, path, problems)
            a_ = ends[0] if len(ends) == 2 else None
            b_ = ends[1] if len(ends) == 2 else None
            has_event = bool((lopts or {}).get("door_name")) or any(
                e is not None and vertices[e]["id"] in lift_of for e in (a_, b_)
            )
            if lopts is not None and lopts.get("dock_name") and has_event:
                lane_no += 1  # the fleet adapter adds a lane to a stacked dock waypoint first
            this_lane = lane_no
            lane_no += 1
            if lopts is None or a_ is None or b_ is None:
                continue  # reported (or a malformed vertex, already reported)
            if i == j:
                problems.append(Problem(path, f"lane from vertex {vertices[a_]['id']!r} to itself"))
                continue
            pending.append((path, a_, b_, lopts, lname, this_lane))

    # The fleet adapter moves a lift's waypoints to their mean position (after a 0.1 m check).
    for lift, members in lifts.items():
        xs = [vertices[m]["x"] for m in members]
        ys = [vertices[m]["y"] for m in members]
        spread = diameter(list(zip(xs, ys, strict=True)))
        if spread > 0.1:
            problems.append(
                Problem(
                    origins[f"$.vertices[{members[-1]}]"],
                    f"lift {lift!r}: its waypoints are {spread:.3f} m apart (the fleet adapter allows 0.1)",
                )
            )
        cx, cy = math.fsum(xs) / len(xs), math.fsum(ys) / len(ys)
        for m in members:
            vertices[m]["x"], vertices[m]["y"] = cx, cy

    arcs: list[Arc] = []
    for path, a_, b_, lopts, _lname, this_lane in pending:
        va, vb = vertices[a_], vertices[b_]
        bad = False
        speed = opts.vehicle_speed
        limit = lopts.get("speed_limit")
        if limit is not None:
            if not (_number(limit) and limit >= 0):
                problems.append(Problem(f"{path}[2].speed_limit", f"must be a number >= 0, got {limit!r}"))
                bad = True
            elif limit > 0:
                speed = min(speed, float(limit))
        door = lopts.get("door_name")
        if door is not None and not (isinstance(door, str) and door):
            problems.append(Problem(f"{path}[2].door_name", f"must be a non-empty string, got {door!r}"))
            bad = True
        p_open: float | None = None
        if "p_open" in lopts and not door:
            problems.append(
                Problem(
                    f"{path}[2].p_open", "p_open on a lane without a door_name: name the door it belongs to"
                )
            )
            bad = True
        elif door:
            p = lopts["p_open"] if "p_open" in lopts else opts.door_prior(door)
            if not (_number(p) and 0.0 <= p <= 1.0):
                problems.append(Problem(f"{path}[2].p_open", f"p_open must be in [0, 1], got {p!r}"))
                bad = True
            else:
                p_open = float(p)
        if bad:
            continue
        length = math.dist((va["x"], va["y"]), (vb["x"], vb["y"]))
        seconds = travel_time(length, speed, opts.vehicle_accel)
        in_a, in_b = va["id"] in lift_of, vb["id"] in lift_of
        if in_b and not in_a:  # the fleet adapter gives a lift lane lift events, never door events
            seconds += opts.lift_enter_s
        elif in_a and not in_b:
            seconds += opts.lift_exit_s
        elif door and not in_a:
            seconds += opts.door_open_s + opts.door_close_s
        elif in_a and in_b and lift_of[va["id"]] != lift_of[vb["id"]]:
            problems.append(
                Problem(path, f"lane between two different lifts ({lift_of[va['id']]}, {lift_of[vb['id']]})")
            )
            continue
        if lopts.get("dock_name"):
            seconds += opts.dock_s
        if seconds <= 0.0:
            problems.append(
                Problem(path, f"lane {va['id']!r} -> {vb['id']!r} has length 0 and no event time")
            )
            continue
        name = door if door else None
        arcs.append(Arc(va["id"], vb["id"], seconds, path, p_open, name, name, (str(this_lane),), name))

    pairs = pair_arcs(arcs)
    # (a door on several lane pairs is one switch with several lanes: connections_document)
    edges, switches, corigins = connections_document(pairs, problems=problems)
    del pending, arcs, pairs  # (else held while validate builds the map: 1 KB a vertex)
    if not vertices and not problems:
        problems.append(Problem("$.levels", "the nav graph has no vertices"))
    if problems:
        raise MapError(problems, source)

    origins.update(corigins)
    if lifts and opts.lift_move_s <= 0:
        raise MapError([Problem("$.lifts", "import option lift_move_s must be > 0 for lifts")], source)
    for lift, members in lifts.items():
        for u, v in itertools.pairwise(members):
            vu, vv = vertices[u]["id"], vertices[v]["id"]
            origins[f"$.edges[{len(edges)}]"] = origins[f"$.vertices[{v}]"]
            edges.append(
                {
                    "from": vu,
                    "to": vv,
                    "weight": opts.lift_move_s,
                    "id": f"lift {lift}: {vu}-{vv}",
                    "origin": {"ids": [str(lane_no)], "back": [str(lane_no + 1)], "lift": lift},
                }
            )
            lane_no += 2
    raw: dict[str, Any] = {"vertices": vertices, "edges": edges, "switches": switches}
    if isinstance(doc.get("building_name"), str):
        raw["name"] = doc["building_name"]
    try:
        return validate(raw, source, limits)
    except MapError as exc:
        raise remap_problems(exc, origins, source) from None


def loads(
    data: bytes | str,
    source: str = "rmf",
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Decode nav-graph YAML (or JSON) and convert it (see :func:`parse_nav_graph`)."""
    if isinstance(data, str):
        data = data.encode()
    doc = decode_document(data, ".yaml", source, limits)
    return parse_nav_graph(doc, source, options=options, warnings=warnings, limits=limits)


def load(
    path: str | Path,
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Read an Open-RMF nav-graph file (see :func:`parse_nav_graph`); ``OSError`` if unreadable."""
    p = Path(path)
    limits.check("max_map_bytes", p.stat().st_size, str(p))
    return loads(p.read_bytes(), str(p), options, warnings, limits)
