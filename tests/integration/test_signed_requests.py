"""Signed requests over real zenoh sessions (issue 16, item 2: the service checks identity too).

The router is *not* one we control (plain tcp, no access list), so a second session can ask
and report under agent r1's key.  A service without ``require-signed`` takes it (the attack is
real here); one with it (``PlannerService.authority``) refuses everything r1 did not sign:
unsigned requests, requests signed with r2's valid key, and r1's own signed report published
again by an eavesdropper.  Loopback only, multicast scouting off, every wait bounded.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.client import PlannerClient, knowledge
from planner_svc.errors import Unauthenticated

from .conftest import endpoint, running_service

pytest.importorskip("cryptography")

from planner_svc.bus.agentauth import AgentAuthority, RequestSigner, agent_key_path
from planner_svc.cli.security import security_main


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dep")
    assert security_main(["init", "--agents", "r1,r2", "--out", str(out)]) == 0
    return out


def _known(session: zenoh.Session, prefix: str) -> dict[str, bool]:
    snap = knowledge(session, "office", prefix=prefix, timeout=30)
    return {s.switch: s.open for s in snap.switches}


def _wait_known(session: zenoh.Session, prefix: str, switch: str, timeout: float = 5.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if switch in _known(session, prefix):
            return True
        time.sleep(0.05)
    return False


def test_a_service_that_requires_signatures_takes_only_the_named_agents(
    prefix: str, deployment: Path
) -> None:
    r1_key = RequestSigner.from_file(agent_key_path(deployment, "r1"))
    r2_key = RequestSigner.from_file(agent_key_path(deployment, "r2"))
    with running_service(prefix) as run:
        attacker = zenoh.open(make_config(mode="client", connect=[endpoint(run.port)]))
        try:
            # without the check: the attacker's report under r1's key is taken (the attack is real)
            with PlannerClient(attacker, "r1", prefix=prefix, timeout=30, liveliness=False) as forger:
                time.sleep(0.3)
                forger.report("yard-gate", False, map_id="office")
                assert _wait_known(run.agents, prefix, "yard-gate")
            run.service.authority = auth = AgentAuthority(deployment)
            with PlannerClient(run.agents, "r1", prefix=prefix, timeout=30, sign=r1_key) as c:
                a = c.assign("office", "lobby", "lab")
                assert c.next_action("lobby", [("yard-gate", False)]).task == a.task
                for sign in (None, r2_key):  # unsigned; signed with r2's valid key as r1
                    with PlannerClient(
                        attacker, "r1", prefix=prefix, timeout=30, liveliness=False, sign=sign
                    ) as forger:
                        time.sleep(0.2)
                        with pytest.raises(Unauthenticated, match="not signed by agent 'r1'"):
                            forger.next_action("lobby")
                        with pytest.raises(Unauthenticated):
                            forger.cancel()
                        forger.report("storage-door", False, map_id="office")
                assert c.next_action("lobby").task == a.task  # r1's task was not cancelled
                # r1's own signed report, captured and published again by an eavesdropper
                captured: list[tuple[bytes, bytes]] = []
                spy = attacker.declare_subscriber(
                    f"{prefix}/agents/r1/reports",
                    lambda s: captured.append((bytes(s.payload.to_bytes()), bytes(s.attachment.to_bytes()))),
                )
                try:
                    time.sleep(0.3)
                    c.report("fire-door", True, map_id="office")
                    assert _wait_known(run.agents, prefix, "fire-door")
                    end = time.monotonic() + 5.0
                    while not captured and time.monotonic() < end:
                        time.sleep(0.02)
                    assert captured
                    before = auth.refused
                    attacker.put(f"{prefix}/agents/r1/reports", captured[0][0], attachment=captured[0][1])
                    end = time.monotonic() + 5.0
                    while auth.refused == before and time.monotonic() < end:
                        time.sleep(0.02)
                    assert auth.refused == before + 1
                finally:
                    spy.undeclare()  # type: ignore[no-untyped-call]
            assert "storage-door" not in _known(run.agents, prefix)  # the forged reports taught nothing
            assert auth.refused == 7  # 2 x (next, cancel, report) and the replay
        finally:
            close_session(attacker)
