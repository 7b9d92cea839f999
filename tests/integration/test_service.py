"""The service on real zenoh sessions (loopback): tasks, errors, sharing, concurrency, shutdown."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any

import msgspec
import pytest
import zenoh

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.bus.keys import Keys
from planner_svc.bus.service import PlannerService
from planner_svc.client import PlannerClient, knowledge, map_document, status, wait_for_service
from planner_svc.errors import PlannerError, PositionInconsistent, ServiceError, Unavailable, UnknownVertex
from planner_svc.fleet.driver import SyncDriver
from planner_svc.fleet.sim import World, walk, worlds
from planner_svc.messages import Action, AssignTask, ErrorReply, NextAction, Notice, PlanUpdate, SwitchObs
from planner_svc.model import load_map
from planner_svc.planning import registry
from planner_svc.planning.base import CancelFlag, Task
from tests.paths import EXAMPLES

from .conftest import OFFICE, running_service

FIG2 = load_map(EXAMPLES / "figure2.json")


def ask_with(c: PlannerClient) -> Any:
    return lambda at, o: c.next_action(at, o)


def test_an_agent_completes_a_task_and_pays_what_the_world_charges(prefix: str) -> None:
    w = World(OFFICE, 1 << OFFICE.switch_index("lab-door"))  # only the lab door is open
    with running_service(prefix) as r, PlannerClient(r.agents, "r1", prefix=prefix, timeout=10) as c:
        a = c.assign("office", "lobby", "lab")
        assert a.summary.expected_cost == pytest.approx(44.95) and a.task == c.task_id
        res = walk(ask_with(c), w, "lobby")
    # the same world through the in-memory engine: same walk, same cost
    d = SyncDriver()
    d.load("office", OFFICE.spec)
    d.request("r1", AssignTask("office", "lobby", "lab"))
    ref = walk(lambda at, o: d.request("r1", NextAction(at, o)), w, "lobby")  # type: ignore[arg-type, return-value]
    assert res.outcome == "arrived" and res.visited == ref.visited
    assert res.visited == ["lobby", "hall_w", "storage", "hall_w", "hall_e", "lab"]
    assert res.cost == ref.cost == 10 + 20 + 20 + 20 + 20  # the world's charges, summed by hand


def test_mean_realised_cost_over_every_world_is_the_announced_cost(prefix: str) -> None:
    """One map copy per world (knowledge is shared per map), one agent per world."""
    cases = list(worlds(OFFICE))
    maps = {f"office{i}": OFFICE.spec for i in range(len(cases))}
    total = 0.0
    with running_service(prefix, maps) as r:
        for i, (p, w) in enumerate(cases):
            with PlannerClient(r.agents, f"a{i}", prefix=prefix, timeout=10) as c:
                a = c.assign(f"office{i}", "lobby", "lab")
                assert a.summary.expected_cost == pytest.approx(44.95)
                total += p * walk(ask_with(c), w, "lobby").cost
    assert total == pytest.approx(44.95, rel=1e-12)


def test_errors_are_typed_replies_and_the_service_keeps_serving(prefix: str) -> None:
    with running_service(prefix) as r:
        s = r.agents
        key = f"{prefix}/agents/r1/next"

        def raw(k: str, payload: bytes) -> ErrorReply:
            (reply,) = list(s.get(k, payload=payload, timeout=5))
            assert reply.err is not None, reply.ok
            return msgspec.json.decode(reply.err.payload.to_bytes(), type=ErrorReply)

        assert raw(key, b"{not json").code == "malformed"
        assert raw(key, b'{"type":"next","at":"lobby","extra":1}').code == "malformed"
        assert raw(f"{prefix}/agents/r1/task", b'{"type":"next","at":"x"}').code == "malformed"
        assert raw(key, b'{"at":"lobby"}').code == "unknown_agent"
        assert raw(f"{prefix}/agents/*/next", b'{"at":"lobby"}').code == "invalid_request"
        assert raw(f"{prefix}/maps/moon", b"").code == "unknown_map"
        with PlannerClient(s, "r1", prefix=prefix, timeout=10) as c:
            with pytest.raises(ServiceError) as info:
                c.assign("office", "lobby", "moon")
            assert info.value.code == "unknown_vertex"
            assert isinstance(info.value, UnknownVertex)  # the declared class, across the bus
            c.assign("office", "lobby", "lab")
            with pytest.raises(ServiceError) as info:
                c.next_action("lab", [("lab-door", True)])
            assert info.value.code == "position_inconsistent"
            assert isinstance(info.value, PositionInconsistent)
            a = c.next_action("lobby", [("yard-gate", True)])
            assert a.kind == "move" and a.path == ("lobby", "yard")
        st = status(s, prefix=prefix)
        assert st.state == "serving" and st.malformed == 3 and st.fleet.agents[0].agent == "r1"
        assert st.fleet.agents_total == 1 and st.fleet.by_state == {"active": 1}
        assert status(s, prefix=prefix, offset=1, limit=5).fleet.agents == ()  # (a page past the end)
        assert raw(f"{prefix}/status?limit=100000", b"").code == "limit_exceeded"  # max_status_agents
        assert raw(f"{prefix}/status?limit=x", b"").code == "invalid_request"
        assert knowledge(s, "office", prefix=prefix).switches[0].switch == "yard-gate"
        assert map_document(s, "office", prefix=prefix).digest == OFFICE.digest
        r.service.close()
        with pytest.raises(Unavailable):  # nobody serves this prefix any more
            status(s, prefix=prefix, timeout=1.0)
        t = time.monotonic()
        with pytest.raises(Unavailable):  # waiting for one gives up after its timeout
            wait_for_service(s, prefix=prefix, timeout=0.3, poll=0.05)
        assert time.monotonic() - t < 5


def test_a_discovery_reaches_another_agent_as_a_plan_update(prefix: str) -> None:
    with running_service(prefix) as r:
        got: list[object] = []
        arrived = threading.Event()

        def on_update(u: object) -> None:
            got.append(u)
            arrived.set()

        with (
            PlannerClient(r.agents, "b", prefix=prefix, timeout=10, on_update=on_update) as b,  # type: ignore[arg-type]
            PlannerClient(r.agents, "a", prefix=prefix, timeout=10) as a,
        ):
            b.assign("office", "lobby", "lab")
            b1 = b.next_action("lobby", [("yard-gate", False)])
            assert b1.path == ("lobby", "hall_w", "storage")
            a.assign("office", "storage", "lab")
            a.next_action("storage", [("storage-door", False)])
            assert arrived.wait(5.0)
            (u,) = got
            assert isinstance(u, PlanUpdate) and u.supersedes == b1.decision
            assert u.action.path == ("lobby", "hall_w", "hall_e")
            assert b.updates() == [u]
            assert b.next_action("hall_w").path == ("hall_w", "hall_e")
            a.report("lab-door", True, at="moon")  # a bad report comes back as a notice
            n = a.wait_update(5.0)
            assert isinstance(n, Notice) and n.code == "unknown_vertex"


class _Slow:
    """A planner that computes for ``SECONDS`` in pure Python (holding the GIL), then plans."""

    SECONDS = 1.5

    def __init__(self, seed: int = 0) -> None:
        self.name = "slow"

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> Any:
        end = time.perf_counter() + self.SECONDS
        x = 0
        while time.perf_counter() < end:
            x += 1
        return registry.get_planner("exact").plan(task, budget)


def test_a_slow_plan_does_not_delay_other_agents(prefix: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.PLANNERS, "slow", _Slow)
    with (
        running_service(prefix) as r,
        PlannerClient(r.agents, "fast", prefix=prefix, timeout=10) as fast,
        PlannerClient(r.agents, "slow", prefix=prefix, timeout=10) as slow,
    ):
        fast.assign("office", "lobby", "lab")
        fast.next_action("lobby", [("yard-gate", True)])
        done: list[float] = []
        t = threading.Thread(
            target=lambda: (slow.assign("office", "lobby", "lab", planner="slow"), done.append(1))
        )
        t0 = time.perf_counter()
        t.start()
        time.sleep(0.2)  # the slow plan is running now
        lat = []
        while not done and time.perf_counter() - t0 < 1.2:
            q = time.perf_counter()
            a = fast.next_action("lobby")
            lat.append(time.perf_counter() - q)
            assert a.path == ("lobby", "yard")
        t.join(10)
        assert done, "the slow assignment was answered"
    assert len(lat) >= 20 and max(lat) < 0.25, f"{len(lat)} answers, slowest {max(lat):.3f} s"
    print(f"{len(lat)} answers during the slow plan, slowest {max(lat) * 1e3:.1f} ms")


def test_shutdown_answers_everything_and_joins_workers(prefix: str, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(registry.PLANNERS, "slow", _Slow)
    monkeypatch.setattr(_Slow, "SECONDS", 0.8)
    results: dict[str, Any] = {}
    with running_service(prefix, workers=1) as r:
        clients = [PlannerClient(r.agents, f"s{i}", prefix=prefix, timeout=10) for i in range(2)]

        def assign(c: PlannerClient) -> None:
            try:
                results[c.agent] = c.assign("office", "lobby", "lab", planner="slow")
            except PlannerError as exc:
                results[c.agent] = exc

        threads = [threading.Thread(target=assign, args=(c,)) for c in clients]
        for t in threads:
            t.start()
            time.sleep(0.2)  # s0's plan runs, s1's waits for the only worker
        t0 = time.perf_counter()
        r.service.close()
        closing = time.perf_counter() - t0
        for t in threads:
            t.join(5)
        for c in clients:
            c.close()
    assert closing < 3.0
    assert results["s0"].summary.expected_cost == pytest.approx(44.95)  # its running plan finished
    assert isinstance(results["s1"], ServiceError) and results["s1"].code == "unavailable"
    assert not [t for t in threading.enumerate() if t.name.startswith("planner-job")]


def test_liveliness_of_service_and_agents(prefix: str) -> None:
    with running_service(prefix) as r:
        tokens = [
            str(x.ok.key_expr) for x in r.agents.liveliness().get(f"{prefix}/live/service/*", timeout=2)
        ]
        assert tokens == [f"{prefix}/live/service/{r.service.service_id}"]
        c = PlannerClient(r.agents, "r7", prefix=prefix)
        end = time.monotonic() + 5
        while "r7" not in status(r.agents, prefix=prefix).live_agents and time.monotonic() < end:
            time.sleep(0.02)
        assert status(r.agents, prefix=prefix).live_agents == ("r7",)
        c.close()
        while status(r.agents, prefix=prefix).live_agents and time.monotonic() < end:
            time.sleep(0.02)
        assert status(r.agents, prefix=prefix).live_agents == ()


def test_figure2_over_the_bus(prefix: str) -> None:
    """The paper's Figure 2: min(d1, d2 + p(d4 + d3) + (1 - p)(d2 + d1)) = 7.4."""
    with running_service(prefix, {"fig2": FIG2.spec}) as r, PlannerClient(r.agents, "r", prefix=prefix) as c:
        a = c.assign("fig2", "A", "B")
        assert a.summary.expected_cost == pytest.approx(2 + 0.8 * 4 + 0.2 * 11)
        first = c.next_action("A")
        assert first.path == ("A", "C") and isinstance(first, Action)
        closed = c.next_action("C", [SwitchObs("C-D", False)])
        assert closed.path == ("C", "A", "B") and closed.expected_cost == 11


def test_only_requests_nobody_received_are_retried() -> None:
    from planner_svc.bus.client import _get

    class Ok:
        class payload:
            @staticmethod
            def to_bytes() -> bytes:
                return b"answer"

    class Reply:
        ok = Ok()
        err = None

    calls: list[int] = []

    def getter(payload: bytes | None) -> list[Reply]:
        calls.append(1)
        return [] if len(calls) < 3 else [Reply()]

    assert _get(getter, b"x", "next", 1.0, grace=1.0) == b"answer" and len(calls) == 3
    t = time.perf_counter()
    with pytest.raises(Unavailable):
        _get(lambda p: [], b"x", "next", 1.0, grace=0.1)
    assert 0.1 <= time.perf_counter() - t < 1.0


def test_the_client_takes_the_first_good_reply_without_waiting_for_the_rest() -> None:
    from planner_svc.bus.client import _get

    def reply(data: bytes | None, error: bytes | None = None) -> object:
        def payload(b: bytes) -> object:
            return type("P", (), {"payload": type("B", (), {"to_bytes": staticmethod(lambda: b)})})

        return type(
            "R",
            (),
            {"ok": None if data is None else payload(data), "err": None if error is None else payload(error)},
        )

    taken: list[int] = []

    def replies(p: bytes | None) -> Iterator[object]:
        for i, r in enumerate(
            [reply(None, b'{"code":"unavailable","message":"not the leader"}'), reply(b"good")]
        ):
            taken.append(i)
            yield r
        raise AssertionError("waited for the end of the query")

    assert _get(replies, b"x", "next", 1.0) == b"good" and taken == [0, 1]
    with pytest.raises(ServiceError) as err:  # only error replies: the first one is raised
        _get(lambda p: [reply(None, b'{"code":"unavailable","message":"not the leader"}')], b"x", "next", 1.0)
    assert err.value.code == "unavailable"


def test_a_request_caught_by_close_is_answered_unavailable(prefix: str) -> None:
    """A request whose callback is past the service's state check when close() runs used to be
    held after close() had answered the others: the agent waited its whole timeout."""
    import zenoh

    from planner_svc.bus.config import close_session, make_config
    from planner_svc.bus.service import PlannerService

    from .conftest import endpoint, free_port, wait_for_service

    slow = threading.Event()

    def clock() -> int:  # widens the window between the state check and the engine lock
        if slow.is_set() and threading.current_thread() is not threading.main_thread():
            time.sleep(0.5)
        return time.time_ns()

    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[endpoint(port)]))
    ag = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
    try:
        svc = PlannerService(ss, prefix=prefix, clock=clock)
        svc.load_map("office", OFFICE.spec)
        svc.start()
        wait_for_service(ag, prefix)
        got: dict[str, Any] = {}
        with PlannerClient(ag, "a", prefix=prefix, timeout=5) as c:

            def ask() -> None:
                t0 = time.monotonic()
                try:
                    got["answer"] = c.assign("office", "lobby", "lab")
                except PlannerError as exc:
                    got["answer"] = exc
                got["seconds"] = time.monotonic() - t0

            slow.set()
            t = threading.Thread(target=ask)
            t.start()
            time.sleep(0.2)
            svc.close()
            t.join(10)
        # (under heavy load the request may arrive after close(): no service, also unavailable)
        assert isinstance(got["answer"], PlannerError) and got["answer"].code == "unavailable"
        assert got["seconds"] < 4.5 and not svc._queries  # the bug: held until the 5 s timeout
    finally:
        close_session(ag)
        close_session(ss)


def test_a_service_that_answers_its_status_serves_agents_already(
    prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The status and the liveliness token say "here I am" only once the agents' keys are
    declared: a request sent as soon as the status answers gets a reply (here: a typed refusal
    of its payload), not silence.  The agents' declaration is slowed to make the window wide."""
    declare = PlannerService._declare_agents

    def slow(self: PlannerService) -> None:
        time.sleep(1.5)
        declare(self)

    monkeypatch.setattr(PlannerService, "_declare_agents", slow)
    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"]))
    agents = zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
    svc = PlannerService(ss, prefix=prefix, workers=1)
    starter = threading.Thread(target=svc.start)
    try:
        starter.start()
        wait_for_service(agents, prefix=prefix, timeout=30, poll=0.02)
        replies = list(agents.get(Keys(prefix).next("r1"), payload=b"{}", timeout=5))
        assert replies, "the status answered before the agents' keys were declared"
        tokens = list(agents.liveliness().get(f"{prefix}/live/service/*", timeout=2))
        assert len(tokens) == 1
    finally:
        starter.join(timeout=30)
        svc.close()
        close_session(agents)
        close_session(ss)
