"""Benchmark the planning service over zenoh on loopback; prints a markdown table.

The service runs in a child process (``--child``, started with subprocess: no fork after a
zenoh session is open) on a peer session listening on a free 127.0.0.1 port, multicast
scouting off; the same session also serves a *bare* queryable that answers a fixed payload of
the size of a next-action answer.  The measuring process is a zenoh client.

1. **Latency, known plan**: median and p99 of next-action answers when the plan is known, in
   two flavours (a re-ask on the route; a walk through the decision points of a known plan,
   re-assigning from the plan cache at each arrival), measured in alternating blocks with the
   bare get/reply round trip, and the ratio of the medians.  The bare round trip is measured
   twice: waiting for the end of the query (``list(get(...))``, the ratios' reference), and
   done at the first reply, as ``planner_svc.client`` is (a few us less).  ``--rounds`` fresh
   service processes (default 3; the last one also runs parts 2 and 3): which core a process
   lands on moves a single run's ratio by several per cent, so the table gives the medians
   over all rounds' samples, and each round's own ratio.
2. **Concurrency**: N agents (threads over a few client sessions) walking tasks in one hidden
   world for T seconds: throughput, p50/p99, errors, and the service's RSS over the run.
3. **Replan latency**: an agent's route is invalidated by another agent's report; time from
   the report's put to the plan update's arrival (median, p99), on fresh map copies.

Small defaults; the issue's targets: ``--agents 200 --seconds 30``.  Run with ``nice``::

    nice -n 10 .venv/bin/python benchmarks/bench_service.py
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import zenoh

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.bus.service import PlannerService
from planner_svc.client import PlannerClient, status, wait_for_service
from planner_svc.errors import PlannerError
from planner_svc.fleet.sim import World, sample_world
from planner_svc.messages import PlanUpdate
from planner_svc.model import load_map

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT / "planner_svc" / "examples" / "office.json"
PREFIX = "bench/planner"
BARE_PAYLOAD = b"x" * 330  # about the size of an encoded Action


# --------------------------------------------------------------------------- child: the service


def child(port: int, copies: int, workers: int) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    sys.setswitchinterval(0.001)  # as planner-svc serve does
    session = zenoh.open(make_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"]))
    svc = PlannerService(session, prefix=PREFIX, workers=workers).start()
    spec = load_map(OFFICE).spec
    svc.load_map("office", spec)
    svc.load_map("fleet", spec)
    for i in range(copies):
        svc.load_map(f"office{i}", spec)

    def bare(q: zenoh.Query) -> None:
        with q:
            q.reply(q.key_expr, BARE_PAYLOAD, encoding=zenoh.Encoding.APPLICATION_JSON)

    qbl = session.declare_queryable(f"{PREFIX}/bare", bare)
    print("READY", flush=True)
    while not stop.wait(0.2):
        pass
    qbl.undeclare()  # type: ignore[no-untyped-call]
    svc.close()
    close_session(session)
    return 0


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


# --------------------------------------------------------------------------- measurements


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


def walk_once(
    c: PlannerClient, map_id: str, world: World, start: str, goal: str, lat: list[float] | None
) -> None:
    c.assign(map_id, start, goal)
    at = start
    for _ in range(100):
        t = time.perf_counter()
        a = c.next_action(at, world.observe(at))
        if lat is not None:
            lat.append(time.perf_counter() - t)
        if a.kind != "move":
            return
        at = a.path[-1]


def latency(session: zenoh.Session, n: int, block: int) -> dict[str, list[float]]:
    """Alternating blocks of bare gets, re-asks and decision-point walks."""
    bare = session.declare_querier(f"{PREFIX}/bare", timeout=10)
    g = load_map(OFFICE)
    world = sample_world(g, random.Random(11))
    c = PlannerClient(session, "lat", prefix=PREFIX, timeout=10)
    out: dict[str, list[float]] = {"bare": [], "bare_first": [], "reask": [], "walk": []}
    walk_once(c, "office", world, "lobby", "lab", None)  # warm: the plan is in the cache now
    req = b'{"type":"next","at":"lobby"}'
    for _ in range(max(1, n // block)):
        c.assign("office", "lobby", "lab")
        first = c.next_action("lobby", world.observe("lobby"))
        for _ in range(block):
            t = time.perf_counter()
            replies = list(bare.get(payload=req))
            out["bare"].append(time.perf_counter() - t)
            assert replies and replies[0].ok is not None
        for _ in range(block):  # as the client library does: done at the first good reply
            t = time.perf_counter()
            r = next(iter(bare.get(payload=req)))
            out["bare_first"].append(time.perf_counter() - t)
            assert r.ok is not None
        for _ in range(block):
            t = time.perf_counter()
            a = c.next_action("lobby")
            out["reask"].append(time.perf_counter() - t)
            assert a.path == first.path
        walks: list[float] = []
        while len(walks) < block:
            walk_once(c, "office", world, "lobby", "lab", walks)
        out["walk"].extend(walks[:block])
    c.close()
    bare.undeclare()  # type: ignore[no-untyped-call]
    return out


def concurrent(sessions: list[zenoh.Session], agents: int, seconds: float, pid: int) -> dict[str, Any]:
    g = load_map(OFFICE)
    world = sample_world(g, random.Random(5))  # one hidden world for the whole fleet
    pairs = [(a, b) for a in g.vertex_ids for b in g.vertex_ids if a != b]
    lat: list[list[float]] = [[] for _ in range(agents)]
    errors: list[str] = []
    stop = threading.Event()
    rss: list[int] = [rss_kb(pid)]

    def run(i: int) -> None:
        rng = random.Random(1000 + i)
        c = PlannerClient(sessions[i % len(sessions)], f"c{i}", prefix=PREFIX, timeout=20)
        try:
            while not stop.is_set():
                s, t = rng.choice(pairs)
                walk_once(c, "fleet", world, s, t, lat[i])
        except PlannerError as exc:
            errors.append(f"c{i}: {exc.code}: {exc.message}")
        finally:
            c.close()

    threads = [threading.Thread(target=run, args=(i,)) for i in range(agents)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    while time.perf_counter() - t0 < seconds:
        time.sleep(min(1.0, seconds / 10))
        rss.append(rss_kb(pid))
    stop.set()
    for t in threads:
        t.join(60)
    elapsed = time.perf_counter() - t0
    flat = [x for xs in lat for x in xs]
    return {
        "agents": agents,
        "seconds": round(elapsed, 1),
        "answers": len(flat),
        "per_second": len(flat) / elapsed,
        "p50_us": pct(flat, 0.5) * 1e6 if flat else float("nan"),
        "p99_us": pct(flat, 0.99) * 1e6 if flat else float("nan"),
        "errors": errors,
        "rss_kb": rss,
    }


def replans(session: zenoh.Session, trials: int) -> list[float]:
    out: list[float] = []
    for i in range(trials):
        got = threading.Event()
        stamp: list[float] = []

        def on_update(u: Any, got: threading.Event = got, stamp: list[float] = stamp) -> None:
            if isinstance(u, PlanUpdate) and not got.is_set():
                stamp.append(time.perf_counter())
                got.set()

        b = PlannerClient(session, f"b{i}", prefix=PREFIX, timeout=20, on_update=on_update)
        a = PlannerClient(session, f"a{i}", prefix=PREFIX, timeout=20)
        b.assign(f"office{i}", "lobby", "lab")
        first = b.next_action("lobby", [("yard-gate", False)])
        assert first.path[-1] == "storage", first
        t = time.perf_counter()
        a.report("storage-door", False, map_id=f"office{i}", at="storage")
        if got.wait(20):
            out.append(stamp[0] - t)
        b.close()
        a.close()
    return out


# --------------------------------------------------------------------------- main


def run_service(
    args: argparse.Namespace, full: bool
) -> tuple[dict[str, list[float]], dict[str, Any], list[float], Any] | None:
    """Start a service process, measure (latency; with ``full`` also the concurrent run and the
    replans), stop it."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, __file__, "--child", "--port", str(port), "--replans", str(args.replans),
         "--workers", str(args.workers)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )  # fmt: skip
    assert proc.stdout is not None
    if proc.stdout.readline().strip() != "READY":
        proc.kill()
        print("the service process did not start", file=sys.stderr)
        return None
    sessions = [
        zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
        for _ in range(args.sessions if full else 1)
    ]
    conc: dict[str, Any] = {}
    rep: list[float] = []
    try:
        wait_for_service(sessions[0], prefix=PREFIX, timeout=20)
        lat = latency(sessions[0], args.queries, args.block)
        if full:
            conc = concurrent(sessions, args.agents, args.seconds, proc.pid)
            rep = replans(sessions[0], args.replans)
        st = status(sessions[0], prefix=PREFIX)
    finally:
        for s in sessions:
            close_session(s)
        proc.send_signal(signal.SIGTERM)
        proc.wait(30)
        proc.stdout.close()
    return lat, conc, rep, st


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--queries", type=int, default=2000, help="latency samples per kind and round (default 2000)"
    )
    ap.add_argument(
        "--rounds", type=int, default=3, help="fresh service processes for the latency part (default 3)"
    )
    ap.add_argument("--block", type=int, default=100, help="samples per alternating block")
    ap.add_argument("--agents", type=int, default=20, help="concurrent agents (issue target: 200)")
    ap.add_argument("--seconds", type=float, default=5.0, help="concurrent run time (issue target: 30)")
    ap.add_argument("--sessions", type=int, default=4, help="client sessions the agents share")
    ap.add_argument("--replans", type=int, default=30, help="replan trials")
    ap.add_argument("--workers", type=int, default=2, help="service planning workers")
    ap.add_argument("--json", action="store_true", help="also print the raw figures as JSON")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args.port, args.replans, args.workers)

    lat: dict[str, list[float]] = {}
    rounds: list[dict[str, float]] = []
    conc: dict[str, Any] = {}
    rep: list[float] = []
    for r in range(max(1, args.rounds)):  # a fresh service process per round; the last one also
        full = r == max(1, args.rounds) - 1  # runs the concurrent and replan parts
        got = run_service(args, full)
        if got is None:
            return 1
        lat_r, conc_r, rep_r, st = got
        for k, v in lat_r.items():
            lat.setdefault(k, []).extend(v)
        base = statistics.median(lat_r["bare"])
        rounds.append({k: statistics.median(v) / base for k, v in lat_r.items()})
        if full:
            conc, rep = conc_r, rep_r

    med = {k: statistics.median(v) * 1e6 for k, v in lat.items()}
    p99 = {k: pct(v, 0.99) * 1e6 for k, v in lat.items()}
    rss = conc["rss_kb"]
    print(f"planner-svc service benchmark ({os.cpu_count()} cores; service in its own process, loopback)\n")
    print("| measurement | n | median | p99 | ratio to bare (median; per round) |")
    print("|---|---:|---:|---:|---:|")
    print(
        f"| bare zenoh get/reply | {len(lat['bare'])} | {med['bare']:.0f} us | {p99['bare']:.0f} us | 1.00 |"
    )
    for k, label in (("bare_first", "bare zenoh get, done at the first reply (as the client library is)"),
                     ("reask", "next-action, known plan: re-ask on the route"),
                     ("walk", "next-action, known plan: decision points of a walk")):  # fmt: skip
        per = ", ".join(f"{r[k]:.2f}" for r in rounds)
        ratio = f"{med[k] / med['bare']:.2f} ({per})"
        print(f"| {label} | {len(lat[k])} | {med[k]:.0f} us | {p99[k]:.0f} us | {ratio} |")
    print(
        f"| {conc['agents']} agents for {conc['seconds']} s: {conc['per_second']:.0f} answers/s,"
        f" {len(conc['errors'])} errors | {conc['answers']} | {conc['p50_us']:.0f} us"
        f" | {conc['p99_us']:.0f} us | |"
    )
    if rep:
        print(
            f"| replan after an invalidating discovery (report -> plan update) | {len(rep)} |"
            f" {statistics.median(rep) * 1e3:.2f} ms | {pct(rep, 0.99) * 1e3:.2f} ms | |"
        )
    print(
        f"\nservice RSS during the concurrent run: start {rss[0] / 1024:.1f} MiB,"
        f" end {rss[-1] / 1024:.1f} MiB,"
        f" max {max(rss) / 1024:.1f} MiB; engine: {st.fleet.events} events, {st.fleet.decisions} decisions,"
        f" {st.fleet.jobs_started} planning jobs"
    )
    print("service RSS samples (MiB, start to end):", " ".join(f"{x / 1024:.1f}" for x in rss))
    if conc["errors"]:
        print("errors:", *conc["errors"][:5], sep="\n  ")
    if args.json:
        print(
            json.dumps(
                {"median_us": med, "p99_us": p99, "rounds": rounds, "concurrent": conc, "replan_s": rep},
                indent=1,
            )
        )
    return 0 if not conc["errors"] and len(rep) == args.replans else 1


if __name__ == "__main__":
    sys.exit(main())
