"""Drawing primitives shared by the map picture and the trial picture (matplotlib axes in, nothing out).

Conventions, the same in every picture: certain connections are solid grey lines; switches are
dashed, in a colour the caller chooses (by ``p_open``, or by status found); a one-way
connection carries an arrowhead two thirds of the way along; vertices are small white discs
with their id beside them on a white patch, drawn above every line so that no line or marker
hides a label; levels are framed side by side with their names above.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any

from planner_svc.model.spec import Switch
from planner_svc.model.ugraph import UGraph
from planner_svc.viz.layout import Layout, Point, connections

EDGE_COLOR = "0.62"
LABEL_BOX = {"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.85}


def font_size(n_vertices: int) -> float:
    """A label size that keeps large maps legible without covering them."""
    return 8.0 if n_vertices <= 16 else 7.0 if n_vertices <= 40 else 6.0


Curve = list[Point]


def _near_segment(p: Point, a: Point, b: Point, tol: float) -> bool:
    (ax_, ay), (bx, by), (px, py) = a, b, p
    dx, dy = bx - ax_, by - ay
    ll = dx * dx + dy * dy
    if ll == 0:
        return False
    t = ((px - ax_) * dx + (py - ay) * dy) / ll
    if not 0.02 < t < 0.98:
        return False
    return math.hypot(ax_ + t * dx - px, ay + t * dy - py) < tol


def geometry(graph: UGraph, lay: Layout) -> dict[tuple[str, str], Curve]:
    """The drawn shape of every connection, keyed ``(from, to)`` both ways (the cheapest
    connection of a pair).  A straight segment, unless it would pass over another vertex or
    another connection joins the same two vertices: then an arc, bent to the left of its
    direction in the map, so that it stays visible."""
    pos = lay.pos
    tol = lay.scale * 0.12
    out: dict[tuple[str, str], Curve] = {}
    best: dict[tuple[str, str], float] = {}
    seen: dict[frozenset[str], int] = {}
    for c in connections(graph):
        a, b = pos[c.source], pos[c.target]
        pair = frozenset((c.source, c.target))
        k = seen.get(pair, 0)
        seen[pair] = k + 1
        over = any(_near_segment(q, a, b, tol) for v, q in pos.items() if v not in pair)
        bend = 0.22 * (k + over)
        if bend:
            dx, dy = b[0] - a[0], b[1] - a[1]
            ctrl = ((a[0] + b[0]) / 2 - dy * bend * 2, (a[1] + b[1]) / 2 + dx * bend * 2)
            ts = [i / 24 for i in range(25)]
            pts = [
                (
                    (1 - t) ** 2 * a[0] + 2 * (1 - t) * t * ctrl[0] + t * t * b[0],
                    (1 - t) ** 2 * a[1] + 2 * (1 - t) * t * ctrl[1] + t * t * b[1],
                )
                for t in ts
            ]
        else:
            pts = [a, b]
        for key, shape in (((c.source, c.target), pts), ((c.target, c.source), pts[::-1])):
            if key not in best or c.weight < best[key]:
                best[key] = c.weight
                out[key] = shape
    return out


def _shape(geo: dict[tuple[str, str], Curve], source: str, target: str, lay: Layout) -> Curve:
    return geo.get((source, target)) or [lay.pos[source], lay.pos[target]]


def _mid(pts: Curve) -> Point:
    if len(pts) == 2:
        return ((pts[0][0] + pts[1][0]) / 2, (pts[0][1] + pts[1][1]) / 2)
    return pts[len(pts) // 2]


def _arrow_on(ax: Any, pts: Curve, color: Any, lw: float, zorder: float) -> None:
    if len(pts) == 2:
        _arrowhead(ax, pts[0], pts[1], color, lw, zorder)
    else:
        k = int(len(pts) * 0.62)
        _arrowhead(ax, pts[k - 1], pts[k + 1], color, lw, zorder, whole=True)


def _arrowhead(
    ax: Any, p0: Point, p1: Point, color: Any, lw: float, zorder: float, whole: bool = False
) -> None:
    (x0, y0), (x1, y1) = p0, p1
    a, b = (0.0, 1.0) if whole else (0.55, 0.70)
    ax.annotate(
        "",
        xy=(x0 + (x1 - x0) * b, y0 + (y1 - y0) * b),
        xytext=(x0 + (x1 - x0) * a, y0 + (y1 - y0) * a),
        arrowprops={"arrowstyle": "-|>", "color": color, "lw": lw, "mutation_scale": 14},
        zorder=zorder,
    )


def draw_frames(ax: Any, lay: Layout) -> None:
    """The level frames and their names."""
    from matplotlib.patches import Rectangle

    for f in lay.frames:
        ax.add_patch(
            Rectangle((f.x0, f.y0), f.x1 - f.x0, f.y1 - f.y0, fc="0.97", ec="0.7", lw=0.8, zorder=0, ls="-")
        )
        ax.text(
            (f.x0 + f.x1) / 2, f.y1, f"level {f.name}" if not f.name.startswith("level") else f.name,
            ha="center", va="bottom", fontsize=9, color="0.3", zorder=1,
        )  # fmt: skip


def draw_connections(
    ax: Any,
    graph: UGraph,
    lay: Layout,
    switch_style: Callable[[Switch], tuple[Any, str]],
    *,
    weights: bool = True,
    fontsize: float = 7.0,
) -> None:
    """Every edge and switch; ``switch_style(s)`` gives a switch's colour and label."""
    geo = geometry(graph, lay)
    for e in graph.spec.edges:
        pts = _shape(geo, e.source, e.target, lay)
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color=EDGE_COLOR, lw=2.2, zorder=1,
                solid_capstyle="round")  # fmt: skip
        if e.directed:
            _arrow_on(ax, pts, EDGE_COLOR, 1.5, 1.5)
        if weights:
            ax.annotate(
                f"{e.weight:.4g}", _mid(pts), fontsize=fontsize - 1,
                color="0.35", ha="center", va="center", bbox=LABEL_BOX, zorder=6,
            )  # fmt: skip
    for s in graph.spec.switches:
        color, label = switch_style(s)
        for c in s.connections():  # a switch of several lanes: each drawn and labelled alike
            pts = _shape(geo, c.source, c.target, lay)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], color=color, lw=2.6, ls=(0, (4, 2)), zorder=2)
            if c.directed:
                _arrow_on(ax, pts, color, 1.8, 2.5)
            if label:
                ax.annotate(
                    label, _mid(pts), fontsize=fontsize, color=color,
                    ha="center", va="center", bbox={**LABEL_BOX, "ec": color, "lw": 0.6}, zorder=7,
                )  # fmt: skip


def draw_vertices(ax: Any, lay: Layout, fontsize: float = 7.0, labels: bool = True) -> None:
    """Vertex discs and their ids, above every line and route."""
    xs = [p[0] for p in lay.pos.values()]
    ys = [p[1] for p in lay.pos.values()]
    ax.scatter(xs, ys, s=22, c="white", edgecolors="black", linewidths=0.9, zorder=8)
    if labels:
        for vid, (x, y) in lay.pos.items():
            ax.annotate(
                vid, (x, y), xytext=(4, 4), textcoords="offset points", fontsize=fontsize,
                ha="left", va="bottom", bbox=LABEL_BOX, zorder=9,
            )  # fmt: skip


def offset_path(
    lay: Layout, route: Sequence[str], offset: float, geo: dict[tuple[str, str], Curve] | None = None
) -> tuple[list[float], list[float]]:
    """The polyline of ``route`` along the drawn connections (``geo`` from :func:`geometry`),
    shifted sideways by ``offset`` (picture units)."""
    xs: list[float] = []
    ys: list[float] = []
    for u, v in itertools.pairwise(route):
        pts = _shape(geo or {}, u, v, lay)
        n = len(pts)
        for i, (x, y) in enumerate(pts):
            (ax_, ay), (bx, by) = pts[max(i - 1, 0)], pts[min(i + 1, n - 1)]
            dx, dy = bx - ax_, by - ay
            norm = math.hypot(dx, dy) or 1.0
            xs.append(x - dy / norm * offset)
            ys.append(y + dx / norm * offset)
        xs.append(math.nan)  # a break between hops keeps each arrow on its hop
        ys.append(math.nan)
    if not xs and route:
        xs, ys = [lay.pos[route[0]][0]], [lay.pos[route[0]][1]]
    return xs, ys


def route_arrows(ax: Any, xs: Sequence[float], ys: Sequence[float], color: Any, zorder: float) -> None:
    """An arrowhead on each hop of a polyline made by :func:`offset_path`."""
    hop: Curve = []
    for x, y in zip(xs, ys, strict=True):
        if math.isnan(x):
            if len(hop) >= 2:
                _arrow_on(ax, hop, color, 1.4, zorder)
            hop = []
        else:
            hop.append((x, y))


def finish(ax: Any, lay: Layout, graph: UGraph | None = None) -> None:
    """Equal aspect, no axes, a margin around the drawing (arcs of ``graph`` included)."""
    pts = list(lay.pos.values()) + [(c, d) for f in lay.frames for c, d in ((f.x0, f.y0), (f.x1, f.y1))]
    if graph is not None:
        pts += [p for shape in geometry(graph, lay).values() for p in shape]
    xs = [p[0] for p in pts]
    ys = [p[1] for p in pts]
    m = lay.scale * 0.5
    ax.set_xlim(min(xs) - m, max(xs) + m)
    ax.set_ylim(min(ys) - m, max(ys) + m * 1.4)
    ax.set_aspect("equal", adjustable="box")
    ax.axis("off")
