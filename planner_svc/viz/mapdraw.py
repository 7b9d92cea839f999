"""A map, and optionally its conditional plan, as a PNG or SVG picture (``planner-svc draw``,
whose command line is :mod:`planner_svc.cli.draw`).

The map (left): vertices at the map's coordinates (or the stable layout of :mod:`.layout`),
certain connections in grey with their costs, doors and other switches dashed with their
``p_open`` (the colour darkens as a door gets less likely to be open), one-way connections
with arrowheads, levels side by side.

With ``--from``/``--to`` the task is planned with the planner registry (``--planner``,
``--budget``) and the plan's first moves are drawn over the map: the first walk in dark blue,
then each outcome of what is observed at its end in its own colour, offset sideways so that
walks along the same corridor stay apart; the legend says which is which.  The plan itself
(right) is the conditional tree of :func:`planner_svc.planning.plantree.plan_tree`, read left
to right: each box is a walk with the expected cost from there (objective of the plan), each
fork an observation, each branch labelled with the switches it finds open or closed and its
probability.  The tree stops after ``--depth`` decisions along any branch (``...`` marks a cut).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from planner_svc.model.spec import Switch
from planner_svc.model.ugraph import UGraph
from planner_svc.viz.planview import Box

FIRST_MOVE = "#1f3d7a"
BRANCH_COLORS = ("#2a9df4", "#9b59b6", "#17a589", "#c0392b", "#7f8c8d", "#b7950b", "#e67e22", "#34495e")


# ---- the picture ------------------------------------------------------------------------------


def _door_style(s: Switch, named: bool) -> tuple[Any, str]:
    import matplotlib.pyplot as plt

    color = plt.get_cmap("Oranges")(0.45 + 0.5 * (1.0 - s.p_open))
    return color, f"{s.id} p={s.p_open:.2g}" if named else f"{s.p_open:.2g}"


def _walk(b: Box) -> str:
    if b.kind == "arrived":
        return "arrived"
    if b.kind == "unreachable":
        return "stop: goal unreachable"
    hops = b.path[1:]
    shown = ", ".join(hops) if len(hops) <= 4 else f"{hops[0]}, {hops[1]}, ..., {hops[-1]}"
    return f"go {shown} ({b.cost:.4g})" + (": arrive" if b.kind == "goal" else "")


def _box_text(b: Box) -> str:
    if b.kind == "look":
        more = ", ..." if len(b.observe) > 3 else ""
        return f"at {b.at}: look at {', '.join(b.observe[:3])}{more}"
    head = f"if {b.label}, p={b.probability:.3g}:\n" if b.label else ""
    if b.kind == "more":
        return head + "..."
    text = f"{head}at {b.at}: {_walk(b)}\nE[cost] {b.expected_cost:.4g}"
    if b.p_success < 1.0 - 1e-9:
        text += f", P(success) {b.p_success:.3g}"
    return text


def _first_moves(root: Box) -> list[tuple[str, list[str], str]]:
    """(legend label, path, role) of the first walk and each walk that follows what it observes."""
    moves: list[tuple[str, list[str], str]] = []
    first = root.kind not in ("look", "more") and len(root.path) >= 2
    if first:
        moves.append((f"first: {_walk(root)}, E[cost] {root.expected_cost:.4g}", root.path, "first"))
    for b in root.kids:
        if b.kind != "more" and len(b.path) >= 2:
            cond = f"if {b.label}, p={b.probability:.3g}: " if b.label else ""
            moves.append(
                (
                    f"{'then ' if first else ''}{cond}{_walk(b)}, E[cost] {b.expected_cost:.4g}",
                    b.path,
                    "branch",
                )
            )
    return moves


def _tree_extent(b: Box) -> tuple[int, int]:
    """(leaves, depth) of a plan tree."""
    if not b.kids:
        return 1, 1
    ext = [_tree_extent(c) for c in b.kids]
    return sum(e[0] for e in ext), 1 + max(e[1] for e in ext)


def _draw_tree(ax: Any, root: Box) -> None:
    slot = [0.0]

    def place(b: Box, d: int) -> float:
        if not b.kids:
            y = -slot[0]
            slot[0] += 1.0
        else:
            ys = [place(c, d + 1) for c in b.kids]
            y = sum(ys) / len(ys)
            for yc in ys:
                ax.plot([d, d + 1], [y, yc], color="0.6", lw=1.0, zorder=1)
        ax.annotate(
            _box_text(b), (d, y), fontsize=7, ha="center", va="center", zorder=4, linespacing=1.3,
            bbox={"boxstyle": "round,pad=0.35", "fc": "#fff8ef" if b.label else "white",
                  "ec": FIRST_MOVE if d == 0 else "0.45", "lw": 1.2 if d == 0 else 0.8},
        )  # fmt: skip
        return y

    place(root, 0)
    leaves, depth = _tree_extent(root)
    ax.set_xlim(-0.6, depth - 0.4)
    ax.set_ylim(-leaves + 0.4, 0.6)
    ax.axis("off")


def draw(
    graph: UGraph,
    path: Path,
    *,
    levels: dict[str, str] | None = None,
    tree: Box | None = None,
    start: str | None = None,
    goal: str | None = None,
    title: str = "",
    subtitle: str = "",
) -> Path:
    """Draw the map (and the plan ``tree`` of :func:`plan_tree`, if given) to ``path`` (module doc)."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from planner_svc.viz import save
    from planner_svc.viz.layout import connections, layout
    from planner_svc.viz.mapart import (
        draw_connections,
        draw_frames,
        draw_vertices,
        finish,
        font_size,
        geometry,
        offset_path,
        route_arrows,
    )

    lay = layout(graph, levels)
    fs = font_size(graph.n_vertices)
    allpts = [p for shape in geometry(graph, lay).values() for p in shape] + list(lay.pos.values())
    allpts += [(c, d) for f in lay.frames for c, d in ((f.x0, f.y0), (f.x1, f.y1))]
    xs = [p[0] for p in allpts]
    ys = [p[1] for p in allpts]
    aspect = (max(ys) - min(ys) + lay.scale) / max(max(xs) - min(xs) + lay.scale, 1e-9)
    map_w = 7.5 if graph.n_vertices <= 40 else 10.0
    map_h = min(max(map_w * aspect, 3.5), 10.0)
    shown = tree
    moves = _first_moves(tree) if tree is not None else []
    legend_rows = 4 + min(len(moves), len(BRANCH_COLORS) + 1) + 2 * (tree is not None)
    legend_h = 0.2 * (legend_rows if tree is not None else (legend_rows + 1) // 2) + 0.2
    tree_w, tree_h = 0.0, 0.0
    if shown is not None:
        leaves, tdepth = _tree_extent(shown)
        tree_w, tree_h = 2.5 * tdepth, 0.62 * leaves + 0.8
    height = max(map_h + legend_h + 0.9, tree_h)
    fig = plt.figure(figsize=(map_w + tree_w, height))
    grid = fig.add_gridspec(
        2, 2 if shown is not None else 1, width_ratios=[map_w, tree_w] if shown is not None else [1],
        height_ratios=[height - legend_h, legend_h],
    )  # fmt: skip
    ax = fig.add_subplot(grid[0, 0])
    lax = fig.add_subplot(grid[1, 0])
    lax.axis("off")
    tax = fig.add_subplot(grid[:, 1]) if shown is not None else None
    try:
        draw_frames(ax, lay)
        named = graph.n_switches <= 12
        draw_connections(
            ax,
            graph,
            lay,
            lambda sw: _door_style(sw, named),
            weights=len(graph.spec.edges) <= 60,
            fontsize=fs,
        )
        handles: list[Any] = [
            Line2D([], [], color="0.62", lw=2.2, label="certain connection (cost)"),
            Line2D([], [], color=plt.get_cmap("Oranges")(0.7), lw=2.6, ls=(0, (4, 2)),
                   label="door / switch (p_open; darker = less likely open)"),
        ]  # fmt: skip
        if any(c.directed for c in connections(graph)):
            handles.append(Line2D([], [], color="0.4", marker=">", lw=0, label="one-way"))
        if tree is not None:
            geo = geometry(graph, lay)
            k = 0
            for label, route, role in moves[: len(BRANCH_COLORS)]:
                color = FIRST_MOVE if role == "first" else BRANCH_COLORS[k % len(BRANCH_COLORS)]
                off = 0.0 if role == "first" else lay.scale * 0.05 * (k + 1)
                k += role == "branch"
                px, py = offset_path(lay, route, off, geo)
                ax.plot(px, py, color=color, lw=3.2 if role == "first" else 2.0, alpha=0.9, zorder=4,
                        solid_capstyle="round")  # fmt: skip
                route_arrows(ax, px, py, color, 4.5)
                handles.append(Line2D([], [], color=color, lw=2.6, label=label))
            if len(moves) > len(BRANCH_COLORS):
                handles.append(
                    Line2D([], [], lw=0, label=f"... {len(moves) - len(BRANCH_COLORS)} more outcomes")
                )
        draw_vertices(ax, lay, fontsize=fs)
        for vid, marker, color, name in ((start, "^", FIRST_MOVE, "start"), (goal, "*", "#f1c40f", "goal")):
            if vid is not None:
                x, y = lay.pos[vid]
                ax.scatter([x], [y], marker=marker, s=170, c=color, edgecolors="black", linewidths=0.8,
                           zorder=8.5)  # fmt: skip
                handles.append(Line2D([], [], marker=marker, color=color, markeredgecolor="black", lw=0,
                                      markersize=10, label=f"{name} {vid}"))  # fmt: skip
        finish(ax, lay, graph)
        lax.legend(handles=handles, loc="upper left", fontsize=7, frameon=False,
                   ncol=1 if tree is not None else 2)  # fmt: skip
        where = "coordinates from the map" if lay.from_map else "layout by travel cost (no coordinates)"
        ax.set_title(f"{graph.n_vertices} vertices, {graph.n_switches} switches; {where}", fontsize=8,
                     color="0.35")  # fmt: skip
        if tax is not None and shown is not None:
            _draw_tree(tax, shown)
            tax.set_title("the conditional plan (read left to right)", fontsize=9)
        fig.suptitle(title + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
        fig.tight_layout()
        save(fig, path)
    finally:
        plt.close(fig)
    return path
