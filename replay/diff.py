"""Readable differences between two JSON values: which field, recorded vs replayed."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

MISSING: Any = type("Missing", (), {"__repr__": lambda self: "(absent)"})()
"""Stands for a field that one side does not have."""


@dataclass(frozen=True, slots=True)
class FieldDiff:
    """``path`` (``answer.path[1]``; empty for the whole value): ``recorded`` vs ``replayed``."""

    path: str
    recorded: Any
    replayed: Any

    def describe(self, width: int = 160) -> str:
        where = self.path or "(the whole output)"
        return f"{where}: recorded {show(self.recorded, width)}, replayed {show(self.replayed, width)}"


def show(value: Any, width: int = 160) -> str:
    """Compact JSON of ``value``, cut to ``width`` characters."""
    if value is MISSING:
        return "(absent)"
    text = json.dumps(value, sort_keys=False, separators=(",", ":"), ensure_ascii=False)
    return text if len(text) <= width else text[: width - 3] + "..."


def diff(recorded: Any, replayed: Any, path: str = "") -> list[FieldDiff]:
    """Every leaf where ``recorded`` and ``replayed`` differ, in document order.

    Objects are compared key by key (recorded keys first), lists element by element; a value of
    another type, or on one side only, is one difference.  ``1`` and ``1.0`` differ (they are
    different bytes)."""
    if isinstance(recorded, dict) and isinstance(replayed, dict):
        out: list[FieldDiff] = []
        keys = list(recorded) + [k for k in replayed if k not in recorded]
        for k in keys:
            sub = f"{path}.{k}" if path else str(k)
            out.extend(diff(recorded.get(k, MISSING), replayed.get(k, MISSING), sub))
        return out
    if isinstance(recorded, list) and isinstance(replayed, list):
        out = []
        for i in range(max(len(recorded), len(replayed))):
            a = recorded[i] if i < len(recorded) else MISSING
            b = replayed[i] if i < len(replayed) else MISSING
            out.extend(diff(a, b, f"{path}[{i}]"))
        return out
    if type(recorded) is type(replayed) and recorded == replayed:
        return []
    return [FieldDiff(path, recorded, replayed)]
