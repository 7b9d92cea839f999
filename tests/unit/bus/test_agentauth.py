"""Signed requests (:mod:`planner_svc.bus.agentauth`): what the service takes, without zenoh.

The keys and certificates come from ``planner-svc security init`` (an independent path: the
``cryptography`` package issues them; the check only reads them)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

pytest.importorskip("cryptography")

from planner_svc.bus import agentauth
from planner_svc.bus.agentauth import AgentAuthority, RequestSigner, agent_key_path
from planner_svc.bus.signing import NONCE_BYTES, ReplySigner, ReplyVerifier, new_nonce, query_nonce
from planner_svc.cli.security import security_main
from planner_svc.errors import InvalidRequest, Unauthenticated

NEXT = "planner/agents/r1/next"
TASK = "planner/agents/r1/task"
REPORTS = "planner/agents/r1/reports"
BODY = b'{"type":"next","at":"lobby"}'


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dep")
    assert security_main(["init", "--agents", "r1,r2", "--out", str(out)]) == 0
    return out


def test_a_request_signed_by_its_agent_is_taken_once(deployment: Path) -> None:
    auth = AgentAuthority(deployment)
    r1 = RequestSigner.from_file(agent_key_path(deployment, "r1"))
    nonce = new_nonce()
    att = r1.attachment(NEXT, nonce, BODY)
    auth.check("r1", NEXT, att, BODY, query=True)
    with pytest.raises(Unauthenticated, match="replay"):
        auth.check("r1", NEXT, att, BODY, query=True)  # the captured request sent again
    auth.check("r1", NEXT, r1.attachment(NEXT, new_nonce(), BODY), BODY, query=True)  # the next one
    # a report: no nonce
    rep = r1.attachment(REPORTS, b"", b'{"switch":"d"}')
    auth.check("r1", REPORTS, rep, b'{"switch":"d"}', query=False)
    with pytest.raises(Unauthenticated):
        auth.check("r1", REPORTS, rep, b'{"switch":"d"}', query=False)
    assert auth.refused == 2


def test_anything_not_signed_by_the_named_agent_is_refused(deployment: Path) -> None:
    auth = AgentAuthority(deployment)
    r1 = RequestSigner.from_file(agent_key_path(deployment, "r1"))
    r2 = RequestSigner.from_file(agent_key_path(deployment, "r2"))
    nonce = new_nonce()
    cases = [
        ("r1", NEXT, None, BODY),  # unsigned
        ("r1", NEXT, nonce, BODY),  # a nonce only (a verifying client that does not sign)
        ("r1", NEXT, r2.attachment(NEXT, nonce, BODY), BODY),  # r2's key, r1's name
        ("r1", NEXT, r1.attachment(NEXT, nonce, BODY), BODY + b" "),  # tampered
        ("r1", TASK, r1.attachment(NEXT, nonce, BODY), BODY),  # signed for next, sent to task
        ("r2", "planner/agents/r2/next", r1.attachment(NEXT, nonce, BODY), BODY),  # under r2
        ("r1", NEXT, r1.attachment(NEXT, nonce, BODY)[:-3], BODY),  # truncated signature
        ("r3", "planner/agents/r3/next", r1.attachment(NEXT, nonce, BODY), BODY),  # no certificate
    ]
    for agent, key, att, body in cases:
        with pytest.raises(Unauthenticated):
            auth.check(agent, key, att, body, query=True)
    assert auth.refused == len(cases)


def test_a_certificate_must_be_the_deployment_cas_and_name_the_agent(
    deployment: Path, tmp_path: Path
) -> None:
    dep = tmp_path / "dep"
    shutil.copytree(deployment, dep)
    other = tmp_path / "other"
    assert security_main(["init", "--agents", "r3", "--out", str(other)]) == 0
    shutil.copytree(other / "agent-r3", dep / "agent-r3")  # a foreign CA's certificate for r3
    shutil.copytree(dep / "agent-r2", dep / "agent-r4")  # r2's certificate posing as r4's
    auth = AgentAuthority(dep)
    r3 = RequestSigner.from_file(agent_key_path(other, "r3"))
    with pytest.raises(Unauthenticated, match="deployment CA"):
        auth.check(
            "r3", "p/agents/r3/next", r3.attachment("p/agents/r3/next", new_nonce(), b""), b"", query=True
        )
    r2 = RequestSigner.from_file(agent_key_path(dep, "r4"))
    with pytest.raises(Unauthenticated, match="names"):
        auth.check(
            "r4", "p/agents/r4/next", r2.attachment("p/agents/r4/next", new_nonce(), b""), b"", query=True
        )


def test_the_reply_signature_still_binds_the_querys_nonce(deployment: Path) -> None:
    r1 = RequestSigner.from_file(agent_key_path(deployment, "r1"))
    nonce = new_nonce()
    att = r1.attachment(NEXT, nonce, BODY)
    assert len(nonce) == NONCE_BYTES and query_nonce(att) == nonce and query_nonce(nonce) == nonce
    signer = ReplySigner.from_file(deployment / "signing" / "key.pem")
    verifier = ReplyVerifier.from_file(deployment / "signing" / "public.pem")
    assert verifier.reply(NEXT, nonce, b"{}", signer.reply(NEXT, att, b"{}"))
    with pytest.raises(InvalidRequest):
        r1.attachment(NEXT, b"short", BODY)


def test_the_agents_kept_are_bounded(deployment: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(agentauth, "MAX_AGENTS", 1)
    auth = AgentAuthority(deployment)
    r1 = RequestSigner.from_file(agent_key_path(deployment, "r1"))
    r2 = RequestSigner.from_file(agent_key_path(deployment, "r2"))
    att = r1.attachment(NEXT, new_nonce(), BODY)
    auth.check("r1", NEXT, att, BODY, query=True)
    k2 = "planner/agents/r2/next"
    auth.check("r2", k2, r2.attachment(k2, new_nonce(), BODY), BODY, query=True)
    assert list(auth._agents) == ["r2"]
    # the price of the bound: r1's replay state went with it, so its old request is taken again
    auth.check("r1", NEXT, att, BODY, query=True)


def test_bad_directories_and_keys_are_typed_errors(tmp_path: Path, deployment: Path) -> None:
    with pytest.raises(InvalidRequest, match="cannot read"):
        AgentAuthority(tmp_path)
    (tmp_path / "ca.pem").write_text("junk")
    with pytest.raises(InvalidRequest, match="not a certificate"):
        AgentAuthority(tmp_path)
    with pytest.raises(InvalidRequest, match="cannot read"):
        RequestSigner.from_file(tmp_path / "nope.pem")
    with pytest.raises(InvalidRequest, match="not an ECDSA"):
        RequestSigner.from_file(deployment / "signing" / "key.pem")  # the Ed25519 service key


def test_serve_refuses_a_missing_deployment(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from planner_svc.cli.serve import serve_main

    assert serve_main(["--no-examples", "--require-signed", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error [invalid_request]:") and "ca.pem" in err
