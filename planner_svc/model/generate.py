"""Seeded generators of benchmark maps: grids of corridors with doors, Delaunay graphs.

Both return a :class:`~planner_svc.model.spec.MapSpec`; the same arguments give the same map
on every machine (``random.Random(seed)``, fixed iteration orders).
"""

from __future__ import annotations

import math
import random

from planner_svc.model.spec import Edge, MapSpec, Switch, Vertex


def grid_with_doors(
    width: int = 100,
    height: int = 100,
    doors: int = 20,
    seed: int = 0,
    rooms: tuple[int, int] = (5, 4),
    one_way: str = "none",
) -> MapSpec:
    """A building: a ``width`` x ``height`` grid of corridors (weight 1 per segment) divided by
    walls into ``rooms[0]`` x ``rooms[1]`` rooms.

    The walls along a serpentine through the rooms (left to right in even rows of rooms, back
    in odd ones) each have one certain opening at a random place, so the goal is always
    reachable, though by a long way; ``doors`` randomly placed doors in any wall are switches
    with ``p_open`` uniform in [0.2, 0.9], the short cuts worth trying.  Vertex ids are
    ``x,y``; the natural task is the corner ``0,0`` -> ``{width-1},{height-1}`` (:func:`grid_task`).

    ``one_way``: ``none``; ``aisles``, every row of corridor segments one-way, alternating
    direction from row to row (a warehouse; the columns stay two-way, so no agent can strand
    itself); ``serpentine``, the aisles and also the certain openings of the serpentine one-way,
    from the start's room towards the goal's (a one-way circulation: an agent that passes an
    opening, or a door, cannot come back the way it came).  The same seed places the same doors
    whatever ``one_way`` is.
    """
    if one_way not in ("none", "aisles", "serpentine"):
        raise ValueError(f"one_way must be none, aisles or serpentine, not {one_way!r}")
    rng = random.Random(seed)
    rx, ry = rooms
    wall_x = {width * k // rx for k in range(1, rx)}  # a wall between columns x-1 and x
    wall_y = {height * k // ry for k in range(1, ry)}

    def room(x: int, y: int) -> tuple[int, int]:
        return sum(x >= w for w in wall_x), sum(y >= w for w in wall_y)

    vertices = [Vertex(id=f"{x},{y}", x=float(x), y=float(y)) for y in range(height) for x in range(width)]
    inner: list[tuple[str, str]] = []
    crossings: dict[tuple[tuple[int, int], tuple[int, int]], list[tuple[str, str]]] = {}
    for y in range(height):
        for x in range(width):
            for nx_, ny_ in ((x + 1, y), (x, y + 1)):
                if nx_ >= width or ny_ >= height:
                    continue
                a, b = f"{x},{y}", f"{nx_},{ny_}"
                ra, rb = room(x, y), room(nx_, ny_)
                if ra == rb:
                    inner.append((a, b))
                else:
                    crossings.setdefault((ra, rb), []).append((a, b))

    def aisle(a: str, b: str) -> Edge:
        ya, yb = (int(v.split(",")[1]) for v in (a, b))
        if one_way == "none" or ya != yb:
            return Edge(source=a, target=b, weight=1.0)
        forward = ya % 2 == 0  # even rows run towards larger x
        return Edge(source=a if forward else b, target=b if forward else a, weight=1.0, directed=True)

    def rank(r: tuple[int, int]) -> int:  # a room's place on the serpentine
        return r[1] * rx + (r[0] if r[1] % 2 == 0 else rx - 1 - r[0])

    edges = [aisle(a, b) for a, b in inner]
    candidates: list[tuple[str, str]] = []
    for wall in sorted(crossings):
        spots = crossings[wall]
        (ax, ay), (bx, by) = wall
        along_row = ay == by
        at_row_end = ax == bx and ax == (rx - 1 if ay % 2 == 0 else 0)
        if along_row or at_row_end:  # the certain route: a serpentine through the rooms
            opening = rng.randrange(len(spots))
            a, b = spots[opening]
            if one_way == "serpentine":
                if rank(room(*map(int, a.split(",")))) > rank(room(*map(int, b.split(",")))):
                    a, b = b, a
                edges.append(Edge(source=a, target=b, weight=1.0, directed=True))
            else:
                edges.append(Edge(source=a, target=b, weight=1.0))
            candidates.extend(spot for i, spot in enumerate(spots) if i != opening)
        else:
            candidates.extend(spots)
    switches = [
        Switch(id=f"door{i}", source=a, target=b, p_open=round(rng.uniform(0.2, 0.9), 3), weight=1.0)
        for i, (a, b) in enumerate(rng.sample(candidates, doors))
    ]
    name = f"building{width}x{height}-d{doors}-s{seed}" + ("" if one_way == "none" else f"-{one_way}")
    return MapSpec(vertices=vertices, edges=edges, switches=switches, name=name)


def grid_task(width: int = 100, height: int = 100) -> tuple[str, str]:
    """Start and goal of :func:`grid_with_doors`: opposite corners."""
    return "0,0", f"{width - 1},{height - 1}"


def _delaunay(points: list[tuple[float, float]]) -> list[tuple[int, int]]:
    """Delaunay triangulation edges by Bowyer-Watson (O(n^2); fine for a few hundred points)."""
    xs = [p[0] for p in points]
    ys = [p[1] for p in points]
    span = max(max(xs) - min(xs), max(ys) - min(ys)) * 10 + 1
    cx, cy = (max(xs) + min(xs)) / 2, (max(ys) + min(ys)) / 2
    pts = [*points, (cx - span, cy - span), (cx + span, cy - span), (cx, cy + span)]
    n = len(points)
    tris: list[tuple[int, int, int]] = [(n, n + 1, n + 2)]

    def circum(t: tuple[int, int, int]) -> tuple[float, float, float]:
        (ax, ay), (bx, by), (qx, qy) = pts[t[0]], pts[t[1]], pts[t[2]]
        d = 2 * (ax * (by - qy) + bx * (qy - ay) + qx * (ay - by))
        ux = (
            (ax * ax + ay * ay) * (by - qy)
            + (bx * bx + by * by) * (qy - ay)
            + (qx * qx + qy * qy) * (ay - by)
        ) / d
        uy = (
            (ax * ax + ay * ay) * (qx - bx)
            + (bx * bx + by * by) * (ax - qx)
            + (qx * qx + qy * qy) * (bx - ax)
        ) / d
        return ux, uy, (ax - ux) ** 2 + (ay - uy) ** 2

    cache = {tris[0]: circum(tris[0])}
    for i in range(n):
        px, py = pts[i]
        bad = [t for t in tris if (px - cache[t][0]) ** 2 + (py - cache[t][1]) ** 2 < cache[t][2]]
        count: dict[tuple[int, int], int] = {}
        for t in bad:
            for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
                e = (min(a, b), max(a, b))
                count[e] = count.get(e, 0) + 1
        bad_set = set(bad)
        tris = [t for t in tris if t not in bad_set]
        for (a, b), c in sorted(count.items()):
            if c == 1:
                t = (a, b, i)
                tris.append(t)
                cache[t] = circum(t)
    edges: set[tuple[int, int]] = set()
    for t in tris:
        for a, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0])):
            if a < n and b < n:
                edges.add((min(a, b), max(a, b)))
    return sorted(edges)


def delaunay_map(
    n: int = 200,
    switch_fraction: float = 0.25,
    seed: int = 0,
    switches: int | None = None,
    one_way: float = 0.0,
) -> tuple[MapSpec, str, str]:
    """A Delaunay graph on ``n`` random points in the unit square (weights: Euclidean length x 100).

    A ``switch_fraction`` of the edges (or exactly ``switches`` of them) become switches with
    ``p_open`` uniform in [0, 1).  Returns the map and the two farthest-apart vertices (the task
    of Aksakalli et al.).  ``one_way``: the fraction of the connections (certain or not) made
    one-way, in a random direction (drawn from a second stream, so the undirected map of the
    same seed is unchanged).
    """
    rng = random.Random(seed)
    pts = [(rng.random(), rng.random()) for _ in range(n)]
    tri = _delaunay(pts)
    k = round(len(tri) * switch_fraction) if switches is None else switches
    chosen = set(rng.sample(range(len(tri)), k))
    vertices = [Vertex(id=f"v{i}", x=round(x, 6), y=round(y, 6)) for i, (x, y) in enumerate(pts)]
    edges: list[Edge] = []
    sws: list[Switch] = []
    turn = random.Random(f"one-way {seed}")
    for i, (a, b) in enumerate(tri):
        w = round(100 * math.dist(pts[a], pts[b]), 6) or 1e-6
        directed = turn.random() < one_way
        if directed and turn.random() < 0.5:
            a, b = b, a
        if i in chosen:
            sws.append(
                Switch(
                    id=f"s{min(a, b)}-{max(a, b)}",
                    source=f"v{a}",
                    target=f"v{b}",
                    p_open=round(rng.random(), 6),
                    weight=w,
                    directed=directed,
                )
            )
        else:
            edges.append(Edge(source=f"v{a}", target=f"v{b}", weight=w, directed=directed))
    far = max(
        ((a, b) for a in range(n) for b in range(a + 1, n)), key=lambda ab: math.dist(pts[ab[0]], pts[ab[1]])
    )
    spec = MapSpec(vertices=vertices, edges=edges, switches=sws, name=f"delaunay{n}-k{k}-s{seed}")
    return spec, f"v{far[0]}", f"v{far[1]}"
