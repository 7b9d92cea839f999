"""Service replicas on one zenoh network (loopback, a Python router): catching up, sharing,
failover, and recordings that replay (:mod:`planner_svc.bus.service`, :mod:`planner_svc.bus.replica`)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.bus.replica import EventLog, Inbox, ReportBuffer, elect
from planner_svc.bus.service import PlannerService
from planner_svc.client import PlannerClient
from planner_svc.fleet.engine import Engine
from planner_svc.messages import (
    STATUS_DECODER,
    Inbound,
    PlanFinished,
    ReplicaEntry,
    SwitchReport,
    encode,
)
from planner_svc.trial.harness import TrialOptions, memory_report, run_trial

from .conftest import OFFICE, endpoint, free_port

# --------------------------------------------------------------------------- bookkeeping (no zenoh)


def entry(seq: int) -> ReplicaEntry:
    return ReplicaEntry(seq, 1, "r1", PlanFinished(seq, seq))


def test_the_log_inbox_and_report_buffer() -> None:
    log = EventLog()
    log.append(entry(1))
    with pytest.raises(ValueError):
        log.append(entry(3))
    assert log.last == 1 and log.page(1) == (entry(1),) and log.page(2) == ()
    box = Inbox()
    box.put([entry(3), entry(2), entry(1), entry(5)], applied=1)  # 1 is applied already
    assert box.following(1) == [entry(2), entry(3)] and box.highest() == 5
    with box.cv:  # an entry stays held (visible to peers and to failover) until it is applied
        assert box.peek(1) == entry(2) and box.peek(1) == entry(2)
        assert box.peek(2) == entry(3) and box.peek(3) is None and box.gap(3) == 4
    assert box.following(3) == [] and box.highest() == 5
    buf = ReportBuffer()
    r1, r2 = SwitchReport("lab-door", True), SwitchReport("yard-gate", False)
    buf.received("a", r1)
    buf.logged("b", r2)  # logged before it arrived here
    buf.received("b", r2)
    buf.received("a", r2)
    buf.logged("a", r1)
    assert buf.drain() == [("a", r2)] and len(buf) == 0
    assert elect(["r3", "r1", "r2"], ["r1"]) == "r2" and elect([], []) is None


# --------------------------------------------------------------------------- a cluster on loopback


class Cluster:
    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.ep = endpoint(free_port())
        self.router = zenoh.open(make_config(mode="router", listen=[self.ep]))
        self.sessions: list[zenoh.Session] = []
        self.services: list[PlannerService] = []
        self.agents = self.session()

    def session(self) -> zenoh.Session:
        s = zenoh.open(make_config(mode="client", connect=[self.ep]))
        self.sessions.append(s)
        return s

    def replica(self, rid: str, **kw: Any) -> PlannerService:
        svc = PlannerService(
            self.session(), Engine(), prefix=self.prefix, service_id=rid, replicate=True, **kw
        )
        self.services.append(svc)
        return svc.start()

    def statuses(self) -> dict[str, Any]:
        out = {}
        for r in self.agents.get(
            f"{self.prefix}/status",
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
            timeout=5,
        ):
            assert r.ok is not None
            s = STATUS_DECODER.decode(r.ok.payload.to_bytes())
            out[s.service] = s
        return out

    def close(self) -> None:
        for svc in reversed(self.services):
            svc.close()
        for s in reversed(self.sessions):
            close_session(s)
        close_session(self.router)


@contextmanager
def cluster(prefix: str) -> Iterator[Cluster]:
    c = Cluster(prefix)
    try:
        yield c
    finally:
        c.close()


def until(cond: Callable[[], bool], timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)


def same_state(a: PlannerService, b: PlannerService) -> bool:
    return a.log.last == b.log.last and encode(a.engine.status()) == encode(b.engine.status())


def test_a_late_replica_obtains_knowledge_and_tasks_and_then_shares_discoveries(prefix: str) -> None:
    with cluster(prefix) as c:
        r1 = c.replica("r1")
        assert (r1.role, r1.term) == ("leader", 1)
        r1.load_map("office", OFFICE.spec)
        with PlannerClient(c.agents, "a", prefix=prefix, timeout=10) as a:
            a.assign("office", "lobby", "lab")
            a.next_action("lobby", [("yard-gate", False)])
            r2 = c.replica("r2")  # starts late
            assert (r2.role, r2.leader, r2.term) == ("follower", "r1", 1)
            assert same_state(r1, r2)  # tasks, plans, counters
            k1, k2 = r1.engine.knowledge_snapshot("office"), r2.engine.knowledge_snapshot("office")
            assert encode(k1) == encode(k2) and k2.switches[0].switch == "yard-gate"
            with PlannerClient(c.agents, "b", prefix=prefix, timeout=10) as b:
                b.assign("office", "storage", "hall_w")
                b.next_action("storage", [("storage-door", False)])  # a discovery, at the leader
            until(lambda: not r1.engine.jobs and same_state(r1, r2))  # (a's replan included)
            assert encode(r1.engine.knowledge_snapshot("office")) == encode(
                r2.engine.knowledge_snapshot("office")
            )
            st = c.statuses()
            assert {k: (v.role, v.leader) for k, v in st.items()} == {
                "r1": ("leader", "r1"),
                "r2": ("follower", "r1"),
            }
            assert st["r1"].log_seq == st["r2"].log_seq == r1.log.last
            # followers answer read-only gets with the same knowledge
            replies = list(
                c.agents.get(
                    f"{prefix}/knowledge/office",
                    target=zenoh.QueryTarget.ALL,
                    consolidation=zenoh.ConsolidationMode.NONE,
                    timeout=5,
                )
            )
            assert len(replies) == 2 and len({r.ok.payload.to_bytes() for r in replies if r.ok}) == 1


def test_the_next_leader_resumes_a_pending_job_and_answers_the_waiting_agent(
    prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    with cluster(prefix) as c:
        r1 = c.replica("r1")
        r1.load_map("office", OFFICE.spec)
        r2 = c.replica("r2")
        with (
            PlannerClient(c.agents, "a", prefix=prefix, timeout=10, grace=5.0) as a,
            PlannerClient(c.agents, "scout", prefix=prefix, timeout=10) as scout,
        ):
            a.assign("office", "lobby", "lab")
            assert a.next_action("lobby", [("yard-gate", False)]).path == ("lobby", "hall_w", "storage")
            monkeypatch.setattr(r1, "_queue", lambda job, map_id: None)  # r1 will die before planning
            scout.report("lab-door", False, at="hall_e", map_id="office")  # a's plan must be redone
            until(lambda: r1.engine.jobs != {} and r2.log.last == r1.log.last)
            assert r2.engine.jobs.keys() == r1.engine.jobs.keys()  # the follower knows it is pending
            got: list[Any] = []
            t = threading.Thread(
                target=lambda: got.append(a.next_action("storage", [("storage-door", False)]))
            )
            t.start()
            until(lambda: r2.log.last == r1.log.last and r1.engine.tasks["a"].pending != [])
            close_session(r1.session)  # the leader crashes with a's request waiting for the job
            t.join(20)
            assert not t.is_alive()
            (ans,) = got  # lab door, storage door, yard gate closed: the long way, 80
            assert (
                ans.path == ("storage", "hall_w", "hall_e", "stairs", "workshop", "lab")
                and ans.purpose == "goal"
            )
            assert (r2.role, r2.term, r2.failovers) == ("leader", 2, 1) and r2.engine.jobs == {}
            assert a.next_action("lab").kind == "arrived"


def test_a_report_the_dead_leader_never_applied_is_applied_by_the_next(
    prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    with cluster(prefix) as c:
        r1 = c.replica("r1")
        r1.load_map("office", OFFICE.spec)
        r2 = c.replica("r2")
        submit = r1.submit

        def lossy(event: Any, *args: Any, **kw: Any) -> Any:
            if isinstance(event, Inbound) and isinstance(event.request, SwitchReport):
                return []  # received, but the leader dies before applying it
            return submit(event, *args, **kw)

        monkeypatch.setattr(r1, "submit", lossy)
        with PlannerClient(c.agents, "scout", prefix=prefix, timeout=10) as s:
            s.report("fire-door", False, at="yard", map_id="office")
            until(lambda: len(r2.replication.reports) == 1)
        close_session(r1.session)
        until(lambda: r2.role == "leader")
        until(lambda: r2.engine.knowledge_snapshot("office").version == 1)
        (st,) = r2.engine.knowledge_snapshot("office").switches
        assert (st.switch, st.open, st.source, st.at) == ("fire-door", False, "scout", "yard")


def test_a_request_the_dead_leader_applied_but_never_answered_is_applied_again_harmlessly(
    prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The leader applies and replicates a next-action, and dies before its answer leaves.  The
    agent's get ends with no reply at all, so the client tries again (planner_svc.client._get),
    and the next leader, which has the request from the log, applies it a second time: a re-ask
    at the same vertex, answered with the route the first one was given."""
    with cluster(prefix) as c:
        r1 = c.replica("r1")
        r1.load_map("office", OFFICE.spec)
        r2 = c.replica("r2")
        with PlannerClient(c.agents, "a", prefix=prefix, timeout=10, grace=5.0) as a:
            a.assign("office", "lobby", "lab")
            held: list[Any] = []
            monkeypatch.setattr(r1, "_send", lambda q, key, answer, data=None: held.append(q))
            got: list[Any] = []
            t = threading.Thread(target=lambda: got.append(a.next_action("lobby", [("yard-gate", False)])))
            t.start()
            until(lambda: held != [] and r2.log.last == r1.log.last)
            applied = r1.log.last  # the request is in both logs; its answer never left
            close_session(r1.session)
            t.join(20)
            held.clear()
            assert not t.is_alive()
            (ans,) = got
            assert ans.path == ("lobby", "hall_w", "storage") and (ans.task, ans.purpose) == (1, "explore")
            assert (r2.role, r2.log.last) == ("leader", applied + 1)  # applied again, once
            assert a.next_action("storage", [("storage-door", True)]).path == ("storage", "lab")


def test_kill_the_leader_mid_trial_agents_finish_nothing_is_lost_recordings_replay(tmp_path: Path) -> None:
    """The issue's check: two replicas in their own processes, the leader SIGKILLed mid-trial.
    Every agent finishes, every walk is the one the in-memory reference makes (nothing was
    lost or repeated), and both recordings replay with zero mismatches."""
    opts = TrialOptions(
        agents=12, seed=5, replicas=2, processes=True, record=tmp_path / "rec", kill_leader_at=14
    )
    rep = run_trial(OFFICE, "office", opts, plot=False)
    ref = memory_report(OFFICE, "office", TrialOptions(agents=12, seed=5))
    assert rep.killed == ("r1",) and rep.failovers == 1
    assert all(a.outcome == "arrived" for a in (*rep.shared.agents, *rep.solo.agents))
    for got, want in zip(
        (*rep.shared.agents, *rep.solo.agents), (*ref.shared.agents, *ref.solo.agents), strict=True
    ):
        assert (got.agent, got.route, got.realised, got.updates) == (
            want.agent,
            want.route,
            want.realised,
            want.updates,
        )
    assert (rep.shared.total, rep.solo.total) == (ref.shared.total, ref.solo.total)
    from planner_replay.check import check

    from planner_svc.record import open_recordings

    for d in rep.recordings:
        (rec,) = open_recordings([d])
        result = check(rec)
        assert result.ok, "\n".join(result.lines())
    assert len(list(Path(rep.recordings[0]).iterdir())) == 1


class _SlowInPlace(Engine):
    """A follower on a big map: applying a PlanFinished takes a while (the follower plans in
    place; it computes the outcome just before, off the engine lock), so it lags behind a
    leader that plans on its workers."""

    def apply(self, event: Any, outcome: Any = None) -> Any:
        if isinstance(event, PlanFinished):
            time.sleep(0.5)
        return super().apply(event, outcome)


def test_a_lagging_follower_applies_everything_it_acknowledged_before_it_leads(prefix: str) -> None:
    """It used to wait at most replica_timeout, lead with a shorter log and drop entries whose
    answers the agents already had (found by review: replicas diverged, agents were refused)."""
    ep = endpoint(free_port())
    router = zenoh.open(make_config(mode="router", listen=[ep]))
    sessions: list[zenoh.Session] = []

    def session() -> zenoh.Session:
        s = zenoh.open(make_config(mode="client", connect=[ep]))
        sessions.append(s)
        return s

    r1 = r2 = None
    clients: list[PlannerClient] = []
    try:
        r1 = PlannerService(  # waits for acknowledgements even on a loaded machine (default 2 s:
            # an entry whose acknowledgement came too late is rightly not held by r2, and then
            # r2's log is shorter than r1's for reasons that are not what this test checks)
            session(),
            Engine(),
            prefix=prefix,
            service_id="r1",
            replicate=True,
            replica_timeout=30,
        ).start()
        r1.load_map("office", OFFICE.spec)
        r2 = PlannerService(  # (replica_timeout: how long the old code waited for its backlog)
            session(), _SlowInPlace(), prefix=prefix, service_id="r2", replicate=True, replica_timeout=0.3
        )
        r2.start()
        agents = session()
        starts = ["storage", "hall_w", "stairs", "workshop"]
        clients = [PlannerClient(agents, f"a{i}", prefix=prefix, timeout=20, grace=20) for i in range(4)]
        from planner_svc.fleet.sim import World

        world = World(OFFICE, (1 << OFFICE.n_switches) - 1)  # every door open
        routes = {}
        for i, c in enumerate(clients):
            c.assign("office", starts[i], "lab", seed=i)
            routes[c.agent] = c.next_action(starts[i], world.observe(starts[i])).path
        # The leader goes on after the last answer: the agents' observations made it replan
        # others in the background, and each PlanFinished is appended to its log (and applied to
        # its engine) *before* it is sent to r2 and acknowledged, so its log may hold an entry r2
        # never saw when it dies; r2 rightly never applies that one (nobody was answered with it).
        # So the crash comes once r1 is idle: no job left, and (under its lock) no entry in flight;
        # every entry in its log then had r2's acknowledgement (replica_timeout=30, not refused).
        end = time.monotonic() + 30
        while True:
            with r1._lock:
                if not r1.engine.jobs:
                    before = r1.log.last
                    decided = {a.agent: a.decisions for a in r1.engine.status().agents}
                    state = encode(r1.engine.status())
                    break
            assert time.monotonic() < end, "r1 did not finish its jobs"
            time.sleep(0.01)
        assert r2.replication._held() == before  # r2 acknowledged (holds) every entry,
        assert r2.log.last < before  # but has not applied them all: it is still planning in place
        close_session(r1.session)  # the leader crashes
        end = time.monotonic() + 30
        while r2.role != "leader":
            assert time.monotonic() < end, "r2 did not take over"
            time.sleep(0.01)
        assert r2.log.last == before  # everything it acknowledged, applied; nothing else was sent
        assert {a.agent: a.decisions for a in r2.engine.status().agents} == decided
        assert encode(r2.engine.status()) == state  # tasks, plans, counters: r1's when it died
        for c in clients:  # each agent goes on from where the old leader sent it
            path = routes[c.agent]
            a = c.next_action(path[1], world.observe(path[1])) if len(path) > 1 else None
            assert a is None or a.kind in ("move", "arrived"), a
    finally:
        for c in clients:
            c.close()
        for svc in (r2, r1):
            if svc is not None:
                svc.close()
        for s in reversed(sessions):
            close_session(s)
        close_session(router)


def test_an_entry_acknowledged_while_the_follower_is_being_promoted_is_applied_before_it_leads(
    prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The old leader's last append is in flight when it dies: it reaches the elected follower
    after that one caught up and before it took the lead.  The follower acknowledges it, so it
    must apply it before it leads (the old leader may have answered agents with it); it used to
    lead without it, the entry stayed in its inbox and was served to peers as part of its log
    (found by review).  The entry arrives from the test, in the window, as r1 would send it."""
    with cluster(prefix) as c:
        r1 = c.replica("r1")
        r1.load_map("office", OFFICE.spec)
        r2 = c.replica("r2")
        until(lambda: same_state(r1, r2))
        rep = r2.replication
        real = rep._catch_up
        acks: list[Any] = []

        def catch_up_then_receive() -> None:
            real()
            if acks:
                return
            late = ReplicaEntry(
                r2.log.last + 1, rep.term, "r1", Inbound(1, "ghost", SwitchReport("lab-door", True))
            )
            acks.extend(c.agents.get(rep.rkeys.append("r2"), payload=encode(late), timeout=5))

        follow = rep._follow_job

        def slow_follow(event: Any) -> Any:  # applying it takes a while, as a job planned in place does
            if isinstance(event, Inbound) and event.agent == "ghost":
                time.sleep(0.5)
            return follow(event)

        monkeypatch.setattr(rep, "_catch_up", catch_up_then_receive)
        monkeypatch.setattr(rep, "_follow_job", slow_follow)
        seq = r1.log.last + 1
        close_session(r1.session)  # the leader dies; its last entry arrives during the election
        until(lambda: r2.role == "leader", timeout=30)
        assert len(acks) == 1 and acks[0].ok is not None  # acknowledged (held) ...
        assert r2.log.last == seq and r2.log.page(seq)[0].event.agent == "ghost"  # ... and applied
        assert rep._held() == r2.log.last  # nothing from the old term is held beyond its own log


@pytest.mark.parametrize("held", ["_catch_up", "drain"])
def test_a_replica_closed_while_it_is_being_elected_does_not_serve_agents(
    prefix: str, monkeypatch: pytest.MonkeyPatch, held: str
) -> None:
    """The leader dies; the follower is elected, and close() begins while the election is held
    before it takes the lead (``_catch_up``) or while it is taking it (``drain``, under its
    locks).  Either way, once both are done, nobody may answer agents: the session it was
    given stays open (an embedding program may start another service on it), and agents would
    be answered "stopping" by a service that was closed."""
    with cluster(prefix) as c:
        r1 = c.replica("r1")
        r1.load_map("office", OFFICE.spec)
        r2 = c.replica("r2")
        entered, go = threading.Event(), threading.Event()
        owner: Any = r2.replication if held == "_catch_up" else r2.replication.reports
        real = getattr(owner, held)

        def hold(*args: Any) -> Any:
            entered.set()
            go.wait(10)
            return real(*args)

        monkeypatch.setattr(owner, held, hold)
        close_session(r1.session)  # the leader dies: r2 is elected, and waits in `held`
        assert entered.wait(10)
        closing = threading.Thread(target=r2.close)
        closing.start()
        until(lambda: r2.state != "serving")
        go.set()
        closing.join(20)
        elections = [t for t in threading.enumerate() if t.name == "planner-elect"]
        for t in elections:
            t.join(20)
        assert not closing.is_alive() and not any(t.is_alive() for t in elections)
        assert r2.state == "stopped" and r2._agent_entities == []
        if held == "_catch_up":
            assert r2.role != "leader"  # closed before it led
        replies = list(c.agents.get(f"{prefix}/agents/a/next", payload=b'{"at":"lobby"}', timeout=2))
        assert replies == []  # nobody serves agents any more
