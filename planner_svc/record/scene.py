"""The scene channel: what a recording looks like in Foxglove's 3D panel.

A recording carries, beside its events and outputs, a channel :data:`SCENE_TOPIC` of
``foxglove.SceneUpdate`` messages (JSON encoding, schema :func:`scene_update_schema`, written
here from Foxglove's published definition of the message).  They are **derived**: a pure
function of the recorded events and outputs, in their order (:class:`SceneBuilder`), so a
replay regenerates them byte for byte (``planner-replay check`` compares them) and nothing in
them comes from the clock or from iteration over unordered sets.

What it shows (frame :data:`FRAME`, entity ids in brackets):

- each loaded map (``map/ID``): its vertices (grey spheres, labelled when the map has at most
  :data:`LABEL_VERTICES`), its certain connections (grey lines), and (``map/ID/switches``)
  each switch as a line coloured by the fleet's knowledge (:data:`COLORS`: amber unknown,
  green open, red closed) with a label ``id p=0.90`` (its ``p_open``) or ``id open`` /
  ``id closed`` once known.  Vertices take the map's ``x``/``y``; a map without coordinates is
  laid out on a circle in file order; a vertex's ``level`` lifts it by :data:`LEVEL_HEIGHT`
  per level (levels in sorted order).  Updated when the map loads and whenever the fleet's
  knowledge of it changes (a ``knowledge_out`` output).
- each agent (``agent/NAME``): a blue sphere at the vertex of its latest answer, its name,
  and the route of that answer (the ``path`` of a ``move``) as a blue line; updated on every
  ``Action`` (a reply or a plan update).

When it is written: as the recorder records (:mod:`.writer`, "the live scene"): each event's
update just before the event's own record, a file's full state at its first event, so a live
file shows the fleet and a file cut anywhere holds the scene of exactly its complete events
(:mod:`.recover` keeps those).  Older files (written before the live scene, or with
``scene=False``) get it derived at ``planner-replay compact`` / ``recover``, starting from the
state the previous file ended with when a directory is compacted in order; a later segment
compacted on its own draws only what its own events show (channel metadata ``start``
``empty``, which ``check`` takes into account).  The live view (``serve --foxglove-port``,
:mod:`planner_svc.bus.foxglove_live`) sends the same messages over the Foxglove WebSocket
protocol.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import msgspec

from planner_svc.messages import (
    Action,
    Event,
    Logged,
    MapLoaded,
    Output,
    PlanUpdate,
    SendKnowledge,
    SendReply,
    SendUpdate,
)
from planner_svc.model.spec import MapSpec
from planner_svc.record.format import CANONICAL, NS_PER_SEC

SCENE_TOPIC = "/planner/scene"
SCENE_SCHEMA = "foxglove.SceneUpdate"
FRAME = "map"
LABEL_VERTICES = 60
LEVEL_HEIGHT = 5.0
COLORS = {
    "vertex": (0.6, 0.6, 0.6, 1.0),
    "edge": (0.55, 0.55, 0.55, 1.0),
    "unknown": (1.0, 0.7, 0.0, 1.0),
    "open": (0.1, 0.8, 0.2, 1.0),
    "closed": (0.9, 0.1, 0.1, 1.0),
    "agent": (0.15, 0.45, 1.0, 1.0),
    "text": (1.0, 1.0, 1.0, 1.0),
}


# --------------------------------------------------------------------------- the schema


def _num() -> dict[str, Any]:
    return {"type": "number"}


def _obj(title: str, props: dict[str, Any], required: Iterable[str] | None = None) -> dict[str, Any]:
    return {
        "title": title,
        "type": "object",
        "properties": props,
        "required": list(props if required is None else required),
    }


def _enum(title: str, names: Iterable[str]) -> dict[str, Any]:
    return {
        "title": title,
        "type": "integer",
        "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)],
    }


def _array(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


def scene_update_schema() -> dict[str, Any]:
    """``foxglove.SceneUpdate`` as a JSON Schema, written from Foxglove's published message
    definition (every field of every primitive, so that every Foxglove reader finds the
    fields it expects; ``type`` given on every field, enums as integers)."""
    time = {
        "title": "time",
        "type": "object",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }
    duration = {
        "title": "duration",
        "type": "object",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
    }
    vec3 = _obj("foxglove.Vector3", {"x": _num(), "y": _num(), "z": _num()})
    point3 = _obj("foxglove.Point3", {"x": _num(), "y": _num(), "z": _num()})
    quat = _obj("foxglove.Quaternion", {"x": _num(), "y": _num(), "z": _num(), "w": _num()})
    pose = _obj("foxglove.Pose", {"position": vec3, "orientation": quat})
    color = _obj("foxglove.Color", {"r": _num(), "g": _num(), "b": _num(), "a": _num()})
    flag = {"type": "boolean"}
    indices = _array({"type": "integer", "minimum": 0})
    prims = {
        "arrows": _obj(
            "foxglove.ArrowPrimitive",
            {
                "pose": pose,
                "shaft_length": _num(),
                "shaft_diameter": _num(),
                "head_length": _num(),
                "head_diameter": _num(),
                "color": color,
            },
        ),
        "cubes": _obj("foxglove.CubePrimitive", {"pose": pose, "size": vec3, "color": color}),
        "spheres": _obj("foxglove.SpherePrimitive", {"pose": pose, "size": vec3, "color": color}),
        "cylinders": _obj(
            "foxglove.CylinderPrimitive",
            {"pose": pose, "size": vec3, "bottom_scale": _num(), "top_scale": _num(), "color": color},
        ),
        "lines": _obj(
            "foxglove.LinePrimitive",
            {
                "type": _enum("foxglove.LineType", ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]),
                "pose": pose,
                "thickness": _num(),
                "scale_invariant": flag,
                "points": _array(point3),
                "color": color,
                "colors": _array(color),
                "indices": indices,
            },
        ),
        "triangles": _obj(
            "foxglove.TriangleListPrimitive",
            {
                "pose": pose,
                "points": _array(point3),
                "color": color,
                "colors": _array(color),
                "indices": indices,
            },
        ),
        "texts": _obj(
            "foxglove.TextPrimitive",
            {
                "pose": pose,
                "billboard": flag,
                "font_size": _num(),
                "scale_invariant": flag,
                "color": color,
                "text": {"type": "string"},
            },
        ),
        "models": _obj(
            "foxglove.ModelPrimitive",
            {
                "pose": pose,
                "scale": vec3,
                "color": color,
                "override_color": flag,
                "url": {"type": "string"},
                "media_type": {"type": "string"},
                "data": {"type": "string", "contentEncoding": "base64"},
            },
        ),
    }
    kv = _obj("foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}})
    entity = _obj(
        "foxglove.SceneEntity",
        {
            "timestamp": time,
            "frame_id": {"type": "string"},
            "id": {"type": "string"},
            "lifetime": duration,
            "frame_locked": flag,
            "metadata": _array(kv),
            **{k: _array(v) for k, v in prims.items()},
        },
    )
    deletion = _obj(
        "foxglove.SceneEntityDeletion",
        {
            "timestamp": time,
            "type": _enum("foxglove.SceneEntityDeletionType", ["MATCHING_ID", "ALL"]),
            "id": {"type": "string"},
        },
    )
    doc = _obj("foxglove.SceneUpdate", {"deletions": _array(deletion), "entities": _array(entity)})
    doc["description"] = "An update to the entities displayed in a 3D scene"
    return doc


def scene_schema_bytes() -> bytes:
    return json.dumps(scene_update_schema(), sort_keys=True, separators=(",", ":")).encode()


# --------------------------------------------------------------------------- the state


@dataclass(slots=True)
class _Map:
    spec: MapSpec
    xyz: dict[str, tuple[float, float, float]]
    known: dict[str, bool] = field(default_factory=dict)
    raw: dict[Any, msgspec.Raw] = field(default_factory=dict)
    """Encoded pieces of the drawing that do not change (:meth:`SceneBuilder.render`: the
    recorder draws on the engine lock, so each update reuses what it can)."""

    def piece(self, key: Any, make: Callable[..., Any], *args: Any) -> msgspec.Raw:
        """The canonical JSON of ``make(*args)``, computed once per ``key``."""
        r = self.raw.get(key)
        if r is None:
            r = self.raw[key] = msgspec.Raw(CANONICAL.encode(make(*args)))
        return r


@dataclass(slots=True)
class _Agent:
    map: str
    at: str
    path: tuple[str, ...]
    kind: str


def _layout(spec: MapSpec) -> dict[str, tuple[float, float, float]]:
    """Each vertex's position: its ``x``/``y``, else a circle in file order; ``z`` by level."""
    vs = spec.vertices
    levels = {lv: i for i, lv in enumerate(sorted({v.level for v in vs if v.level is not None}))}
    n = len(vs)
    radius = max(2.0, n / math.pi)  # about two units between neighbours
    out = {}
    for i, v in enumerate(vs):
        if v.x is not None and v.y is not None:
            x, y = v.x, v.y
        else:
            a = 2 * math.pi * i / n
            x, y = round(radius * math.cos(a), 6), round(radius * math.sin(a), 6)
        out[v.id] = (x, y, LEVEL_HEIGHT * levels[v.level] if v.level is not None else 0.0)
    return out


class SceneBuilder:
    """The scene of a recording, fed its events and outputs in order (module doc).

    :meth:`apply` updates the state and returns the ids of the entities that changed;
    :meth:`render` encodes a ``SceneUpdate`` of some entities; :meth:`copy` snapshots the
    state (the recorder hands one to each file's compaction)."""

    def __init__(self) -> None:
        self.maps: dict[str, _Map] = {}
        self.agents: dict[str, _Agent] = {}

    def copy(self) -> SceneBuilder:
        b = SceneBuilder()
        b.maps = {k: _Map(m.spec, m.xyz, dict(m.known), m.raw) for k, m in self.maps.items()}
        b.agents = dict(self.agents)
        return b

    def entity_ids(self) -> list[str]:
        """Every entity of the current state, in order (maps, then agents)."""
        out = []
        for mid in self.maps:
            out += [f"map/{mid}", f"map/{mid}/switches"]
        return out + [f"agent/{a}" for a in self.agents]

    def apply(self, event: Event, outputs: list[Output]) -> list[str]:
        """Take in one recorded event and its outputs; the entity ids they changed, in order."""
        changed: list[str] = []
        if type(event) is MapLoaded and any(type(o) is Logged and o.code == "map_loaded" for o in outputs):
            self.maps[event.map] = _Map(event.spec, _layout(event.spec))
            changed += [f"map/{event.map}", f"map/{event.map}/switches"]
        for o in outputs:
            a: Action | None = None
            if isinstance(o, SendReply):
                if isinstance(o.answer, Action):
                    a = o.answer
            elif isinstance(o, SendUpdate):
                if isinstance(o.update, PlanUpdate):
                    a = o.update.action
            elif isinstance(o, SendKnowledge):
                k = o.update
                m = self.maps.get(k.map)
                if m is not None:
                    for s in k.changed:
                        m.known[s.switch] = s.open
                    for sid in k.expired:
                        m.known.pop(sid, None)
                    changed.append(f"map/{k.map}/switches")
            if a is not None and a.map in self.maps:
                self.agents[a.agent] = _Agent(a.map, a.at, a.path if a.kind == "move" else (), a.kind)
                changed.append(f"agent/{a.agent}")
        return list(dict.fromkeys(changed))

    # ------------------------------------------------------------------ rendering

    def render(self, ids: Iterable[str], time_ns: int) -> bytes:
        """One ``SceneUpdate`` (canonical JSON) with the entities ``ids`` as they are now."""
        sec, nsec = divmod(time_ns, NS_PER_SEC)
        stamp = {"sec": sec, "nsec": nsec}
        entities = []
        for eid in ids:
            kind, _, rest = eid.partition("/")
            if kind == "agent":
                entities.append(self._agent(rest, stamp))
            elif rest.endswith("/switches"):
                entities.append(self._switches(rest[: -len("/switches")], stamp))
            else:
                entities.append(self._map(rest, stamp))
        return CANONICAL.encode({"deletions": [], "entities": entities})

    def _map(self, mid: str, stamp: dict[str, int]) -> dict[str, Any]:
        m = self.maps[mid]
        line_pts = []
        for e in m.spec.edges:
            line_pts += [_pt(m.xyz[e.source]), _pt(m.xyz[e.target])]
        spheres = [_sphere(m.xyz[v.id], 0.3, COLORS["vertex"]) for v in m.spec.vertices]
        texts = []
        if len(m.spec.vertices) <= LABEL_VERTICES:
            texts = [_text(m.xyz[v.id], 0.4, v.name or v.id) for v in m.spec.vertices]
        lines = [_line(2, line_pts, 0.08, COLORS["edge"])] if line_pts else []
        meta = [
            ("map", mid),
            ("vertices", str(len(m.spec.vertices))),
            ("switches", str(len(m.spec.switches))),
        ]
        return _entity(f"map/{mid}", stamp, meta, spheres=spheres, lines=lines, texts=texts)

    def _switches(self, mid: str, stamp: dict[str, int]) -> dict[str, Any]:
        m = self.maps[mid]
        lines: list[Any] = []
        texts: list[Any] = []
        for s in m.spec.switches:
            state = m.known.get(s.id)
            key = "unknown" if state is None else ("open" if state else "closed")
            label = f"{s.id} p={s.p_open:.2f}" if state is None else f"{s.id} {key}"
            for i, c in enumerate(s.connections()):  # one door on several lanes: drawn (and named) on each
                k = (s.id, i, key)
                if ("sw-line", *k) not in m.raw:
                    a, b = m.xyz[c.source], m.xyz[c.target]
                    mid_pt = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2, (a[2] + b[2]) / 2 + 0.3)
                    m.piece(("sw-line", *k), _line, 0, [_pt(a), _pt(b)], 0.15, COLORS[key])
                    m.piece(("sw-text", *k), _text, mid_pt, 0.35, label, COLORS[key])
                lines.append(m.raw[("sw-line", *k)])
                texts.append(m.raw[("sw-text", *k)])
        known = sum(1 for s in m.spec.switches if s.id in m.known)
        meta = [("map", mid), ("known", str(known)), ("switches", str(len(m.spec.switches)))]
        return _entity(f"map/{mid}/switches", stamp, meta, lines=lines, texts=texts)

    def _agent(self, name: str, stamp: dict[str, int]) -> dict[str, Any]:
        ag = self.agents[name]
        m = self.maps.get(ag.map)
        xyz = m.xyz if m is not None else {}
        meta = [("agent", name), ("map", ag.map), ("at", ag.at), ("kind", ag.kind)]
        at = xyz.get(ag.at)
        if m is None or at is None:  # (its map was replaced by one without that vertex: nothing to draw)
            return _entity(f"agent/{name}", stamp, meta)
        raw = m.raw
        route = [raw.get(("pt", v)) or m.piece(("pt", v), _pt, xyz[v]) for v in ag.path if v in xyz]
        lines = [_line(0, route, 0.2, COLORS["agent"])] if len(route) >= 2 else []
        head = (at[0], at[1], at[2] + 0.8)
        return _entity(
            f"agent/{name}",
            stamp,
            meta,
            spheres=[m.piece(("agent-sphere", ag.at), _sphere, at, 0.7, COLORS["agent"])],
            lines=lines,
            texts=[m.piece(("agent-text", ag.at, name), _text, head, 0.5, name)],
        )


def _pt(p: tuple[float, float, float]) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_ORIGIN = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY}


def _color(c: tuple[float, float, float, float]) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3]}


def _sphere(p: tuple[float, float, float], d: float, c: tuple[float, float, float, float]) -> dict[str, Any]:
    return {
        "pose": {"position": _pt(p), "orientation": _IDENTITY},
        "size": {"x": d, "y": d, "z": d},
        "color": _color(c),
    }


def _text(
    p: tuple[float, float, float],
    size: float,
    text: str,
    c: tuple[float, float, float, float] = COLORS["text"],
) -> dict[str, Any]:
    return {
        "pose": {"position": _pt(p), "orientation": _IDENTITY},
        "billboard": True,
        "font_size": size,
        "scale_invariant": False,
        "color": _color(c),
        "text": text,
    }


def _line(kind: int, pts: list[Any], width: float, c: tuple[float, float, float, float]) -> dict[str, Any]:
    return {
        "type": kind,
        "pose": _ORIGIN,
        "thickness": width,
        "scale_invariant": False,
        "points": pts,
        "color": _color(c),
        "colors": [],
        "indices": [],
    }


def _entity(
    eid: str, stamp: dict[str, int], meta: list[tuple[str, str]], **prims: list[Any]
) -> dict[str, Any]:
    e: dict[str, Any] = {
        "timestamp": stamp,
        "frame_id": FRAME,
        "id": eid,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [{"key": k, "value": v} for k, v in meta],
    }
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        e[k] = prims.get(k, [])
    return e


def scene_messages(
    records: Iterable[tuple[int, Event, list[Output]]], start: SceneBuilder | None = None
) -> list[tuple[int, bytes]]:
    """``(log_time, SceneUpdate JSON)`` for recorded ``(log_time, event, outputs)`` in order,
    from the state ``start`` (default: empty; ``start`` is advanced to the state after them):
    the full state first (at the first event's log time, if it has any entity), then one
    update per event that changed something."""
    b = start if start is not None else SceneBuilder()
    out: list[tuple[int, bytes]] = []
    first = True
    for t, event, outputs in records:
        if first:
            first = False
            ids = b.entity_ids()
            if ids:
                out.append((t, b.render(ids, t)))
        changed = b.apply(event, outputs)
        if changed:
            out.append((t, b.render(changed, t)))
    return out
