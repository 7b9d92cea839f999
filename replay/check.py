"""``check``: feed a recording's events to a fresh engine and compare every output byte for byte.

The engine is built from the recorded configuration (``run`` metadata), the events are applied
in their recorded order, planning jobs run in place (``PlanFinished`` without a result), and
each event's outputs, encoded canonically, are compared with the recorded bytes.  An event
whose outputs differ is a mismatch; the report names the event, the output (for a decision:
its decision id, agent and request id) and every field that differs, recorded vs replayed.
Replay goes on after a mismatch (the engine's state follows the recorded inputs, not its own
outputs), so every affected decision is counted.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import msgspec

from planner_svc import __version__
from planner_svc.errors import PlannerError
from planner_svc.fleet.engine import Engine
from planner_svc.messages import AssignTask, Event, Inbound, MapLoaded, NextAction, PlanFinished, SwitchReport
from planner_svc.record.errors import RecordingError
from planner_svc.record.format import CANONICAL, is_decision
from planner_svc.record.reader import Entry, Progress, Recording, RunInfo

from .diff import MISSING, FieldDiff, diff


@dataclass(frozen=True, slots=True)
class Mismatch:
    """One output that differs: ``kind`` ``changed``, ``missing`` (recorded, not replayed) or
    ``extra`` (replayed, not recorded)."""

    seq: int
    event: str
    index: int
    output: str
    kind: str
    diffs: tuple[FieldDiff, ...]

    def lines(self, max_fields: int = 12) -> list[str]:
        head = {
            "changed": f"{self.output} differs",
            "missing": f"{self.output} was recorded but not produced by the replay",
            "extra": f"{self.output} was produced by the replay but not recorded",
        }[self.kind]
        out = [f"{self.event}, output {self.index}: {head}"]
        out.extend(f"    {d.describe()}" for d in self.diffs[:max_fields])
        if len(self.diffs) > max_fields:
            out.append(f"    ... and {len(self.diffs) - max_fields} more fields")
        return out


@dataclass(slots=True)
class CheckReport:
    """The outcome of :func:`check` (``ok``: no mismatch)."""

    label: str
    run: RunInfo
    events: int = 0
    outputs: int = 0
    decisions: int = 0
    mismatched_events: int = 0
    mismatches: list[Mismatch] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    seconds: float = 0.0
    incomplete: str | None = None
    """Why the recording ends early (a killed writer): then it is never reported as OK."""

    @property
    def ok(self) -> bool:
        return self.mismatched_events == 0

    def lines(self) -> list[str]:
        r = self.run
        out = [
            f"recording {self.label}",
            f"  format {r.format}, written by planner-svc {r.software}; replayed with {__version__};"
            f" engine configuration sha256 {r.config_sha256[:16]}",
        ]
        out.extend(f"  note: {n}" for n in self.notes)
        rate = f"{self.decisions / self.seconds:,.0f} decisions/s" if self.seconds > 0 else "-"
        counts = f"{self.events} events, {self.outputs} outputs, {self.decisions} decisions"
        if self.ok and self.incomplete is not None:
            out.append(
                f"  INCOMPLETE: {counts} readable, every output identical byte for byte; the rest of"
                " the recording is lost (its writer was stopped; planner-replay recover keeps the rest)"
            )
            return out
        if self.ok:
            out.append(f"  OK: {counts}, every output identical byte for byte ({self.seconds:.2f} s, {rate})")
            return out
        shown = len({m.seq for m in self.mismatches})
        out.append(
            f"  MISMATCH: {self.mismatched_events} of {self.events} events replay differently"
            f" (the first {shown} shown):"
        )
        for m in self.mismatches:
            out.extend("  " + line for line in m.lines())
        n = self.mismatched_events
        out.append(f"  FAILED: {counts} replayed; {n} event{'s differ' if n != 1 else ' differs'}")
        return out


def check(rec: Recording, *, max_shown: int = 10, progress: Progress | None = None) -> CheckReport:
    """Replay ``rec`` and compare (module doc).  Raises :class:`RecordingError` for a
    recording that cannot be read or whose configuration this version cannot build."""
    report = CheckReport(rec.label, rec.run)
    try:
        engine = Engine(rec.run.config)
    except PlannerError as exc:
        raise RecordingError(
            f"{rec.label}: the recorded engine configuration cannot be used by planner-svc {__version__}"
            f" ({exc.code}: {exc.message})"
        ) from None
    if rec.run.software != __version__:
        report.notes.append(
            f"recorded by planner-svc {rec.run.software}, replayed with {__version__}: a difference may"
            " come from a change in the software"
        )
    encode = CANONICAL.encode
    apply = engine.apply
    shown: set[int] = set()
    t0 = time.perf_counter()
    for e in rec.entries(progress):
        outs = apply(e.event)
        got = [encode(o) for o in outs]
        report.events += 1
        report.outputs += len(got)
        report.decisions += sum(1 for o in outs if is_decision(o))
        if got != e.outputs:
            report.mismatched_events += 1
            if len(shown) < max_shown:
                shown.add(e.seq)
                report.mismatches.extend(mismatches(e, got))
    report.seconds = time.perf_counter() - t0
    report.notes.extend(rec.notes)
    report.incomplete = rec.incomplete
    return report


def mismatches(e: Entry, got: list[bytes]) -> list[Mismatch]:
    """The outputs of ``e`` that differ from ``got`` (the replayed bytes), field by field."""
    where = describe_event(e.seq, e.event)
    out = []
    for i in range(max(len(e.outputs), len(got))):
        a = e.outputs[i] if i < len(e.outputs) else None
        b = got[i] if i < len(got) else None
        if a == b:
            continue
        ra = _json(a)
        rb = _json(b)
        if a is None:
            out.append(Mismatch(e.seq, where, i, describe_output(rb), "extra", (FieldDiff("", MISSING, rb),)))
        elif b is None:
            out.append(
                Mismatch(e.seq, where, i, describe_output(ra), "missing", (FieldDiff("", ra, MISSING),))
            )
        else:
            fields = tuple(diff(ra, rb)) or (FieldDiff("(bytes)", a.decode(errors="replace"), b.decode()),)
            out.append(Mismatch(e.seq, where, i, describe_output(ra), "changed", fields))
    return out


def _json(data: bytes | None) -> Any:
    if data is None:
        return MISSING
    try:
        return msgspec.json.decode(data)
    except msgspec.DecodeError:
        return data.decode(errors="replace")


def describe_event(seq: int, ev: Event) -> str:
    """``event 57 (next at 'lobby' from 'r2', rid 31)``."""
    if isinstance(ev, Inbound):
        req = ev.request
        if isinstance(req, NextAction):
            what = f"next action at {req.at!r}"
        elif isinstance(req, AssignTask):
            what = f"task {req.start!r} -> {req.goal!r} on {req.map!r}"
        elif isinstance(req, SwitchReport):
            what = f"report {req.switch!r} {'open' if req.open else 'closed'}"
        else:
            what = "cancel"
        rid = "" if ev.rid is None else f", rid {ev.rid}"
        return f"event {seq} ({what} from {ev.agent!r}{rid})"
    if isinstance(ev, PlanFinished):
        return f"event {seq} (planning job {ev.job} finished)"
    if isinstance(ev, MapLoaded):
        return f"event {seq} (map {ev.map!r} loaded)"
    return f"event {seq}"


def describe_output(doc: Any) -> str:
    """What an output is, for a person: ``decision 44 (answer to 'r2', rid 31)``."""
    if not isinstance(doc, dict):
        return "an unreadable output"
    t = doc.get("type")
    agent = doc.get("agent")
    if t == "reply":
        a = doc.get("answer") or {}
        at = a.get("type")
        if at in ("action", "assigned"):
            role = "answer" if at == "action" else "task assigned"
            return f"decision {a.get('decision')} ({role} to {agent!r}, rid {doc.get('rid')})"
        if at == "error":
            return f"error reply {a.get('code')!r} to {agent!r} (rid {doc.get('rid')})"
        return f"{at} reply to {agent!r} (rid {doc.get('rid')})"
    if t == "update":
        u = doc.get("update") or {}
        if u.get("type") == "plan_update":
            d = (u.get("action") or {}).get("decision")
            return f"decision {d} (plan update to {agent!r}, superseding decision {u.get('supersedes')})"
        return f"notice {u.get('code')!r} to {agent!r}"
    if t == "knowledge_out":
        u = doc.get("update") or {}
        return f"knowledge update of map {u.get('map')!r} (version {u.get('version')})"
    if t == "start_plan":
        return f"planning job {doc.get('job')} for {agent!r} ({doc.get('reason')})"
    if t == "plan_done":
        s = doc.get("summary") or {}
        return f"plan {s.get('plan')} for {agent!r} ({'used' if doc.get('used') else 'not used'})"
    if t == "log":
        return f"log {doc.get('code')!r}"
    return f"output {t!r}"
