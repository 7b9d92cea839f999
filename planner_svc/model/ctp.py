"""Importer for the public Canadian Traveller Problem format (mdp-engine, mdp-lib).

::

    p N M             N vertices (1..N), M edges
    e U V P COST      undirected edge U-V, P = probability that it is traversable

Start is vertex ``1`` and goal vertex ``N`` by convention.  An edge with ``P == 1`` is a
certain edge; every other edge becomes a switch with id ``U-V``.  Lines starting with ``c`` or
``#`` and blank lines are comments.
"""

from __future__ import annotations

import math

from planner_svc.errors import MapError, Problem
from planner_svc.model.mapfile import validate
from planner_svc.model.spec import MapSpec


def parse_ctp(text: str, source: str = "ctp") -> MapSpec:
    """Parse CTP text into a validated :class:`~planner_svc.model.spec.MapSpec`.

    Raises :class:`MapError` listing every malformed line (``line N`` as the path).
    """
    problems: list[Problem] = []
    n_vertices: int | None = None
    declared_edges: int | None = None
    edges: list[dict[str, object]] = []
    switches: list[dict[str, object]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split()
        if not parts or parts[0] in ("c", "#") or parts[0].startswith("#"):
            continue
        where = f"line {lineno}"
        if parts[0] == "p":
            if len(parts) != 3 or not (parts[1].isdigit() and parts[2].isdigit()):
                problems.append(Problem(where, f"expected 'p N M', got {line.strip()!r}"))
                continue
            n_vertices, declared_edges = int(parts[1]), int(parts[2])
            continue
        if parts[0] != "e":
            problems.append(Problem(where, f"unknown line type {parts[0]!r}"))
            continue
        if len(parts) != 5:
            problems.append(Problem(where, f"expected 'e U V P COST', got {line.strip()!r}"))
            continue
        try:
            p = float(parts[3])
            cost = float(parts[4])
        except ValueError:
            problems.append(Problem(where, f"P and COST must be numbers, got {parts[3]!r} {parts[4]!r}"))
            continue
        u, v = parts[1], parts[2]
        if not math.isfinite(p) or p < 0 or p > 1:
            problems.append(Problem(where, f"P must be in [0, 1], got {parts[3]}"))
            continue
        if p == 1.0:
            edges.append({"from": u, "to": v, "weight": cost, "id": f"{u}-{v}"})
        else:
            switches.append({"id": f"{u}-{v}", "from": u, "to": v, "p_open": p, "weight": cost})
    if n_vertices is None:
        problems.append(Problem("line 1", "missing 'p N M' header"))
    elif declared_edges is not None and declared_edges != len(edges) + len(switches) and not problems:
        problems.append(
            Problem("header", f"declares {declared_edges} edges, file has {len(edges) + len(switches)}")
        )
    if problems:
        raise MapError(problems, source)
    assert n_vertices is not None
    raw = {
        "vertices": [{"id": str(i)} for i in range(1, n_vertices + 1)],
        "edges": edges,
        "switches": switches,
    }
    return validate(raw, source)
