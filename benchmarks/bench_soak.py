"""Soak and flood (issue 15, item 7): good agents and a flooder against ``planner-svc serve``.

The service runs as a subprocess (``planner-svc serve --mode client``) behind a router-mode
zenoh session of this process, on 127.0.0.1 only (multicast scouting off).  Two phases in one
invocation, on the same service process:

1. **unloaded** (``--unloaded`` seconds): the good agents alone;
2. **loaded** (``--seconds``): the good agents and a flooder, which at once

   - holds hard plans (a 12-vertex, 30-switch CTP map that spends the whole budget) for
     ``--flood-agents`` agents and re-assigns each of them every 0.5 s (superseding),
   - re-assigns one agent as fast as it is answered,
   - floods reports (``--reports`` per second, on the hard map: conflicts and replans),
   - sends oversized payloads (1 MiB) and malformed ones, and floods status requests.

The flooder runs in its own process (it does not compete with the measuring agents for this
process's GIL).  A good agent loops: a *fresh* assign on the office map (a new seed each time,
so it is a planning job, not a cache hit), then ``--asks`` cached next-actions (a re-ask where
it stands: answered by the engine from the plan, no job), one every ``--pace`` seconds.

Printed: the service's RSS over each phase (min, median, max), the scheduler's queue lengths
(``status``: queued and running jobs), the good agents' assign and cached next-action
latency (p50, p99) in both phases side by side with the ratio, and every error code seen, by
who saw it.  Only typed refusals are allowed (:data:`ALLOWED`); anything else (``internal``,
a timeout, ``unavailable``) is reported as a failure and makes the exit status 1.

    nice -n 10 python benchmarks/bench_soak.py                      # 200 agents, 30 minutes
    python benchmarks/bench_soak.py --agents 20 --seconds 30 --unloaded 10

Before and after, side by side in one run (issue 15, item 3): ``--compare ROOT`` runs the same
soak first against a service from the source tree ``ROOT`` (for example ``git archive`` of an
older commit unpacked in ``/tmp``: ``PYTHONPATH=ROOT``), then against this tree's, and prints
both and a table of the two's latencies and ratios.  ``--probe FILE`` runs the service under
``benchmarks/probe_service.py``, which writes where a request's time goes inside the service
(engine lock wait and hold, CPU, run-queue wait, per callback) for each phase to ``FILE``.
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
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import zenoh

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.client import PlannerClient, status, wait_for_service
from planner_svc.errors import PlannerError
from planner_svc.messages import AssignTask, SwitchReport, encode

ROOT = Path(__file__).resolve().parents[1]
PREFIX = "soak/planner"
ALLOWED = frozenset(
    {
        "limit_exceeded",
        "malformed",
        "superseded",
        "no_active_task",
        "stale_task",
        "knowledge_conflict",
        "unknown_switch",
    }
)
"""Error codes a flood may provoke: typed refusals of bad or superseded requests."""


def hard_ctp_map(path: Path, seed: int = 3) -> list[str]:
    """12 vertices, 30 uncertain edges: the exact planner spends its whole budget on it."""
    rng = random.Random(seed)
    edges: set[tuple[int, int]] = set()
    while len(edges) < 30:
        a, b = sorted(rng.sample(range(1, 13), 2))
        edges.add((a, b))
    lines = [f"p 12 {len(edges)}"]
    lines += [f"e {a} {b} {rng.uniform(0.3, 0.9):.3f} {rng.randint(2, 50)}" for a, b in sorted(edges)]
    path.write_text("\n".join(lines) + "\n")
    return [f"{a}-{b}" for a, b in sorted(edges)]  # (the CTP importer's switch ids)


def rss_mib(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    s = sorted(xs)
    return s[min(len(s) - 1, int(q * len(s)))]


@dataclass
class Phase:
    name: str
    assign: list[float] = field(default_factory=list)
    nxt: list[float] = field(default_factory=list)
    rss: list[float] = field(default_factory=list)
    queued: list[int] = field(default_factory=list)
    running: list[int] = field(default_factory=list)
    good_errors: Counter[str] = field(default_factory=Counter)
    flood_errors: Counter[str] = field(default_factory=Counter)
    lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass
class SoakResult:
    unloaded: Phase
    loaded: Phase
    answered_after: bool
    bad_codes: dict[str, int]

    def summary(self) -> dict[str, Any]:
        u, ld = self.unloaded, self.loaded
        return {
            "rss_mib": {"min": min(ld.rss), "median": statistics.median(ld.rss), "max": max(ld.rss)},
            "queued_max": max(ld.queued, default=0),
            "running_max": max(ld.running, default=0),
            "next_p50_ms": [pct(u.nxt, 0.5) * 1e3, pct(ld.nxt, 0.5) * 1e3],
            "next_p99_ms": [pct(u.nxt, 0.99) * 1e3, pct(ld.nxt, 0.99) * 1e3],
            "assign_p50_ms": [pct(u.assign, 0.5) * 1e3, pct(ld.assign, 0.5) * 1e3],
            "assign_p99_ms": [pct(u.assign, 0.99) * 1e3, pct(ld.assign, 0.99) * 1e3],
            "good_errors": dict(ld.good_errors),
            "flood_errors": dict(ld.flood_errors),
            "bad_codes": self.bad_codes,
            "answered_after": self.answered_after,
        }


def _code(exc: BaseException) -> str:
    return exc.code if isinstance(exc, PlannerError) else type(exc).__name__


def good_agent(
    session: zenoh.Session, name: str, phase: Phase, stop: threading.Event, asks: int, pace: float
) -> None:
    seed = 0
    with PlannerClient(session, name, prefix=PREFIX, timeout=60) as c:
        while not stop.is_set():
            seed += 1
            try:
                t0 = time.perf_counter()
                c.assign("office", "lobby", "lab", seed=seed)
                dt = time.perf_counter() - t0
                with phase.lock:
                    phase.assign.append(dt)
                c.next_action("lobby", [("yard-gate", True)])
                for _ in range(asks):
                    if stop.wait(pace):
                        return
                    t0 = time.perf_counter()
                    c.next_action("lobby")
                    dt = time.perf_counter() - t0
                    with phase.lock:
                        phase.nxt.append(dt)
            except PlannerError as exc:
                with phase.lock:
                    phase.good_errors[_code(exc)] += 1
                stop.wait(0.1)


def _reply_code(replies: Any) -> str | None:
    for r in replies:
        if r.ok is not None:
            return None
        try:
            return str(msgspec.json.decode(r.err.payload.to_bytes()).get("code", "?"))
        except (msgspec.DecodeError, AttributeError):
            return "timeout"
    return "no_reply"


def flooder(
    session: zenoh.Session,
    phase: Phase,
    stop: threading.Event,
    agents: int,
    reports: int,
    switches: list[str],
) -> None:
    """Every flood at once (module doc), each on its own thread; waits for ``stop``."""
    codes = phase.flood_errors

    def count(code: str | None) -> None:
        if code is not None:
            if code not in ALLOWED:  # say which flood it was: each runs on a thread named after it
                code = f"{code} ({threading.current_thread().name})"
            with phase.lock:
                codes[code] += 1

    def hard_plans() -> None:
        seed = 0
        pending: list[Any] = []
        while not stop.is_set():
            seed += 1
            for i in range(agents):
                req = AssignTask("hard", "1", "12", budget=100_000, seed=seed)
                pending.append(
                    session.get(f"{PREFIX}/agents/flood-h{i}/task", payload=encode(req), timeout=120)
                )
            while len(pending) > 4 * agents:
                count(_reply_code(pending.pop(0)))
            stop.wait(0.5)
        for p in pending:
            count(_reply_code(p))

    def reassigner() -> None:
        seed = 0
        while not stop.is_set():
            seed += 1
            req = AssignTask("hard", "1", "12", budget=100_000, seed=seed)
            count(_reply_code(session.get(f"{PREFIX}/agents/flood-r/task", payload=encode(req), timeout=120)))

    def report_flood() -> None:
        pub = session.declare_publisher(f"{PREFIX}/agents/flood-rep/reports")
        rng = random.Random(7)
        while not stop.is_set():
            for _ in range(max(1, reports // 10)):
                s = rng.choice(switches)
                pub.put(encode(SwitchReport(s, rng.random() < 0.5, map="hard")))
            stop.wait(0.1)
        pub.undeclare()  # type: ignore[no-untyped-call]

    def bad_payloads() -> None:
        big = b'{"type":"assign","map":"office","start":"lobby","goal":"lab","x":"' + b"x" * (1 << 20) + b'"}'
        while not stop.is_set():
            count(_reply_code(session.get(f"{PREFIX}/agents/flood-big/task", payload=big, timeout=30)))
            count(
                _reply_code(session.get(f"{PREFIX}/agents/flood-bad/next", payload=b"{not json", timeout=30))
            )
            count(
                _reply_code(
                    session.get(f"{PREFIX}/agents/flood-deep/task", payload=b"[" * 50_000, timeout=30)
                )
            )
            stop.wait(0.2)

    def status_flood() -> None:
        while not stop.is_set():
            try:
                status(session, prefix=PREFIX, timeout=30)
            except PlannerError as exc:
                count(_code(exc))
            stop.wait(0.02)

    threads = [
        threading.Thread(target=f, name=f.__name__, daemon=True)
        for f in (hard_plans, reassigner, report_flood, bad_payloads, status_flood)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def sampler(session: zenoh.Session, pid: int, phase: Phase, stop: threading.Event) -> None:
    while not stop.wait(1.0):
        phase.rss.append(rss_mib(pid))
        try:
            st = status(session, prefix=PREFIX, timeout=30)
            phase.queued.append(st.queued_jobs)
            phase.running.append(st.running_jobs)
        except PlannerError:
            pass


def run_phase(
    sessions: list[zenoh.Session],
    pid: int,
    phase: Phase,
    seconds: float,
    args: argparse.Namespace,
    flood: bool,
) -> None:
    stop = threading.Event()
    threads = [
        threading.Thread(
            target=good_agent,
            args=(sessions[i % len(sessions)], f"good-{i:03d}", phase, stop, args.asks, args.pace),
            daemon=True,
        )
        for i in range(args.agents)
    ]
    threads.append(threading.Thread(target=sampler, args=(sessions[0], pid, phase, stop), daemon=True))
    child = None
    if flood:  # its own process: the flood does not compete with the measuring agents' GIL
        cmd = [sys.executable, str(Path(__file__).resolve()), "--flood-child", args.endpoint]
        cmd += ["--seconds", str(seconds), "--flood-agents", str(args.flood_agents)]
        cmd += ["--reports", str(args.reports), "--workdir", args.workdir]
        child = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, text=True)
    for t in threads:
        t.start()
    time.sleep(seconds)
    stop.set()
    for t in threads:
        t.join(180)
    if child is not None:
        out, _ = child.communicate(timeout=300)
        phase.flood_errors.update(
            json.loads(out.strip().splitlines()[-1]) if out.strip() else {"no_report": 1}
        )


def flood_child(args: argparse.Namespace) -> int:
    """``--flood-child ENDPOINT``: flood for ``--seconds``, then print the codes seen as JSON."""
    session = zenoh.open(make_config(mode="client", connect=[args.flood_child]))
    phase, stop = Phase("flood"), threading.Event()
    switches = hard_ctp_map(Path(args.workdir) / "hard-ids.graph")
    t = threading.Thread(
        target=flooder, args=(session, phase, stop, args.flood_agents, args.reports, switches), daemon=True
    )
    t.start()
    time.sleep(args.seconds)
    stop.set()
    t.join(180)
    close_session(session)
    print(json.dumps(dict(phase.flood_errors)), flush=True)
    return 0


def soak(args: argparse.Namespace, root: Path = ROOT, probe: str | None = None) -> SoakResult:
    """One soak (module doc) against a service run from the source tree ``root``."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(make_config(mode="router", listen=[ep]))
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    hard = work / "hard.graph"
    hard_ctp_map(hard)
    args.endpoint = ep
    new_layout = (root / "planner_svc" / "cli").is_dir()  # (--compare: a tree from before planner_svc/cli/)
    serve_module = "planner_svc.cli" if new_layout else "planner_svc.bus.commands"
    entry = ["-m", serve_module] if probe is None else [str(ROOT / "benchmarks" / "probe_service.py")]
    cmd = [sys.executable, *entry, "serve", "--mode", "client", "--connect", ep]
    cmd += ["--prefix", PREFIX, "--map", f"hard={hard}", "--no-record"]
    cmd += [] if args.workers is None else ["--workers", str(args.workers)]
    cmd += list(args.serve_arg)
    env = dict(os.environ, PYTHONPATH=str(root))
    if probe is not None:
        env["PLANNER_PROBE_OUT"] = probe
    proc = subprocess.Popen(cmd, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    sessions: list[zenoh.Session] = []
    try:
        sessions = [zenoh.open(make_config(mode="client", connect=[ep])) for _ in range(args.sessions)]
        wait_for_service(sessions[0], prefix=PREFIX, timeout=300)
        unloaded, loaded = Phase("unloaded"), Phase("loaded")
        run_phase(sessions, proc.pid, unloaded, args.unloaded, args, flood=False)
        if probe is not None:  # the probe writes the unloaded phase's figures and starts afresh
            os.kill(proc.pid, signal.SIGUSR1)
            time.sleep(0.5)
        run_phase(sessions, proc.pid, loaded, args.seconds, args, flood=True)
        answered = False
        with PlannerClient(sessions[0], "after", prefix=PREFIX, timeout=60) as c:
            try:
                answered = c.assign("office", "lobby", "lab").summary.status == "solved"
            except PlannerError:
                answered = False
        bad = {
            k: v
            for k, v in (loaded.good_errors + loaded.flood_errors + unloaded.good_errors).items()
            if k not in ALLOWED
        }
        return SoakResult(unloaded, loaded, answered, bad)
    finally:
        for s in sessions:
            close_session(s)
        proc.terminate()
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        close_session(router)


def print_tables(r: SoakResult, args: argparse.Namespace, label: str = "") -> None:
    u, ld = r.unloaded, r.loaded
    workers = "default" if args.workers is None else args.workers
    print(
        f"soak{label}: {args.agents} good agents, flooder with {args.flood_agents} hard-plan agents,"
        f" {args.reports} reports/s; unloaded {args.unloaded:g} s, loaded {args.seconds:g} s;"
        f" service --workers {workers}"
    )
    print()
    print("| phase | RSS MiB min | median | max | queued jobs max | running max |")
    print("|---|---|---|---|---|---|")
    for p in (u, ld):
        lo, mid, hi = (min(p.rss), statistics.median(p.rss), max(p.rss)) if p.rss else (0.0, 0.0, 0.0)
        q, run = max(p.queued, default=0), max(p.running, default=0)
        print(f"| {p.name} | {lo:.0f} | {mid:.0f} | {hi:.0f} | {q} | {run} |")
    print()
    print(
        "| good agents | unloaded p50 ms | loaded p50 ms | ratio | unloaded p99 ms | loaded p99 ms | ratio |"
    )
    print("|---|---|---|---|---|---|---|")
    for label, a, b in (("cached next-action", u.nxt, ld.nxt), ("fresh assign", u.assign, ld.assign)):
        p50a, p50b, p99a, p99b = pct(a, 0.5), pct(b, 0.5), pct(a, 0.99), pct(b, 0.99)
        print(
            f"| {label} | {p50a * 1e3:.2f} | {p50b * 1e3:.2f} | {p50b / p50a:.2f} |"
            f" {p99a * 1e3:.2f} | {p99b * 1e3:.2f} | {p99b / p99a:.2f} |"
        )
    print()
    n = f"{len(u.nxt)} + {len(ld.nxt)} cached next-actions, {len(u.assign)} + {len(ld.assign)} assigns"
    print(f"answers (unloaded + loaded): {n}")
    print()
    print("| who | error code | count | allowed |")
    print("|---|---|---|---|")
    for who, c in (("good agents", ld.good_errors + u.good_errors), ("flooder", ld.flood_errors)):
        for code, k in sorted(c.items()):
            print(f"| {who} | {code} | {k} | {'yes' if code in ALLOWED else '**NO**'} |")
    print()
    print(
        f"answered afterwards: {r.answered_after}; codes that are not typed refusals: {r.bad_codes or 'none'}"
    )


def print_comparison(before: SoakResult, after: SoakResult, root: Path) -> None:
    """The two soaks of ``--compare`` side by side: each one's loaded/unloaded ratio."""
    print(f"before: the service from {root}; after: from {ROOT} (same run, same machine)")
    print()
    print("| good agents | | unloaded ms | loaded ms | loaded / unloaded |")
    print("|---|---|---|---|---|")
    for label, attr in (("cached next-action", "nxt"), ("fresh assign", "assign")):
        for q, name in ((0.5, "p50"), (0.99, "p99")):
            for who, r in (("before", before), ("after", after)):
                a, b = pct(getattr(r.unloaded, attr), q), pct(getattr(r.loaded, attr), q)
                print(f"| {label} {name} | {who} | {a * 1e3:.2f} | {b * 1e3:.2f} | {b / a:.2f} |")


# ---------------------------------------------------------------------------- A/B windows

WINDOW_KINDS = ("unloaded", "control", "loaded")
"""``--ab``: the window kinds of one cycle, in order (module doc of :func:`ab_soak`)."""


@dataclass
class Window:
    kind: str
    cycle: int
    start: float = 0.0
    end: float = 0.0
    nxt: list[float] = field(default_factory=list)
    assign: list[float] = field(default_factory=list)
    cpu: dict[str, float] = field(default_factory=dict)
    inside: dict[str, float] = field(default_factory=dict)  # the probe's figures (ms)


def _ticks(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` so far (0 if it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            parts = f.read().rsplit(")", 1)[1].split()
        return (int(parts[11]) + int(parts[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _children(pid: int) -> list[int]:
    out: list[int] = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(c) for c in f.read().split()]
    except OSError:
        pass
    return out


def _machine_busy() -> float:
    """CPU seconds every process of the machine has used (``/proc/stat``: all but idle, iowait)."""
    with open("/proc/stat") as f:
        vals = [int(x) for x in f.readline().split()[1:]]
    return (sum(vals[:8]) - vals[3] - vals[4]) / os.sysconf("SC_CLK_TCK")


class CpuMeter:
    """CPU used per party between two :meth:`read` calls: the service process (its threads), its
    planning processes (its children), the flooder, this benchmark (agents and router) and every
    other process of the machine (other engineers' jobs on a shared machine)."""

    def __init__(self, service: int, flooder: int) -> None:
        self.service, self.flooder = service, flooder
        self.seen: dict[int, float] = {}
        self.last = self._now()

    def _now(self) -> dict[str, float]:
        kids = _children(self.service)
        for k in kids:
            self.seen[k] = max(self.seen.get(k, 0.0), _ticks(k))
        t = os.times()
        now = {
            "service": _ticks(self.service),
            "planning processes": sum(self.seen.values()),
            "flooder": _ticks(self.flooder),
            "benchmark": t.user + t.system,
            "machine": _machine_busy(),
        }
        return now

    def read(self) -> dict[str, float]:
        now = self._now()
        d = {k: now[k] - self.last[k] for k in now}
        self.last = now
        d["others"] = d.pop("machine") - sum(d.values())
        return d


def ab_asker(
    session: zenoh.Session,
    name: str,
    seed: int,
    out: list[tuple[float, float]],
    stop: threading.Event,
    pace: float,
) -> None:
    """One measured agent: one assign, then a cached next-action every ``pace`` seconds on a
    fixed schedule (a late answer does not delay the schedule, nor does it make a burst): the
    same stream whatever the service is doing."""
    with PlannerClient(session, name, prefix=PREFIX, timeout=60) as c:
        c.assign("office", "lobby", "lab", seed=seed)
        c.next_action("lobby", [("yard-gate", True)])
        due = time.perf_counter()
        while not stop.is_set():
            due = max(due + pace, time.perf_counter())
            if stop.wait(max(0.0, due - time.perf_counter())):
                return
            t0 = time.perf_counter()
            try:
                c.next_action("lobby")
            except PlannerError as exc:
                out.append((t0, -1.0))
                print(f"{name}: {_code(exc)}", file=sys.stderr)
                continue
            out.append((t0, time.perf_counter() - t0))


def ab_fresh(
    session: zenoh.Session, out: list[tuple[float, float]], stop: threading.Event, pace: float
) -> None:
    """One agent whose every request is a fresh assign (a planning job), one every ``pace`` s."""
    with PlannerClient(session, "fresh-0", prefix=PREFIX, timeout=120) as c:
        seed = 0
        due = time.perf_counter()
        while not stop.is_set():
            due = max(due + pace, time.perf_counter())
            if stop.wait(max(0.0, due - time.perf_counter())):
                return
            seed += 1
            t0 = time.perf_counter()
            try:
                c.assign("office", "lobby", "lab", seed=seed)
            except PlannerError:
                out.append((t0, -1.0))
                continue
            out.append((t0, time.perf_counter() - t0))


def ab_flood_child(args: argparse.Namespace) -> int:
    """``--flood-child ENDPOINT --ab``: hold plans for ``--flood-agents`` agents, re-assigned every
    ``--flood-every`` seconds (0: once, when the window starts), with the budget the mode read
    from stdin says: ``loaded`` 100,000 (the hard map spends it all: the pool is saturated),
    ``control`` 1 (the same requests, trivial jobs), ``unloaded`` none (one budget-1 assign each
    supersedes what runs, then nothing); ``quit`` ends."""
    session = zenoh.open(make_config(mode="client", connect=[args.flood_child]))
    mode = ["unloaded"]
    codes: Counter[str] = Counter()
    pending: list[Any] = []

    def send(budget: int, seed: int) -> None:
        for i in range(args.flood_agents):
            req = AssignTask("hard", "1", "12", budget=budget, seed=seed)
            pending.append(session.get(f"{PREFIX}/agents/flood-h{i}/task", payload=encode(req), timeout=120))
        while len(pending) > 4 * args.flood_agents:
            c = _reply_code(pending.pop(0))
            if c is not None:
                codes[c] += 1

    def loop() -> None:
        seed, was = 0, "unloaded"
        while mode[0] != "quit":
            m = mode[0]
            seed += 1
            if m in ("loaded", "control"):
                if args.flood_every > 0 or m != was:
                    send(100_000 if m == "loaded" else 1, seed)
            elif was != "unloaded":
                send(1, seed)
            was = m
            time.sleep(args.flood_every or 0.05)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    for line in sys.stdin:
        mode[0] = line.strip()
        if mode[0] == "quit":
            break
    mode[0] = "quit"
    t.join(30)
    send(1, 10**9)  # (supersede what still runs; the replies still pending are not waited for)
    codes["not waited for"] = len(pending)
    close_session(session)
    print(json.dumps(dict(codes)), flush=True)
    return 0


def _probe_figures(path: Path) -> dict[str, float]:
    """From one probe file: the next-action callback's time (p50, p99) and the 1 ms sleeper's
    lateness with its run-queue part (p50, p99), in ms."""
    out: dict[str, float] = {}
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) < 8:
            continue
        where, what = cells[0], cells[1]
        for (w, m), name in (
            (("_on_next", "wall"), "callback"),
            (("_on_next", "lock_wait"), "lock wait"),
            (("_on_next", "runq"), "callback runq"),
            (("probe-1ms-sleep", "late"), "sleeper late"),
            (("probe-1ms-sleep", "runq"), "sleeper runq"),
        ):
            if (where, what) == (w, m):
                out[f"{name} p50"] = float(cells[3])
                out[f"{name} p99"] = float(cells[5])
    return out


def ab_soak(
    args: argparse.Namespace, root: Path = ROOT, kind: str | None = None, label: str = ""
) -> list[Window]:
    """``--ab N``: one service, ``N`` cycles of three windows of ``--window`` seconds each
    (:data:`WINDOW_KINDS`), the measured agents' stream unchanged throughout (:func:`ab_asker`);
    only the flooder's budget changes.  The first ``--settle`` seconds of a window are not
    counted (the previous window's jobs end or are superseded)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = zenoh.open(make_config(mode="router", listen=[ep]))
    work = Path(args.workdir)
    work.mkdir(parents=True, exist_ok=True)
    hard = work / "hard.graph"
    hard_ctp_map(hard)
    probe = None if args.probe is None else f"{args.probe}{label}"
    entry = ["-m", "planner_svc.cli"] if probe is None else [str(ROOT / "benchmarks" / "probe_service.py")]
    cmd = [sys.executable, *entry, "serve", "--mode", "client", "--connect", ep]
    cmd += ["--prefix", PREFIX, "--map", f"hard={hard}", "--no-record"]
    cmd += [] if args.workers is None else ["--workers", str(args.workers)]
    if kind is not None:  # "KIND" or "KIND-nopreempt" (this tree with --max-preempted 0)
        base, _, variant = kind.partition("-")
        cmd += ["--workers-kind", base] + (["--max-preempted", "0"] if variant == "nopreempt" else [])
    cmd += list(args.serve_arg)
    env = dict(os.environ, PYTHONPATH=str(root))
    if probe is not None:
        env["PLANNER_PROBE_OUT"] = probe
        env["PLANNER_PROBE_WINDOWS"] = "1"
    proc = subprocess.Popen(cmd, cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    sessions: list[zenoh.Session] = []
    flood = None
    windows: list[Window] = []
    try:
        sessions = [zenoh.open(make_config(mode="client", connect=[ep])) for _ in range(args.sessions)]
        wait_for_service(sessions[0], prefix=PREFIX, timeout=300)
        fcmd = [sys.executable, str(Path(__file__).resolve()), "--flood-child", ep, "--ab", "1"]
        fcmd += ["--flood-agents", str(args.flood_agents), "--workdir", args.workdir]
        fcmd += ["--flood-every", str(args.flood_every)]
        flood = subprocess.Popen(fcmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        stop = threading.Event()
        asks: list[tuple[float, float]] = []
        fresh: list[tuple[float, float]] = []
        threads = [
            threading.Thread(
                target=ab_asker,
                args=(sessions[i % len(sessions)], f"good-{i:03d}", i + 1, asks, stop, args.pace),
                daemon=True,
            )
            for i in range(args.agents)
        ]
        threads.append(threading.Thread(target=ab_fresh, args=(sessions[0], fresh, stop, 1.0), daemon=True))
        for t in threads:
            t.start()
        end = time.monotonic() + 120
        while len({round(t0, 9) for t0, _ in asks}) < args.agents and time.monotonic() < end:
            time.sleep(0.2)  # (until the agents have their plans and ask)
        assert flood.stdin is not None
        flood.stdin.write("loaded\n")  # warm-up, not counted: the planners load their kernels
        flood.stdin.flush()
        time.sleep(2 * args.settle)
        meter = CpuMeter(proc.pid, flood.pid)
        for cycle in range(args.ab):
            for wk in WINDOW_KINDS:
                flood.stdin.write(wk + "\n")
                flood.stdin.flush()
                time.sleep(args.settle)
                w = Window(wk, cycle, start=time.perf_counter())
                meter.read()
                if probe is not None:
                    os.kill(proc.pid, signal.SIGUSR1)  # (the probe starts this window afresh)
                time.sleep(args.window)
                w.end = time.perf_counter()
                w.cpu = meter.read()
                if probe is not None:
                    os.kill(proc.pid, signal.SIGUSR1)
                    time.sleep(0.3)
                    n = 2 * len(windows) + 1  # (odd files: the windows; even: the settles)
                    w.inside = _probe_figures(Path(f"{probe}.{n}"))
                windows.append(w)
        flood.stdin.write("quit\n")
        flood.stdin.flush()
        stop.set()
        for t in threads:
            t.join(120)
        for w in windows:
            w.nxt = [dt for t0, dt in asks if w.start <= t0 < w.end and dt >= 0]
            w.assign = [dt for t0, dt in fresh if w.start <= t0 < w.end and dt >= 0]
        errors = sum(1 for _, dt in asks if dt < 0)
        try:
            out, _ = flood.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            flood.kill()
            out, _ = flood.communicate(timeout=30)
        print(
            f"ab{label}: measured agents' errors: {errors}; flooder's codes: {out.strip().splitlines()[-1:]}"
        )
        return windows
    finally:
        if flood is not None and flood.poll() is None:
            flood.kill()
        for s in sessions:
            close_session(s)
        proc.terminate()
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)
        close_session(router)


def print_ab(windows: list[Window], title: str) -> dict[str, float]:
    """Every window, then the per-cycle ratios and their medians; returns the medians."""
    print(f"### {title}")
    print()
    cpu_keys = ("service", "planning processes", "flooder", "benchmark", "others")
    inside_keys = ("callback p50", "callback p99", "lock wait p99", "sleeper late p99", "sleeper runq p99")
    head = "| cycle | window | asks | next p50 ms | next p99 ms | assign p50 ms | assign p99 ms |"
    head += "".join(f" CPU {k} % |" for k in cpu_keys)
    has_inside = any(w.inside for w in windows)
    if has_inside:
        head += "".join(f" {k} |" for k in inside_keys)
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for w in windows:
        span = max(w.end - w.start, 1e-9)
        row = f"| {w.cycle} | {w.kind} | {len(w.nxt)} |"
        row += f" {pct(w.nxt, 0.5) * 1e3:.2f} | {pct(w.nxt, 0.99) * 1e3:.2f} |"
        row += f" {pct(w.assign, 0.5) * 1e3:.1f} | {pct(w.assign, 0.99) * 1e3:.1f} |"
        row += "".join(f" {100 * w.cpu.get(k, 0.0) / span:.0f} |" for k in cpu_keys)
        if has_inside:
            row += "".join(f" {w.inside.get(k, float('nan')):.2f} |" for k in inside_keys)
        print(row)
    print()
    ratios: dict[str, list[float]] = {}
    cycles = sorted({w.cycle for w in windows})
    for c in cycles:
        by = {w.kind: w for w in windows if w.cycle == c}
        for a, b in (("loaded", "unloaded"), ("control", "unloaded"), ("loaded", "control")):
            for q in (0.5, 0.99):
                key = f"next p{int(q * 100)} {a}/{b}"
                ratios.setdefault(key, []).append(pct(by[a].nxt, q) / pct(by[b].nxt, q))
            for q in (0.5, 0.99):
                key = f"assign p{int(q * 100)} {a}/{b}"
                ratios.setdefault(key, []).append(pct(by[a].assign, q) / pct(by[b].assign, q))
    print("| ratio | per cycle | median |")
    print("|---|---|---|")
    medians = {}
    for key, xs in ratios.items():
        medians[key] = statistics.median(xs)
        print(f"| {key} | {', '.join(f'{x:.2f}' for x in xs)} | **{medians[key]:.2f}** |")
    print()
    return medians


def ab_main(args: argparse.Namespace) -> int:
    """``--ab N`` (module doc): for each tree and workers kind asked, one A/B soak; then the
    median ratios side by side."""
    runs: list[tuple[str, Path, str | None]] = []
    if args.compare is not None:
        runs.append((f"before: {args.compare}", args.compare.resolve(), None))
    for k in args.kinds.split(","):
        runs.append((f"this tree, --workers-kind {k}", ROOT, k))
    results = []
    for i, (title, root, kind) in enumerate(runs):
        ws = ab_soak(args, root, kind, label=f".{i}")
        results.append((title, print_ab(ws, title), ws))
        sys.stdout.flush()
    print("### side by side: medians of the per-cycle ratios")
    print()
    keys = list(results[0][1])
    print("| ratio | " + " | ".join(t for t, _, _ in results) + " |")
    print("|---|" + "---|" * len(results))
    for key in keys:
        print(f"| {key} | " + " | ".join(f"{m[key]:.2f}" for _, m, _ in results) + " |")
    print()
    print("| median over windows | " + " | ".join(t for t, _, _ in results) + " |")
    print("|---|" + "---|" * len(results))
    for wk in WINDOW_KINDS:
        for q in (0.5, 0.99):
            vals = [
                statistics.median(pct(w.nxt, q) * 1e3 for w in ws if w.kind == wk) for _, _, ws in results
            ]
            print(f"| {wk} next p{int(q * 100)} ms | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    for wk in WINDOW_KINDS:
        for q in (0.5, 0.99):
            vals = [
                statistics.median(pct(w.assign, q) * 1e3 for w in ws if w.kind == wk) for _, _, ws in results
            ]
            print(f"| {wk} fresh assign p{int(q * 100)} ms | " + " | ".join(f"{v:.1f}" for v in vals) + " |")
    # Pooled: every window of a kind as one sample (8 windows of 960 asks: a p99 from 77 asks,
    # not 10), so one unlucky window moves it less; the per-cycle ratios above cancel drift.
    print()
    print("| pooled over windows | " + " | ".join(t for t, _, _ in results) + " |")
    print("|---|" + "---|" * len(results))
    pooled = {
        wk: [[x for w in ws if w.kind == wk for x in w.nxt] for _, _, ws in results] for wk in WINDOW_KINDS
    }
    for wk in WINDOW_KINDS:
        for q in (0.5, 0.99):
            vals = [pct(xs, q) * 1e3 for xs in pooled[wk]]
            print(f"| {wk} next p{int(q * 100)} ms | " + " | ".join(f"{v:.2f}" for v in vals) + " |")
    for a, b in (("loaded", "unloaded"), ("control", "unloaded"), ("loaded", "control")):
        vals = [pct(x, 0.99) / pct(y, 0.99) for x, y in zip(pooled[a], pooled[b], strict=True)]
        print(f"| next p99 {a}/{b} | " + " | ".join(f"**{v:.2f}**" for v in vals) + " |")
    print()
    if args.json:
        Path(args.json).write_text(json.dumps({t: m for t, m, _ in results}, indent=1) + "\n")
    return 0


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=200, help="good agents (default 200)")
    ap.add_argument("--seconds", type=float, default=1800, help="loaded phase (default 1800)")
    ap.add_argument("--unloaded", type=float, default=60, help="unloaded phase (default 60)")
    ap.add_argument(
        "--flood-agents", type=int, default=40, help="the flooder's hard-plan agents (default 40)"
    )
    ap.add_argument("--reports", type=int, default=200, help="the flooder's reports per second (default 200)")
    ap.add_argument("--asks", type=int, default=20, help="cached next-actions per assign (default 20)")
    ap.add_argument(
        "--pace", type=float, default=0.5, help="seconds between a good agent's asks (default 0.5)"
    )
    ap.add_argument("--workers", type=int, help="the service's --workers (default: the service's default)")
    ap.add_argument("--sessions", type=int, default=4, help="client sessions the agents share (default 4)")
    ap.add_argument("--workdir", default="/tmp/planner-soak", help="where the hard map is written")
    ap.add_argument("--serve-arg", action="append", default=[], help="extra serve argument (repeatable)")
    ap.add_argument("--json", help="also write the summary as JSON here")
    ap.add_argument(
        "--compare", metavar="ROOT", type=Path, help="first soak a service from the source tree ROOT (before)"
    )
    ap.add_argument(
        "--probe", metavar="FILE", help="time the service's callbacks (probe_service.py) into FILE"
    )
    ap.add_argument(
        "--ab",
        type=int,
        metavar="N",
        help="alternate unloaded / control / loaded windows N times, the measured stream unchanged",
    )
    ap.add_argument("--window", type=float, default=15.0, help="--ab: seconds per window (default 15)")
    ap.add_argument(
        "--flood-every",
        type=float,
        default=0.5,
        help="--ab: seconds between the flooder's re-assigns of each agent (default 0.5); 0: one"
        " assign per agent when a window starts, held (the pool saturated by queued plans alone)",
    )
    ap.add_argument(
        "--settle", type=float, default=3.0, help="--ab: seconds not counted per window (default 3)"
    )
    ap.add_argument(
        "--kinds",
        default="thread,process",
        help="--ab: this tree's --workers-kind values to run (default both); KIND-nopreempt runs"
        " KIND with --max-preempted 0 (no preemption)",
    )
    ap.add_argument("--flood-child", metavar="ENDPOINT", help=argparse.SUPPRESS)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.flood_child:
        return ab_flood_child(args) if args.ab else flood_child(args)
    if args.ab:
        return ab_main(args)
    before = None
    if args.compare is not None:
        probe = None if args.probe is None else f"{args.probe}.before"
        before = soak(args, args.compare.resolve(), probe)
        print_tables(before, args, f" (before: {args.compare})")
        print()
    r = soak(args, ROOT, args.probe)
    print_tables(r, args, "" if before is None else " (after: this tree)")
    if before is not None:
        print()
        print_comparison(before, r, args.compare)
    if args.json:
        summary = r.summary() if before is None else {"before": before.summary(), "after": r.summary()}
        Path(args.json).write_text(json.dumps(summary, indent=1) + "\n")
    ok = r.answered_after and not r.bad_codes
    if before is not None:
        ok = ok and before.answered_after and not before.bad_codes
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
