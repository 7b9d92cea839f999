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
from planner_svc.messages import (
    AssignTask,
    Event,
    Inbound,
    MapLoaded,
    NextAction,
    Output,
    PlanFinished,
    Refused,
    SwitchReport,
)
from planner_svc.record.errors import RecordingError
from planner_svc.record.format import CANONICAL, is_decision
from planner_svc.record.reader import OUTPUT_DECODER, Entry, Progress, Recording, RunInfo
from planner_svc.record.scene import SceneBuilder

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
    scene_messages: int = 0
    """Scene messages (:mod:`planner_svc.record.scene`) found and compared with their derivation."""
    scene_problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.mismatched_events == 0 and not self.scene_problems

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
        if self.scene_messages:
            counts += f", {self.scene_messages} scene messages"
        out.extend(f"  SCENE MISMATCH: {p}" for p in self.scene_problems)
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
        if not self.mismatched_events:
            out.append(f"  FAILED: {counts} replayed; the scene channel is not what the records give")
            return out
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
    scenes = _Scenes(rec)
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
            outs = _recorded(e)  # (the scene is derived from what was recorded)
        scenes.feed(e, outs)
    report.seconds = time.perf_counter() - t0
    report.scene_messages, problems = scenes.compare()
    report.scene_problems.extend(problems)
    report.notes.extend(rec.notes)
    report.incomplete = rec.incomplete
    return report


class _Scenes:
    """Each file's scene channel derived again from the records, to compare (``check``); each
    file is compared (and its messages dropped) as soon as the next file's first event comes."""

    def __init__(self, rec: Recording) -> None:
        self.segments = rec.segments
        self.first = {s.run.first_event: i for i, s in enumerate(rec.segments)}
        self.builder = SceneBuilder()
        self.own: SceneBuilder | None = None  # (a segment whose scene starts empty)
        self.expected: list[tuple[int, bytes]] = []
        self.current = -1
        self.found = 0
        self.problems: list[str] = []

    def feed(self, e: Entry, outs: list[Output]) -> None:
        i = self.first.get(e.seq)
        if i is not None:
            self._finish()
            self.current = i
            self.own = SceneBuilder() if self.segments[i].scene_start == "empty" else None
            b = self.own or self.builder
            ids = b.entity_ids()
            if ids:
                self.expected.append((e.log_time, b.render(ids, e.log_time)))
        changed = self.builder.apply(e.event, outs)
        if self.own is not None:
            changed = self.own.apply(e.event, outs)
        if changed:
            b = self.own or self.builder
            self.expected.append((e.log_time, b.render(changed, e.log_time)))

    def _finish(self) -> None:
        if self.current < 0:
            return
        seg = self.segments[self.current]
        got, want = seg.scene, self.expected
        self.found += len(got)
        if seg.problem is not None and len(got) > len(want) and got[: len(want)] == want:
            got = want  # (a cut file: the scene messages of the event it lost, written before it)
        if got and got != want:  # (an older file not compacted yet has no scene: nothing to compare)
            k = next((j for j, (a, b) in enumerate(zip(got, want, strict=False)) if a != b), None)
            k = min(len(got), len(want)) if k is None else k
            self.problems.append(
                f"{seg.path}: scene message {k + 1} of {len(got)} differs from the one the records"
                f" give ({len(want)} expected)"
            )
        seg.scene = []
        self.expected = []

    def compare(self) -> tuple[int, list[str]]:
        self._finish()
        self.current = -1
        return self.found, self.problems


def _recorded(e: Entry) -> list[Output]:
    try:
        return [OUTPUT_DECODER.decode(o) for o in e.outputs]
    except msgspec.DecodeError:
        return []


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
    if isinstance(ev, Refused):
        rid = "" if ev.rid is None else f", rid {ev.rid}"
        return f"event {seq} ({type(ev.request).__name__} from {ev.agent!r} refused at {ev.limit}{rid})"
    if isinstance(ev, PlanFinished) and ev.waited_ms:
        return f"event {seq} (planning job {ev.job} expired after waiting {ev.waited_ms} ms)"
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
