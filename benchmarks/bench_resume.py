"""Benchmark ``serve --resume``: how long rebuilding the state from a recording takes.

A fleet run on the office map (agents walking in every world, shared knowledge per world,
planning jobs) is recorded as the service records it (default flush policy), then resumed
with :func:`planner_svc.record.resume.resume`, the pure step that ``planner-svc serve --record
DIR --resume`` runs before it serves, from a fresh copy of the directory each time:

- *killed*: the live file as a SIGKILL leaves it (no summary): read, replayed, and its last
  segment recovered (rewritten in zstd chunks with indexes);
- *stopped*: the same events in a finished, compacted file (a clean stop): read and replayed.

Beside them, in the same run, ``planner-replay check`` of the finished file in process (the
same replay, without the rewrite): the ratio says what a resume costs on top of a check.
Two workloads: every assignment from one cached plan, and shared knowledge (plans made
again as the fleet learns; planning runs in place during the replay, as in check).
Medians of ``--runs`` runs; seconds per 100,000 events.

Run with ``nice``: ``nice -n 10 python benchmarks/bench_resume.py`` (``--events 100000``).
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.sim import walk, worlds
from planner_svc.messages import Action, AssignTask, NextAction
from planner_svc.model import load_map
from planner_svc.record import Recorder, RecordOptions, open_recordings
from planner_svc.record.resume import resume
from replay.check import check

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT / "planner_svc" / "examples" / "office.json"
PER = 100_000


def fleet_run(target: int, share: bool) -> SyncDriver:
    """Agents walking the office map in every world until ``target`` events (one map copy
    per world; ``share``: with the world's shared knowledge, so plans are made again as it
    grows; else every assignment hits one cached plan); planning jobs run in order."""
    g = load_map(OFFICE)
    d = SyncDriver()
    cases = list(worlds(g))
    for i in range(len(cases)):
        d.load(f"office{i}", g.spec)
    rnd = 0
    while len(d.events) < target:
        for i, (_, w) in enumerate(cases):
            agent = f"w{i}a{rnd % 6}"
            d.request(agent, AssignTask(f"office{i}", "lobby", "lab", share=share))

            def ask(v: str, o: Any, agent: str = agent) -> Action:
                r = d.request(agent, NextAction(v, o))
                assert isinstance(r, Action), r
                return r

            walk(ask, w, "lobby")
            if len(d.events) >= target:
                break
        rnd += 1
    return d


def recordings(d: SyncDriver, base: Path) -> tuple[Path, Path]:
    """``(killed, stopped)``: directories with the run's live file as a kill leaves it, and
    with the finished, compacted file."""
    live = base / "live"
    rec = Recorder(live, d.engine.config, options=RecordOptions(max_bytes=0))
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
    killed = base / "killed"
    killed.mkdir()
    for p in rec.paths:
        shutil.copyfile(p, killed / p.name)  # (the writer is still open: no summary)
    rec.close()
    return killed, live


def timed(fn: Callable[[], Any], runs: int) -> list[float]:
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--events", type=int, default=PER, help=f"events in the recording (default {PER:,})")
    ap.add_argument("--runs", type=int, default=3, help="runs of each measurement (default 3)")
    args = ap.parse_args(argv)
    print(f"| workload | events | bytes | resume, median s | s per {PER:,} events | vs check |")
    print("|---|---:|---:|---:|---:|---:|")
    for share in (False, True):
        for row in workload(args.events, share, args.runs):
            print("| " + " | ".join(row) + " |")
    print(f"\n(medians of {args.runs} runs; each resume from a fresh copy of the directory; vs check:")
    print(" the resume's time over planner-replay check's of the same finished file, in this process)")
    return 0


def workload(events: int, share: bool, runs: int) -> list[list[str]]:
    """The table rows of one workload (module doc)."""
    base = Path(tempfile.mkdtemp(prefix="bench-resume-"))
    what = "shared knowledge (replans)" if share else "cached plans"
    try:
        d = fleet_run(events, share)
        killed, stopped = recordings(d, base)
        n = len(d.events)

        def size(v: Path) -> int:
            return sum(p.stat().st_size for p in v.iterdir())

        def resume_once(src: Path) -> float:
            """Seconds to resume from a fresh copy of ``src`` (the copy is not timed)."""
            dst = base / "copy"
            shutil.rmtree(dst, ignore_errors=True)
            shutil.copytree(src, dst)
            t0 = time.perf_counter()
            point = resume(dst)
            dt = time.perf_counter() - t0
            assert point.events == n, (point.events, n)
            return dt

        def do_check() -> None:
            (rec,) = open_recordings([stopped])
            assert check(rec).ok

        med_check = statistics.median(timed(do_check, runs))
        rows = []
        for label, src in (("killed: last segment recovered", killed), ("stopped: finished file", stopped)):
            m = statistics.median(resume_once(src) for _ in range(runs))
            rows.append((f"{what}, {label}", src, m))
        rows.append((f"{what}, planner-replay check", stopped, med_check))
        return [
            [label, f"{n:,}", f"{size(src):,}", f"{m:.2f}", f"{m / n * PER:.2f}", f"{m / med_check:.2f}x"]
            for label, src, m in rows
        ]
    finally:
        shutil.rmtree(base, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
