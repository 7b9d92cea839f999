"""The trial's picture: where the fleet went, what it found, and each agent's route.

Top row, two overview panels on the same world, with sharing (left) and without (right): the
map (the conventions of :mod:`planner_svc.viz.mapart`: levels side by side, one-way arrows,
labels above every line and marker) with each switch coloured by what the fleet found (green
open, red closed, light grey if nobody looked) and each connection's *traffic*: a blue band
whose width grows with the number of agents that walked it.  That stays readable with 100
agents, where one line per agent would not.

Below, one small panel per agent (a grid, ten a row at most, in agent order): its route with
sharing (dark blue, solid) and without (orange, dashed), from a disc (start) to a square
(arrived) or a cross (stopped: goal proven unreachable), titled with its id, task and realised
costs.  Agent colours are blue and orange only, never the green and red of switch statuses.
Uses matplotlib's Agg backend; needs the optional extra ``plot``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from planner_svc.model.spec import Switch
from planner_svc.model.ugraph import UGraph
from planner_svc.trial.report import AgentResult, RunResult, TrialReport
from planner_svc.viz.layout import Layout, infer_levels, layout

OPEN = "#1a9850"
CLOSED = "#d73027"
UNKNOWN = "0.78"
SHARED = "#1f3d7a"
SOLO = "#e67e22"
TRAFFIC = "#6baed6"


def positions(graph: UGraph) -> dict[str, tuple[float, float]]:
    """Picture coordinates of every vertex (:func:`planner_svc.viz.layout.layout`)."""
    return layout(graph, infer_levels(graph)).pos


def _traffic(run: RunResult) -> Counter[frozenset[str]]:
    c: Counter[frozenset[str]] = Counter()
    for a in run.agents:
        for u, v in zip(a.route, a.route[1:], strict=False):
            c[frozenset((u, v))] += 1
    return c


def _overview(ax: Any, graph: UGraph, lay: Layout, run: RunResult, title: str) -> None:
    from planner_svc.viz.mapart import (
        draw_connections,
        draw_frames,
        draw_vertices,
        finish,
        font_size,
        geometry,
    )

    known = {k.switch: k.open for k in run.knowledge}

    def style(s: Switch) -> tuple[Any, str]:
        status = known.get(s.id)
        color = UNKNOWN if status is None else (OPEN if status else CLOSED)
        word = "not seen" if status is None else ("open" if status else "closed")
        return color, f"{s.id}: {word}"

    geo = geometry(graph, lay)
    traffic = _traffic(run)
    most = max(traffic.values(), default=1)
    for pair, n in sorted(traffic.items(), key=lambda kv: sorted(kv[0])):
        u, v = sorted(pair)
        pts = geo.get((u, v)) or [lay.pos[u], lay.pos[v]]
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color=TRAFFIC, alpha=0.55,
                lw=3 + 14 * n / most, solid_capstyle="round", zorder=0.5)  # fmt: skip
    draw_frames(ax, lay)
    fs = font_size(graph.n_vertices)
    draw_connections(ax, graph, lay, style, weights=False, fontsize=fs)
    draw_vertices(ax, lay, fontsize=fs)
    finish(ax, lay, graph)
    ax.set_title(title, fontsize=10)


def _agent_panel(ax: Any, graph: UGraph, lay: Layout, shared: AgentResult, solo: AgentResult | None) -> None:
    from planner_svc.viz.mapart import EDGE_COLOR, finish, geometry, offset_path

    geo = geometry(graph, lay)
    for pts in geo.values():
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color=EDGE_COLOR, lw=0.6, alpha=0.5, zorder=0)
    off = lay.scale * 0.06
    for a, color, ls, o in ((shared, SHARED, "-", -off), (solo, SOLO, "--", off)):
        if a is None:
            continue
        xs, ys = offset_path(lay, a.route, o, geo)
        ax.plot(xs, ys, color=color, lw=1.5, ls=ls, zorder=2)
        end = lay.pos[a.route[-1]] if a.route else lay.pos[a.start]
        ax.plot(*end, "s" if a.outcome == "arrived" else "x", color=color, ms=4, zorder=3)
    sx, sy = lay.pos[shared.start]
    ax.plot(sx, sy, "o", color=SHARED, ms=4, zorder=3)
    solo_cost = f" / {solo.realised:.4g}" if solo is not None else ""
    ax.set_title(
        f"{shared.agent} {shared.start}->{shared.goal}\n{shared.realised:.4g}{solo_cost}", fontsize=6.5, pad=2
    )
    finish(ax, lay, graph)


def plot_trial(
    graph: UGraph, report: TrialReport, path: str | Path, levels: Mapping[str, str] | None = None
) -> Path:
    """Write the trial's PNG to ``path`` (module doc); returns the path.  ``levels`` maps vertex
    ids to level names (default: inferred, :func:`planner_svc.viz.layout.infer_levels`).  Raises
    :class:`~planner_svc.errors.MissingExtra` if matplotlib is not installed."""
    from planner_svc.viz import require_matplotlib, save

    require_matplotlib("the trial plot (or use --no-plot)")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    lay = layout(graph, levels if levels is not None else infer_levels(graph))
    agents = list(report.shared.agents)
    solo = {a.agent: a for a in report.solo.agents}
    n = max(len(agents), 1)
    cols = min(10, max(4, math.ceil(math.sqrt(n * 1.5))))
    rows = math.ceil(n / cols)
    xs = [p[0] for p in lay.pos.values()]
    ys = [p[1] for p in lay.pos.values()]
    aspect = (max(ys) - min(ys) + lay.scale) / max(max(xs) - min(xs) + lay.scale, 1e-9)
    width = 16.0
    cell = width / cols
    top = min(max(width / 2 * aspect, 3.5), 8.0) + 1.2
    fig = plt.figure(figsize=(width, top + rows * cell * max(aspect, 0.45) + 1.0))
    grid = fig.add_gridspec(1 + rows, cols, height_ratios=[top] + [cell * max(aspect, 0.45)] * rows)
    try:
        half = cols // 2
        _overview(fig.add_subplot(grid[0, :half]), graph, lay, report.shared,
                  f"with sharing: fleet cost {report.shared.total:.6g}")  # fmt: skip
        _overview(fig.add_subplot(grid[0, half:]), graph, lay, report.solo,
                  f"without sharing: fleet cost {report.solo.total:.6g}")  # fmt: skip
        for i, a in enumerate(agents):
            _agent_panel(fig.add_subplot(grid[1 + i // cols, i % cols]), graph, lay, a, solo.get(a.agent))
        handles = [
            Line2D([], [], color=OPEN, lw=2.6, ls=(0, (4, 2)), label="switch found open"),
            Line2D([], [], color=CLOSED, lw=2.6, ls=(0, (4, 2)), label="switch found closed"),
            Line2D([], [], color=UNKNOWN, lw=2.6, ls=(0, (4, 2)), label="switch nobody saw"),
            Line2D([], [], color=TRAFFIC, lw=8, alpha=0.55, label="traffic (width: agents that walked it)"),
            Line2D([], [], color=SHARED, lw=1.5, label="agent's route, with sharing (cost / cost without)"),
            Line2D([], [], color=SOLO, lw=1.5, ls="--", label="agent's route, without sharing"),
            Line2D([], [], color="0.3", marker="o", lw=0, ms=4, label="start"),
            Line2D([], [], color="0.3", marker="s", lw=0, ms=4, label="arrived"),
            Line2D([], [], color="0.3", marker="x", lw=0, ms=5, label="stopped: goal unreachable"),
        ]
        fig.legend(handles=handles, loc="upper center", ncol=5, fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, 1.0 - 0.75 / fig.get_figheight()))  # fmt: skip
        fig.suptitle(
            f"{report.map}, seed {report.seed}, {report.agents} agents: sharing saved {report.saving:.4g}"
            f" (closed in this world: {', '.join(report.world_closed) or 'none'})",
            fontsize=11,
        )
        fig.tight_layout(rect=(0, 0, 1, 1.0 - 1.5 / fig.get_figheight()))
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        save(fig, out, dpi=100 if n <= 30 else 80)
    finally:
        plt.close(fig)
    return out
