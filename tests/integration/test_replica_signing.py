"""Replica traffic signed with the service's key (issue 16, :mod:`planner_svc.bus.replication`):
a second zenoh session that forges replication messages cannot depose the leader or pose as
one.  The unsigned cluster is run too, as the control: there the same forgery is taken (what
the issue reported), so the signed runs show what the signature changes."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import pytest
import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.bus.service import PlannerService
from planner_svc.fleet.engine import Engine
from planner_svc.messages import MapLoaded, ReplicaEntry, ReplicaInfo, encode

from .conftest import OFFICE, endpoint, free_port

pytest.importorskip("cryptography")

from planner_svc.bus.signing import ReplySigner, make_keys

KEY, _ = make_keys()
OTHER_KEY, _ = make_keys()


class Net:
    def __init__(self, prefix: str) -> None:
        self.prefix = prefix
        self.ep = endpoint(free_port())
        self.router = zenoh.open(make_config(mode="router", listen=[self.ep]))
        self.sessions: list[zenoh.Session] = []
        self.services: list[PlannerService] = []
        self.attacker = self.session()

    def session(self) -> zenoh.Session:
        s = zenoh.open(make_config(mode="client", connect=[self.ep]))
        self.sessions.append(s)
        return s

    def replica(self, rid: str, signed: bool) -> PlannerService:
        svc = PlannerService(self.session(), Engine(), prefix=self.prefix, service_id=rid, replicate=True)
        if signed:
            svc.signer = ReplySigner(KEY)
        self.services.append(svc)
        return svc.start()

    def close(self) -> None:
        for svc in reversed(self.services):
            svc.close()
        for s in reversed(self.sessions):
            close_session(s)
        close_session(self.router)


@contextmanager
def net(prefix: str) -> Iterator[Net]:
    n = Net(prefix)
    try:
        yield n
    finally:
        n.close()


def until(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.01)
    return True


def _append(n: Net, replica: str, entry: ReplicaEntry, attachment: bytes | None = None) -> zenoh.Reply:
    replies = list(
        n.attacker.get(
            f"{n.prefix}/@replica/append/{replica}",
            payload=encode(entry),
            attachment=attachment,
            timeout=5.0,
        )
    )
    assert len(replies) == 1, replies
    return replies[0]


@pytest.mark.parametrize("signed", [True, False], ids=["signed", "unsigned-control"])
def test_a_forged_append_with_a_high_term_does_not_depose_the_leader(prefix: str, signed: bool) -> None:
    with net(prefix) as n:
        r1 = n.replica("r1", signed)
        r2 = n.replica("r2", signed)
        assert (r1.role, r2.role, r2.leader, r2.term) == ("leader", "follower", "r1", 1)
        r1.load_map("office", OFFICE.spec)
        assert until(lambda: r2.log.last == r1.log.last == 1)
        # the most plausible forgery: the real leader's name, the next seq, a high term
        forged = ReplicaEntry(r1.log.last + 1, 99, "r1", MapLoaded(0, "evil", OFFICE.spec))
        unsigned = _append(n, "r2", forged)
        other = ReplySigner(OTHER_KEY).publication(f"{prefix}/@replica/append/*", encode(forged))
        wrong_key = _append(n, "r2", forged, other)
        r1.load_map("office2", OFFICE.spec)  # the real leader's next entry (seq 2, term 1)
        if signed:
            for r in (unsigned, wrong_key):
                assert r.err is not None and b'"unauthenticated"' in r.err.payload.to_bytes(), r
            assert until(lambda: r2.log.last == r1.log.last == 2)
            assert (r2.term, r2.leader) == (1, "r1")
            assert set(r2.engine.maps) == {"office", "office2"}  # the leader's, not the forger's
        else:  # the control: the forgery is taken, and the real leader is refused from then on
            assert unsigned.ok is not None and b'"term":99' in unsigned.ok.payload.to_bytes()
            assert not until(lambda: "office2" in r2.engine.maps, timeout=2.0)
            assert r2.term == 99


def test_a_forged_leader_state_does_not_capture_a_joining_replica(prefix: str) -> None:
    """A queryable on a replica state key answers that it is the leader of a high term: a
    joining replica with the key ignores it (unsigned) and follows the real leader."""
    with net(prefix) as n:
        r1 = n.replica("r1", True)
        r1.load_map("office", OFFICE.spec)
        fake = encode(ReplicaInfo("a-fake", "leader", 50, 10_000))

        def answer(q: zenoh.Query) -> None:
            with q:
                q.reply(f"{prefix}/@replica/state/a-fake", fake)

        qbl = n.attacker.declare_queryable(f"{prefix}/@replica/state/a-fake", answer)
        try:
            r2 = n.replica("r2", True)
            assert (r2.role, r2.leader, r2.term) == ("follower", "r1", 1)
            assert until(lambda: r2.log.last == r1.log.last == 1)
        finally:
            qbl.undeclare()
