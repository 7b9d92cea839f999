"""Signed answers (:mod:`planner_svc.bus.signing`): what verifies and what does not, without zenoh."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("cryptography")

from planner_svc.bus.signing import TAG, ReplySigner, ReplyVerifier, make_keys, new_nonce
from planner_svc.cli.security import security_main
from planner_svc.errors import InvalidRequest

KEY = "planner/agents/r1/next"
PAYLOAD = b'{"type":"action","agent":"r1"}'


@pytest.fixture(scope="module")
def pair() -> tuple[ReplySigner, ReplyVerifier]:
    private, public = make_keys()
    return ReplySigner(private), ReplyVerifier(public)


def test_a_signed_reply_verifies_for_its_own_key_nonce_and_payload_only(
    pair: tuple[ReplySigner, ReplyVerifier],
) -> None:
    signer, verifier = pair
    nonce = new_nonce()
    att = signer.reply(KEY, nonce, PAYLOAD)
    assert att.startswith(TAG) and verifier.reply(KEY, nonce, PAYLOAD, att)
    assert not verifier.reply(KEY, new_nonce(), PAYLOAD, att)  # a genuine answer replayed to another query
    assert not verifier.reply(KEY, nonce, PAYLOAD + b" ", att)  # tampered
    assert not verifier.reply("planner/agents/r2/next", nonce, PAYLOAD, att)  # for another agent
    assert not verifier.reply(KEY, nonce, PAYLOAD, None)  # unsigned
    assert not verifier.reply(KEY, nonce, PAYLOAD, att[:-1] + bytes([att[-1] ^ 1]))
    assert not verifier.reply(KEY, nonce, PAYLOAD, b"ps1:" + b"\0" * 64)
    assert not verifier.publication(KEY, PAYLOAD, att)  # a reply's signature is no publication's


def test_publications_verify_and_another_key_pair_does_not(pair: tuple[ReplySigner, ReplyVerifier]) -> None:
    signer, verifier = pair
    att = signer.publication("planner/agents/r1/updates", PAYLOAD)
    assert verifier.publication("planner/agents/r1/updates", PAYLOAD, att)
    assert not verifier.publication("planner/agents/r2/updates", PAYLOAD, att)
    other = ReplySigner(make_keys()[0])
    assert not verifier.publication("planner/agents/r1/updates", PAYLOAD, other.publication(KEY, PAYLOAD))


def test_an_oversized_nonce_is_not_used(pair: tuple[ReplySigner, ReplyVerifier]) -> None:
    signer, verifier = pair
    big = b"n" * 65
    att = signer.reply(KEY, big, PAYLOAD)
    assert not verifier.reply(KEY, big, PAYLOAD, att) and verifier.reply(KEY, b"", PAYLOAD, att)


def test_bad_key_files_are_typed_errors(tmp_path: Path) -> None:
    with pytest.raises(InvalidRequest, match="cannot read"):
        ReplySigner.from_file(tmp_path / "missing.pem")
    (tmp_path / "junk.pem").write_bytes(b"not a key")
    with pytest.raises(InvalidRequest, match="not a usable"):
        ReplyVerifier.from_file(tmp_path / "junk.pem")
    public = make_keys()[1]
    with pytest.raises(InvalidRequest):
        ReplySigner(public)  # the public key is no signing key


def test_security_init_writes_a_key_pair_that_works(tmp_path: Path) -> None:
    assert security_main(["init", "--agents", "r1", "--out", str(tmp_path)]) == 0
    key, pub = tmp_path / "signing" / "key.pem", tmp_path / "signing" / "public.pem"
    assert key.stat().st_mode & 0o077 == 0  # the private key is not readable by others
    signer, verifier = ReplySigner.from_file(key), ReplyVerifier.from_file(pub)
    assert verifier.reply(KEY, b"n", PAYLOAD, signer.reply(KEY, b"n", PAYLOAD))


def test_serve_refuses_an_unreadable_signing_key(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from planner_svc.cli.serve import serve_main

    assert serve_main(["--no-examples", "--sign-key", str(tmp_path / "nope.pem")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error [invalid_request]:") and "nope.pem" in err
