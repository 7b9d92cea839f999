"""Importer for Nav2 route-server graphs (``nav2_route``, GeoJSON ``FeatureCollection``).

It reads a file the way Nav2's ``GeoJsonGraphFileLoader`` and route planner read it (checked
against ``ros-navigation/navigation2`` at a3a97043, ``nav2_route/src``), so that a route's cost
here is the cost Nav2 gives it with its default scorers (``DistanceScorer`` and
``DynamicEdgesScorer``):

- **Nodes** are ``Point`` features.  ``properties.id`` becomes the vertex id (node ``7`` is
  vertex ``"7"``; Nav2 needs unsigned integers, a string id is accepted with a warning);
  ``geometry.coordinates`` ``[x, y]`` the pose; ``properties.frame`` the frame (absent or empty:
  the route frame, ``map`` unless ``ImportOptions.route_frame`` says otherwise).  A node in
  another frame is moved into the route frame by ``ImportOptions.frames`` (Nav2 asks TF);
  without a transform it keeps its frame as the vertex's ``level``.
- **Edges** are ``LineString`` / ``MultiLineString`` features with ``id``, ``startid``,
  ``endid``; every edge is **directed**.  Their geometry is ignored, as by Nav2.
- **Cost**, as Nav2's ``RoutePlanner::getTraversalCost``: with ``overridable: false`` the
  file's ``cost``, which must then be > 0 (Nav2 fails with ``NoValidGraph`` otherwise: here an
  error).  Otherwise (``overridable`` defaults to true) the scorers decide and the file's cost is
  ignored (with a warning if given): ``DistanceScorer`` = ``weight * |end - start| /
  metadata.speed_limit`` (node to node, straight; ``speed_limit`` defaults to 1 and is Nav2's
  percentage-or-factor as written, not a speed in m/s), ``DynamicEdgesScorer`` adds 0 for a
  static file.  ``ImportOptions.speed_tag`` and ``distance_weight`` are the scorer's parameters.
- **Doors**: an edge with ``metadata.p_open`` in [0, 1] is a *switch* open with that prior.  An
  edge with an ``open_door`` operation (by type or name) is a door too: its prior is its own
  ``metadata.p_open``, else the sidecar's ``p_open`` for the edge id or the operation's
  ``door_id``, else ``door_p_open``.  Nav2 ignores ``p_open``, so the same file still works there.
- **Accepted with a warning, as Nav2 accepts them**: a repeated edge id (the second connection
  gets ``ID#2``; the map keeps the file's id in its ``origin``), a self-loop (dropped: it is
  never part of a shortest route), an integer ``speed_limit`` (Nav2 reads it as a float).
- **Two directions, one connection**: an edge ``A -> B`` and a later edge ``B -> A`` with the
  same cost and ``p_open`` (or both certain) become one undirected connection; the map's
  ``origin.ids`` / ``origin.back`` keep both file edge ids.  Two door edges that are each
  other's reverse but differ in cost or prior are an error: a switch has one status, cost, prior.
- **One door on several edges**: door edges that name the same ``open_door`` ``door_id`` are
  one switch (its first connection, the others its ``lanes``): one door, one status.  Their
  priors must agree.

:func:`parse_geojson` returns a validated :class:`~planner_svc.model.spec.MapSpec` and reports
every problem of the file at once, at its path (``$.features[12].properties.startid``).
"""

from __future__ import annotations

import math
import sys
from array import array
from pathlib import Path
from typing import Any

from planner_svc.errors import MapError, Problem
from planner_svc.model.importopts import ImportOptions
from planner_svc.model.leandecode import LazyItems
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits
from planner_svc.model.mapcheck import (
    Arc,
    check_counts,
    connections_document,
    decode_document,
    kind,
    pair_arcs,
    remap_problems,
    validate,
)
from planner_svc.model.spec import MapSpec

_EDGE_TYPES = ("LineString", "MultiLineString")
OPEN_DOOR = "open_door"


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _node_id(v: Any) -> str | None:
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)
    if isinstance(v, str) and v:
        return v
    return None


def _position(v: Any) -> tuple[float, float] | None:
    if isinstance(v, list) and len(v) in (2, 3) and all(_number(c) for c in v):
        return float(v[0]), float(v[1])
    return None


def _door_operation(props: dict[str, Any], path: str, problems: list[Problem]) -> tuple[bool, str | None]:
    """``(is a door, door id)`` from an edge's ``operations`` (Nav2 needs ``type`` and ``trigger``)."""
    ops = props.get("operations")
    if ops is None:
        return False, None
    if not isinstance(ops, dict | list):
        problems.append(Problem(f"{path}.properties.operations", f"expected an object, got {kind(ops)}"))
        return False, None
    items = list(ops.items()) if isinstance(ops, dict) else [(str(i), o) for i, o in enumerate(ops)]
    door, door_id = False, None
    for name, op in items:
        at = f"{path}.properties.operations.{name}"
        if not isinstance(op, dict) or not isinstance(op.get("type"), str) or "trigger" not in op:
            problems.append(
                Problem(at, "an operation needs a string type and a trigger (Nav2 fails without)")
            )
            continue
        if OPEN_DOOR in (op["type"], name):
            door = True
            md = op.get("metadata")
            if isinstance(md, dict) and isinstance(md.get("door_id"), int | str) and door_id is None:
                door_id = str(md["door_id"])
    return door, door_id


def parse_geojson(
    doc: Any,
    source: str = "geojson",
    *,
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Convert a decoded Nav2 GeoJSON route graph into a validated :class:`MapSpec`.

    Raises :class:`MapError` listing every problem, with paths into the GeoJSON document;
    appends to ``warnings`` what Nav2 accepts but planner-svc changes or notes.

    ``doc["features"]`` may be a :class:`~.leandecode.LazyItems` (what :func:`loads` and
    :func:`~.mapfile.load_spec` decode): the features are read in three passes, one at a time,
    and nothing is kept of a feature but what the map needs, so the decoded document is never
    held whole (issue 15 item 6); the lazy features are released after the last pass.
    """
    opts = options or ImportOptions()
    warn: list[Problem] = warnings if warnings is not None else []
    problems: list[Problem] = []
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise MapError([Problem("$", "a Nav2 route graph must be a GeoJSON FeatureCollection")], source)
    features = doc.get("features")
    if not isinstance(features, list | LazyItems):
        raise MapError(
            [Problem("$.features", f"expected an array of features, got {kind(features)}")], source
        )

    # The features are read in three passes, one feature at a time (the loader's features are
    # decoded again for each pass: the decoded document is never held whole): count, nodes,
    # then edges (which need every node).  Paths are made for a problem, an origin or an arc.
    points = sum(
        1
        for f in features
        if isinstance(f, dict) and isinstance(g := f.get("geometry"), dict) and g.get("type") == "Point"
    )
    check_counts(points, len(features) - points, source, limits)  # before anything is built
    transforms = opts.frame_table()
    vertices: list[dict[str, Any]] = []
    vertex_feature = array("q")  # the feature of each vertex (for remapping a problem's path)
    position: dict[str, tuple[float, float]] = {}
    frame_of: dict[str, str] = {}
    first_node: dict[str, int] = {}
    edge_index = array("q")  # the features that are edges, in file order
    for i, f in enumerate(features):
        if not isinstance(f, dict):
            problems.append(Problem(f"$.features[{i}]", f"expected a feature object, got {kind(f)}"))
            continue
        geometry, props = f.get("geometry"), f.get("properties")
        if not isinstance(geometry, dict) or not isinstance(geometry.get("type"), str):
            problems.append(Problem(f"$.features[{i}].geometry", "a feature needs a geometry with a type"))
            continue
        gtype = geometry["type"]
        if gtype != "Point" and gtype not in _EDGE_TYPES:
            continue  # not part of the graph (Nav2 ignores these too)
        if not isinstance(props, dict):
            problems.append(Problem(f"$.features[{i}].properties", f"a {gtype} feature needs properties"))
            continue
        if gtype in _EDGE_TYPES:
            edge_index.append(i)
            continue
        path = f"$.features[{i}]"
        raw_id = props.get("id")
        vid = _node_id(raw_id)
        if vid is None or (isinstance(raw_id, int) and raw_id < 0):
            problems.append(
                Problem(f"{path}.properties.id", f"node id must be an unsigned integer, got {raw_id!r}")
            )
            continue
        if isinstance(raw_id, str):
            warn.append(
                Problem(f"{path}.properties.id", f"node id {raw_id!r} is a string: Nav2 needs integers")
            )
        if vid in first_node:
            problems.append(
                Problem(
                    f"{path}.properties.id",
                    f"duplicate node id {vid} (first at $.features[{first_node[vid]}]): Nav2 would route"
                    " every edge to the last one and strand the first",
                )
            )
            continue
        vid = sys.intern(vid)  # one string per node id, shared by the edges that name it
        first_node[vid] = i
        pos = _position(geometry.get("coordinates"))
        if pos is None:
            problems.append(
                Problem(f"{path}.geometry.coordinates", f"node {vid}: expected [x, y] of finite numbers")
            )
            continue
        frame = props.get("frame", "")
        if not isinstance(frame, str):
            problems.append(Problem(f"{path}.properties.frame", f"node {vid}: frame must be a string"))
            continue
        frame = frame or opts.route_frame
        level: str | None = None
        if frame != opts.route_frame:
            if frame in transforms:
                tx, ty, yaw = transforms[frame]
                c, s = math.cos(yaw), math.sin(yaw)
                pos = (tx + c * pos[0] - s * pos[1], ty + s * pos[0] + c * pos[1])
                frame = opts.route_frame
            else:
                level = frame
        position[vid] = pos
        frame_of[vid] = frame
        vertex: dict[str, Any] = {"id": vid, "x": pos[0], "y": pos[1]}
        if isinstance(props.get("name"), str):
            vertex["name"] = props["name"]
        if level is not None:
            vertex["level"] = level
        vertex_feature.append(i)
        vertices.append(vertex)
    if not first_node and not problems:
        problems.append(Problem("$.features", "the graph has no nodes (Point features): Nav2 refuses it"))
    if not edge_index and not problems:
        problems.append(
            Problem("$.features", "the graph has no edges (LineString features): Nav2 refuses it")
        )

    arcs: list[Arc] = []
    first_edge: dict[str, str] = {}  # (the path string is the arc's too)
    edges_left = iter(edge_index)
    next_edge = next(edges_left, -1)
    for i, f in enumerate(features):
        if i != next_edge:
            if next_edge < 0:
                break
            continue
        next_edge = next(edges_left, -1)
        props = f["properties"]
        path = f"$.features[{i}]"
        raw_id = props.get("id")
        eid = _node_id(raw_id)
        bad = False
        if eid is None:
            problems.append(
                Problem(f"{path}.properties.id", f"edge id must be an unsigned integer, got {raw_id!r}")
            )
            bad = True
        elif eid in first_edge:
            warn.append(
                Problem(
                    f"{path}.properties.id",
                    f"edge id {eid} used again (first at {first_edge[eid]}): Nav2 loads both, and"
                    f" blocking {eid} there blocks both",
                )
            )
        else:
            first_edge[eid] = path
        label = f"edge {eid}" if eid is not None else "edge"
        ends: list[str] = []
        for key in ("startid", "endid"):
            nid = _node_id(props.get(key))
            if nid is None or nid not in first_node:
                what = "missing" if key not in props else f"unknown node {props.get(key)!r}"
                problems.append(Problem(f"{path}.properties.{key}", f"{label}: {key} {what}"))
                bad = True
            elif nid not in position:
                bad = True  # the node itself is malformed, and reported
            else:
                ends.append(sys.intern(nid))  # the node's own string
        metadata = props.get("metadata", {})
        if not isinstance(metadata, dict):
            problems.append(Problem(f"{path}.properties.metadata", f"{label}: metadata must be an object"))
            metadata, bad = {}, True
        is_door, door_id = _door_operation(props, path, problems)
        p_open: float | None = None
        if "p_open" in metadata:
            p = metadata["p_open"]
            if not (_number(p) and 0.0 <= p <= 1.0):
                problems.append(
                    Problem(
                        f"{path}.properties.metadata.p_open", f"{label}: p_open must be in [0, 1], got {p!r}"
                    )
                )
                bad = True
            else:
                p_open = float(p)
        elif is_door:
            p_open = opts.door_prior(eid, door_id)
        cost = props.get("cost")
        if cost is not None and not (_number(cost) and cost >= 0):
            problems.append(
                Problem(
                    f"{path}.properties.cost", f"{label}: cost must be a finite number >= 0, got {cost!r}"
                )
            )
            bad = True
        overridable = props.get("overridable", True)
        if not isinstance(overridable, bool):
            problems.append(Problem(f"{path}.properties.overridable", f"{label}: must be true or false"))
            bad = True
        speed = 1.0
        if opts.speed_tag in metadata:
            sp = metadata[opts.speed_tag]
            if not (_number(sp) and sp > 0):
                problems.append(
                    Problem(
                        f"{path}.properties.metadata.{opts.speed_tag}",
                        f"{label}: {opts.speed_tag} must be a number > 0, got {sp!r}",
                    )
                )
                bad = True
            else:
                if isinstance(sp, int):
                    warn.append(
                        Problem(
                            f"{path}.properties.metadata.{opts.speed_tag}",
                            f"{label}: an integer {opts.speed_tag}; Nav2 reads it as a float and fails"
                            f" on an integer: write {float(sp)!r}",
                        )
                    )
                speed = float(sp)
        if bad or len(ends) != 2:
            continue
        assert eid is not None
        if ends[0] == ends[1]:
            warn.append(
                Problem(path, f"{label} goes from node {ends[0]} to itself: dropped (no route uses it)")
            )
            continue
        if overridable is False:
            if cost is None or cost <= 0:
                problems.append(
                    Problem(
                        f"{path}.properties.cost",
                        f"{label}: overridable is false, so Nav2 uses the file's cost, which must be > 0"
                        f" (got {cost!r}; Nav2 fails with NoValidGraph)",
                    )
                )
                continue
            weight = float(cost)
        else:
            if cost is not None and cost > 0:
                warn.append(
                    Problem(
                        f"{path}.properties.cost",
                        f"{label}: cost {cost!r} is ignored, as Nav2 ignores it: the edge is overridable"
                        " (the default), so its scorers compute the cost; set overridable false to use it",
                    )
                )
            a, b = ends
            if frame_of[a] != frame_of[b]:
                problems.append(
                    Problem(
                        path,
                        f"{label}: nodes {a} and {b} are in frames {frame_of[a]!r} and {frame_of[b]!r}: give"
                        " the frames' transforms (import option frames) or overridable false and a cost",
                    )
                )
                continue
            weight = opts.distance_weight * math.dist(position[a], position[b]) / speed
            if weight == 0.0:
                problems.append(
                    Problem(
                        path,
                        f"{label}: nodes {a} and {b} are at the same position, so Nav2 scores it 0;"
                        " planner-svc needs costs > 0: set overridable false and a cost",
                    )
                )
                continue
        door = (door_id or eid) if is_door else None
        arcs.append(Arc(ends[0], ends[1], weight, path, p_open, eid, door_id, (eid,), door))

    if isinstance(features, LazyItems):
        features.release()  # the loader's: its raw features and the file's bytes are not needed now
    del features, position, frame_of, first_node, first_edge
    pairs = pair_arcs(arcs)
    del arcs
    unpaired: dict[tuple[str, str], Arc] = {}
    for arc, mate in pairs:
        if mate is None and arc.p_open is not None:
            rev = unpaired.get((arc.target, arc.source))
            if rev is not None:
                problems.append(
                    Problem(
                        arc.origin,
                        f"door edges {rev.id} and {arc.id} are the two directions of one connection but"
                        f" differ in cost ({rev.weight:g} vs {arc.weight:g}) or p_open ({rev.p_open} vs"
                        f" {arc.p_open}): one switch has one status, cost and prior",
                    )
                )
            else:
                unpaired.setdefault((arc.source, arc.target), arc)
    edges, switches, origins = connections_document(pairs, warn, problems)
    del pairs, unpaired
    if problems:
        raise MapError(problems, source)
    raw: dict[str, Any] = {"vertices": vertices, "edges": edges, "switches": switches}
    if isinstance(doc.get("name"), str):
        raw["name"] = doc["name"]
    try:
        return validate(raw, source, limits)
    except MapError as exc:
        origins.update({f"$.vertices[{k}]": f"$.features[{i}]" for k, i in enumerate(vertex_feature)})
        raise remap_problems(exc, origins, source) from None


def loads(
    data: bytes | str,
    source: str = "geojson",
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Decode GeoJSON bytes and convert them (see :func:`parse_geojson`)."""
    if isinstance(data, str):
        data = data.encode()
    doc = decode_document(data, ".json", source, limits, lazy="features")
    del data
    return parse_geojson(doc, source, options=options, warnings=warnings, limits=limits)


def load(
    path: str | Path,
    options: ImportOptions | None = None,
    warnings: list[Problem] | None = None,
    limits: MapLimits = DEFAULT_LIMITS,
) -> MapSpec:
    """Read a Nav2 GeoJSON route graph file (see :func:`parse_geojson`); ``OSError`` if unreadable."""
    p = Path(path)
    limits.check("max_map_bytes", p.stat().st_size, str(p))
    return loads(p.read_bytes(), str(p), options, warnings, limits)
