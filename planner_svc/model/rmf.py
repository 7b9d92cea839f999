"""Importer for Open-RMF navigation graphs (the fleet adapter's nav-graph YAML).

::

    building_name: office                 # optional: names the map
    levels:
      L1:
        vertices:                         # [x, y, {options}]; the options are optional
          - [0.0, 0.0, {name: lobby}]
          - [0.0, 2.0, {name: ""}]
          - [3.0, 6.0, {name: lab, lift: lift_a}]
        lanes:                            # [i, j, {options}]: a directed lane from i to j
          - [0, 1, {speed_limit: 0.5}]    # indices into this level's vertices
          - [1, 0, {speed_limit: 0.5}]
          - [1, 2, {door_name: lab_door}]
          - [2, 1, {door_name: lab_door}]

The convention:

- **Vertex ids**: a vertex's non-empty ``name`` (names must be unique in the whole file, as the
  RMF fleet adapter requires); an unnamed vertex is ``LEVEL:INDEX`` (``L1:1`` above).
- **Lanes are directed**.  A lane ``i -> j`` and a later lane ``j -> i`` of the same level with
  the same weight, door and ``p_open`` form one undirected connection (one physical connection,
  one status); any other lane is a directed connection.
- **Weight** = Euclidean distance / speed, where the speed is the lane's ``speed_limit`` if it is
  > 0 and ``default_speed`` otherwise (so every weight is a travel time in the same unit).  A lane
  of length 0 is an error.
- **Doors**: a lane with a ``door_name`` is a *switch* with id = the door name, open with the
  lane's own ``p_open`` option if it has one, else ``door_p_open`` (default
  :data:`DEFAULT_DOOR_P_OPEN`); a ``p_open`` on a lane without a door is an error.  A door is
  one connection: a door name on lanes that do not form one lane and its exact reverse is an
  error (planner-svc cannot express two connections that share one status).
- **Lifts**: vertices with the same non-empty ``lift`` option (on different levels) are joined,
  in file order, by undirected certain edges of weight ``lift_cost``.
- Other options (``is_charger``, ``is_holding_point``, ``mutex``, ``orientation_constraint``,
  ``dock_name``, ...) and other top-level keys are ignored.

:func:`parse_nav_graph` returns a validated :class:`~planner_svc.model.spec.MapSpec` and reports
every problem at its path in the YAML document (``$.levels.L1.lanes[3]``).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

from planner_svc.errors import InvalidRequest, MapError, Problem
from planner_svc.model.mapfile import (
    Arc,
    connections_document,
    decode_document,
    key_path,
    kind,
    pair_arcs,
    remap_problems,
    validate,
)
from planner_svc.model.spec import MapSpec

DEFAULT_DOOR_P_OPEN = 0.9
"""Prior that a door is open when neither the lane nor the caller says (STRANDS uses 0.9 too)."""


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


def parse_nav_graph(
    doc: Any,
    source: str = "rmf",
    *,
    door_p_open: float = DEFAULT_DOOR_P_OPEN,
    default_speed: float = 1.0,
    lift_cost: float = 10.0,
) -> MapSpec:
    """Convert a decoded Open-RMF nav graph into a validated :class:`MapSpec`.

    Raises :class:`MapError` listing every problem (paths into the nav-graph document), or
    :class:`~planner_svc.errors.InvalidRequest` for a bad argument.
    """
    if not (_number(door_p_open) and 0.0 <= door_p_open <= 1.0):
        raise InvalidRequest(f"door_p_open must be in [0, 1], got {door_p_open!r}")
    for arg, value in (("default_speed", default_speed), ("lift_cost", lift_cost)):
        if not (_number(value) and value > 0):
            raise InvalidRequest(f"{arg} must be a finite number > 0, got {value!r}")
    problems: list[Problem] = []
    if not isinstance(doc, dict):
        raise MapError([Problem("$", f"an Open-RMF nav graph must be an object, got {kind(doc)}")], source)
    levels = doc.get("levels")
    if not isinstance(levels, dict):
        raise MapError([Problem("$.levels", f"expected an object of levels, got {kind(levels)}")], source)

    vertices: list[dict[str, Any]] = []
    origins: dict[str, str] = {}
    named: dict[str, str] = {}
    lifts: dict[str, list[tuple[str, str]]] = {}  # lift name -> [(vertex id, path)] in file order
    arcs: list[Arc] = []
    for level_key, level in levels.items():
        lname = str(level_key)
        lpath = key_path("$.levels", level_key)
        if not isinstance(level, dict):
            problems.append(Problem(lpath, f"level {lname!r}: expected an object, got {kind(level)}"))
            continue
        raw_vertices = level.get("vertices", [])
        raw_lanes = level.get("lanes", [])
        ids: list[tuple[str, float, float] | None] = []
        if not isinstance(raw_vertices, list):
            problems.append(Problem(f"{lpath}.vertices", f"expected an array, got {kind(raw_vertices)}"))
            raw_vertices = []
        for k, item in enumerate(raw_vertices):
            path = f"{lpath}.vertices[{k}]"
            ids.append(None)
            if not (isinstance(item, list) and len(item) >= 2 and _number(item[0]) and _number(item[1])):
                problems.append(Problem(path, "expected [x, y, {options}] with finite numbers x and y"))
                continue
            opts = _options(item, 2, path, problems)
            if opts is None:
                continue
            name = opts.get("name", "")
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
            lift = opts.get("lift", "")
            if isinstance(lift, str) and lift:
                lifts.setdefault(lift, []).append((vid, path))
            x, y = float(item[0]), float(item[1])
            ids[k] = (vid, x, y)
            vertex: dict[str, Any] = {"id": vid, "x": x, "y": y}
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
                continue
            i, j = item[0], item[1]
            ends = []
            for pos, v in ((0, i), (1, j)):
                if not 0 <= v < len(ids):
                    problems.append(
                        Problem(f"{path}[{pos}]", f"no vertex {v} on level {lname!r} ({len(ids)} vertices)")
                    )
                else:
                    ends.append(ids[v])
            opts = _options(item, 2, path, problems)
            if opts is None or len(ends) != 2:
                continue
            a, b = ends
            if a is None or b is None:
                continue  # a malformed vertex, already reported
            if i == j:
                problems.append(Problem(path, f"lane from vertex {a[0]!r} to itself"))
                continue
            bad = False
            speed = default_speed
            limit = opts.get("speed_limit")
            if limit is not None:
                if not (_number(limit) and limit >= 0):
                    problems.append(
                        Problem(f"{path}[2].speed_limit", f"must be a number >= 0, got {limit!r}")
                    )
                    bad = True
                elif limit > 0:
                    speed = float(limit)
            door = opts.get("door_name")
            if door is not None and not (isinstance(door, str) and door):
                problems.append(Problem(f"{path}[2].door_name", f"must be a non-empty string, got {door!r}"))
                bad = True
            p_open: float | None = None
            if "p_open" in opts and not door:
                problems.append(
                    Problem(
                        f"{path}[2].p_open",
                        "p_open on a lane without a door_name: name the door it belongs to",
                    )
                )
                bad = True
            elif door:
                p = opts.get("p_open", door_p_open)
                if not (_number(p) and 0.0 <= p <= 1.0):
                    problems.append(Problem(f"{path}[2].p_open", f"p_open must be in [0, 1], got {p!r}"))
                    bad = True
                else:
                    p_open = float(p)
            dist = math.dist((a[1], a[2]), (b[1], b[2]))
            if dist == 0.0:
                problems.append(Problem(path, f"lane {a[0]!r} -> {b[0]!r} has length 0 (same position)"))
                bad = True
            if bad:
                continue
            arcs.append(
                Arc(a[0], b[0], dist / speed, path, p_open, door if door else None, door if door else None)
            )

    pairs = pair_arcs(arcs)
    doors: dict[str, Arc] = {}
    for arc, _ in pairs:
        if arc.group is not None:
            if arc.group in doors:
                problems.append(
                    Problem(
                        arc.origin,
                        f"door {arc.group!r} is on more than one connection (also {doors[arc.group].origin}):"
                        " a door must be one lane, or a lane and its reverse with the same speed and p_open",
                    )
                )
            else:
                doors[arc.group] = arc
    if not vertices and not problems:
        problems.append(Problem("$.levels", "the nav graph has no vertices"))
    if problems:
        raise MapError(problems, source)

    edges, switches, corigins = connections_document(pairs)
    origins.update(corigins)
    for lift, members in lifts.items():
        for (u, _), (v, vpath) in itertools.pairwise(members):
            origins[f"$.edges[{len(edges)}]"] = vpath
            edges.append({"from": u, "to": v, "weight": lift_cost, "id": f"lift {lift}: {u}-{v}"})
    raw: dict[str, Any] = {"vertices": vertices, "edges": edges, "switches": switches}
    if isinstance(doc.get("building_name"), str):
        raw["name"] = doc["building_name"]
    try:
        return validate(raw, source)
    except MapError as exc:
        raise remap_problems(exc, origins, source) from None


def loads(data: bytes | str, source: str = "rmf", **options: Any) -> MapSpec:
    """Decode nav-graph YAML (or JSON) and convert it; ``options`` as for :func:`parse_nav_graph`."""
    if isinstance(data, str):
        data = data.encode()
    return parse_nav_graph(decode_document(data, ".yaml", source), source, **options)


def load(path: str | Path, **options: Any) -> MapSpec:
    """Read an Open-RMF nav-graph file (see :func:`parse_nav_graph`); ``OSError`` if unreadable."""
    p = Path(path)
    return loads(p.read_bytes(), str(p), **options)
