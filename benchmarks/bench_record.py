"""Benchmark recording and replay; prints markdown tables.

1. **Recording overhead, side by side**: two ``planner-svc serve`` processes at once (real
   command, loopback, multicast scouting off), one with ``--record DIR`` (the default flush
   policy: flushed before every answer leaves), one with ``--no-record``.  One client walks
   the same task on each in alternating blocks, so both see the same machine load; next-action
   latency (median, p99) of each, and the ratio of the medians (target: <= 1.10).  Two kinds:
   a walk through the decision points of a known plan (each answer records an event with
   observations and a reply), and a re-ask on the route.  ``--rounds`` fresh pairs of
   processes (which core each lands on changes the latency by several per cent; an A/A run of
   two unrecorded services shows it).
2. **The recorder's own cost**, in process: microseconds per recorded event on the engine
   lock and live bytes per event, for each flush policy; then the compaction of the finished
   file (done on a background thread by the service): microseconds and bytes per event, for
   each compression.
3. **Replay speed** (``planner-replay check`` in a fresh process, as a user runs it):
   a. cached-plan decisions: agents walking the office map in every world, all from one plan
      (assignments hit the plan cache, decisions come from the policy's memo); target
      >= 20,000 decisions/s;
   b. decisions that need exact planning: one agent per generated grid map with doors (every
      assignment is a new exact plan, then its walk).

Run with ``nice``: ``nice -n 10 .venv/bin/python benchmarks/bench_record.py``.
"""

from __future__ import annotations

import argparse
import os
import random
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import zenoh

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.client import PlannerClient, wait_for_service
from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.sim import World, sample_world, walk, worlds
from planner_svc.messages import Action, AssignTask, NextAction, SendReply
from planner_svc.model import load_map
from planner_svc.model.generate import grid_task, grid_with_doors
from planner_svc.model.ugraph import UGraph
from planner_svc.record import Recorder, RecordOptions, compact
from planner_svc.record.format import CANONICAL

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT / "planner_svc" / "examples" / "office.json"


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


# --------------------------------------------------------------------------- 1. overhead


def _serve(port: int, prefix: str, record: list[str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "planner_svc.cli", "serve", "--listen", f"tcp/127.0.0.1:{port}",
         "--prefix", prefix, *(record or ["--no-record"])],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip


def _connect(port: int) -> zenoh.Session:
    end = time.monotonic() + 180  # (a service compiling its kernels in a cold cache, under load)
    while True:
        try:
            return zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
        except zenoh.ZError:
            if time.monotonic() > end:
                raise
            time.sleep(0.2)


def walk_block(c: PlannerClient, world: World, n: int, out: list[float]) -> None:
    got = 0
    while got < n:
        c.assign("office", "lobby", "lab")
        at = "lobby"
        for _ in range(50):
            t = time.perf_counter()
            a = c.next_action(at, world.observe(at))
            out.append(time.perf_counter() - t)
            got += 1
            if a.kind != "move":
                break
            at = a.path[-1]


def reask_block(c: PlannerClient, world: World, n: int, out: list[float]) -> None:
    c.assign("office", "lobby", "lab")
    first = c.next_action("lobby", world.observe("lobby"))
    for _ in range(n):
        t = time.perf_counter()
        a = c.next_action("lobby")
        out.append(time.perf_counter() - t)
        assert a.path == first.path


def alternate(
    clients: dict[str, PlannerClient], world: World, blocks: int, block: int, warm: int
) -> tuple[dict[str, list[float]], dict[str, list[float]]]:
    """Walk and re-ask latencies of each client (by name), after ``warm`` unmeasured walk steps
    each (plans cached, kernels compiled): ``blocks`` rounds of ``block`` samples per kind and
    client, a different client first in each round, so that every client sees the same machine
    load; also used by ``probe_recording.py``."""
    for c in clients.values():
        walk_block(c, world, warm, [])
    names = list(clients)
    walks: dict[str, list[float]] = {n: [] for n in names}
    reasks: dict[str, list[float]] = {n: [] for n in names}
    for b in range(blocks):
        order = names[b % len(names) :] + names[: b % len(names)]  # each goes first in turn
        for n in order:
            walk_block(clients[n], world, block, walks[n])
        for n in order:
            reask_block(clients[n], world, block, reasks[n])
    return walks, reasks


MODES = {
    "on": ("recording (default: flush before every answer)", ["--record", "{dir}/on"]),
    "on10": ("recording, --record-flush-every 10", ["--record", "{dir}/on10", "--record-flush-every", "10"]),
}
KINDS = ("walk", "reask")


def overhead(queries: int, block: int, rounds: int, aa: bool = False) -> dict[str, Any]:
    """``rounds`` fresh sets of services (one unrecorded, one per recording mode), ``queries``
    samples per kind and service in each (``aa``: a second unrecorded one, the noise floor)."""
    out: dict[str, Any] = {"lat": {}, "rounds": [], "files": 0, "bytes": 0}
    for _ in range(rounds):
        r = _overhead_round(queries, block, aa)
        for k, v in r["lat"].items():
            out["lat"].setdefault(k, []).extend(v)
        out["rounds"].append(
            {
                f"{k}/{m}": statistics.median(r["lat"][f"{k}/{m}"]) / statistics.median(r["lat"][f"{k}/off"])
                for k in KINDS
                for m in r["modes"]
                if m != "off"
            }
        )
        out["files"] += r["files"]
        out["bytes"] += r["bytes"]
    return out


def _overhead_round(queries: int, block: int, aa: bool) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="bench-record-"))
    args: dict[str, list[str]] = {"off": []}
    if aa:
        args["aa"] = []
    else:
        args.update({m: [a.format(dir=tmp) for a in v[1]] for m, v in MODES.items()})
    modes = list(args)
    ports = {m: free_port() for m in modes}
    procs = {m: _serve(ports[m], f"bench-{m}/planner", args[m]) for m in modes}
    sessions: dict[str, zenoh.Session] = {}
    lat: dict[str, list[float]] = {}
    try:
        for m, port in ports.items():
            sessions[m] = _connect(port)
            wait_for_service(sessions[m], prefix=f"bench-{m}/planner", timeout=30)
        world = sample_world(load_map(OFFICE), random.Random(11))
        clients = {
            m: PlannerClient(s, "lat", prefix=f"bench-{m}/planner", timeout=10) for m, s in sessions.items()
        }
        walks, reasks = alternate(clients, world, max(1, queries // block), block, warm=50)
        lat = {**{f"walk/{m}": v for m, v in walks.items()}, **{f"reask/{m}": v for m, v in reasks.items()}}
        for c in clients.values():
            c.close()
    finally:
        for s in sessions.values():
            close_session(s)
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            p.wait(30)
    files = sorted(tmp.glob("*/*.mcap"))
    size = sum(f.stat().st_size for f in files)
    shutil.rmtree(tmp, ignore_errors=True)
    return {"lat": lat, "files": len(files), "bytes": size, "modes": modes}


# --------------------------------------------------------------------------- 2. recorder cost


def _office_run(tasks_per_world: int, agents_per_world: int = 4) -> SyncDriver:
    """Agents walking the office map in every world (one map copy per world, so the shared
    knowledge of each is consistent); share=False: every assignment hits one cached plan."""
    g = load_map(OFFICE)
    d = SyncDriver()
    cases = list(worlds(g))
    for i in range(len(cases)):
        d.load(f"office{i}", g.spec)
    for _ in range(tasks_per_world):
        for i, (_, w) in enumerate(cases):
            for k in range(agents_per_world):
                agent = f"w{i}a{k}"
                d.request(agent, AssignTask(f"office{i}", "lobby", "lab", share=False))

                def ask(v: str, o: Any, agent: str = agent) -> Action:
                    r = d.request(agent, NextAction(v, o))
                    assert isinstance(r, Action), r
                    return r

                walk(ask, w, "lobby")
    return d


def recorder_cost(d: SyncDriver) -> list[dict[str, Any]]:
    """Per policy: microseconds per event on the engine lock and live bytes per event; then
    the compaction of the finished file (a background thread in the service): its time and
    the compacted bytes per event.  Each call gets the replies' JSON beside the outputs, as
    the service passes it (it encodes each answer once, for the reply and the file)."""
    pairs = list(zip(d.events, d.outputs, strict=True))
    given = [
        [CANONICAL.encode(o.answer) if isinstance(o, SendReply) else None for o in outs] for _, outs in pairs
    ]
    out: list[dict[str, Any]] = []
    for label, opts, n in (
        ("flush before every answer (default: live scene)", RecordOptions(), len(pairs)),
        ("flush before every answer, no scene", RecordOptions(scene=False), len(pairs)),
        ("flush every 10 answered events", RecordOptions(flush_every=10), len(pairs)),
        ("flush every 10 answered events, no scene", RecordOptions(flush_every=10, scene=False), len(pairs)),
        ("flush every 1024 events (flush_every 0)", RecordOptions(flush_every=0), len(pairs)),
        ("flush before every answer + fsync", RecordOptions(fsync=True), min(2000, len(pairs))),
    ):
        tmp = Path(tempfile.mkdtemp(prefix="bench-rec-cost-"))
        rec = Recorder(tmp, d.engine.config, options=replace(opts, max_bytes=0, compact=False))
        t = time.perf_counter()
        for (ev, outs), answers in zip(pairs[:n], given, strict=False):
            rec(ev, outs, answers)
        dt = time.perf_counter() - t
        rec.close()
        (path,) = rec.paths
        live = path.stat().st_size
        row: dict[str, Any] = {"label": label, "events": n, "us": dt / n * 1e6, "live": live / n}
        row["compacted"] = {}
        for comp in ("zstd", "lz4", "none"):
            copy = tmp / f"{comp}.mcap"
            shutil.copyfile(path, copy)
            t = time.perf_counter()
            compact(copy, compression=comp)
            row["compacted"][comp] = ((time.perf_counter() - t) / n * 1e6, copy.stat().st_size / n)
        out.append(row)
        shutil.rmtree(tmp, ignore_errors=True)
    return out


# --------------------------------------------------------------------------- 3. replay


def _write(d: SyncDriver, path: Path) -> Path:
    rec = Recorder(path, d.engine.config, options=RecordOptions(max_bytes=0))
    for ev, outs in zip(d.events, d.outputs, strict=True):
        rec(ev, outs)
    rec.close()
    return path


def _planning_run(maps: int, width: int, doors: int) -> SyncDriver:
    d = SyncDriver()
    start, goal = grid_task(width, width)
    for s in range(maps):
        spec = grid_with_doors(width, width, doors, seed=s, rooms=(3, 3))
        d.load(f"grid{s}", spec)
        w = sample_world(UGraph(spec), random.Random(s))
        agent = f"g{s}"
        d.request(agent, AssignTask(f"grid{s}", start, goal, budget=2_000_000))

        def ask(v: str, o: Any, agent: str = agent) -> Action:
            r = d.request(agent, NextAction(v, o))
            assert isinstance(r, Action), r
            return r

        walk(ask, w, start)
    return d


_OK = re.compile(r"OK: (\d+) events, (\d+) outputs, (\d+) decisions.*\(([\d.]+) s, ([\d,]+) decisions/s\)")


def replay_in_fresh_process(directory: Path) -> dict[str, Any]:
    t = time.perf_counter()
    p = subprocess.run(
        [sys.executable, "-m", "planner_replay", "check", str(directory), "--no-progress"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=1800,
        check=False,
    )
    wall = time.perf_counter() - t
    m = _OK.search(p.stdout)
    if p.returncode != 0 or m is None:
        raise RuntimeError(f"check failed ({p.returncode}): {p.stdout[-2000:]} {p.stderr[-2000:]}")
    events, outputs, decisions, seconds = int(m[1]), int(m[2]), int(m[3]), float(m[4])
    return {"events": events, "outputs": outputs, "decisions": decisions, "seconds": seconds, "wall": wall}


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--queries", type=int, default=2000, help="latency samples per kind and mode (default 2000)"
    )
    ap.add_argument("--block", type=int, default=100, help="samples per alternating block (default 100)")
    ap.add_argument("--rounds", type=int, default=3, help="fresh pairs of services (default 3)")
    ap.add_argument("--aa", action="store_true", help="also an A/A run (neither service records)")
    ap.add_argument(
        "--tasks", type=int, default=200, help="tasks per world in the cached-plan replay (default 200)"
    )
    ap.add_argument(
        "--grid-maps", type=int, default=30, help="maps in the exact-planning replay (default 30)"
    )
    ap.add_argument("--grid-width", type=int, default=20)
    ap.add_argument("--grid-doors", type=int, default=12)
    ap.add_argument("--skip-overhead", action="store_true", help="only the in-process parts")
    ap.add_argument("--skip-replay", action="store_true", help="no replay-speed part")
    args = ap.parse_args(argv)
    print(f"planner-svc recording benchmark ({os.cpu_count()} cores, Python {sys.version.split()[0]})\n")
    ok = True
    if not args.skip_overhead:
        ov = overhead(args.queries, args.block, args.rounds)
        lat = ov["lat"]
        print("### Recording overhead: next-action latency, recording off vs on, side by side\n")
        print("| next-action | service | n | median | ratio to off | ratio per round | p90 | p99 |")
        print("|---|---|---:|---:|---:|---|---:|---:|")
        for kind, label in (("walk", "decision points of a walk"), ("reask", "re-ask on the route")):
            off = lat[f"{kind}/off"]
            mo = statistics.median(off)
            print(
                f"| {label} | not recording | {len(off)} | {mo * 1e6:.0f} us | 1 | |"
                f" {pct(off, 0.9) * 1e6:.0f} us | {pct(off, 0.99) * 1e6:.0f} us |"
            )
            for m, (what, _) in MODES.items():
                on = lat[f"{kind}/{m}"]
                ratio = statistics.median(on) / mo
                if m == "on":
                    ok = ok and ratio <= 1.10
                per = ", ".join(f"{r[f'{kind}/{m}']:.3f}" for r in ov["rounds"])
                print(
                    f"| | {what} | {len(on)} | {statistics.median(on) * 1e6:.0f} us | {ratio:.3f} | {per} |"
                    f" {pct(on, 0.9) * 1e6:.0f} us | {pct(on, 0.99) * 1e6:.0f} us |"
                )
        print(
            f"\nratio = median / median of the unrecorded service, over all rounds (target <= 1.10);"
            f" recorded {ov['files']} file(s), {ov['bytes'] / 1e6:.2f} MB (compacted)\n"
        )
        if args.aa:
            aa = overhead(args.queries, args.block, args.rounds, aa=True)
            for kind in KINDS:
                r = statistics.median(aa["lat"][f"{kind}/aa"]) / statistics.median(aa["lat"][f"{kind}/off"])
                per = ", ".join(f"{x[f'{kind}/aa']:.3f}" for x in aa["rounds"])
                print(f"A/A (two unrecorded services), {kind}: ratio {r:.3f} (per round {per})")
            print()

    t = time.perf_counter()
    d = _office_run(args.tasks)
    gen = time.perf_counter() - t
    print("### The recorder's own cost (in process, the cached-plan run below)\n")
    print(
        "| flush policy | events | us per event (engine lock, answers given) | live bytes per event"
        " | compaction us per event (background) | compacted bytes per event: zstd / lz4 / none |"
    )
    print("|---|---:|---:|---:|---:|---|")
    for r in recorder_cost(d):
        c = r["compacted"]
        print(
            f"| {r['label']} | {r['events']} | {r['us']:.1f} | {r['live']:.0f} | {c['zstd'][0]:.1f}"
            f" | {c['zstd'][1]:.0f} / {c['lz4'][1]:.0f} / {c['none'][1]:.0f} |"
        )

    if args.skip_replay:
        return 0 if ok else 1
    tmp = Path(tempfile.mkdtemp(prefix="bench-replay-"))
    try:
        cached = replay_in_fresh_process(_write(d, tmp / "cached"))
        t = time.perf_counter()
        dp = _planning_run(args.grid_maps, args.grid_width, args.grid_doors)
        plan_gen = time.perf_counter() - t
        planning = replay_in_fresh_process(_write(dp, tmp / "planning"))
        plans = sum(1 for outs in dp.outputs for o in outs if type(o).__name__ == "StartPlan")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print("\n### Replay speed: planner-replay check in a fresh process\n")
    print("| recording | events | decisions | plans | replay s | decisions/s | process wall s |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    rate_c = cached["decisions"] / cached["seconds"]
    ok = ok and rate_c >= 20_000
    print(
        f"| cached-plan decisions (office, 16 worlds x 4 agents x {args.tasks} tasks) | {cached['events']}"
        f" | {cached['decisions']} | 1 | {cached['seconds']:.2f} | {rate_c:,.0f} | {cached['wall']:.2f} |"
    )
    print(
        f"| exact planning ({args.grid_maps} grids {args.grid_width}x{args.grid_width},"
        f" {args.grid_doors} doors, one task each) | {planning['events']} | {planning['decisions']}"
        f" | {plans} | {planning['seconds']:.2f} | {planning['decisions'] / planning['seconds']:,.0f}"
        f" | {planning['wall']:.2f} |"
    )
    print(
        f"\nexact planning replay: {plans / planning['seconds']:.1f} plans/s"
        f" (the live run planned them in {plan_gen:.2f} s); generating the cached-plan run took {gen:.2f} s."
        " Target: >= 20,000 decisions/s for cached-plan decisions."
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
