"""Writing a map back in the robots' formats: a Nav2 route graph, an Open-RMF nav graph, GeoJSON.

Pure functions from a :class:`~planner_svc.model.spec.MapSpec` to a document (``dict``) that the
original tool loads and that the importers here read back to the same map (tested):

- :func:`to_geojson` with ``nav2=True`` (``export --to nav2``): what Nav2's route server loads.
  Nodes get unsigned integer ids (the vertex id itself if it is one, else the vertex's position
  in the map, with the vertex id in ``metadata.planner_id``); every connection becomes one
  edge per direction it can be used in, with ``cost`` = its weight and ``overridable: false``
  (so Nav2 routes with exactly these costs), ``metadata.p_open`` for a switch, and
  ``metadata.status`` ``open``/``closed`` for a switch whose status is given (learnt).  A door
  keeps an ``open_door`` operation; a switch of several lanes is one door (``door_id`` the same
  on every lane, which the importer joins back into one switch).  Vertices need positions.
- :func:`to_geojson` with ``nav2=False`` (``--to geojson``): the same layout with the vertex ids
  as they are (strings where they are not integers), for GIS tools and Foxglove's GeoJSON panel.
- :func:`to_rmf` (``--to rmf``): a nav graph.  Levels from each vertex's ``level`` (``L1`` if
  none); every vertex named by its id; a lane per direction, with ``speed_limit`` chosen so that
  the fleet adapter's travel time plus its event times (:class:`~.importopts.ImportOptions`) is
  the connection's weight; ``door_name`` and ``p_open`` on door lanes; connections between
  levels as lifts.  A weight that Open-RMF cannot express (faster than the vehicle, shorter
  than the door's events, a lift ride other than ``lift_move_s``) is an error naming it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from planner_svc.errors import InvalidRequest, MapError, Problem
from planner_svc.model.importopts import ImportOptions
from planner_svc.model.spec import Edge, Lane, MapSpec, Switch

TARGETS = ("nav2", "rmf", "geojson")


def _connections(spec: MapSpec) -> list[tuple[str, Edge | Switch | Lane, Switch | None]]:
    """Every connection with its path and the switch that governs it (None: certain), a
    switch's ``lanes`` right after it."""
    out: list[tuple[str, Edge | Switch | Lane, Switch | None]] = [
        (f"$.edges[{i}]", e, None) for i, e in enumerate(spec.edges)
    ]
    for i, s in enumerate(spec.switches):
        out.append((f"$.switches[{i}]", s, s))
        out += [(f"$.switches[{i}].lanes[{j}]", c, s) for j, c in enumerate(s.lanes)]
    return out


def _door(s: Switch) -> str | None:
    """The door a switch's lanes name: its ``origin.door``, else (a switch of several lanes,
    which the importers join by door) its id."""
    if s.origin is not None and s.origin.door is not None:
        return s.origin.door
    return s.id if s.lanes else None


def _positions(spec: MapSpec) -> tuple[dict[str, tuple[float, float]], list[Problem]]:
    pos, problems = {}, []
    for i, v in enumerate(spec.vertices):
        if v.x is None or v.y is None:
            problems.append(
                Problem(f"$.vertices[{i}]", f"vertex {v.id!r} has no position (x, y): robots need one")
            )
        else:
            pos[v.id] = (v.x, v.y)
    return pos, problems


def _check_statuses(spec: MapSpec, statuses: Mapping[str, bool]) -> None:
    ids = {s.id for s in spec.switches}
    unknown = sorted(k for k in statuses if k not in ids)
    if unknown:
        raise InvalidRequest(f"unknown switch {unknown[0]!r} in the statuses: not a switch of the map")


def to_geojson(
    spec: MapSpec, *, nav2: bool = True, statuses: Mapping[str, bool] | None = None
) -> dict[str, Any]:
    """The map as a Nav2 route graph (``nav2``) or a GeoJSON graph with the map's own ids.

    Raises :class:`MapError` if a vertex has no position, :class:`InvalidRequest` for a status
    of an unknown switch.
    """
    statuses = statuses or {}
    _check_statuses(spec, statuses)
    pos, problems = _positions(spec)
    if problems:
        raise MapError(problems, spec.name or "map")
    integral = all(v.id.isdigit() and v.id.isascii() for v in spec.vertices)
    node_id: dict[str, int | str] = {}
    features: list[dict[str, Any]] = []
    for k, v in enumerate(spec.vertices):
        nid: int | str = int(v.id) if integral else (k if nav2 else v.id)
        node_id[v.id] = nid
        props: dict[str, Any] = {"id": nid}
        if v.level is not None:
            props["frame"] = v.level
        if v.name is not None:
            props["name"] = v.name
        if nav2 and not integral:
            props["metadata"] = {"planner_id": v.id}
        features.append(
            {
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "Point", "coordinates": list(pos[v.id])},
            }
        )
    next_id = 0
    for _, c, sw in _connections(spec):
        dirs = [(c.source, c.target)] + ([] if c.directed else [(c.target, c.source)])
        for a, b in dirs:
            md: dict[str, Any] = {}
            props = {
                "id": next_id,
                "startid": node_id[a],
                "endid": node_id[b],
                "cost": c.weight,
                "overridable": False,
            }
            next_id += 1
            if sw is not None:
                md["p_open"] = sw.p_open
                md["planner_connection"] = sw.id
                if sw.id in statuses:
                    md["status"] = "open" if statuses[sw.id] else "closed"
                door = _door(sw)
                if door is not None:
                    props["operations"] = {
                        "open_door": {
                            "type": "open_door",
                            "trigger": "ON_ENTER",
                            "metadata": {"door_id": door},
                        }
                    }
            elif isinstance(c, Edge) and c.id is not None:
                md["planner_connection"] = c.id
            if md:
                props["metadata"] = md
            geom = {"type": "LineString", "coordinates": [list(pos[a]), list(pos[b])]}
            features.append({"type": "Feature", "properties": props, "geometry": geom})
    doc: dict[str, Any] = {"type": "FeatureCollection", "features": features}
    if spec.name is not None:
        doc["name"] = spec.name
    return doc


def to_rmf(
    spec: MapSpec, options: ImportOptions | None = None, statuses: Mapping[str, bool] | None = None
) -> dict[str, Any]:
    """The map as an Open-RMF nav graph whose travel times, read with ``options``, are its weights.

    Raises :class:`MapError` listing every connection or vertex Open-RMF cannot express.
    """
    opts = options or ImportOptions()
    if opts.vehicle_accel is not None:
        raise InvalidRequest("export to rmf needs vehicle_accel unset (travel times at a constant speed)")
    statuses = statuses or {}
    _check_statuses(spec, statuses)
    pos, problems = _positions(spec)
    level_of = {v.id: v.level or "L1" for v in spec.vertices}
    levels: dict[str, dict[str, Any]] = {}
    index: dict[str, int] = {}
    for v in spec.vertices:
        lv = levels.setdefault(level_of[v.id], {"vertices": [], "lanes": []})
        index[v.id] = len(lv["vertices"])
        x, y = pos.get(v.id, (0.0, 0.0))
        lv["vertices"].append([x, y, {"name": v.id}])
    lifts: dict[str, dict[str, Any]] = {}
    doors: dict[str, dict[str, Any]] = {}
    lift_of: dict[str, str] = {}
    conns = _connections(spec)
    for path, c, sw in conns:  # lifts first: a lane's events depend on them
        if level_of[c.source] != level_of[c.target]:
            cid = c.id if isinstance(c, Edge | Switch) else None
            name = (
                c.origin.lift
                if c.origin is not None and c.origin.lift
                else (cid or f"lift_{c.source}_{c.target}")
            )
            if sw is not None or c.directed or not math.isclose(c.weight, opts.lift_move_s, rel_tol=1e-12):
                problems.append(
                    Problem(
                        path,
                        "a connection between levels is a lift: certain, both ways, weight"
                        f" lift_move_s ({opts.lift_move_s:g})",
                    )
                )
                continue
            if c.source in pos and c.target in pos and math.dist(pos[c.source], pos[c.target]) > 0.1:
                problems.append(Problem(path, "the two ends of a lift must be within 0.1 m of each other"))
            for vid in (c.source, c.target):
                if lift_of.setdefault(vid, name) != name:
                    problems.append(Problem(path, f"vertex {vid!r} is in two lifts"))
                levels[level_of[vid]]["vertices"][index[vid]][2]["lift"] = name
            x, y = pos.get(c.source, (0.0, 0.0))
            lifts[name] = {"position": [x, y, 0.0], "dims": [1.0, 1.0]}
    for path, c, sw in conns:
        if level_of[c.source] == level_of[c.target]:
            door = None
            if sw is not None:
                door = _door(sw) or sw.id
            for a, b in [(c.source, c.target)] + ([] if c.directed else [(c.target, c.source)]):
                if a not in pos or b not in pos:
                    continue
                in_a, in_b = a in lift_of, b in lift_of
                events = 0.0
                if in_b and not in_a:
                    events = opts.lift_enter_s
                elif in_a and not in_b:
                    events = opts.lift_exit_s
                elif door is not None and not in_a:
                    events = opts.door_open_s + opts.door_close_s
                length = math.dist(pos[a], pos[b])
                drive = c.weight - events
                lane_opts: dict[str, Any] = {}
                if length == 0.0:
                    if not math.isclose(drive, 0.0, abs_tol=1e-9):
                        problems.append(
                            Problem(
                                path,
                                f"{a!r} and {b!r} are at one position: the lane takes {events:g} s in RMF",
                            )
                        )
                        continue
                else:
                    if drive <= 0:
                        problems.append(
                            Problem(
                                path,
                                f"weight {c.weight:g} is not more than the lane's event times ({events:g} s)",
                            )
                        )
                        continue
                    speed = length / drive
                    if speed > opts.vehicle_speed * (1 + 1e-12):
                        problems.append(
                            Problem(
                                path,
                                f"weight {c.weight:g} needs {speed:g} m/s, faster than the vehicle"
                                f" ({opts.vehicle_speed:g})",
                            )
                        )
                        continue
                    if not math.isclose(speed, opts.vehicle_speed, rel_tol=1e-12):
                        lane_opts["speed_limit"] = speed
                if sw is not None:
                    assert door is not None
                    lane_opts["door_name"] = door
                    lane_opts["p_open"] = sw.p_open
                    if sw.id in statuses:
                        lane_opts["status"] = "open" if statuses[sw.id] else "closed"
                    (xa, ya), (xb, yb) = pos[a], pos[b]
                    mx, my, d = (xa + xb) / 2, (ya + yb) / 2, max(length, 1e-9)
                    nx, ny = -(yb - ya) / d * 0.5, (xb - xa) / d * 0.5
                    doors.setdefault(
                        door, {"endpoints": [[mx + nx, my + ny], [mx - nx, my - ny]], "map": level_of[a]}
                    )
                levels[level_of[a]]["lanes"].append([index[a], index[b], lane_opts])
    if problems:
        raise MapError(problems, spec.name or "map")
    doc: dict[str, Any] = {
        "building_name": spec.name or "map",
        "doors": doors,
        "lifts": lifts,
        "levels": levels,
    }
    return doc
