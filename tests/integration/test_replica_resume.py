"""A replica cluster whose members all stopped resumes from its recordings (issue 17 item 5):
``planner-svc serve --replicate --record DIR --resume``, two replica processes, stopped and
started again together; the fleet's knowledge, the agent's task and the log position are back,
the agent goes on, and a replica that joins afterwards gets the whole log from the resumed
leader."""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.client import PlannerClient, knowledge
from planner_svc.fleet.sim import World
from planner_svc.messages import STATUS_DECODER, ServiceStatus, encode
from planner_svc.model.spec import MAP_ENCODER

from .conftest import OFFICE, endpoint, free_port, serve_process

WAIT = 180.0  # seconds (each replica process loads the compiled kernels first: slow under load)


def _statuses(s: zenoh.Session, prefix: str) -> dict[str, ServiceStatus]:
    out = {}
    for r in s.get(
        f"{prefix}/status",
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=5,
    ):
        if r.ok is not None:
            st = STATUS_DECODER.decode(r.ok.payload.to_bytes())
            out[st.service] = st
    return out


def _until(cond: Callable[[], bool], timeout: float = WAIT) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.1)


def _roles(s: zenoh.Session, prefix: str) -> dict[str, tuple[str | None, int]]:
    return {k: (v.role, v.log_seq) for k, v in _statuses(s, prefix).items()}


def test_a_stopped_replica_cluster_resumes_from_its_recordings(prefix: str, tmp_path: Path) -> None:
    mapfile = tmp_path / "office.json"
    mapfile.write_bytes(MAP_ENCODER.encode(OFFICE.spec))
    port = free_port()
    base = ("--no-examples", "--map", f"office={mapfile}", "--replicate", "--resume")

    def replica(rid: str) -> subprocess.Popen[str]:
        return serve_process(port, prefix, *base, "--service-id", rid, "--record", str(tmp_path / rid))

    router = zenoh.open(make_config(mode="router", listen=[endpoint(port)]))
    agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
    procs: list[subprocess.Popen[str]] = []
    world = World(OFFICE, (1 << OFFICE.n_switches) - 1)  # every door open
    try:
        procs.append(replica("r1"))  # first start: nothing to resume, a new run
        _until(lambda: _roles(agents, prefix).get("r1", (None, 0))[0] == "leader")
        procs.append(replica("r2"))
        _until(lambda: _roles(agents, prefix).get("r2", (None, 0))[0] == "follower")
        with PlannerClient(agents, "a", prefix=prefix, timeout=WAIT, liveliness=False) as a:
            assigned = a.assign("office", "lobby", "lab")
            act = a.next_action("lobby", world.observe("lobby"))
            assert act.kind == "move" and len(act.path) > 1
        _until(lambda: len({seq for _, seq in _roles(agents, prefix).values()}) == 1)
        before = _roles(agents, prefix)
        seq = before["r1"][1]
        known = encode(knowledge(agents, "office", prefix=prefix))
        assert seq > 0 and before == {"r1": ("leader", seq), "r2": ("follower", seq)}
        for p in procs:  # the whole cluster stops
            p.terminate()
        for p in procs:
            assert p.wait(60) == 0
        _until(lambda: _roles(agents, prefix) == {}, 30)

        procs = [replica("r1"), replica("r2")]  # both again, at once, from their recordings
        _until(lambda: sorted(r for r, _ in _roles(agents, prefix).values()) == ["follower", "leader"])
        after = _roles(agents, prefix)
        assert all(s >= seq for _, s in after.values()), (before, after)
        assert encode(knowledge(agents, "office", prefix=prefix)) == known
        with PlannerClient(agents, "a", prefix=prefix, timeout=WAIT, liveliness=False) as a:
            a.task_id = assigned.task  # the agent goes on with its task, from where it was sent
            nxt = a.next_action(act.path[1], world.observe(act.path[1]))
            assert nxt.kind in ("move", "arrived") and nxt.task == assigned.task
        procs.append(replica("r3"))  # a late replica gets every entry from the resumed leader
        _until(lambda: "r3" in _roles(agents, prefix))
        _until(lambda: len({s for _, s in _roles(agents, prefix).values()}) == 1)
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            if p.poll() is None:
                try:
                    p.wait(60)
                except subprocess.TimeoutExpired:
                    p.kill()
        close_session(agents)
        close_session(router)
    assert all(p.returncode == 0 for p in procs)


def test_a_resumed_replica_refuses_to_follow_a_leader_with_a_shorter_log(prefix: str) -> None:
    """Following it would diverge (its entries 1..n are not the leader's): a typed refusal."""
    from planner_svc.bus.service import PlannerService
    from planner_svc.errors import Unavailable
    from planner_svc.fleet.engine import Engine
    from planner_svc.messages import MapLoaded

    ep = endpoint(free_port())
    router = zenoh.open(make_config(mode="router", listen=[ep]))
    sessions = [zenoh.open(make_config(mode="client", connect=[ep])) for _ in range(2)]
    r1 = PlannerService(sessions[0], Engine(), prefix=prefix, service_id="r1", replicate=True)
    r2 = PlannerService(sessions[1], Engine(), prefix=prefix, service_id="r2", replicate=True, join_timeout=5)
    try:
        r1.start()
        r1.load_map("office", OFFICE.spec)  # the leader holds 1 entry
        r2.replication.restore([MapLoaded(i, f"m{i}", OFFICE.spec) for i in range(3)])  # r2 holds 3
        with pytest.raises(Unavailable, match="holds 3 log entries, the leader r1 only 1"):
            r2.start()
        assert r2.role == "joining" and r1.log.last == 1
    finally:
        r2.close()
        r1.close()
        for s in sessions:
            close_session(s)
        close_session(router)
