"""Importer for the public Canadian Traveller Problem format (mdp-engine, mdp-lib).

::

    p N M             N vertices (1..N), M edges
    e U V P COST      undirected edge U-V, P = probability that it is traversable

Start is vertex ``1`` and goal vertex ``N`` by convention.  An edge with ``P == 1`` is a
certain edge; every other edge becomes a switch; both get the id ``U-V``.  Blank lines, lines
whose first word is ``c`` and everything after a ``#`` are comments.

Every malformed line is reported with its number (``line 7``): an unknown line type, a wrong
number of fields, a vertex that is not an integer in 1..N, a self-loop, ``P`` outside [0, 1], a
``COST`` that is not finite and > 0, an edge given twice (in either orientation), a missing or
repeated ``p`` line, and an edge count that differs from the header's ``M``.
"""

from __future__ import annotations

import re

from planner_svc.errors import LimitExceeded, MapError, Problem
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits
from planner_svc.model.mapcheck import remap_problems, validate
from planner_svc.model.spec import MapSpec

_INT = re.compile(r"[0-9]+\Z")
_MAX_DIGITS = 18  # any count or vertex number with more digits is over every bound (and int()
# of a few thousand digits raises ValueError)


def _shown(token: str) -> str:
    return repr(token if len(token) <= 24 else f"{token[:20]}... ({len(token)} characters)")


def _declared(token: str, limit: str, limits: MapLimits, lineno: int, source: str) -> int:
    """A header count, refused over its bound before anything is allocated."""
    if len(token) > _MAX_DIGITS:
        bound = getattr(limits, limit)
        raise LimitExceeded(limit, float(token), bound, f"{source} line {lineno}: a {len(token)}-digit count")
    value = int(token)
    limits.check(limit, value, f"{source} line {lineno}: declared in the 'p' line")
    return value


_NUMBER = re.compile(r"[+-]?([0-9]+(\.[0-9]*)?|\.[0-9]+)([eE][+-]?[0-9]+)?\Z")


def parse_ctp(text: str, source: str = "ctp", limits: MapLimits = DEFAULT_LIMITS) -> MapSpec:
    """Parse CTP text into a validated :class:`~planner_svc.model.spec.MapSpec`.

    Raises :class:`MapError` listing every malformed line (``line N`` as the path), and
    :class:`~planner_svc.errors.LimitExceeded` as soon as the ``p`` line declares more vertices
    or edges than ``limits`` allow (before any vertex is built).
    """
    problems: list[Problem] = []
    header: tuple[int, int, int] | None = None  # (line, N, M)
    lines: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        parts = line.split("#", 1)[0].split()
        if not parts or parts[0] == "c":
            continue
        where = f"line {lineno}"
        if parts[0] == "p":
            if len(parts) != 3 or not (_INT.match(parts[1]) and _INT.match(parts[2])):
                problems.append(
                    Problem(where, f"expected 'p N M' with integers N, M; got {_shown(line.strip())}")
                )
            elif header is not None:
                problems.append(Problem(where, f"a second 'p' line (the first is line {header[0]})"))
            else:
                n_ = _declared(parts[1], "max_map_vertices", limits, lineno, source)
                header = (lineno, n_, _declared(parts[2], "max_map_connections", limits, lineno, source))
                if header[1] == 0:
                    problems.append(Problem(where, "the map has no vertices (N = 0)"))
        elif parts[0] == "e":
            lines.append((lineno, parts))
        else:
            problems.append(
                Problem(where, f"unknown line type {_shown(parts[0])} (expected 'p', 'e' or 'c')")
            )
    if header is None:
        problems.append(Problem("line 1", "missing 'p N M' header"))
    elif header[2] != len(lines):
        problems.append(
            Problem(f"line {header[0]}", f"the header declares {header[2]} edges, the file has {len(lines)}")
        )
    n = header[1] if header is not None else None

    edges: list[dict[str, object]] = []
    switches: list[dict[str, object]] = []
    origins: dict[str, str] = {}
    first: dict[tuple[int, int], int] = {}
    for lineno, parts in lines:
        where = f"line {lineno}"
        if len(parts) != 5:
            problems.append(Problem(where, f"expected 'e U V P COST', got {_shown(' '.join(parts))}"))
            continue
        _, su, sv, sp, sc = parts
        bad = False
        ends: list[int] = []
        for s in (su, sv):
            if not _INT.match(s) or len(s) > _MAX_DIGITS or (n is not None and not 1 <= int(s) <= n):
                rng = f" in 1..{n}" if n is not None else ""
                problems.append(Problem(where, f"vertex {_shown(s)} is not an integer{rng}"))
                bad = True
            else:
                ends.append(int(s))
        if not bad and ends[0] == ends[1]:
            problems.append(Problem(where, f"edge {su}-{sv} connects vertex {su} to itself"))
            bad = True
        if not _NUMBER.match(sp) or not 0.0 <= float(sp) <= 1.0:
            problems.append(Problem(where, f"P must be a number in [0, 1], got {_shown(sp)}"))
            bad = True
        if not _NUMBER.match(sc) or not float(sc) > 0.0 or float(sc) == float("inf"):
            problems.append(Problem(where, f"COST must be a finite number > 0, got {_shown(sc)}"))
            bad = True
        if bad:
            continue
        key = (min(ends), max(ends))
        if key in first:
            problems.append(Problem(where, f"edge {su}-{sv} is given twice (first at line {first[key]})"))
            continue
        first[key] = lineno
        p, cost = float(sp), float(sc)
        if p == 1.0:
            origins[f"$.edges[{len(edges)}]"] = where
            edges.append({"from": su, "to": sv, "weight": cost, "id": f"{su}-{sv}"})
        else:
            origins[f"$.switches[{len(switches)}]"] = where
            switches.append({"id": f"{su}-{sv}", "from": su, "to": sv, "p_open": p, "weight": cost})
    if problems:
        raise MapError(problems, source)
    assert n is not None
    raw = {
        "vertices": [{"id": str(i)} for i in range(1, n + 1)],
        "edges": edges,
        "switches": switches,
    }
    try:
        return validate(raw, source, limits)
    except MapError as exc:  # not expected (but for too large weights): the rules are checked above
        raise remap_problems(exc, origins, source) from None
