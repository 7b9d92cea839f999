"""The trial's picture: the map, each agent's route, and the switches as the fleet found them.

Two panels, with sharing and without, on the same world.  Certain edges are grey lines;
switches are dashed: green if the fleet found them open, red if closed, light grey if nobody
looked (an arrow for a one-way switch).  Each agent's route is a coloured line, offset a
little so that routes along the same corridor stay apart, from a circle (start) to a square
(arrived) or a cross (stopped: goal proven unreachable).  Vertices without coordinates are
placed by a seeded spring layout.  Uses matplotlib's non-interactive Agg backend.
"""

from __future__ import annotations

import math
from pathlib import Path

from planner_svc.errors import InvalidRequest
from planner_svc.model.ugraph import UGraph
from planner_svc.trial.report import RunResult, TrialReport


def positions(graph: UGraph) -> dict[str, tuple[float, float]]:
    """Vertex coordinates from the map, or a seeded spring layout if any is missing."""
    vs = graph.spec.vertices
    if all(v.x is not None and v.y is not None for v in vs):
        return {v.id: (float(v.x or 0.0), float(v.y or 0.0)) for v in vs}
    import networkx as nx

    g = nx.Graph()
    g.add_nodes_from(graph.vertex_ids)
    g.add_edges_from((e.source, e.target) for e in graph.spec.edges)
    g.add_edges_from((s.source, s.target) for s in graph.spec.switches)
    pos = nx.spring_layout(g, seed=1)
    return {k: (float(p[0]), float(p[1])) for k, p in pos.items()}


def _panel(
    ax: object, graph: UGraph, pos: dict[str, tuple[float, float]], run: RunResult, title: str
) -> None:
    from matplotlib.axes import Axes

    assert isinstance(ax, Axes)
    span = max(
        max(p[0] for p in pos.values()) - min(p[0] for p in pos.values()),
        max(p[1] for p in pos.values()) - min(p[1] for p in pos.values()),
        1e-9,
    )
    for e in graph.spec.edges:
        (x0, y0), (x1, y1) = pos[e.source], pos[e.target]
        ax.plot([x0, x1], [y0, y1], color="0.75", lw=3, zorder=1, solid_capstyle="round")
    known = {k.switch: k.open for k in run.knowledge}
    for s in graph.spec.switches:
        (x0, y0), (x1, y1) = pos[s.source], pos[s.target]
        status = known.get(s.id)
        color: str = "0.8" if status is None else ("tab:green" if status else "tab:red")
        ax.plot([x0, x1], [y0, y1], color=color, lw=3, ls="--", zorder=2)
        if s.directed:
            ax.annotate(
                "",
                xy=((x0 + 2 * x1) / 3, (y0 + 2 * y1) / 3),
                xytext=((2 * x0 + x1) / 3, (2 * y0 + y1) / 3),
                arrowprops={"arrowstyle": "->", "color": color, "lw": 2},
                zorder=2,
            )
        label = s.id + ("" if status is None else (" (open)" if status else " (closed)"))
        ax.text(
            (x0 + x1) / 2, (y0 + y1) / 2, label, fontsize=7, color=color, ha="center", va="bottom", zorder=5
        )
    import matplotlib.pyplot as plt

    cmap = plt.get_cmap("tab20")
    n = max(len(run.agents), 1)
    for i, a in enumerate(run.agents):
        rgba = cmap(i % 20)
        off = (i - (n - 1) / 2) * span * 0.05 / n
        xs, ys = [], []
        for u, v in zip(a.route, a.route[1:], strict=False):
            (x0, y0), (x1, y1) = pos[u], pos[v]
            dx, dy = x1 - x0, y1 - y0
            norm = math.hypot(dx, dy) or 1.0
            ox, oy = -dy / norm * off, dx / norm * off
            xs += [x0 + ox, x1 + ox]
            ys += [y0 + oy, y1 + oy]
        if not xs:
            xs, ys = [pos[a.start][0]], [pos[a.start][1]]
        ax.plot(xs, ys, color=rgba, lw=1.4, alpha=0.9, zorder=3, label=f"{a.agent} {a.realised:g}")
        ax.plot(xs[0], ys[0], "o", color=rgba, ms=5, zorder=4)
        end = "s" if a.outcome == "arrived" else "x"
        ax.plot(xs[-1], ys[-1], end, color=rgba, ms=6, zorder=4)
    for vid, (x, y) in pos.items():
        ax.plot(x, y, "o", color="black", ms=4, zorder=5)
        ax.text(x, y, " " + vid, fontsize=7, ha="left", va="top", zorder=6)
    ax.set_title(title, fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.axis("off")
    if len(run.agents) <= 24:
        ax.legend(fontsize=6, loc="upper left", bbox_to_anchor=(1.0, 1.0), frameon=False)


def plot_trial(graph: UGraph, report: TrialReport, path: str | Path) -> Path:
    """Write the trial's PNG to ``path`` (module doc); returns the path.  Raises
    :class:`~planner_svc.errors.InvalidRequest` if matplotlib is not installed."""
    try:
        import matplotlib
    except ImportError:
        raise InvalidRequest(
            "the trial plot needs matplotlib (pip install matplotlib), or use --no-plot"
        ) from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pos = positions(graph)
    fig, axes = plt.subplots(1, 2, figsize=(16, 7))
    try:
        _panel(axes[0], graph, pos, report.shared, f"with sharing: fleet cost {report.shared.total:g}")
        _panel(axes[1], graph, pos, report.solo, f"without sharing: fleet cost {report.solo.total:g}")
        fig.suptitle(
            f"{report.map}, seed {report.seed}, {report.agents} agents: sharing saved {report.saving:g}"
            f" (closed: {', '.join(report.world_closed) or 'none'})",
            fontsize=11,
        )
        fig.tight_layout()
        out = Path(path)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
    finally:
        plt.close(fig)
    return out
