"""Where each vertex goes in a picture: the map's coordinates, or a stable layout; levels side by side.

- **Coordinates**: if every vertex of the map has ``x`` and ``y``, they are used as they are.
  Otherwise every vertex is placed by a *stress layout* of the map's shortest-path distances
  (classical multidimensional scaling, then SMACOF stress majorisation with weights
  ``1/d^2``): straight-line distances in the picture follow travel costs.  It uses no random
  numbers at all and iterates over vertices in map order, so it is the same for every
  ``PYTHONHASHSEED``; only the signs of the two axes are a convention (the vertex farthest from
  the centre along each axis lies on its positive side, the first such vertex in map order on a tie).
- **Levels**: a multi-level map (an Open-RMF nav graph) is drawn with its levels side by side, left
  to right in file order, each in its own frame, so that vertices of different levels that share
  coordinates are never printed over each other.  Lift connections then run between frames.
  Levels are read from the nav-graph document itself (:func:`levels_from_file`); for a graph
  alone (:func:`infer_levels`) the lift edges that the importer names ``lift NAME: U-V`` split
  the map into its levels (the connected parts left once the lifts are removed).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner_svc.model.spec import Edge, Lane, Switch
from planner_svc.model.ugraph import UGraph

Point = tuple[float, float]
LIFT_PREFIX = "lift "


@dataclass(frozen=True, slots=True)
class Frame:
    """The box of one level in picture coordinates."""

    name: str
    x0: float
    y0: float
    x1: float
    y1: float


@dataclass(frozen=True, slots=True)
class Layout:
    """Picture coordinates of every vertex (by id), the level frames (empty for one level) and
    the picture's scale: the typical length of a connection, for sizing offsets and labels."""

    pos: dict[str, Point]
    frames: tuple[Frame, ...]
    scale: float
    from_map: bool  # the map's own coordinates (else the stress layout)


def connections(graph: UGraph) -> list[Edge | Switch | Lane]:
    """Every connection of the map: its edges, then its switches (each with its lanes), in file order."""
    return [*graph.spec.edges, *(c for s in graph.spec.switches for c in s.connections())]


def levels_from_file(path: str | Path) -> dict[str, str] | None:
    """The level of each vertex id of an Open-RMF nav-graph file, or ``None`` if the file is not
    one (or has one level).  Vertex ids follow the importer's rule (:mod:`planner_svc.model.rmf`):
    the vertex's name, else ``LEVEL:INDEX``.  The file must already have loaded as a map."""
    p = Path(path)
    if p.suffix.lower() not in (".yaml", ".yml", ".json"):
        return None
    from planner_svc.model.mapfile import decode_document

    doc = decode_document(p.read_bytes(), p.suffix.lower(), str(p))
    if not (isinstance(doc, dict) and isinstance(doc.get("levels"), dict) and "vertices" not in doc):
        return None
    out: dict[str, str] = {}
    for key, level in doc["levels"].items():
        verts = level.get("vertices", []) if isinstance(level, dict) else []
        for k, item in enumerate(verts if isinstance(verts, list) else []):
            opts = item[2] if isinstance(item, list) and len(item) > 2 and isinstance(item[2], dict) else {}
            name = opts.get("name", "")
            out[name if isinstance(name, str) and name else f"{key}:{k}"] = str(key)
    return out if len(set(out.values())) > 1 else None


def infer_levels(graph: UGraph) -> dict[str, str] | None:
    """Levels of a map imported from Open-RMF, from its lift edges (module doc), or ``None``.

    A part is named after the level prefix of an unnamed vertex in it (``L2:0``), else ``level N``."""
    lifts = [e for e in graph.spec.edges if (e.id or "").startswith(LIFT_PREFIX)]
    if not lifts:
        return None
    ids = graph.vertex_ids
    parent = {v: v for v in ids}

    def find(v: str) -> str:
        while parent[v] != v:
            parent[v] = parent[parent[v]]
            v = parent[v]
        return v

    for e in graph.spec.edges:
        if not (e.id or "").startswith(LIFT_PREFIX):
            parent[find(e.source)] = find(e.target)
    for s in graph.spec.switches:
        for c in s.connections():
            parent[find(c.source)] = find(c.target)
    roots: list[str] = []
    for v in ids:  # parts numbered in map order
        if find(v) not in roots:
            roots.append(find(v))
    if len(roots) < 2:
        return None
    names: dict[str, str] = {}
    for n, r in enumerate(roots, start=1):
        members = [v for v in ids if find(v) == r]
        prefixes = [v.rsplit(":", 1)[0] for v in members if ":" in v and v.rsplit(":", 1)[1].isdigit()]
        names[r] = prefixes[0] if prefixes and prefixes[0] not in names.values() else f"level {n}"
    return {v: names[find(v)] for v in ids}


def _distances(graph: UGraph) -> np.ndarray:
    """Target distances: all-pairs shortest travel costs, every connection taken both ways, except
    that two vertices joined by a connection get its own (cheapest) cost, so that a long corridor
    is drawn long even where a detour is shorter; unreachable pairs get 1.5 times the largest
    finite distance (so separate parts sit apart, not at infinity)."""
    n = graph.n_vertices
    adj: list[list[tuple[int, float]]] = [[] for _ in range(n)]
    idx = graph.index
    for c in connections(graph):
        a, b = idx[c.source], idx[c.target]
        adj[a].append((b, c.weight))
        adj[b].append((a, c.weight))
    d = np.full((n, n), math.inf)
    for s in range(n):
        row = d[s]
        row[s] = 0.0
        heap = [(0.0, s)]
        while heap:
            du, u = heapq.heappop(heap)
            if du > row[u]:
                continue
            for v, w in adj[u]:
                if du + w < row[v]:
                    row[v] = du + w
                    heapq.heappush(heap, (du + w, v))
    direct: dict[tuple[int, int], float] = {}
    for c in connections(graph):  # a connection is drawn at its own length
        key = (min(idx[c.source], idx[c.target]), max(idx[c.source], idx[c.target]))
        direct[key] = min(direct.get(key, math.inf), c.weight)
    for (a, b), w in direct.items():
        d[a, b] = d[b, a] = w
    finite = d[np.isfinite(d)]
    big = 1.5 * float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    d[~np.isfinite(d)] = big
    return d


def stress_layout(graph: UGraph, iterations: int = 300) -> dict[str, Point]:
    """The stress layout of the module doc (deterministic; no random numbers)."""
    n = graph.n_vertices
    ids = graph.vertex_ids
    if n == 1:
        return {ids[0]: (0.0, 0.0)}
    d = _distances(graph)
    j = np.eye(n) - 1.0 / n
    b = -0.5 * j @ (d**2) @ j
    vals, vecs = np.linalg.eigh(b)
    order = np.argsort(-vals, kind="stable")[:2]
    x = vecs[:, order] * np.sqrt(np.maximum(vals[order], 1e-12))
    if x.shape[1] < 2:
        x = np.column_stack([x, np.zeros(n)])
    # a fixed, tiny bend so that a start on a line (collinear distances) can leave it
    spread = float(np.abs(x).max()) or 1.0
    x = x + 1e-3 * spread * np.column_stack([np.cos(np.arange(n) * 2.4), np.sin(np.arange(n) * 2.4)])
    # SMACOF (Guttman transform) with weights 1/d^2
    w = np.zeros_like(d)
    off = d > 0
    w[off] = d[off] ** -2.0
    v = -w.copy()
    np.fill_diagonal(v, w.sum(axis=1))
    vplus = np.linalg.pinv(v + 1.0 / n) - 1.0 / n
    for _ in range(iterations):
        dist = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=2))
        ratio = np.zeros_like(d)
        nz = dist > 1e-12
        ratio[nz] = w[nz] * d[nz] / dist[nz]
        bz = -ratio
        np.fill_diagonal(bz, ratio.sum(axis=1))
        x = vplus @ bz @ x
    x = x - x.mean(axis=0)
    for axis in range(2):  # the sign convention of the module doc
        col = x[:, axis]
        k = int(np.argmax(np.round(np.abs(col), 9)))
        if col[k] < 0:
            x[:, axis] = -col
    return {ids[i]: (float(x[i, 0]), float(x[i, 1])) for i in range(n)}


def _scale(graph: UGraph, pos: Mapping[str, Point]) -> float:
    lengths = sorted(math.dist(pos[c.source], pos[c.target]) for c in connections(graph))
    lengths = [x for x in lengths if x > 0]
    if lengths:
        return lengths[len(lengths) // 2]
    xs = [p[0] for p in pos.values()]
    ys = [p[1] for p in pos.values()]
    return max(max(xs) - min(xs), max(ys) - min(ys), 1.0)


def layout(graph: UGraph, levels: Mapping[str, str] | None = None) -> Layout:
    """Picture coordinates for ``graph`` (module doc); ``levels`` maps vertex ids to level names."""
    vs = graph.spec.vertices
    from_map = all(v.x is not None and v.y is not None for v in vs)
    if from_map:
        raw = {v.id: (float(v.x or 0.0), float(v.y or 0.0)) for v in vs}
    else:
        raw = stress_layout(graph)
    scale = _scale(graph, raw)
    if not levels or len(set(levels.values())) < 2:
        return Layout(raw, (), scale, from_map)
    names: list[str] = []
    for vid in graph.vertex_ids:  # levels in map order
        lv = levels.get(vid, "?")
        if lv not in names:
            names.append(lv)
    groups: dict[str, Sequence[str]] = {
        lv: [v for v in graph.vertex_ids if levels.get(v, "?") == lv] for lv in names
    }
    spans = []
    for lv in names:
        xs = [raw[v][0] for v in groups[lv]]
        ys = [raw[v][1] for v in groups[lv]]
        spans.append((min(xs), max(xs), min(ys), max(ys)))
    pad = scale * 0.6
    gap = max(max(s[1] - s[0] for s in spans), scale) * 0.25 + 2 * pad
    pos: dict[str, Point] = {}
    frames: list[Frame] = []
    cursor = 0.0
    for lv, (x0, x1, y0, y1) in zip(names, spans, strict=True):
        for v in groups[lv]:
            pos[v] = (raw[v][0] - x0 + cursor, raw[v][1])
        frames.append(Frame(lv, cursor - pad, y0 - pad, cursor + (x1 - x0) + pad, y1 + pad))
        cursor += (x1 - x0) + gap
    return Layout(pos, tuple(frames), scale, from_map)
