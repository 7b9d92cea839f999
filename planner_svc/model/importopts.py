"""Import options: the door priors and travel-time parameters that the Nav2 and Open-RMF importers use.

Nothing here is a constant of the importers: every value is a field of :class:`ImportOptions`,
set by the command line (``plan``, ``validate``, ``serve``: ``--door-p-open``, ``--vehicle-speed``,
``--import-option KEY=VALUE``) and per map by a **sidecar file** next to the map,
``NAME.planner-svc.yaml`` for ``NAME.geojson`` or ``NAME.yaml`` (see :func:`sidecar_path`)::

    format: planner-svc/import@1     # optional
    door_p_open: 0.8                 # prior of every door the file does not give one
    p_open: {coe_door: 0.5, "14": 0.7}   # per door name (Open-RMF) or edge id (Nav2)
    vehicle_speed: 0.7               # m/s, Open-RMF travel times
    door_open_s: 4                   # seconds, as Open-RMF's fleet adapter (DoorOpen event)
    frames: {odom: [1.0, 2.0, 0.0]}  # Nav2: frame -> [x, y, yaw] of it in the route frame

Which value wins, the most specific first: a ``p_open`` in the map file itself (a lane option or
an edge's ``metadata.p_open``); then the sidecar's ``p_open`` for that door or edge; then
``door_p_open``.  For one setting given in several places, the command line wins over the
sidecar, and the sidecar over the defaults below.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from planner_svc.errors import InvalidRequest, MapError, Problem

SIDECAR_FORMAT = "planner-svc/import@1"


def _frozen(d: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted(d.items()))


@dataclass(frozen=True, slots=True)
class ImportOptions:
    """Every parameter of the Nav2 and Open-RMF importers, with its default.

    Times are in seconds and speeds in m/s, so an Open-RMF weight is a travel time; a Nav2
    weight is whatever Nav2's own ``DistanceScorer`` gives (metres, divided by the edge's
    ``speed_limit``).
    """

    door_p_open: float = 0.9
    """Prior that a door is open when nothing more specific says (STRANDS uses 0.9 too)."""
    p_open: tuple[tuple[str, float], ...] = ()
    """Per door name (Open-RMF) or edge id (Nav2): the prior of that door."""
    vehicle_speed: float = 1.0
    """Open-RMF: the vehicle's nominal speed; a lane's ``speed_limit`` only lowers it."""
    vehicle_accel: float | None = None
    """Open-RMF: nominal acceleration; with it a lane takes the time of a trapezoidal profile."""
    door_open_s: float = 4.0
    """Open-RMF: seconds of the door-open event on entering a door lane (the fleet adapter's)."""
    door_close_s: float = 4.0
    """Open-RMF: seconds of the door-close event on leaving a door lane."""
    lift_enter_s: float = 4.0
    """Open-RMF: lift session begin, on a lane into a lift."""
    lift_exit_s: float = 4.0
    """Open-RMF: lift door open, on a lane out of a lift."""
    lift_move_s: float = 1.0
    """Open-RMF: the lift's move between two consecutive levels (the fleet adapter's nominal 1 s)."""
    dock_s: float = 5.0
    """Open-RMF: the dock event of a lane with a ``dock_name``."""
    speed_tag: str = "speed_limit"
    """Nav2: the metadata key that the DistanceScorer divides by (its ``speed_tag``)."""
    distance_weight: float = 1.0
    """Nav2: the DistanceScorer's ``weight``."""
    route_frame: str = "map"
    """Nav2: the route server's frame; nodes without a frame are in it."""
    frames: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    """Nav2: ``(frame, (x, y, yaw))``, the pose of another frame in the route frame."""
    source: str = field(default="defaults", compare=False)
    """Where the values came from, for messages."""

    def door_prior(self, *keys: str | None) -> float:
        """The prior of a door known by ``keys`` (door name, edge id): the first one in ``p_open``."""
        table = dict(self.p_open)
        for k in keys:
            if k is not None and k in table:
                return table[k]
        return self.door_p_open

    def frame_table(self) -> dict[str, tuple[float, float, float]]:
        return dict(self.frames)

    def updated(self, values: Mapping[str, Any], source: str = "options") -> ImportOptions:
        """These options with ``values`` (field name -> value) applied and checked.

        Raises :class:`~planner_svc.errors.InvalidRequest` naming the first bad value.
        """
        problems = check_values(values, "$")
        if problems:
            raise InvalidRequest(f"{source}: {problems[0].path[2:] or 'options'}: {problems[0].message}")
        changes = dict(values)
        if "p_open" in changes:
            changes["p_open"] = _frozen({**dict(self.p_open), **changes["p_open"]})
        if "frames" in changes:
            merged = {**self.frame_table(), **{k: tuple(map(float, v)) for k, v in changes["frames"].items()}}
            changes["frames"] = _frozen(merged)
        for k, v in list(changes.items()):
            if k not in ("p_open", "frames", "speed_tag", "route_frame") and v is not None:
                changes[k] = float(v)
        return dataclasses.replace(self, **changes, source=source)


_NUMBERS = {
    "door_p_open": (0.0, 1.0, True),
    "vehicle_speed": (0.0, math.inf, False),
    "vehicle_accel": (0.0, math.inf, False),
    "distance_weight": (0.0, math.inf, False),
}
_TIMES = ("door_open_s", "door_close_s", "lift_enter_s", "lift_exit_s", "lift_move_s", "dock_s")
FIELDS = tuple(f.name for f in dataclasses.fields(ImportOptions) if f.name != "source")


def _num(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def check_values(values: Mapping[str, Any], path: str) -> list[Problem]:
    """Every problem of a mapping of option values (unknown names, types, ranges)."""
    out: list[Problem] = []
    for k, v in values.items():
        at = f"{path}.{k}"
        if k not in FIELDS:
            out.append(Problem(at, f"unknown import option {k!r}; known: {', '.join(FIELDS)}"))
        elif k in _NUMBERS:
            lo, hi, closed = _NUMBERS[k]
            if k == "vehicle_accel" and v is None:
                continue
            ok = _num(v) and (lo <= v <= hi if closed else lo < v < hi)
            if not ok:
                rng = f"in [{lo:g}, {hi:g}]" if closed else "a finite number > 0"
                out.append(Problem(at, f"{k} must be {rng}, got {v!r}"))
        elif k in _TIMES:
            if not (_num(v) and v >= 0):
                out.append(Problem(at, f"{k} must be a finite number of seconds >= 0, got {v!r}"))
        elif k in ("speed_tag", "route_frame"):
            if not (isinstance(v, str) and v):
                out.append(Problem(at, f"{k} must be a non-empty string, got {v!r}"))
        elif k == "p_open":
            if not isinstance(v, dict):
                out.append(Problem(at, f"expected an object of door or edge -> p_open, got {v!r}"))
                continue
            for name, p in v.items():
                if not (isinstance(name, str) and _num(p) and 0.0 <= p <= 1.0):
                    out.append(Problem(f"{at}.{name}", f"p_open of {name!r} must be in [0, 1], got {p!r}"))
        elif k == "frames":
            if not isinstance(v, dict):
                out.append(Problem(at, f"expected an object of frame -> [x, y, yaw], got {v!r}"))
                continue
            for name, pose in v.items():
                if not (isinstance(pose, list | tuple) and len(pose) == 3 and all(_num(c) for c in pose)):
                    out.append(Problem(f"{at}.{name}", f"frame {name!r}: expected [x, y, yaw], got {pose!r}"))
    return out


def sidecar_path(map_path: str | Path) -> Path:
    """The sidecar of a map file: ``NAME.planner-svc.yaml`` next to ``NAME.SUFFIX``."""
    p = Path(map_path)
    return p.with_name(p.stem + ".planner-svc.yaml")


def parse_sidecar(doc: Any, source: str, base: ImportOptions) -> ImportOptions:
    """``base`` updated with a decoded sidecar document; :class:`MapError` lists every problem."""
    if doc is None:
        return base
    if not isinstance(doc, dict):
        raise MapError([Problem("$", "a sidecar must be an object of import options")], source)
    values = dict(doc)
    problems = []
    fmt = values.pop("format", SIDECAR_FORMAT)
    if fmt != SIDECAR_FORMAT:
        problems.append(
            Problem("$.format", f"unsupported sidecar format {fmt!r}; expected {SIDECAR_FORMAT!r}")
        )
    problems += check_values(values, "$")
    if problems:
        raise MapError(problems, source)
    return base.updated(values, source)


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (``--import-option``) as option values: numbers, or JSON for objects.

    Raises :class:`~planner_svc.errors.InvalidRequest` for a malformed item.
    """
    import json

    out: dict[str, Any] = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise InvalidRequest(f"--import-option expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(text)
        except ValueError:
            out[key] = text
    return out


def import_options_help() -> str:
    """One line naming every option, for ``--help``."""
    return "any import option (repeatable): " + ", ".join(FIELDS) + "; objects as JSON"
