"""The JSON Schema files of planner-svc's msgspec types (``schemas/NAME.schema.json``).

The schemas are in the form Foxglove accepts (:mod:`planner_svc.schemaform`).  The registry
:data:`SCHEMAS` names every generated file: ``schemas/NAME.schema.json``.
``python -m planner_svc.cli.schemas`` writes them (:mod:`planner_svc.cli.schemas`);
``--check`` only compares and exits 1 if a file is missing or stale.  Output is byte-stable
(sorted keys, two-space indent, ASCII, a trailing newline).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from planner_svc import messages as m
from planner_svc.model.spec import MapSpec
from planner_svc.record.format import EventRecord, OutputRecord
from planner_svc.schemaform import DIALECT, foxglove_problems, normalized_schema

SCHEMAS: dict[str, Any] = {
    "map": MapSpec,
    "bus_task_request": m.TaskRequest,
    "bus_next_request": m.NextAction,
    "bus_report": m.SwitchReport,
    "bus_answer": m.Answer,
    "bus_update": m.Update,
    "bus_knowledge": m.KnowledgeUpdate | m.KnowledgeSnapshot,
    "bus_status": m.ServiceStatus,
    "bus_map": m.MapDocument,
    "bus_voi": m.VoiReport,
    "replica_entry": m.ReplicaEntry,
    "replica_answer": m.ReplicaInfo | m.ReplicaLog,
    "engine_event": m.Event,
    "engine_output": m.Output,
    "record_event": EventRecord,
    "record_output": OutputRecord,
}
"""Generated schema files: ``schemas/NAME.schema.json`` for each ``NAME: type``."""

DEFAULT_DIR = Path(__file__).resolve().parent.parent / "schemas"


def render(tp: Any) -> str:
    """The schema file text for ``tp``: byte-stable JSON with a trailing newline."""
    return json.dumps(normalized_schema(tp), indent=2, sort_keys=True, ensure_ascii=True) + "\n"


def write_all(directory: str | Path = DEFAULT_DIR) -> list[Path]:
    """Write every schema of :data:`SCHEMAS` into ``directory``; returns the paths written."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for name, tp in SCHEMAS.items():
        path = d / f"{name}.schema.json"
        path.write_text(render(tp), encoding="ascii", newline="\n")
        written.append(path)
    return written


def stale(directory: str | Path = DEFAULT_DIR) -> list[Path]:
    """The schema files in ``directory`` that are missing or differ from what would be written."""
    d = Path(directory)
    out = []
    for name, tp in SCHEMAS.items():
        path = d / f"{name}.schema.json"
        if not path.is_file() or path.read_bytes() != render(tp).encode("ascii"):
            out.append(path)
    return out


__all__ = [
    "DEFAULT_DIR",
    "DIALECT",
    "SCHEMAS",
    "foxglove_problems",
    "normalized_schema",
    "render",
    "stale",
    "write_all",
]
