"""Signed answers over real zenoh sessions (issue 16, item 2: a service nobody can impersonate).

The router here is *not* one we control (plain tcp, no access list): a second session answers
the agent's keys and publishes on its updates key, as in the issue's attack table.  A client
that verifies (``verify=``) takes only the service's signed answers and updates; one that does
not is fooled, which shows the attack is real on this set-up.  Loopback only, multicast
scouting off, every wait bounded.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import msgspec
import pytest
import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.client import PlannerClient, knowledge, status
from planner_svc.errors import LimitExceeded, NoActiveTask, Unauthenticated, UnknownAgent
from planner_svc.messages import ErrorReply, Notice, TaskAssigned, encode

from .conftest import endpoint, running_service

pytest.importorskip("cryptography")

from planner_svc.bus.signing import ReplySigner, ReplyVerifier, make_keys

FORGED_TASK = 999_999


def _forger(session: zenoh.Session, prefix: str, forged: bytes) -> list[zenoh.Queryable[None]]:
    def answer(q: zenoh.Query) -> None:
        with q:
            q.reply(q.key_expr, forged)

    return [
        session.declare_queryable(f"{prefix}/agents/r1/{k}", answer, complete=True) for k in ("task", "next")
    ]


def test_a_verifying_agent_takes_only_the_services_answers(prefix: str) -> None:
    private, public = make_keys()
    verify = ReplyVerifier(public)
    with running_service(prefix) as run:
        run.service.signer = ReplySigner(private)
        with PlannerClient(run.agents, "r1", prefix=prefix, timeout=10, verify=verify) as c:
            real = c.assign("office", "lobby", "lab")
        forged = encode(msgspec.structs.replace(real, task=FORGED_TASK))
        attacker = zenoh.open(make_config(mode="client", connect=[endpoint(run.port)]))
        entities = _forger(attacker, prefix, forged)
        try:
            time.sleep(0.3)  # the declarations reach the service's session
            fooled = 0
            with PlannerClient(run.agents, "r1", prefix=prefix, timeout=10) as plain:
                for _ in range(10):
                    plain._task.undeclare()  # type: ignore[no-untyped-call]
                    plain._task = run.agents.declare_querier(
                        f"{prefix}/agents/r1/task", timeout=10, target=zenoh.QueryTarget.ALL
                    )
                    fooled += plain.assign("office", "lobby", "lab").task == FORGED_TASK
            assert fooled, "the forger never got its answer taken: this set-up proves nothing"
            with PlannerClient(run.agents, "r1", prefix=prefix, timeout=10, verify=verify) as c:
                for _ in range(10):
                    a = c.assign("office", "lobby", "lab")
                    assert isinstance(a, TaskAssigned) and a.task != FORGED_TASK
                    act = c.next_action("lobby", [("yard-gate", False)])
                    assert act.task == a.task
                assert knowledge(run.agents, "office", prefix=prefix, verify=verify).map == "office"
                assert status(run.agents, prefix=prefix, verify=verify).service == run.service.service_id
        finally:
            for e in entities:
                e.undeclare()  # type: ignore[no-untyped-call]
            close_session(attacker)


def test_unsigned_answers_are_refused_and_error_replies_still_raise(prefix: str) -> None:
    private, public = make_keys()
    verify = ReplyVerifier(public)
    with running_service(prefix) as run:  # a service that does not sign: a forger, to the agent
        with PlannerClient(run.agents, "r1", prefix=prefix, timeout=10, verify=verify) as c:
            with pytest.raises(Unauthenticated, match="none signed"):
                c.assign("office", "lobby", "lab")
            with pytest.raises(Unauthenticated):
                status(run.agents, prefix=prefix, verify=verify)
        run.service.signer = ReplySigner(make_keys()[0])  # signs, but with a key the agent does not trust
        with (
            PlannerClient(run.agents, "r2", prefix=prefix, timeout=10, verify=verify) as c,
            pytest.raises(Unauthenticated),
        ):
            c.assign("office", "lobby", "lab")
        run.service.signer = ReplySigner(private)
        with (
            PlannerClient(run.agents, "r3", prefix=prefix, timeout=10, verify=verify) as c,
            pytest.raises(UnknownAgent),  # an error reply: unsigned (zenoh), raised as typed
        ):
            c.next_action("lobby")


def test_forged_updates_are_dropped_and_signed_ones_arrive(prefix: str) -> None:
    private, public = make_keys()
    with running_service(prefix) as run:
        run.service.signer = ReplySigner(private)
        attacker = zenoh.open(make_config(mode="client", connect=[endpoint(run.port)]))
        try:
            with PlannerClient(
                run.agents, "r1", prefix=prefix, timeout=10, verify=ReplyVerifier(public)
            ) as c:
                time.sleep(0.3)
                forged = Notice("knowledge_conflict", "forged: stop where you are", "r1")
                attacker.put(f"{prefix}/agents/r1/updates", encode(forged))
                c.report("moon-door", True, map_id="office")  # the service answers with a notice
                got = c.wait_update(5.0)
                assert isinstance(got, Notice) and got.code == "unknown_switch", got
                end = time.monotonic() + 5.0
                while c.forged < 1 and time.monotonic() < end:
                    time.sleep(0.02)
                assert c.forged == 1 and c.updates() == []
        finally:
            close_session(attacker)


def _error_forger(
    session: zenoh.Session, prefix: str, payload: Callable[[], bytes], asked: list[str]
) -> list[Any]:
    def answer(q: zenoh.Query) -> None:
        with q:
            asked.append(str(q.key_expr))
            q.reply_err(payload())  # at once: before the service, which queues the request

    return [
        session.declare_queryable(f"{prefix}/agents/r1/{k}", answer, complete=True) for k in ("task", "next")
    ]


def test_forged_and_replayed_error_replies_do_not_deny_a_verifying_agent(prefix: str) -> None:
    private, public = make_keys()
    verify = ReplyVerifier(public)
    with running_service(prefix) as run:
        run.service.signer = ReplySigner(private)
        attacker = zenoh.open(make_config(mode="client", connect=[endpoint(run.port)]))
        # a genuine refusal, signed by the service, captured by the attacker for its own query
        got = list(
            attacker.get(
                f"{prefix}/agents/r1/next",
                payload=b'{"type":"next","at":"lobby"}',
                attachment=b"attacker-nonce-0",
                timeout=10,
            )
        )
        assert got and got[0].err is not None
        captured = bytes(got[0].err.payload.to_bytes())
        assert b'"code":"unknown_agent"' in captured and b',"sig":"' in captured
        forged = encode(ErrorReply("limit_exceeded", "forged: the service refuses you", "r1"))
        use = {"payload": forged}
        asked: list[str] = []
        entities = _error_forger(attacker, prefix, lambda: use["payload"], asked)
        try:
            time.sleep(0.3)  # the declarations reach the agents' session
            for payload in (forged, captured):
                use["payload"] = payload
                del asked[:]
                with PlannerClient(run.agents, "r1", prefix=prefix, timeout=10, verify=verify) as c:
                    for _ in range(3):
                        a = c.assign("office", "lobby", "lab")
                        assert isinstance(a, TaskAssigned)
                        assert c.next_action("lobby", [("yard-gate", False)]).task == a.task
                        c.cancel()
                        # the forger's refusal comes first; the service's own signed one is taken
                        with pytest.raises(NoActiveTask):
                            c.next_action("lobby")
                assert len(asked) >= 12, "the forger was not asked: this set-up proves nothing"
        finally:
            for e in entities:
                e.undeclare()  # type: ignore[no-untyped-call]
            close_session(attacker)


def test_only_forged_errors_are_unauthenticated_not_the_forgers_code(prefix: str) -> None:
    _, public = make_keys()
    with running_service(prefix) as run:
        other = f"{prefix}x"  # no service on this prefix: the forger is alone
        attacker = zenoh.open(make_config(mode="client", connect=[endpoint(run.port)]))
        forged = encode(ErrorReply("limit_exceeded", "forged", "r1"))
        entities = _error_forger(attacker, other, lambda: forged, [])
        try:
            time.sleep(0.3)
            verify = ReplyVerifier(public)
            with (
                PlannerClient(run.agents, "r1", prefix=other, timeout=10, verify=verify) as c,
                pytest.raises(Unauthenticated, match="none signed"),
            ):
                c.assign("office", "lobby", "lab")
            with (
                PlannerClient(run.agents, "r1", prefix=other, timeout=10) as plain,
                pytest.raises(LimitExceeded, match="forged"),  # what a non-verifying agent believes
            ):
                plain.assign("office", "lobby", "lab")
        finally:
            for e in entities:
                e.undeclare()  # type: ignore[no-untyped-call]
            close_session(attacker)


def test_a_captured_genuine_update_published_again_is_dropped_as_a_replay(prefix: str) -> None:
    private, public = make_keys()
    with running_service(prefix) as run:
        run.service.signer = ReplySigner(private)
        attacker = zenoh.open(make_config(mode="client", connect=[endpoint(run.port)]))
        captured: list[tuple[bytes, bytes | None]] = []

        def capture(s: zenoh.Sample) -> None:
            att = s.attachment
            captured.append((bytes(s.payload.to_bytes()), None if att is None else bytes(att.to_bytes())))

        spy = attacker.declare_subscriber(f"{prefix}/agents/r1/updates", capture)
        try:
            verify = ReplyVerifier(public)
            with (
                PlannerClient(run.agents, "r1", prefix=prefix, timeout=10, verify=verify) as c,
                PlannerClient(run.agents, "r1", prefix=prefix, timeout=10, liveliness=False) as plain,
            ):
                time.sleep(0.3)
                c.report("moon-door", True, map_id="office")  # the service answers with a notice
                got = c.wait_update(5.0)
                assert isinstance(got, Notice) and got.code == "unknown_switch", got
                assert isinstance(plain.wait_update(5.0), Notice)
                end = time.monotonic() + 5.0
                while not captured and time.monotonic() < end:
                    time.sleep(0.02)
                assert len(captured) == 1 and captured[0][1] is not None
                payload, att = captured[0]
                for _ in range(3):  # the genuine, signed update, published again by the attacker
                    attacker.put(f"{prefix}/agents/r1/updates", payload, attachment=att)
                assert isinstance(plain.wait_update(5.0), Notice)  # a client that does not check: fooled
                end = time.monotonic() + 5.0
                while c.replayed < 3 and time.monotonic() < end:
                    time.sleep(0.02)
                assert c.replayed == 3 and c.forged == 0 and c.updates() == []
                c.report("moon-door", True, map_id="office")  # a new genuine update still arrives
                again = c.wait_update(5.0)
                assert isinstance(again, Notice) and again.code == "unknown_switch"
        finally:
            spy.undeclare()  # type: ignore[no-untyped-call]
            close_session(attacker)
