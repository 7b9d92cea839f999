"""Loading and validating map files (JSON, YAML) into a :class:`UGraph`.

Validation reports *every* problem it finds, each with a JSON path, in one
:class:`~planner_svc.errors.MapError`: malformed elements, unknown vertices, duplicate ids,
weights that are not finite and > 0, ``p_open`` outside [0, 1], self-loops, a connection that
is both an edge and a switch, and an empty map.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import msgspec

from planner_svc.errors import MapError, Problem
from planner_svc.model.spec import MAP_FORMAT, Edge, MapSpec, Switch, Vertex
from planner_svc.model.ugraph import UGraph


def _convert(obj: Any, typ: type, path: str, problems: list[Problem]) -> Any:
    try:
        return msgspec.convert(obj, typ)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        where = path
        if " - at `$" in msg:
            msg, _, rest = msg.rpartition(" - at `$")
            where = path + rest.rstrip("`")
        problems.append(Problem(where, msg))
        return None


def validate(raw: Any, source: str = "map") -> MapSpec:
    """Validate a decoded JSON/YAML document and return the :class:`MapSpec`.

    Raises :class:`MapError` listing every problem found.
    """
    problems: list[Problem] = []
    if not isinstance(raw, dict):
        raise MapError([Problem("$", f"expected an object, got {type(raw).__name__}")], source)
    known = {"vertices", "edges", "switches", "name", "version", "format"}
    for key in raw:
        if key not in known:
            problems.append(Problem(f"$.{key}", "unknown field"))
    fmt = raw.get("format", MAP_FORMAT)
    if fmt != MAP_FORMAT:
        problems.append(Problem("$.format", f"unsupported map format {fmt!r}; expected {MAP_FORMAT!r}"))
    for key in ("name", "version"):
        if key in raw and raw[key] is not None and not isinstance(raw[key], str):
            problems.append(Problem(f"$.{key}", "expected a string"))

    def items(key: str) -> list[Any]:
        value = raw.get(key, [])
        if not isinstance(value, list):
            problems.append(Problem(f"$.{key}", "expected an array"))
            return []
        return value

    vertices = [_convert(v, Vertex, f"$.vertices[{i}]", problems) for i, v in enumerate(items("vertices"))]
    edges = [_convert(e, Edge, f"$.edges[{i}]", problems) for i, e in enumerate(items("edges"))]
    switches = [_convert(s, Switch, f"$.switches[{i}]", problems) for i, s in enumerate(items("switches"))]
    if "vertices" not in raw or not items("vertices"):
        problems.append(Problem("$.vertices", "the map has no vertices"))

    seen: dict[str, int] = {}
    for i, v in enumerate(vertices):
        if v is None:
            continue
        if v.id in seen:
            problems.append(
                Problem(
                    f"$.vertices[{i}].id", f"duplicate vertex id {v.id!r} (first at $.vertices[{seen[v.id]}])"
                )
            )
        else:
            seen[v.id] = i
        for axis in ("x", "y"):
            c = getattr(v, axis)
            if c is not None and not math.isfinite(c):
                problems.append(Problem(f"$.vertices[{i}].{axis}", "coordinate is not finite"))

    def check_connection(c: Edge | Switch, path: str) -> None:
        for field, name in (("source", "from"), ("target", "to")):
            vid = getattr(c, field)
            if vid not in seen:
                problems.append(Problem(f"{path}.{name}", f"unknown vertex {vid!r}"))
        if c.source == c.target:
            problems.append(Problem(path, f"connects vertex {c.source!r} to itself"))
        if not (math.isfinite(c.weight) and c.weight > 0):
            problems.append(Problem(f"{path}.weight", f"weight must be finite and > 0, got {c.weight!r}"))

    edge_ids: dict[str, str] = {}
    edge_pairs: dict[tuple[str, str], int] = {}
    for i, e in enumerate(edges):
        if e is None:
            continue
        path = f"$.edges[{i}]"
        check_connection(e, path)
        if e.id is not None:
            if e.id in edge_ids:
                problems.append(
                    Problem(f"{path}.id", f"duplicate connection id {e.id!r} (first at {edge_ids[e.id]})")
                )
            else:
                edge_ids[e.id] = path
        edge_pairs.setdefault((e.source, e.target), i)
        if not e.directed:
            edge_pairs.setdefault((e.target, e.source), i)

    for i, s in enumerate(switches):
        if s is None:
            continue
        path = f"$.switches[{i}]"
        check_connection(s, path)
        if s.id in edge_ids:
            problems.append(
                Problem(f"{path}.id", f"duplicate connection id {s.id!r} (first at {edge_ids[s.id]})")
            )
        else:
            edge_ids[s.id] = path
        if not (0.0 <= s.p_open <= 1.0):
            problems.append(Problem(f"{path}.p_open", f"p_open must be in [0, 1], got {s.p_open!r}"))
        pairs = [(s.source, s.target)] if s.directed else [(s.source, s.target), (s.target, s.source)]
        for pair in pairs:
            if pair in edge_pairs:
                problems.append(
                    Problem(
                        path,
                        f"switch {s.id!r} is also an edge ($.edges[{edge_pairs[pair]}]):"
                        " a connection is either certain or uncertain",
                    )
                )
                break

    if problems:
        raise MapError(problems, source)
    return MapSpec(
        vertices=vertices,
        edges=edges,
        switches=switches,
        name=raw.get("name"),
        version=raw.get("version"),
    )


def decode_document(data: bytes, suffix: str, source: str) -> Any:
    """Decode JSON or YAML bytes into Python objects; syntax errors become :class:`MapError`."""
    try:
        if suffix in (".yaml", ".yml"):
            return msgspec.yaml.decode(data)
        return msgspec.json.decode(data)
    except (msgspec.DecodeError, ValueError) as exc:
        raise MapError(
            [Problem("$", f"not valid {'YAML' if suffix in ('.yaml', '.yml') else 'JSON'}: {exc}")], source
        ) from None


def load_map(path: str | Path) -> UGraph:
    """Load a map file (``.json``, ``.yaml``/``.yml``, or ``.graph`` in the CTP format).

    Raises :class:`MapError` (every problem, with its path) or ``OSError`` if unreadable.
    """
    p = Path(path)
    data = p.read_bytes()
    if p.suffix == ".graph":
        from planner_svc.model.ctp import parse_ctp

        return UGraph(parse_ctp(data.decode("utf-8", errors="replace"), source=str(p)))
    return UGraph(validate(decode_document(data, p.suffix.lower(), str(p)), str(p)))


def loads_map(data: bytes | str, fmt: str = "json", source: str = "map") -> UGraph:
    """Like :func:`load_map` for in-memory data; ``fmt`` is ``json``, ``yaml`` or ``ctp``."""
    if isinstance(data, str):
        data = data.encode()
    if fmt == "ctp":
        from planner_svc.model.ctp import parse_ctp

        return UGraph(parse_ctp(data.decode("utf-8", errors="replace"), source=source))
    return UGraph(validate(decode_document(data, "." + fmt, source), source))
