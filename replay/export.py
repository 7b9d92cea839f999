"""``export``: a recording's decisions as a table (JSON Lines or CSV), from the recorded bytes.

One row per decision: an answer to a next-action request (``action``), an assignment's answer
(``assigned``: its first plan's summary) or a plan update (``plan_update``); with ``errors``
also error replies (``error``).  Columns are :data:`COLUMNS`; a field a row does not have is
empty (CSV) or absent (JSON Lines).  In CSV, ``path`` is the vertex ids joined by spaces and
booleans are ``true``/``false``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from typing import IO, Any

import msgspec

from planner_svc.record.reader import Progress, Recording

_ACTION_FIELDS = (
    "decision",
    "task",
    "kind",
    "at",
    "next_hop",
    "path",
    "purpose",
    "path_cost",
    "expected_cost",
    "p_success",
    "optimal",
    "plan",
    "planner",
    "map",
    "knowledge_version",
    "state",
    "reason",
)
COLUMNS = (
    "event",
    "log_time_ns",
    "agent",
    "via",
    "rid",
    "type",
    *_ACTION_FIELDS[:-1],
    "supersedes",
    "reason",
    "code",
    "message",
)


def rows(
    rec: Recording, *, errors: bool = False, progress: Progress | None = None
) -> Iterator[dict[str, Any]]:
    """The decision rows of ``rec`` in engine order (module doc)."""
    for e in rec.entries(progress):
        for data in e.outputs:
            doc = msgspec.json.decode(data)
            row = _row(doc, errors)
            if row is not None:
                yield {"event": e.seq, "log_time_ns": e.log_time, **row}


def _row(doc: dict[str, Any], errors: bool) -> dict[str, Any] | None:
    t = doc.get("type")
    if t == "reply":
        a = doc["answer"]
        base = {"agent": doc["agent"], "via": "reply", "rid": doc["rid"], "type": a.get("type")}
        if a.get("type") == "action":
            return {**base, **{k: a[k] for k in _ACTION_FIELDS if k in a}}
        if a.get("type") == "assigned":
            s = a.get("summary", {})
            return {
                **base,
                "decision": a.get("decision"),
                "task": a.get("task"),
                "kind": s.get("status"),
                "at": s.get("origin"),
                "expected_cost": s.get("expected_cost"),
                "p_success": s.get("p_success"),
                "optimal": s.get("optimal", False),
                "plan": s.get("plan"),
                "planner": s.get("planner"),
                "map": a.get("map"),
                "knowledge_version": a.get("knowledge_version"),
                "state": a.get("state"),
                "reason": s.get("error"),
            }
        if a.get("type") == "error" and errors:
            return {**base, "code": a.get("code"), "message": a.get("message")}
        return None
    if t == "update" and doc["update"].get("type") == "plan_update":
        u = doc["update"]
        a = u["action"]
        row = {"agent": doc["agent"], "via": "update", "type": "plan_update"}
        row.update({k: a[k] for k in _ACTION_FIELDS if k in a})
        row["supersedes"] = u.get("supersedes")
        row["reason"] = u.get("reason")
        return row
    return None


def write_jsonl(rows_: Iterator[dict[str, Any]], out: IO[str]) -> int:
    n = 0
    for r in rows_:
        out.write(json.dumps(r, ensure_ascii=False, separators=(",", ":")) + "\n")
        n += 1
    return n


def write_csv(rows_: Iterator[dict[str, Any]], out: IO[str]) -> int:
    w = csv.DictWriter(out, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    n = 0
    for r in rows_:
        w.writerow({k: _cell(v) for k, v in r.items()})
        n += 1
    return n


def _cell(v: Any) -> Any:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, list):
        return " ".join(map(str, v))
    return "" if v is None else v
