"""Decoding and validating map documents, and the helpers the importers share.

The importers (:mod:`.nav2`, :mod:`.rmf`, :mod:`.ctp`) build on this module; :mod:`.mapfile`
chooses between them and loads files.  Nothing here imports an importer, so the arrows run one
way: ``mapcheck`` < importers < ``mapfile``.

Validation reports *every* problem it finds, each with a JSON path such as
``$.edges[3].weight``, in one :class:`~planner_svc.errors.MapError`:

- malformed documents: not JSON/YAML (with line and column), ``NaN``/``Infinity`` in JSON,
  duplicate keys in an object (the last value would silently win);
- wrong types (a boolean is never a number, a number never a boolean or a string), unknown and
  missing fields, a list that is not a list;
- unknown vertices, duplicate vertex ids, duplicate connection ids (edges and switches share one
  namespace), self-loops, an empty map;
- weights that are not finite and > 0, ``p_open`` outside [0, 1] or NaN, coordinates that are
  not finite;
- a connection that is both an edge and a switch: the same ordered pair of vertices, taking
  direction into account (a directed edge ``a -> b`` and a directed switch ``b -> a`` are two
  different connections; an undirected one covers both directions).

Parallel edges and parallel switches (two doors between the same rooms) are allowed.  A switch's
``lanes`` (more connections it governs) are checked as connections of their own, at
``$.switches[i].lanes[j]``.

Every message names the element it is about (``edge 'a'-'b'``, ``switch 'door-1'``), so a
problem can be found without counting list positions.  The rules that a JSON Schema can express
are also declared on the Structs in :mod:`planner_svc.model.spec`; a final strict ``msgspec``
conversion guarantees that nothing this module accepts is rejected by the schema.
"""

from __future__ import annotations

import datetime
import itertools
import json
import math
import re
import sys
import types
import typing
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import msgspec

from planner_svc.errors import LimitExceeded, MapError, Problem
from planner_svc.model.leandecode import DECLINED, decode_collection, decode_json, decode_yaml
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits, json_scan
from planner_svc.model.spec import MAP_FORMAT, Edge, Lane, MapSpec, Switch, Vertex
from planner_svc.names import bad_label

if TYPE_CHECKING:
    import yaml

"""Map formats that :func:`loads_map` and :func:`load_spec` accept."""

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


# ---------------------------------------------------------------------------------------------
# paths and messages


def key_path(path: str, key: object) -> str:
    """The JSON path of ``key`` inside the object at ``path`` (``$.a`` or ``$["a b"]``)."""
    k = str(key)
    return f"{path}.{k}" if _IDENT.match(k) else f"{path}[{json.dumps(k)}]"


def kind(value: object) -> str:
    """A JSON-ish name for the type of ``value``, for messages."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "object"
    return type(value).__name__


def _label(what: str, obj: Any) -> str:
    """``switch 'd1'`` or ``edge 'a'-'b'``, from whatever the raw element offers."""
    if not isinstance(obj, dict):
        return what
    ident = obj.get("id")
    if isinstance(ident, str) and ident:
        return f"{what} {ident!r}"
    a, b = obj.get("from"), obj.get("to")
    if isinstance(a, str) and isinstance(b, str):
        arrow = "->" if obj.get("directed") is True else "-"
        return f"{what} {a!r}{arrow}{b!r}"
    return what


# ---------------------------------------------------------------------------------------------
# decoding JSON and YAML, with duplicate-key detection


Dups = dict[int, list[tuple[Any, int | None]]]
"""Keys given twice, by ``id()`` of the decoded object: ``[(key, line or None)]``."""


def _json_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


_YAML_LOADER: list[type[Any]] = []


def _yaml_loader() -> type[Any]:
    """A safe YAML loader whose mappings record duplicate keys (merge keys ``<<`` excepted);
    built on first use, so that JSON maps load without importing yaml."""
    if _YAML_LOADER:
        return _YAML_LOADER[0]
    import yaml

    try:
        from yaml import CSafeLoader as _SafeBase  # libyaml's parser: much faster on big maps
    except ImportError:  # pragma: no cover - PyYAML built without libyaml
        from yaml import SafeLoader as _SafeBase  # type: ignore[assignment]

    class _YamlLoader(_SafeBase):
        dups: Dups

    def _yaml_map(loader: _YamlLoader, node: yaml.MappingNode) -> Any:
        obj: dict[Any, Any] = {}
        yield obj
        own = {id(k) for k, _ in node.value if k.tag != "tag:yaml.org,2002:merge"}
        loader.flatten_mapping(node)
        seen_own: set[Any] = set()
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=False)
            try:
                hash(key)
            except TypeError:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping",
                    node.start_mark,
                    "found unhashable key",
                    key_node.start_mark,
                ) from None
            if id(key_node) in own:
                if key in seen_own:
                    loader.dups.setdefault(id(obj), []).append((key, key_node.start_mark.line + 1))
                seen_own.add(key)
            obj[key] = loader.construct_object(value_node, deep=False)

    _YamlLoader.add_constructor("tag:yaml.org,2002:map", _yaml_map)
    _YAML_LOADER.append(_YamlLoader)
    return _YamlLoader


def _decode_yaml(text: str, dups: Dups, source: str, limits: MapLimits) -> Any:
    import yaml

    try:
        loader = _yaml_loader()(text)  # a SafeLoader: plain data only
        loader.dups = dups
        try:
            node = loader.get_single_node()
            if node is None:
                return None
            if _ANCHOR.search(text) is not None:  # else no alias (and libyaml nests <= 1000)
                _check_yaml_nodes(node, limits, source)
            return loader.construct_document(node)
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        msg = "; ".join(str(m) for m in (exc.context, exc.problem) if m)
        raise MapError([Problem("$", f"not valid YAML: {msg}{where}")], source) from None
    except (yaml.YAMLError, ValueError, RecursionError) as exc:
        msg = " ".join(str(exc).split())
        raise MapError([Problem("$", f"not valid YAML: {msg}")], source) from None


def _duplicate_problems(doc: Any, path: str, dups: Dups, out: list[Problem]) -> None:
    if isinstance(doc, dict):
        for k, line in dups.get(id(doc), ()):
            where = f" (line {line})" if line is not None else ""
            out.append(Problem(key_path(path, k), f"key {k!r} given twice{where}: the last value would win"))
        for k, v in doc.items():
            _duplicate_problems(v, key_path(path, k), dups, out)
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            _duplicate_problems(v, f"{path}[{i}]", dups, out)


def _check_yaml_nodes(root: yaml.Node, limits: MapLimits, source: str) -> None:
    """Refuse a composed YAML node graph whose aliases expand too far or that nests too deeply.

    An alias is the same node object as its anchor, so the node graph is a DAG (or has a cycle,
    for a recursive alias): each node's expanded size is computed once, children first, by an
    explicit stack, so that the time is linear in the number of distinct nodes whatever the
    expansion would be.  The depth of a node counts the aliases it goes through.
    """
    size: dict[int, int] = {}
    height: dict[int, int] = {}
    distinct = 0
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    on_path: set[int] = set()
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            kids = _yaml_children(node)
            size[key] = 1 + sum(size[id(c)] for c in kids)
            height[key] = 1 + max((height[id(c)] for c in kids), default=0)
            continue
        if key in size:
            continue
        if key in on_path:
            raise MapError(
                [Problem("$", "not valid YAML: a recursive alias (an anchor used inside itself)")], source
            )
        distinct += 1
        on_path.add(key)
        stack.append((node, True))
        for c in _yaml_children(node):
            if id(c) not in size:
                stack.append((c, False))
    added = size[id(root)] - distinct
    if added > limits.max_yaml_aliases:
        raise LimitExceeded(
            "max_yaml_aliases", added, limits.max_yaml_aliases, f"{source}: nodes added by aliases"
        )
    limits.check("max_json_depth", height[id(root)] - 1, f"{source}: YAML nesting")


def _yaml_children(node: yaml.Node) -> list[yaml.Node]:
    import yaml

    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [n for pair in node.value for n in pair]
    return []


_ANCHOR = re.compile(r"&[^\s,\[\]{}]")


def _surrogate_problems(doc: Any, out: list[Problem]) -> None:
    """Every string (key or value) of ``doc`` that holds a lone surrogate (``"\\ud800"`` in
    JSON decodes to one; no UTF-8 text can hold it, so it would fail when encoded later)."""
    stack: list[tuple[Any, str]] = [(doc, "$")]
    while stack:
        obj, path = stack.pop()
        if isinstance(obj, str):
            if not obj.isascii() and _has_surrogate(obj):
                out.append(Problem(path, f"the string {obj!r} holds a lone surrogate (not Unicode text)"))
        elif isinstance(obj, dict):
            for k, v in obj.items():
                kp = key_path(path, k) if not (isinstance(k, str) and _has_surrogate(k)) else f"{path}[{k!r}]"
                if isinstance(k, str) and _has_surrogate(k):
                    out.append(Problem(kp, f"the key {k!r} holds a lone surrogate (not Unicode text)"))
                stack.append((v, kp))
        elif isinstance(obj, list):
            stack.extend((v, f"{path}[{i}]") for i, v in enumerate(obj))
    out.sort(key=lambda p: p.path)


def _has_surrogate(text: str) -> bool:
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        return True
    return False


def decode_document(
    data: bytes, suffix: str, source: str, limits: MapLimits = DEFAULT_LIMITS, *, lazy: str | None = None
) -> Any:
    """Decode JSON or YAML bytes (``suffix`` ``.yaml``/``.yml`` means YAML) into plain Python objects.

    Syntax errors (with line and column), ``NaN``/``Infinity`` in JSON, text that is not UTF-8,
    a lone surrogate in a string and keys given twice in one object become a :class:`MapError`.
    Before anything is built, ``limits`` are checked (:class:`~planner_svc.errors.LimitExceeded`):
    the size (``max_map_bytes``), the nesting (``max_json_depth``: a byte scan for JSON, the
    composed node graph for a YAML file with anchors; libyaml refuses more than 1000 levels) and,
    for YAML, the nodes that aliases add when expanded (``max_yaml_aliases``; the check runs on
    the node graph, so a "billion laughs" file costs time linear in its size).
    """
    is_yaml = suffix in (".yaml", ".yml")
    what = "YAML" if is_yaml else "JSON"
    limits.check("max_map_bytes", len(data), source)
    if not is_yaml:
        depth, members = json_scan(data)
        limits.check("max_json_depth", depth, source)
        if lazy is not None and b"\\u" not in data:  # (a surrogate check needs the whole document)
            doc = decode_collection(data, members, lazy)
            if doc is not DECLINED:
                return doc
        doc = decode_json(data, members)  # the lean decoder; the exact one below if it declines
        if doc is not DECLINED:
            if b"\\u" in data:
                _raise_surrogates(doc, source)
            return doc
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        msg = f"not valid {what}: not UTF-8 text ({exc.reason} at byte {exc.start})"
        raise MapError([Problem("$", msg)], source) from None
    dups: Dups = {}

    def json_object(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        obj: dict[str, Any] = {}
        for k, v in pairs:
            if k in obj:
                dups.setdefault(id(obj), []).append((k, None))
            obj[k] = v
        return obj

    if is_yaml:
        doc = decode_yaml(text, _yaml_loader())
        if doc is not DECLINED:
            return doc
        doc = _decode_yaml(text, dups, source, limits)
    else:
        try:
            doc = json.loads(text, object_pairs_hook=json_object, parse_constant=_json_constant)
        except (ValueError, RecursionError) as exc:
            msg = " ".join(str(exc).split())
            raise MapError([Problem("$", f"not valid {what}: {msg}")], source) from None
    if dups:
        found: list[Problem] = []
        _duplicate_problems(doc, "$", dups, found)
        raise MapError(found, source)
    if not is_yaml and "\\u" in text:  # only an escape can make a lone surrogate
        _raise_surrogates(doc, source)
    return doc


def _raise_surrogates(doc: Any, source: str) -> None:
    bad: list[Problem] = []
    _surrogate_problems(doc, bad)
    if bad:
        raise MapError(bad, source)


# ---------------------------------------------------------------------------------------------
# field-by-field conversion, so that every bad field of an element is reported


def _strip(tp: Any) -> Any:
    """``tp`` without ``Annotated`` constraints (checked by :func:`validate` with better messages)."""
    if typing.get_origin(tp) is typing.Annotated:
        return _strip(typing.get_args(tp)[0])
    if isinstance(tp, types.UnionType) or typing.get_origin(tp) is typing.Union:
        args = [_strip(a) for a in typing.get_args(tp)]
        out = args[0]
        for a in args[1:]:
            out = out | a
        return out
    return tp


def _convert_field(value: Any, tp: Any, path: str, label: str, problems: list[Problem]) -> tuple[bool, Any]:
    try:
        return True, msgspec.convert(value, tp)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        if " - at `$" in msg:
            msg, _, rest = msg.rpartition(" - at `$")
            path += rest.rstrip("`")
        if "Expected `str`" in msg and isinstance(value, int | float | datetime.date):
            msg += " (quote it)"
        problems.append(Problem(path, f"{label}: {msg}"))
        return False, None


_FIELDS: dict[type[Any], tuple[tuple[str, str, bool, Any], ...]] = {}


def _fields(typ: type[Any]) -> tuple[tuple[str, str, bool, Any], ...]:
    """``(encode_name, name, required, type without constraints)`` for each field of a Struct."""
    if typ not in _FIELDS:
        _FIELDS[typ] = tuple(
            (f.encode_name, f.name, f.required, _strip(f.type)) for f in msgspec.structs.fields(typ)
        )
    return _FIELDS[typ]


def _struct(obj: Any, typ: type[Any], what: str, path: str, problems: list[Problem]) -> Any:
    """Convert one element; every unknown, missing or mistyped field is a problem.  ``None`` if bad.

    Range constraints (weights, ``p_open``, non-empty ids) are left to :func:`validate`, which
    words them better; a well-formed element takes one fast ``msgspec.convert``.
    """
    try:
        return msgspec.convert(obj, typ)
    except msgspec.ValidationError:
        pass
    label = _label(what, obj)
    if not isinstance(obj, dict):
        problems.append(Problem(path, f"{label}: expected an object, got {kind(obj)}"))
        return None
    fields = _fields(typ)
    names = {f[0] for f in fields}
    ok = True
    for key in obj:
        if key not in names:
            problems.append(Problem(key_path(path, key), f"{label}: unknown field {str(key)!r}"))
            ok = False
    values: dict[str, Any] = {}
    for encode_name, name, required, tp in fields:
        if encode_name not in obj:
            if required:
                problems.append(Problem(key_path(path, encode_name), f"{label}: missing required field"))
                ok = False
            continue
        if typ is Switch and name == "lanes" and isinstance(obj[encode_name], list):
            # (each lane converted like an element, so that its range problems are left to validate)
            lanes = [
                _struct(item, Lane, f"{label} lane {j}", f"{key_path(path, encode_name)}[{j}]", problems)
                for j, item in enumerate(obj[encode_name])
            ]
            good, value = all(ln is not None for ln in lanes), lanes
        else:
            good, value = _convert_field(obj[encode_name], tp, key_path(path, encode_name), label, problems)
        ok = ok and good
        values[name] = value
    return typ(**values) if ok else None


# ---------------------------------------------------------------------------------------------
# validation


def _connection_label(what: str, c: Edge | Switch) -> str:
    if isinstance(c, Switch) or c.id is not None:
        return f"{what} {c.id!r}"
    return f"{what} {c.source!r}{'->' if c.directed else '-'}{c.target!r}"


def check_counts(vertices: int, connections: int, source: str, limits: MapLimits = DEFAULT_LIMITS) -> None:
    """Refuse a map of more than ``max_map_vertices`` vertices or ``max_map_connections``
    connections (:class:`~planner_svc.errors.LimitExceeded`), before its elements are built."""
    limits.check("max_map_vertices", vertices, f"{source}: vertices")
    limits.check("max_map_connections", connections, f"{source}: connections")


def _list_len(value: Any) -> int:
    return len(value) if isinstance(value, list) else 0


def _lanes_len(switches: Any) -> int:
    """The lanes of the raw switches (each lane is one more connection)."""
    if not isinstance(switches, list):
        return 0
    return sum(_list_len(s.get("lanes")) for s in switches if isinstance(s, dict))


def weight_problem(weights: Sequence[float], n_switches: int) -> Problem | None:
    """Why a map's finite weights could overflow a path's or a policy's cost, or ``None``.

    A simple path costs at most the sum ``W`` of all weights, and a policy of generic
    transitions (shortest paths, each ending where a switch is revealed, or at the goal) makes
    at most ``switches + 1`` of them, so ``(switches + 1) * W`` bounds every cost a planner
    adds up; if that is not a finite float, a sum of finite weights would become ``inf`` and
    the goal would look unreachable.
    """
    total = 0.0
    for w in weights:
        total += w
    if math.isfinite(total) and math.isfinite(total * (n_switches + 1)):
        return None
    return Problem(
        "$",
        f"the weights are too large: their sum ({total:.4g}) times (switches + 1) = {n_switches + 1}"
        f" is over {sys.float_info.max:.4g}, the largest float, so a path's cost could overflow"
        " to infinity (and a reachable goal look unreachable); scale the weights down",
    )


def validate(raw: Any, source: str = "map", limits: MapLimits = DEFAULT_LIMITS) -> MapSpec:
    """Validate a decoded JSON/YAML document and return the :class:`MapSpec`.

    Raises :class:`MapError` listing every problem found, in a stable order: the shape of the
    document and its elements first, then ids, references and values; the weights last
    (:func:`weight_problem`).  A map over ``limits`` is refused first, with
    :class:`~planner_svc.errors.LimitExceeded`.
    """
    problems: list[Problem] = []
    if not isinstance(raw, dict):
        raise MapError([Problem("$", f"a map must be an object, got {kind(raw)}")], source)
    check_counts(
        _list_len(raw.get("vertices")),
        _list_len(raw.get("edges")) + _list_len(raw.get("switches")) + _lanes_len(raw.get("switches")),
        source,
        limits,
    )
    top = {f.encode_name for f in msgspec.structs.fields(MapSpec)}
    for key in raw:
        if key not in top:
            problems.append(Problem(key_path("$", key), f"unknown field {str(key)!r}"))
    if "format" in raw and raw["format"] != MAP_FORMAT:
        problems.append(
            Problem("$.format", f"unsupported map format {raw['format']!r}; expected {MAP_FORMAT!r}")
        )
    for key in ("name", "version"):
        if key in raw and raw[key] is not None and not isinstance(raw[key], str):
            problems.append(Problem(f"$.{key}", f"expected a string, got {kind(raw[key])}"))

    def elements(key: str, typ: type[Any], what: str) -> list[tuple[int, Any]]:
        value = raw.get(key, [])
        if not isinstance(value, list):
            problems.append(Problem(f"$.{key}", f"expected an array of {key}, got {kind(value)}"))
            return []
        out = []
        for i, item in enumerate(value):
            s = _struct(item, typ, what, f"$.{key}[{i}]", problems)
            if s is not None:
                out.append((i, s))
        return out

    if raw.get("vertices", []) == []:
        problems.append(Problem("$.vertices", "the map has no vertices"))
    vertices: list[tuple[int, Vertex]] = elements("vertices", Vertex, "vertex")
    edges: list[tuple[int, Edge]] = elements("edges", Edge, "edge")
    switches: list[tuple[int, Switch]] = elements("switches", Switch, "switch")

    def raw_ids(key: str) -> Iterator[tuple[str, int, str]]:
        """``(key, index, id)`` of every element with a string id, well-formed or not (the
        paths are made only for a problem: a million of them would cost more than the map)."""
        value = raw.get(key)
        if not isinstance(value, list):
            return
        for i, item in enumerate(value):
            if isinstance(item, dict) and isinstance(ident := item.get("id"), str):
                yield key, i, ident

    # Ids first, from the raw elements, so that a malformed element still counts.
    known: dict[str, int] = {}
    for _, i, vid in raw_ids("vertices"):
        path = f"$.vertices[{i}]"
        if vid == "":
            problems.append(Problem(f"{path}.id", "vertex: id must not be empty"))
        elif (why := bad_label(vid)) is not None:
            problems.append(Problem(f"{path}.id", f"vertex id {vid!r}: {why}"))
        elif vid in known:
            first = f"$.vertices[{known[vid]}]"
            problems.append(Problem(f"{path}.id", f"duplicate vertex id {vid!r} (first at {first})"))
        else:
            known[vid] = i
    first_id: dict[str, tuple[str, int]] = {}
    for key, i, cid in itertools.chain(raw_ids("edges"), raw_ids("switches")):
        path = f"$.{key}[{i}]"
        what = "edge" if key == "edges" else "switch"
        if cid == "":
            problems.append(Problem(f"{path}.id", f"{what}: id must not be empty"))
        elif (why := bad_label(cid)) is not None:
            problems.append(Problem(f"{path}.id", f"{what} id {cid!r}: {why}"))
        elif cid in first_id:
            k0, i0 = first_id[cid]
            problems.append(
                Problem(f"{path}.id", f"{what} {cid!r}: duplicate connection id (first at $.{k0}[{i0}])")
            )
        else:
            first_id[cid] = (key, i)
    del first_id

    for i, v in vertices:
        for axis in ("x", "y"):
            c = getattr(v, axis)
            if c is not None and not math.isfinite(c):
                problems.append(
                    Problem(f"$.vertices[{i}].{axis}", f"vertex {v.id!r}: coordinate {c!r} is not finite")
                )

    def check_connection(c: Edge | Switch | Lane, path: str, label: str) -> None:
        for field, name in (("source", "from"), ("target", "to")):
            vid = getattr(c, field)
            if vid == "":
                problems.append(Problem(f"{path}.{name}", f"{label}: vertex id must not be empty"))
            elif vid not in known:
                problems.append(Problem(f"{path}.{name}", f"{label}: unknown vertex {vid!r}"))
        if c.source == c.target:
            problems.append(Problem(path, f"{label}: connects vertex {c.source!r} to itself"))
        if not (math.isfinite(c.weight) and c.weight > 0):
            problems.append(
                Problem(f"{path}.weight", f"{label}: weight must be finite and > 0, got {c.weight!r}")
            )

    # Only the vertex pairs that a switch joins can make an edge-and-switch conflict: the edges'
    # pairs are kept for those alone (a set per edge would cost more than the edge).
    switch_pairs = {(s.source, s.target) for _, s in switches} | {
        (s.target, s.source) for _, s in switches if not s.directed
    }
    for _, s in switches:
        for c in s.lanes:
            switch_pairs.add((c.source, c.target))
            if not c.directed:
                switch_pairs.add((c.target, c.source))
    edge_pairs: dict[tuple[str, str], int] = {}
    for i, e in edges:
        if (
            not (math.isfinite(e.weight) and e.weight > 0)
            or e.source == e.target
            or not (e.source in known and e.target in known)
        ):
            check_connection(e, f"$.edges[{i}]", _connection_label("edge", e))
        if switch_pairs:
            for pair in ((e.source, e.target), (e.target, e.source))[: 1 if e.directed else 2]:
                if pair in switch_pairs:
                    edge_pairs.setdefault(pair, i)
    del switch_pairs

    for i, s in switches:
        path = f"$.switches[{i}]"
        label = _connection_label("switch", s)
        check_connection(s, path, label)
        if not (0.0 <= s.p_open <= 1.0):
            problems.append(Problem(f"{path}.p_open", f"{label}: p_open must be in [0, 1], got {s.p_open!r}"))
        for j, c in enumerate(s.connections()):
            where = path if j == 0 else f"{path}.lanes[{j - 1}]"
            if j > 0:
                check_connection(c, where, f"{label} lane {j - 1}")
            pairs = [(c.source, c.target)] if c.directed else [(c.source, c.target), (c.target, c.source)]
            for pair in pairs:
                if pair in edge_pairs and c.source != c.target:
                    problems.append(
                        Problem(
                            where,
                            f"{label} from {pair[0]!r} to {pair[1]!r} is also an edge"
                            f" ($.edges[{edge_pairs[pair]}]): a connection is either certain or uncertain",
                        )
                    )
                    break

    if not problems:
        too_big = weight_problem(
            [c.weight for _, c in edges]
            + [c.weight for _, c in switches]
            + [c.weight for _, s in switches for c in s.lanes],
            len(switches),
        )
        if too_big is not None:
            problems.append(too_big)
    if problems:
        raise MapError(problems, source)
    spec = MapSpec(
        vertices=[v for _, v in vertices],
        edges=[e for _, e in edges],
        switches=[s for _, s in switches],
        name=raw.get("name"),
        version=raw.get("version"),
    )
    try:  # the schema's own rules (spec.py); any failure here is a check missing above
        _schema_check(spec)
    except msgspec.ValidationError as exc:
        raise MapError([Problem("$", str(exc))], source) from None
    return spec


_CHUNK = 4096


def _schema_check(spec: MapSpec) -> None:
    """Round-trip ``spec`` through the schema's types, a chunk of elements at a time (the same
    rules as converting the whole map, without a second copy of it in memory)."""
    head = MapSpec(vertices=spec.vertices[:1], name=spec.name, version=spec.version)
    msgspec.convert(msgspec.to_builtins(head), MapSpec)
    for items, tp in ((spec.vertices, Vertex), (spec.edges, Edge), (spec.switches, Switch)):
        for k in range(0, len(items), _CHUNK):
            msgspec.convert(msgspec.to_builtins(items[k : k + _CHUNK]), list[tp])  # type: ignore[valid-type]


def remap_problems(err: MapError, origins: dict[str, str], source: str) -> MapError:
    """Translate the paths of ``err`` (in a generated map) into paths of the original document.

    ``origins`` maps element paths of the generated map (``$.edges[3]``) to where the element
    came from (``$.features[12]``); a problem inside an element is reported at its origin.
    """
    element = re.compile(r"\$\.(vertices|edges|switches)\[\d+\](?:\.lanes\[\d+\])?")

    def translate(m: re.Match[str]) -> str:
        return origins.get(m.group(0), m.group(0))

    out = []
    for p in err.problems:
        m = element.match(p.path)
        path = origins.get(m.group(0), p.path) if m is not None else p.path
        out.append(Problem(path, element.sub(translate, p.message)))
    return MapError(out, source)


# ---------------------------------------------------------------------------------------------
# shared by the importers of directed graph formats (Nav2, Open-RMF)


@dataclass(frozen=True, slots=True)
class Arc:
    """A directed connection read by an importer, before reverse pairs are joined.

    ``p_open`` is ``None`` for a certain connection; ``origin`` is the path of the element in
    the imported document; two arcs can form one undirected connection only if their ``group``
    (for example a door name) is equal.  ``id`` is the connection id to give (made unique by
    :func:`connections_document`), ``refs`` the file's own edge or lane ids, ``door`` and
    ``lift`` what the connection passes (kept in the map's :class:`~.spec.Origin`).
    """

    source: str
    target: str
    weight: float
    origin: str
    p_open: float | None = None
    id: str | None = None
    group: str | None = None
    refs: tuple[str, ...] = ()
    door: str | None = None
    lift: str | None = None


def pair_arcs(arcs: Sequence[Arc]) -> list[tuple[Arc, Arc | None]]:
    """Join each arc with the first earlier unjoined arc that is its exact reverse.

    An exact reverse goes the other way with the same weight, ``p_open`` and ``group``; the pair
    becomes one undirected connection (one physical connection, one status).  The result keeps
    the file order of each connection's first arc, so it is deterministic.
    """
    pending: dict[tuple[str, str, float, float | None, str | None], list[int]] = {}
    partner: list[int | None] = [None] * len(arcs)
    taken = [False] * len(arcs)
    for i, a in enumerate(arcs):
        rev = pending.get((a.target, a.source, a.weight, a.p_open, a.group))
        if rev:
            j = rev.pop(0)
            partner[j] = i
            taken[i] = True
        else:
            pending.setdefault((a.source, a.target, a.weight, a.p_open, a.group), []).append(i)
    out: list[tuple[Arc, Arc | None]] = []
    for i, a in enumerate(arcs):
        if not taken[i]:
            mate = partner[i]
            out.append((a, arcs[mate] if mate is not None else None))
    return out


def connections_document(
    pairs: Sequence[tuple[Arc, Arc | None]],
    warnings: list[Problem] | None = None,
    problems: list[Problem] | None = None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, str]]:
    """Map-file ``edges`` and ``switches`` for joined arcs, and the origin of each element.

    A connection id that an earlier connection already has gets ``#2``, ``#3``, ... (with a
    warning): a file may repeat an id (Nav2 loads such files), a map may not.

    Uncertain connections of one ``group`` (one door on several lane pairs) become *one* switch,
    the first one's, with the others as its ``lanes``: one door, one status.  Their priors must
    agree; a disagreement is a problem (added to ``problems``; the first prior is kept).
    """
    edges: list[dict[str, Any]] = []
    switches: list[dict[str, Any]] = []
    origins: dict[str, str] = {}
    taken: dict[str, str] = {}
    group_of: dict[str, tuple[dict[str, Any], Arc, str]] = {}
    for a, b in pairs:
        item: dict[str, Any] = {"from": a.source, "to": a.target, "weight": a.weight}
        if b is None:
            item["directed"] = True
        first = group_of.get(a.group) if a.p_open is not None and a.group is not None else None
        if first is not None:  # one more lane of an earlier switch
            owner, arc0, owner_path = first
            if a.p_open != arc0.p_open and problems is not None:
                problems.append(
                    Problem(
                        a.origin,
                        f"door {a.group!r} has p_open {a.p_open} here and {arc0.p_open} at {arc0.origin}:"
                        " one door has one prior",
                    )
                )
            lane_origin: dict[str, Any] = {}
            if a.refs:
                lane_origin["ids"] = list(a.refs)
            if b is not None and b.refs:
                lane_origin["back"] = list(b.refs)
            if lane_origin:
                item["origin"] = lane_origin
            owner.setdefault("lanes", []).append(item)
            origins[f"{owner_path}.lanes[{len(owner['lanes']) - 1}]"] = a.origin
            continue
        if a.id is not None:
            cid, k = a.id, 1
            while cid in taken:
                k += 1
                cid = f"{a.id}#{k}"
            if cid != a.id and warnings is not None:
                warnings.append(
                    Problem(
                        a.origin,
                        f"id {a.id!r} used again (first at {taken[a.id]}): this connection is {cid!r}",
                    )
                )
            taken[cid] = a.origin
            item["id"] = cid
        origin: dict[str, Any] = {}
        if a.refs:
            origin["ids"] = list(a.refs)
        if b is not None and b.refs:
            origin["back"] = list(b.refs)
        if a.door is not None:
            origin["door"] = a.door
        if a.lift is not None:
            origin["lift"] = a.lift
        if origin:
            item["origin"] = origin
        if a.p_open is None:
            origins[f"$.edges[{len(edges)}]"] = a.origin
            edges.append(item)
        else:
            item["p_open"] = a.p_open
            here = f"$.switches[{len(switches)}]"
            origins[here] = a.origin
            switches.append(item)
            if a.group is not None:
                group_of[a.group] = (item, a, here)
    return edges, switches, origins
