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

Parallel edges and parallel switches (two doors between the same rooms) are allowed.

Every message names the element it is about (``edge 'a'-'b'``, ``switch 'door-1'``), so a
problem can be found without counting list positions.  The rules that a JSON Schema can express
are also declared on the Structs in :mod:`planner_svc.model.spec`; a final strict ``msgspec``
conversion guarantees that nothing this module accepts is rejected by the schema.
"""

from __future__ import annotations

import datetime
import json
import math
import re
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec

from planner_svc.errors import MapError, Problem
from planner_svc.model.spec import MAP_FORMAT, Edge, MapSpec, Switch, Vertex
from planner_svc.names import bad_label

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


def _decode_yaml(text: str, dups: Dups, source: str) -> Any:
    import yaml

    try:
        loader = _yaml_loader()(text)  # a SafeLoader: plain data only
        loader.dups = dups
        try:
            return loader.get_single_data()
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


def decode_document(data: bytes, suffix: str, source: str) -> Any:
    """Decode JSON or YAML bytes (``suffix`` ``.yaml``/``.yml`` means YAML) into plain Python objects.

    Syntax errors (with line and column), ``NaN``/``Infinity`` in JSON, text that is not UTF-8
    and keys given twice in one object become a :class:`MapError`.
    """
    is_yaml = suffix in (".yaml", ".yml")
    what = "YAML" if is_yaml else "JSON"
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
        doc = _decode_yaml(text, dups, source)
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
    return doc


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


def validate(raw: Any, source: str = "map") -> MapSpec:
    """Validate a decoded JSON/YAML document and return the :class:`MapSpec`.

    Raises :class:`MapError` listing every problem found, in a stable order: the shape of the
    document and its elements first, then ids, references and values.
    """
    problems: list[Problem] = []
    if not isinstance(raw, dict):
        raise MapError([Problem("$", f"a map must be an object, got {kind(raw)}")], source)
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

    def raw_ids(key: str) -> list[tuple[str, str]]:
        """``(path, id)`` of every element with a string id, well-formed or not."""
        value = raw.get(key)
        if not isinstance(value, list):
            return []
        return [
            (f"$.{key}[{i}]", item["id"])
            for i, item in enumerate(value)
            if isinstance(item, dict) and isinstance(item.get("id"), str)
        ]

    # Ids first, from the raw elements, so that a malformed element still counts.
    known: dict[str, str] = {}
    for path, vid in raw_ids("vertices"):
        if vid == "":
            problems.append(Problem(f"{path}.id", "vertex: id must not be empty"))
        elif (why := bad_label(vid)) is not None:
            problems.append(Problem(f"{path}.id", f"vertex id {vid!r}: {why}"))
        elif vid in known:
            problems.append(Problem(f"{path}.id", f"duplicate vertex id {vid!r} (first at {known[vid]})"))
        else:
            known[vid] = path
    first_id: dict[str, str] = {}
    for path, cid in raw_ids("edges") + raw_ids("switches"):
        what = "edge" if path.startswith("$.edges") else "switch"
        if cid == "":
            problems.append(Problem(f"{path}.id", f"{what}: id must not be empty"))
        elif (why := bad_label(cid)) is not None:
            problems.append(Problem(f"{path}.id", f"{what} id {cid!r}: {why}"))
        elif cid in first_id:
            problems.append(
                Problem(f"{path}.id", f"{what} {cid!r}: duplicate connection id (first at {first_id[cid]})")
            )
        else:
            first_id[cid] = path

    for i, v in vertices:
        for axis in ("x", "y"):
            c = getattr(v, axis)
            if c is not None and not math.isfinite(c):
                problems.append(
                    Problem(f"$.vertices[{i}].{axis}", f"vertex {v.id!r}: coordinate {c!r} is not finite")
                )

    def check_connection(c: Edge | Switch, path: str, label: str) -> None:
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

    edge_pairs: dict[tuple[str, str], int] = {}
    for i, e in edges:
        check_connection(e, f"$.edges[{i}]", _connection_label("edge", e))
        edge_pairs.setdefault((e.source, e.target), i)
        if not e.directed:
            edge_pairs.setdefault((e.target, e.source), i)

    for i, s in switches:
        path = f"$.switches[{i}]"
        label = _connection_label("switch", s)
        check_connection(s, path, label)
        if not (0.0 <= s.p_open <= 1.0):
            problems.append(Problem(f"{path}.p_open", f"{label}: p_open must be in [0, 1], got {s.p_open!r}"))
        pairs = [(s.source, s.target)] if s.directed else [(s.source, s.target), (s.target, s.source)]
        for pair in pairs:
            if pair in edge_pairs and s.source != s.target:
                problems.append(
                    Problem(
                        path,
                        f"{label} from {pair[0]!r} to {pair[1]!r} is also an edge"
                        f" ($.edges[{edge_pairs[pair]}]): a connection is either certain or uncertain",
                    )
                )
                break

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
        msgspec.convert(msgspec.to_builtins(spec), MapSpec)
    except msgspec.ValidationError as exc:
        raise MapError([Problem("$", str(exc))], source) from None
    return spec


def remap_problems(err: MapError, origins: dict[str, str], source: str) -> MapError:
    """Translate the paths of ``err`` (in a generated map) into paths of the original document.

    ``origins`` maps element paths of the generated map (``$.edges[3]``) to where the element
    came from (``$.features[12]``); a problem inside an element is reported at its origin.
    """
    element = re.compile(r"\$\.(vertices|edges|switches)\[\d+\]")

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
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], dict[str, str]]:
    """Map-file ``edges`` and ``switches`` for joined arcs, and the origin of each element.

    A connection id that an earlier connection already has gets ``#2``, ``#3``, ... (with a
    warning): a file may repeat an id (Nav2 loads such files), a map may not.
    """
    edges: list[dict[str, Any]] = []
    switches: list[dict[str, Any]] = []
    origins: dict[str, str] = {}
    taken: dict[str, str] = {}
    for a, b in pairs:
        item: dict[str, Any] = {"from": a.source, "to": a.target, "weight": a.weight}
        if b is None:
            item["directed"] = True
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
            origins[f"$.switches[{len(switches)}]"] = a.origin
            switches.append(item)
    return edges, switches, origins
