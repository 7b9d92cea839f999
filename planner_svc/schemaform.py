"""JSON Schemas of msgspec types in the form Foxglove's JSON Schema parser accepts.

``msgspec.json.schema(T)`` is a correct JSON Schema, but Foxglove (the MCAP viewer) cannot use it
as is: its parser (``parseJsonSchema`` in Foxglove's ``mcap-support``) wants a root with
``"type": "object"`` and a ``properties`` map, and a single concrete ``type`` on every field and
array item (``boolean``, ``string``, ``number``, ``integer``, ``object``, ``array``); it follows
no ``$ref``, and of the combinators it knows only ``oneOf`` of numeric ``const`` values.
:func:`normalized_schema` rewrites msgspec's output so that it is:

- self-contained: every ``$ref`` is inlined and ``$defs`` is dropped (recursive types cannot be
  inlined and raise ``ValueError``); the OpenAPI ``discriminator`` keyword goes with its refs;
- ``Optional[X]`` (``anyOf [X, null]``) becomes ``X``, and a ``null`` default is dropped: encode
  such Structs with ``omit_defaults=True`` so that ``null`` is never written;
- an ``enum`` or ``const`` gets the ``type`` of its values;
- a union of objects (a tagged union) keeps its ``anyOf``, for exact validation, and also gets
  ``"type": "object"`` with the union of the variants' properties, for Foxglove to display;
- a fixed-length tuple whose items share one type gets ``items`` of that type;
- an object without ``properties`` (a ``dict``) gets an empty ``properties``.

:func:`foxglove_problems` checks a schema the way Foxglove's parser walks it; a schema that
:func:`normalized_schema` returns has none.

The schema generator (:mod:`planner_svc.schemagen`) and the recorder
(:func:`planner_svc.record.format.record_schema`) both use this module; it imports nothing of
planner-svc, so neither depends on the other.
"""

from __future__ import annotations

import copy
import json
from typing import Any

import msgspec

DIALECT = "https://json-schema.org/draft/2020-12/schema"

_SCALARS = ("boolean", "string", "number", "integer")
_FOXGLOVE_TYPES = (*_SCALARS, "object", "array")


def _value_type(values: list[Any]) -> str:
    kinds = set()
    for v in values:
        if isinstance(v, bool):
            kinds.add("boolean")
        elif isinstance(v, int):
            kinds.add("integer")
        elif isinstance(v, float):
            kinds.add("number")
        elif isinstance(v, str):
            kinds.add("string")
        else:
            raise ValueError(f"enum value {v!r} has no JSON scalar type")
    if kinds == {"integer", "number"}:
        return "number"
    if len(kinds) != 1:
        raise ValueError(f"enum mixes types {sorted(kinds)}: Foxglove needs one type per field")
    return kinds.pop()


def _merge_display(a: dict[str, Any], b: dict[str, Any], where: str) -> dict[str, Any]:
    """A schema accepting what ``a`` and ``b`` accept, with the one ``type`` Foxglove needs."""
    if a == b:
        return a
    ta, tb = a.get("type"), b.get("type")
    if ta != tb:
        if {ta, tb} == {"integer", "number"}:
            return {"type": "number"}
        raise ValueError(f"{where}: the variants of a union give it different types ({ta} and {tb})")
    if ta == "object":
        return _union_object([a, b], where)
    if ta == "array":
        return {
            "type": "array",
            "items": _merge_display(a.get("items", {}), b.get("items", {}), where + "[]"),
        }
    out: dict[str, Any] = {"type": ta}
    if "enum" in a and "enum" in b:
        out["enum"] = list(a["enum"]) + [v for v in b["enum"] if v not in a["enum"]]
    return out


def _union_object(variants: list[dict[str, Any]], where: str) -> dict[str, Any]:
    props: dict[str, dict[str, Any]] = {}
    for v in variants:
        for name, sub in v.get("properties", {}).items():
            props[name] = _merge_display(props[name], sub, f"{where}.{name}") if name in props else sub
    return {"type": "object", "properties": props}


def _normalize(node: Any, defs: dict[str, Any], stack: tuple[str, ...], where: str) -> Any:
    if isinstance(node, list):
        return [_normalize(x, defs, stack, where) for x in node]
    if not isinstance(node, dict):
        return node
    node = dict(node)
    node.pop("discriminator", None)
    if "$ref" in node:
        ref = node.pop("$ref")
        name = ref.rsplit("/", 1)[-1]
        if not ref.startswith("#/$defs/") or name not in defs:
            raise ValueError(f"{where}: cannot resolve $ref {ref!r}")
        if name in stack:
            raise ValueError(f"{where}: recursive type {name!r} cannot be inlined")
        target = _normalize(copy.deepcopy(defs[name]), defs, (*stack, name), where)
        target.update({k: _normalize(v, defs, stack, where) for k, v in node.items()})
        node = target
    else:
        for key, value in list(node.items()):
            if key in ("properties", "$defs"):
                node[key] = {k: _normalize(v, defs, stack, f"{where}.{k}") for k, v in value.items()}
            elif key not in ("enum", "const", "default", "examples", "required"):
                node[key] = _normalize(value, defs, stack, where)
    for comb in ("anyOf", "oneOf"):
        if comb not in node:
            continue
        alts = [a for a in node[comb] if a != {"type": "null"}]
        if len(alts) != len(node[comb]) and node.get("default", ...) is None:
            del node["default"]
        if len(alts) == 1:
            del node[comb]
            merged = dict(alts[0])
            merged.update(node)
            node = merged
        elif alts and all(a.get("type") == "object" for a in alts):
            node[comb] = alts
            node.update({k: v for k, v in _union_object(alts, where).items() if k not in node})
        elif alts and all(a.get("type") in _SCALARS for a in alts):
            types_ = {a["type"] for a in alts}
            if types_ <= {"integer", "number"}:
                node[comb] = alts
                node.setdefault("type", "number")
            else:
                raise ValueError(f"{where}: a union of {sorted(types_)} has no single type for Foxglove")
        else:
            raise ValueError(f"{where}: unsupported union for Foxglove: {json.dumps(alts, sort_keys=True)}")
    if "type" not in node:
        if "enum" in node:
            node["type"] = _value_type(list(node["enum"]))
        elif "const" in node:
            node["type"] = _value_type([node["const"]])
    if node.get("type") == "array" and "prefixItems" in node and not isinstance(node.get("items"), dict):
        item_types = {json.dumps(i, sort_keys=True) for i in node["prefixItems"]}
        if len(item_types) == 1:
            node["items"] = dict(node["prefixItems"][0])
        else:
            kinds = {i.get("type") for i in node["prefixItems"]}
            if kinds <= {"integer", "number"}:
                node["items"] = {"type": "number"}
            else:
                raise ValueError(f"{where}: a tuple of mixed types has no single item type for Foxglove")
    if node.get("type") == "object" and "properties" not in node:
        node["properties"] = {}
    return node


def normalized_schema(tp: Any) -> dict[str, Any]:
    """``msgspec.json.schema(tp)`` made self-contained and acceptable to Foxglove (module doc).

    Raises ``ValueError`` for a type that has no such form (a recursive type, a union of
    different scalar types, a root that is not an object).
    """
    raw = msgspec.json.schema(tp)
    defs = raw.pop("$defs", {})
    out = _normalize(raw, defs, (), "$")
    if out.get("type") != "object":
        raise ValueError(f"the root of a message schema must be an object, got {out.get('type')!r}")
    problems = foxglove_problems(out)
    if problems:
        raise ValueError("; ".join(problems))
    return {"$schema": DIALECT, **out}


def foxglove_problems(schema: dict[str, Any], where: str = "$") -> list[str]:
    """What Foxglove's ``parseJsonSchema`` would reject in ``schema`` (empty: it is accepted)."""
    out: list[str] = []
    if schema.get("type") != "object":
        return [f"{where}: expected type object, got {schema.get('type')!r}"]
    props = schema.get("properties")
    if not isinstance(props, dict):
        return [f"{where}: an object needs properties"]
    for name, field in props.items():
        path = f"{where}.{name}"
        if isinstance(field.get("oneOf"), list):
            if not all(isinstance(a.get("const"), int | float) for a in field["oneOf"]):
                out.append(f"{path}: oneOf alternatives must have number values")
            continue
        t = field.get("type")
        if t not in _FOXGLOVE_TYPES:
            out.append(f"{path}: unsupported type {t!r}")
        elif t == "string" and field.get("contentEncoding") not in (None, "base64"):
            out.append(f"{path}: unsupported contentEncoding {field['contentEncoding']!r}")
        elif t == "object":
            out.extend(foxglove_problems(field, path))
        elif t == "array":
            items = field.get("items")
            it = items.get("type") if isinstance(items, dict) else None
            if it == "object":
                assert isinstance(items, dict)
                out.extend(foxglove_problems(items, path + "[]"))
            elif it not in _SCALARS:
                out.append(f"{path}: unsupported array item type {it!r}")
            elif it == "string" and items is not None and "contentEncoding" in items:
                out.append(f"{path}: contentEncoding is not supported in array items")
    return out
