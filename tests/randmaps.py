"""Seeded random small U-graphs for checking planners against the references in ``reference.py``.

``random_case(seed)`` always returns the same case for the same seed (its own
``random.Random(seed)``; no global state, no iteration over sets or dicts of strings).  Every case
prints as ``seed=N`` and carries its map as JSON (``case.dump()``), so a failure message names
what to replay::

    from tests.randmaps import random_case
    case = random_case(N)

What the generator mixes, by design: 3-7 vertices with shuffled string ids (map order is not
alphabetical order); 0-6 switches and 0-(n+2) certain edges, each directed with probability
1/4; parallel connections; ``p_open`` sometimes exactly 0 or 1; weights drawn from a small set
(integers and dyadic fractions, so equal-cost ties are common, plus a few non-dyadic ones);
start == goal in about one case in ten, and goals cut off from every certain edge in about one
in ten (often unreachable, or reachable only through switches).
"""

from __future__ import annotations

import json
import random
from dataclasses import dataclass
from typing import Any

from planner_svc.model import MapSpec, UGraph, validate

NAMES = ("a", "b", "c", "d", "e", "f", "g", "h", "k", "m", "p", "q", "r", "s", "t", "x", "y", "z")
WEIGHTS = (1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 0.5, 1.5, 2.5, 0.25, 0.1, 0.3, 7.0)
P_OPEN = (0.0, 1.0, 0.5, 0.5, 0.25, 0.75, 0.1, 0.9)


@dataclass(frozen=True)
class Case:
    """One random task: the map document, its compiled graph, and start and goal indices."""

    seed: int
    raw: dict[str, Any]
    spec: MapSpec
    graph: UGraph
    start: int
    goal: int

    @property
    def start_id(self) -> str:
        return self.graph.vertex_ids[self.start]

    @property
    def goal_id(self) -> str:
        return self.graph.vertex_ids[self.goal]

    def dump(self) -> str:
        """The map as JSON plus the task, for failure messages."""
        return f"seed={self.seed} start={self.start_id} goal={self.goal_id} map={json.dumps(self.raw)}"

    def __str__(self) -> str:
        return f"seed={self.seed}"


def _weight(rng: random.Random) -> float:
    return rng.choice(WEIGHTS) if rng.random() < 0.8 else float(rng.randint(1, 9))


def _p_open(rng: random.Random) -> float:
    return rng.choice(P_OPEN) if rng.random() < 0.7 else round(rng.uniform(0.05, 0.95), 3)


def random_map(rng: random.Random, one_way: float = 0.25, sinks: int = 0) -> tuple[dict[str, Any], int, int]:
    """A raw map document and ``(start, goal)`` vertex positions, drawn from ``rng``.

    ``one_way``: the probability that a connection is directed.  ``sinks``: that many extra
    vertices that certain one-way edges lead into and nothing leads out of (dead ends).
    """
    n = rng.randint(3, 7)
    ids = rng.sample(NAMES, n)
    start = rng.randrange(n)
    goal = start if rng.random() < 0.1 else rng.choice([i for i in range(n) if i != start])
    isolate_goal = rng.random() < 0.1
    edges: list[dict[str, Any]] = []
    covered: set[tuple[int, int]] = set()  # ordered pairs some certain edge connects
    for _ in range(rng.randint(0, n + 2)):
        a, b = rng.sample(range(n), 2)
        if isolate_goal and goal in (a, b):
            continue
        directed = rng.random() < one_way
        edges.append({"from": ids[a], "to": ids[b], "weight": _weight(rng), "directed": directed})
        covered.add((a, b))
        if not directed:
            covered.add((b, a))
    switches: list[dict[str, Any]] = []
    want = rng.randint(0, 6)
    tries = 0
    while len(switches) < want and tries < 50:
        tries += 1
        a, b = rng.sample(range(n), 2)
        directed = rng.random() < one_way
        if (a, b) in covered or (not directed and (b, a) in covered):
            continue  # a connection is either certain or uncertain
        switches.append(
            {
                "id": f"s{len(switches)}",
                "from": ids[a],
                "to": ids[b],
                "p_open": _p_open(rng),
                "weight": _weight(rng),
                "directed": directed,
            }
        )
    vertices = [{"id": i} for i in ids]
    for j in range(sinks):
        sink = f"sink{j}"
        vertices.append({"id": sink})
        for a in rng.sample(range(n), rng.randint(1, 2)):
            edges.append({"from": ids[a], "to": sink, "weight": _weight(rng), "directed": True})
    raw = {"name": "random", "vertices": vertices, "edges": edges, "switches": switches}
    return raw, start, goal


def random_case(seed: int, one_way: float = 0.25, sinks: int = 0) -> Case:
    """The random task for ``seed`` (always the same one for the same arguments)."""
    raw, start, goal = random_map(random.Random(seed), one_way, sinks)
    spec = validate(raw, source=f"random map seed={seed}")
    return Case(seed, raw, spec, UGraph(spec), start, goal)
