"""Importer for Nav2 route-server graphs (``nav2_route``, GeoJSON ``FeatureCollection``).

The convention, for a graph file that Nav2's own GeoJSON loader also reads:

- **Nodes** are ``Point`` features.  ``properties.id`` (an integer, or a non-empty string) becomes
  the vertex id (as a string: node ``7`` is vertex ``"7"``); ``geometry.coordinates`` ``[x, y]``
  (a ``z`` is ignored) the vertex position; a string ``properties.name``, if any, its name.
- **Edges** are ``LineString`` or ``MultiLineString`` features with ``properties.id``,
  ``startid`` and ``endid``; every edge is **directed**, from ``startid`` to ``endid``.
- **Cost**: ``properties.cost`` if it is given and > 0.  Absent or ``0`` (Nav2's default, which
  leaves the cost to its scorers) means the Euclidean length: along the edge's own coordinates
  if it has at least two points, else the straight line between its two nodes.  A computed
  length needs all nodes in one ``frame``.
- **Uncertain edges**: an edge whose ``properties.metadata.p_open`` is a number in [0, 1] is a
  *switch* (for example a door) that is open with that prior probability; every other edge is
  certain.  Nav2 itself ignores this key, so the same file still works there.
- **Two directions, one connection**: an edge ``A -> B`` and a later edge ``B -> A`` with the
  same cost and the same ``p_open`` (or both certain) become one undirected connection with the
  id of the first (one door has one status for both directions).  Two uncertain edges that are
  each other's reverse but differ in cost or ``p_open`` are an error: a switch has one status,
  so the file must say which cost and prior the door has.
- Other features (``Polygon``, ...), ``operations``, ``overridable`` and other metadata are
  ignored, as by Nav2's loader; the collection's ``name``, if a string, names the map.

:func:`parse_geojson` returns a validated :class:`~planner_svc.model.spec.MapSpec` and reports
every problem at its path in the GeoJSON document (``$.features[12].properties.startid``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from planner_svc.errors import MapError, Problem
from planner_svc.model.mapfile import (
    Arc,
    connections_document,
    decode_document,
    kind,
    pair_arcs,
    remap_problems,
    validate,
)
from planner_svc.model.spec import MapSpec

_EDGE_TYPES = ("LineString", "MultiLineString")


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _node_id(v: Any) -> str | None:
    if isinstance(v, int) and not isinstance(v, bool):
        return str(v)
    if isinstance(v, str) and v:
        return v
    return None


def _position(v: Any) -> tuple[float, float] | None:
    if isinstance(v, list) and len(v) in (2, 3) and all(_number(c) and math.isfinite(c) for c in v):
        return float(v[0]), float(v[1])
    return None


def _lines(geometry: dict[str, Any], path: str, problems: list[Problem]) -> list[list[tuple[float, float]]]:
    """The polylines of an edge's geometry (none if it has no coordinates)."""
    if "coordinates" not in geometry:
        return []
    coords = geometry["coordinates"]
    raw = [coords] if geometry["type"] == "LineString" else coords
    out: list[list[tuple[float, float]]] = []
    if not isinstance(raw, list) or not all(isinstance(line, list) for line in raw):
        problems.append(Problem(f"{path}.geometry.coordinates", f"malformed {geometry['type']} coordinates"))
        return []
    for line in raw:
        pts = [_position(p) for p in line]
        if any(p is None for p in pts):
            problems.append(
                Problem(f"{path}.geometry.coordinates", "every position must be [x, y] of finite numbers")
            )
            return []
        out.append([p for p in pts if p is not None])
    return out


def parse_geojson(doc: Any, source: str = "geojson") -> MapSpec:
    """Convert a decoded Nav2 GeoJSON route graph into a validated :class:`MapSpec`.

    Raises :class:`MapError` listing every problem, with paths into the GeoJSON document.
    """
    problems: list[Problem] = []
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise MapError([Problem("$", "a Nav2 route graph must be a GeoJSON FeatureCollection")], source)
    features = doc.get("features")
    if not isinstance(features, list):
        raise MapError(
            [Problem("$.features", f"expected an array of features, got {kind(features)}")], source
        )

    vertices: list[dict[str, Any]] = []
    vorigins: dict[str, str] = {}
    position: dict[str, tuple[float, float]] = {}
    first_node: dict[str, str] = {}
    frames: list[str] = []
    edge_features: list[tuple[str, dict[str, Any], dict[str, Any]]] = []
    for i, f in enumerate(features):
        path = f"$.features[{i}]"
        if not isinstance(f, dict):
            problems.append(Problem(path, f"expected a feature object, got {kind(f)}"))
            continue
        geometry, props = f.get("geometry"), f.get("properties")
        if not isinstance(geometry, dict) or not isinstance(geometry.get("type"), str):
            problems.append(Problem(f"{path}.geometry", "a feature needs a geometry with a type"))
            continue
        gtype = geometry["type"]
        if gtype != "Point" and gtype not in _EDGE_TYPES:
            continue  # not part of the graph (Nav2 ignores these too)
        if not isinstance(props, dict):
            problems.append(Problem(f"{path}.properties", f"a {gtype} feature needs properties"))
            continue
        if gtype in _EDGE_TYPES:
            edge_features.append((path, geometry, props))
            continue
        vid = _node_id(props.get("id"))
        if vid is None:
            problems.append(
                Problem(
                    f"{path}.properties.id",
                    f"node id must be an integer or a string, got {props.get('id')!r}",
                )
            )
            continue
        if vid in first_node:
            problems.append(
                Problem(f"{path}.properties.id", f"duplicate node id {vid} (first at {first_node[vid]})")
            )
            continue
        first_node[vid] = path
        pos = _position(geometry.get("coordinates"))
        if pos is None:
            problems.append(
                Problem(f"{path}.geometry.coordinates", f"node {vid}: expected [x, y] of finite numbers")
            )
            continue
        position[vid] = pos
        frame = props.get("frame")
        if isinstance(frame, str) and frame not in frames:
            frames.append(frame)
        vertex: dict[str, Any] = {"id": vid, "x": pos[0], "y": pos[1]}
        if isinstance(props.get("name"), str):
            vertex["name"] = props["name"]
        vorigins[f"$.vertices[{len(vertices)}]"] = path
        vertices.append(vertex)
    if not vertices and not problems:
        problems.append(Problem("$.features", "the graph has no nodes (Point features)"))

    arcs: list[Arc] = []
    first_edge: dict[str, str] = {}
    for path, geometry, props in edge_features:
        eid = _node_id(props.get("id"))
        bad = False
        if eid is None:
            problems.append(
                Problem(
                    f"{path}.properties.id",
                    f"edge id must be an integer or a string, got {props.get('id')!r}",
                )
            )
            bad = True
        elif eid in first_edge:
            problems.append(
                Problem(f"{path}.properties.id", f"duplicate edge id {eid} (first at {first_edge[eid]})")
            )
            bad = True
        else:
            first_edge[eid] = path
        ends: list[str] = []
        for key in ("startid", "endid"):
            nid = _node_id(props.get(key))
            if nid is None or (nid not in first_node):
                what = "missing" if key not in props else f"unknown node {props.get(key)!r}"
                problems.append(Problem(f"{path}.properties.{key}", f"edge {eid}: {key} {what}"))
                bad = True
            elif nid not in position:
                bad = True  # the node itself is malformed, and reported
            else:
                ends.append(nid)
        metadata = props.get("metadata", {})
        p_open: float | None = None
        if not isinstance(metadata, dict):
            problems.append(Problem(f"{path}.properties.metadata", f"edge {eid}: metadata must be an object"))
            bad = True
        elif "p_open" in metadata:
            p = metadata["p_open"]
            if not (_number(p) and 0.0 <= p <= 1.0):
                problems.append(
                    Problem(
                        f"{path}.properties.metadata.p_open",
                        f"edge {eid}: p_open must be in [0, 1], got {p!r}",
                    )
                )
                bad = True
            else:
                p_open = float(p)
        cost = props.get("cost", 0.0)
        if not (_number(cost) and math.isfinite(cost) and cost >= 0):
            problems.append(
                Problem(
                    f"{path}.properties.cost", f"edge {eid}: cost must be a finite number >= 0, got {cost!r}"
                )
            )
            bad = True
        lines = _lines(geometry, path, problems)
        if bad:
            continue
        assert eid is not None
        weight = float(cost)
        if weight == 0.0:
            if len(frames) > 1:
                problems.append(
                    Problem(
                        f"{path}.properties.cost",
                        f"edge {eid}: no cost, and the nodes are in different frames ({', '.join(frames)}):"
                        " give a cost",
                    )
                )
                continue
            segments = [
                math.dist(line[k], line[k + 1])
                for line in lines
                if len(line) >= 2
                for k in range(len(line) - 1)
            ]
            weight = math.fsum(segments) if segments else math.dist(position[ends[0]], position[ends[1]])
            if weight == 0.0:
                problems.append(
                    Problem(
                        f"{path}.properties.cost", f"edge {eid}: no cost, and its length is 0: give a cost"
                    )
                )
                continue
        arcs.append(Arc(ends[0], ends[1], weight, path, p_open, eid))

    pairs = pair_arcs(arcs)
    unpaired: dict[tuple[str, str], Arc] = {}
    for a, b in pairs:
        if b is None and a.p_open is not None:
            rev = unpaired.get((a.target, a.source))
            if rev is not None:
                problems.append(
                    Problem(
                        a.origin,
                        f"uncertain edges {rev.id} and {a.id} are the two directions of one connection but"
                        f" differ in cost ({rev.weight:g} vs {a.weight:g}) or p_open ({rev.p_open} vs"
                        f" {a.p_open}): one switch has one status, cost and prior",
                    )
                )
            else:
                unpaired.setdefault((a.source, a.target), a)
    if problems:
        raise MapError(problems, source)
    edges, switches, origins = connections_document(pairs)
    origins.update(vorigins)
    raw: dict[str, Any] = {"vertices": vertices, "edges": edges, "switches": switches}
    if isinstance(doc.get("name"), str):
        raw["name"] = doc["name"]
    try:
        return validate(raw, source)
    except MapError as exc:
        raise remap_problems(exc, origins, source) from None


def loads(data: bytes | str, source: str = "geojson") -> MapSpec:
    """Decode GeoJSON bytes and convert them (see :func:`parse_geojson`)."""
    if isinstance(data, str):
        data = data.encode()
    return parse_geojson(decode_document(data, ".json", source), source)


def load(path: str | Path) -> MapSpec:
    """Read a Nav2 GeoJSON route graph file (see :func:`parse_geojson`); ``OSError`` if unreadable."""
    p = Path(path)
    return loads(p.read_bytes(), str(p))
