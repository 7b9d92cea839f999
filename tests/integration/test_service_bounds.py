"""Bounds of the service that no other test pushed against (issue 15): ``serve
--max-queued-voi``, ``serve --status-share`` (the status cache) and
:data:`planner_svc.bus.signing.MAX_NONCE`.  Real zenoh sessions on loopback (multicast
scouting off), every wait bounded; each test fails if its bound is removed (checked by
removing it: noted per test)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import msgspec
import pytest
import zenoh

from planner_svc.bus import reads as reads_module
from planner_svc.bus.config import close_session, make_config
from planner_svc.bus.service import PlannerService, ServiceLimits
from planner_svc.cli import serve as commands
from planner_svc.client import status
from planner_svc.fleet.voi import fleet_voi as real_voi
from planner_svc.messages import ErrorReply, ServiceStatus, VoiReport

from .conftest import OFFICE, endpoint, free_port, wait_for_service


@contextmanager
def _serving(prefix: str, limits: ServiceLimits) -> Iterator[tuple[PlannerService, zenoh.Session]]:
    port = free_port()
    ss = zenoh.open(make_config(mode="peer", listen=[endpoint(port)]))
    svc = agents = None
    try:
        svc = PlannerService(ss, prefix=prefix, workers=1, limits=limits).start()
        svc.load_map("office", OFFICE.spec)
        agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
        wait_for_service(agents, prefix)
        yield svc, agents
    finally:
        if svc is not None:
            svc.close()
        if agents is not None:
            close_session(agents)
        close_session(ss)


def _answer(replies: Any) -> tuple[str, bytes]:
    """``("ok" | "err", payload)`` of a get's first reply (its handler waits for it)."""
    for r in replies:
        if r.ok is not None:
            return "ok", bytes(r.ok.payload.to_bytes())
        return "err", bytes(r.err.payload.to_bytes())
    return "none", b""


def test_serve_flags_reach_the_service_limits() -> None:
    args = commands.serve_parser().parse_args(["--max-queued-voi", "3", "--status-share", "0.25"])
    lim = commands._limits(args)
    assert (lim.max_queued_voi, lim.status_share) == (3, 0.25)


def test_value_of_information_requests_beyond_max_queued_voi_are_refused(
    prefix: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One request computing (held at a gate), ``max_queued_voi`` = 2 waiting: the next one is
    ``limit_exceeded`` at once, naming the bound; the held ones are answered afterwards.
    (With the queue unbounded, the fourth request waits like the others: no refusal.)"""
    inside, gate = threading.Event(), threading.Event()

    def held(*a: Any, **k: Any) -> VoiReport:
        inside.set()
        gate.wait(30)
        return real_voi(*a, **k)

    monkeypatch.setattr(reads_module, "fleet_voi", held)  # (the read-only gets: bus/reads.py)
    with _serving(prefix, ServiceLimits(max_queued_voi=2)) as (_svc, agents):
        key = f"{prefix}/voi/office"
        first = agents.get(key, timeout=30)
        assert inside.wait(15), "the value-of-information worker never started"
        waiting = [agents.get(key, timeout=30) for _ in range(2)]
        time.sleep(0.3)  # the two reach the service's queue before the next one
        t0 = time.monotonic()
        kind, data = _answer(agents.get(key, timeout=10))
        assert kind == "err", "a request beyond max_queued_voi was not refused"
        err = msgspec.json.decode(data, type=ErrorReply)
        assert err.code == "limit_exceeded" and "max_queued_voi" in err.message, err
        assert time.monotonic() - t0 < 5  # refused at once, not after a wait
        assert status(agents, prefix=prefix, timeout=10).refused >= 1
        gate.set()
        for replies in (first, *waiting):
            kind, data = _answer(replies)
            assert kind == "ok", data
            assert msgspec.json.decode(data, type=VoiReport).map == "office"


def test_status_floods_use_the_engine_at_most_status_share_of_the_time(prefix: str) -> None:
    """A status that takes 50 ms to compute, with ``status_share`` 0.1, is computed at most
    once per 0.5 s: a flood of 30 requests within about 0.3 s computes it once or twice and
    gets the same answer; after the window a request computes it afresh.  (Without the cache
    every request computes it: 30 times.)"""
    cost = 0.05
    with _serving(prefix, ServiceLimits(status_share=0.1)) as (svc, agents):
        real = svc.engine.status
        calls = []

        def slow(*a: Any, **k: Any) -> Any:
            calls.append(time.monotonic())
            time.sleep(cost)
            return real(*a, **k)

        svc.engine.status = slow  # type: ignore[method-assign]
        time.sleep(cost / 0.1 + 0.1)  # (the cache of wait_for_service's status is stale)
        t0 = time.monotonic()
        answers = [status(agents, prefix=prefix, timeout=10) for _ in range(30)]
        spent = time.monotonic() - t0
        window = cost / 0.1
        # every request in one window is served from the cache: computed at most once per window
        # (plus the first), however slow the machine is
        assert 1 <= len(calls) <= 2 + int(spent / window), (len(calls), spent)
        assert len(calls) < 30
        assert len({msgspec.json.encode(a) for a in answers}) <= len(calls)  # re-sent as computed
        n = len(calls)
        time.sleep(window + 0.2)
        fresh = status(agents, prefix=prefix, timeout=10)
        assert len(calls) == n + 1 and isinstance(fresh, ServiceStatus)  # stale: computed again


def test_a_nonce_longer_than_max_nonce_is_not_signed_over(prefix: str) -> None:
    """A query attachment of ``MAX_NONCE`` bytes is the nonce the reply is signed over; one
    byte more and the reply is signed with no nonce, so it does not verify for that attachment
    (a client's 16-byte nonce is unaffected).  (Without the bound, the 65-byte attachment
    would be signed over and verify.)"""
    pytest.importorskip("cryptography")
    from planner_svc.bus.signing import MAX_NONCE, ReplySigner, ReplyVerifier, make_keys

    private, public = make_keys()
    verify = ReplyVerifier(public)
    with _serving(prefix, ServiceLimits()) as (svc, agents):
        svc.signer = ReplySigner(private)
        key = f"{prefix}/status"
        for size, signed_over in ((16, True), (MAX_NONCE, True), (MAX_NONCE + 1, False), (1 << 16, False)):
            nonce = bytes(range(256)) * (size // 256) + bytes(range(size % 256))
            assert len(nonce) == size
            replies = list(agents.get(key, attachment=nonce, timeout=10))
            ok = [r.ok for r in replies if r.ok is not None]
            assert len(ok) == 1, replies
            sample = ok[0]
            assert verify.sample(sample, nonce) is signed_over, size
            assert verify.sample(sample, b"") is not signed_over, size  # then: signed with none
