"""``info``: what a recording holds: versions, configuration, maps, agents, tasks, counts, time."""

from __future__ import annotations

import json
import time
from collections import Counter
from typing import Any

import msgspec

from planner_svc.messages import AssignTask, Inbound, MapLoaded, PlanFinished, Refused
from planner_svc.record.reader import Progress, Recording


class _Kind(msgspec.Struct):
    type: str


class _Answer(msgspec.Struct):
    type: str
    code: str | None = None


class _Out(msgspec.Struct):
    type: str
    answer: _Answer | None = None
    update: _Answer | None = None


_OUT = msgspec.json.Decoder(_Out)


def summarize(rec: Recording, progress: Progress | None = None) -> dict[str, Any]:
    """A JSON-able summary of ``rec`` (one full pass over it)."""
    events: Counter[str] = Counter()
    outputs: Counter[str] = Counter()
    errors: Counter[str] = Counter()
    agents: set[str] = set()
    tasks = 0
    decisions = 0
    first = last = None
    for e in rec.entries(progress):
        ev = e.event
        if first is None:
            first = e.log_time
        last = e.log_time
        if isinstance(ev, Inbound):
            agents.add(ev.agent)
            tag = type(ev.request).__struct_config__.tag
            events[str(tag)] += 1
            tasks += isinstance(ev.request, AssignTask)
        elif isinstance(ev, Refused):  # a request refused at a scheduling bound
            agents.add(ev.agent)
            events[f"refused:{ev.limit}"] += 1
        elif isinstance(ev, PlanFinished) and ev.waited_ms:  # a job that expired in the queue
            events["expired:max_queue_wait"] += 1
        elif isinstance(ev, PlanFinished):
            events["plan_finished"] += 1
        elif isinstance(ev, MapLoaded):
            events["map_loaded"] += 1
        for data in e.outputs:
            o = _OUT.decode(data)
            inner = o.answer or o.update
            key = o.type if inner is None else f"{o.type}:{inner.type}"
            outputs[key] += 1
            if inner is not None and inner.type in ("action", "assigned", "plan_update"):
                decisions += 1
            if inner is not None and inner.type in ("error", "notice") and inner.code:
                errors[inner.code] += 1
    r = rec.run
    maps = [m for s in rec.segments for m in s.maps]
    return {
        "recording": rec.label,
        "files": [
            {
                "path": str(s.path),
                "segment": s.run.segment,
                "bytes": s.size,
                "finished": s.finished,
                "problem": s.problem,
                "recovered": s.recovered,
            }
            for s in rec.segments
        ],
        "format": r.format,
        "software": r.software,
        "protocol": r.protocol,
        "run_id": r.run_id,
        "created_utc": r.raw.get("created_utc"),
        "service_id": r.raw.get("service_id"),
        "engine_config": json.loads(r.config_json),
        "engine_config_sha256": r.config_sha256,
        "seeds": r.seeds,
        "maps": maps,
        "time": {
            "first_ns": first,
            "last_ns": last,
            "seconds": None if first is None or last is None else (last - first) / 1e9,
        },
        "events": sum(events.values()),
        "events_by_type": dict(sorted(events.items())),
        "outputs": sum(outputs.values()),
        "outputs_by_type": dict(sorted(outputs.items())),
        "decisions": decisions,
        "errors_by_code": dict(sorted(errors.items())),
        "agents": sorted(agents),
        "tasks_assigned": tasks,
        "notes": list(rec.notes),
    }


def _utc(ns: int | None) -> str:
    if ns is None:
        return "-"
    return (
        time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(ns / 1e9)) + f".{ns % 1_000_000_000 // 1_000_000:03d}Z"
    )


def render(s: dict[str, Any]) -> list[str]:
    """The summary as lines of text."""
    files = s["files"]
    size = sum(f["bytes"] for f in files)
    plural = "s" if len(files) != 1 else ""
    out = [
        f"recording:  {s['recording']}  ({len(files)} file{plural}, {size / 1e6:.2f} MB)",
        f"format:     {s['format']}; planner-svc {s['software']}; protocol {s['protocol']}",
        f"run:        {s['run_id']} (created {s['created_utc'] or '-'}"
        + (f", service {s['service_id']}" if s["service_id"] else "")
        + ")",
        f"engine:     config sha256 {s['engine_config_sha256']}",
        f"            {json.dumps(s['engine_config'], sort_keys=True)}",
        f"seeds:      {json.dumps(s['seeds'], sort_keys=True)}",
    ]
    for m in s["maps"]:
        extra = ", ".join(x for x in (m.get("name"), m.get("version") and f"version {m['version']}") if x)
        out.append(
            f"map:        {m['map']} sha256 {m['sha256']} (event {m['event']}{'; ' + extra if extra else ''})"
        )
    t = s["time"]
    span = "-" if t["seconds"] is None else f"{t['seconds']:.3f} s"
    out.append(f"time:       {_utc(t['first_ns'])} .. {_utc(t['last_ns'])} ({span})")
    ev = ", ".join(f"{k} {v}" for k, v in s["events_by_type"].items())
    out.append(f"events:     {s['events']} ({ev})")
    outs = ", ".join(f"{k} {v}" for k, v in s["outputs_by_type"].items())
    out.append(f"outputs:    {s['outputs']} ({outs})")
    errs = ", ".join(f"{k} {v}" for k, v in s["errors_by_code"].items()) or "none"
    out.append(f"decisions:  {s['decisions']}; errors and notices: {errs}")
    names = s["agents"]
    shown = ", ".join(names[:20]) + (f", ... ({len(names) - 20} more)" if len(names) > 20 else "")
    out.append(f"agents:     {len(names)} ({shown}); tasks assigned: {s['tasks_assigned']}")
    for f in files:
        state = "finished" if f["finished"] else "NOT finished (run planner-replay recover)"
        if f["recovered"]:
            state += f"; recovered from {f['recovered'].get('source')}"
        out.append(f"file:       {f['path']} (segment {f['segment']}, {f['bytes']} bytes, {state})")
    out.extend(f"note:       {n}" for n in s["notes"])
    return out
