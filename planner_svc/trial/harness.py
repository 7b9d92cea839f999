"""Field trials on a live service: a router, service replicas, simulated agents as zenoh clients.

:func:`run_trial` sets up, on loopback only (multicast scouting off):

- a zenoh router (a Python session in router mode) on a free ``127.0.0.1`` port;
- ``replicas`` service replicas as zenoh clients of the router, in this process or each in
  its own process (``processes``, :mod:`planner_svc.cli.replica`); with one replica the
  service runs unreplicated.  The first replica leads and loads the map twice (``trial`` for
  the run with sharing, ``trial-solo`` for the run without); the others follow it.  Each
  replica records every event and output to MCAP under ``record/REPLICA/``
  (:mod:`planner_svc.record`; ``planner-replay check`` replays each on its own);
- the agents: a client session with one :class:`~planner_svc.client.PlannerClient` per agent.

Then it runs the same tasks in the same hidden world twice (:mod:`.fleetsim`): with sharing,
then without.  ``kill_leader_at`` kills the replica that leads at that turn of the run with
sharing (SIGKILL for a process; for an in-process replica its session is closed under it, as
a crash would), and the trial goes on with the next leader.  The report (:mod:`.report`)
says what each agent announced, paid, walked and replanned.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from planner_svc.bus.client import knowledge
from planner_svc.bus.config import close_session, free_port, make_config, open_session
from planner_svc.bus.service import PlannerService
from planner_svc.errors import InvalidRequest, Unavailable
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.model.spec import MAP_ENCODER, MapSpec
from planner_svc.model.ugraph import UGraph
from planner_svc.trial import report as rp
from planner_svc.trial.fleetsim import Task3, draw, simulate
from planner_svc.trial.zport import ZenohPort

MAPS = ("trial", "trial-solo")


@dataclass
class TrialOptions:
    """How :func:`run_trial` runs (module doc)."""

    agents: int = 20
    seed: int = 1
    replicas: int = 1
    processes: bool = False
    record: Path | None = None
    kill_leader_at: int | None = None
    workers: int = 2
    policy: str = EngineConfig().conflict_policy  # (witness: serve's default)
    prefix: str | None = None
    timeout: float = 10.0

    def check(self) -> TrialOptions:
        if self.agents < 1 or self.replicas < 1 or self.workers < 1:
            raise InvalidRequest("a trial needs at least 1 agent, 1 replica and 1 worker")
        if self.kill_leader_at is not None and self.replicas < 2:
            raise InvalidRequest("killing the leader needs at least 2 replicas")
        return self


class _InProcess:
    def __init__(self, svc: PlannerService, session: zenoh.Session, recorder: Any) -> None:
        self.svc, self.session, self.recorder = svc, session, recorder


class ReplicaSet:
    """The service replicas of a trial (module doc).  :meth:`close` stops them all."""

    def __init__(
        self, endpoint: str, prefix: str, opts: TrialOptions, config: EngineConfig, maps: dict[str, MapSpec]
    ) -> None:
        self.endpoint, self.prefix, self.opts, self.config, self.maps = endpoint, prefix, opts, config, maps
        self.ids = [f"r{i + 1}" for i in range(opts.replicas)]
        self.inproc: dict[str, _InProcess] = {}
        self.procs: dict[str, subprocess.Popen[str]] = {}
        self.killed: list[str] = []
        self._tmp = tempfile.TemporaryDirectory(prefix="planner-trial-")

    def record_dir(self, rid: str) -> Path | None:
        return None if self.opts.record is None else self.opts.record / rid

    def start(self) -> None:
        for rid in self.ids:  # one at a time: the first leads, the others join it
            if self.opts.processes:
                self._spawn(rid)
            else:
                self._inprocess(rid)

    def _inprocess(self, rid: str) -> None:
        recorder = None
        d = self.record_dir(rid)
        if d is not None:
            from planner_svc.record.writer import Recorder

            recorder = Recorder(d, self.config, seeds={"trial": self.opts.seed}, service_id=rid)
        session = open_session(make_config(mode="client", connect=[self.endpoint]))
        svc = PlannerService(
            session,
            Engine(self.config),
            prefix=self.prefix,
            workers=self.opts.workers,
            service_id=rid,
            recorder=recorder,
            replicate=self.opts.replicas > 1,
        )
        self.inproc[rid] = _InProcess(svc, session, recorder)
        svc.start()
        for map_id, spec in self.maps.items():
            svc.load_map(map_id, spec)

    def _spawn(self, rid: str) -> None:
        cmd = [
            sys.executable,
            "-m",
            "planner_svc.cli.replica",
            "--connect",
            self.endpoint,
            "--prefix",
            self.prefix,
            "--id",
            rid,
            "--workers",
            str(self.opts.workers),
            "--policy",
            self.opts.policy,
            "--seed",
            str(self.opts.seed),
        ]
        for map_id, spec in self.maps.items():
            path = Path(self._tmp.name) / f"{map_id}.json"
            path.write_bytes(MAP_ENCODER.encode(spec))
            cmd += ["--map", f"{map_id}={path}"]
        d = self.record_dir(rid)
        if d is not None:
            cmd += ["--record", str(d)]
        proc = subprocess.Popen(  # fork+exec: no Python runs in the child before exec
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        self.procs[rid] = proc
        assert proc.stdout is not None
        end = time.monotonic() + 60
        lines = []
        while time.monotonic() < end:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line.rstrip())
            if line.startswith("ready"):
                return
        raise Unavailable(f"replica {rid} did not start: {' | '.join(lines[-5:])}")

    def kill(self, rid: str) -> None:
        """Kill replica ``rid`` as a crash would (module doc)."""
        self.killed.append(rid)
        if rid in self.procs:
            self.procs[rid].send_signal(signal.SIGKILL)
            self.procs[rid].wait(timeout=10)
        else:
            close_session(self.inproc[rid].session)

    def recordings(self) -> list[str]:
        return [str(self.record_dir(r)) for r in self.ids if self.record_dir(r) is not None]

    def close(self) -> None:
        for rid in reversed(self.ids):  # followers first: the leader is not replaced at the end
            r = self.inproc.get(rid)
            if r is not None:
                with contextlib.suppress(Exception):
                    r.svc.close()
                close_session(r.session)
                if r.recorder is not None:
                    r.recorder.close()
            p = self.procs.get(rid)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            if p is not None and p.stdout is not None:
                p.stdout.close()
        self._tmp.cleanup()


def run_trial(
    graph: UGraph,
    name: str,
    opts: TrialOptions,
    *,
    out: Path | None = None,
    plot: bool = True,
    progress: Callable[[str, int], None] | None = None,
) -> rp.TrialReport:
    """Run a field trial of ``graph`` (module doc); ``out`` gets ``trial.png`` (if ``plot``).

    ``progress(run, turn)``, if given, is called before every agent turn of each run
    (``"shared"``, then ``"solo"``)."""
    opts.check()
    world, tasks = draw(graph, opts.seed, opts.agents)
    prefix = opts.prefix or f"trial{os.getpid()}x{opts.seed}/planner"
    port_no = free_port()
    endpoint = f"tcp/127.0.0.1:{port_no}"
    config = EngineConfig(conflict_policy=opts.policy)
    router = open_session(make_config(mode="router", listen=[endpoint]))
    replicas = ReplicaSet(endpoint, prefix, opts, config, dict.fromkeys(MAPS, graph.spec))
    agents_session = None
    zport = None
    try:
        replicas.start()
        agents_session = open_session(make_config(mode="client", connect=[endpoint]))
        zport = ZenohPort(agents_session, prefix, [a for a, _, _ in tasks], timeout=opts.timeout)
        _wait_leader(zport)

        def on_turn(turn: int) -> None:
            if progress is not None:
                progress("shared", turn)
            if opts.kill_leader_at is not None and turn == opts.kill_leader_at:
                zport.settle()
                leader = zport.leader()
                if leader is not None:
                    replicas.kill(leader)

        t0 = time.perf_counter()
        shared = simulate(zport, MAPS[0], world, tasks, share=True, on_turn=on_turn)
        t1 = time.perf_counter()
        solo_turn = None if progress is None else (lambda turn: progress("solo", turn))
        solo = simulate(zport, MAPS[1], world, tasks, share=False, on_turn=solo_turn)
        t2 = time.perf_counter()
        zport.settle()
        k_shared = knowledge(agents_session, MAPS[0], prefix=prefix).switches
        k_solo = knowledge(agents_session, MAPS[1], prefix=prefix).switches
        retries = zport.retries
        final = zport.leader_status()
        term = 1 if final is None else final.term
    finally:
        if zport is not None:
            zport.close()
        replicas.close()
        if agents_session is not None:
            close_session(agents_session)
        close_session(router)
    rep = _report(graph, name, opts, world, tasks, shared, solo, (k_shared, k_solo), (t1 - t0, t2 - t1))
    rep = _with(
        rep,
        transport="zenoh" + (f", {opts.replicas} replicas" if opts.replicas > 1 else ""),
        replicas=tuple(replicas.ids) if opts.replicas > 1 else (),
        failovers=max(term - 1, 0) if opts.replicas > 1 else 0,
        killed=tuple(replicas.killed),
        retries=retries,
        recordings=tuple(replicas.recordings()),
    )
    if plot and out is not None:
        from planner_svc.trial.plot import plot_trial

        rep = _with(rep, plot=str(plot_trial(graph, rep, out / "trial.png")))
    return rep


def memory_report(graph: UGraph, name: str, opts: TrialOptions) -> rp.TrialReport:
    """The same trial with the engine in memory (no zenoh): the reference, and fast."""
    from planner_svc.trial.fleetsim import memory_trial

    world, tasks = draw(graph, opts.seed, opts.agents)
    t0 = time.perf_counter()
    shared, solo, port = memory_trial(graph.spec, world, tasks, EngineConfig(conflict_policy=opts.policy))
    dt = time.perf_counter() - t0
    eng = port.driver.engine
    ks = (eng.knowledge_snapshot(MAPS[0]).switches, eng.knowledge_snapshot(MAPS[1]).switches)
    return _report(graph, name, opts, world, tasks, shared, solo, ks, (dt, 0.0))


def _report(
    graph: UGraph,
    name: str,
    opts: TrialOptions,
    world: Any,
    tasks: list[Task3],
    shared: Any,
    solo: Any,
    ks: tuple[Any, Any],
    secs: tuple[float, float],
) -> rp.TrialReport:
    opened, closed = rp.world_summary(world)
    h, bad = rp.hindsight(world, shared)
    a = rp.run_result(shared, True, MAPS[0], ks[0], secs[0])
    b = rp.run_result(solo, False, MAPS[1], ks[1], secs[1])
    return rp.TrialReport(
        format=rp.FORMAT,
        map=name,
        map_digest=graph.digest,
        seed=opts.seed,
        agents=len(tasks),
        transport="memory",
        world_open=opened,
        world_closed=closed,
        shared=a,
        solo=b,
        saving=b.total - a.total,
        announced_total=sum(r.announced or 0.0 for r in shared),
        hindsight_total=h,
        unreachable_in_world=bad,
        policy=opts.policy,
    )


def _with(rep: rp.TrialReport, **changes: Any) -> rp.TrialReport:
    import msgspec

    return msgspec.structs.replace(rep, **changes)


def _wait_leader(zport: ZenohPort, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while zport.leader() is None:
        if time.monotonic() > end:
            raise Unavailable("no service replica answers")
        time.sleep(0.05)
