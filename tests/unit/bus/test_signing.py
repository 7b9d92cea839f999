"""Signed answers (:mod:`planner_svc.bus.signing`): what verifies and what does not, without zenoh."""

from __future__ import annotations

from pathlib import Path

import msgspec
import pytest

pytest.importorskip("cryptography")

from planner_svc.bus.signing import (
    REPLAY_EPOCHS,
    REPLAY_WINDOW,
    TAG,
    ReplayGuard,
    ReplySigner,
    ReplyVerifier,
    make_keys,
    new_nonce,
)
from planner_svc.cli.security import security_main
from planner_svc.errors import InvalidRequest
from planner_svc.messages import ErrorReply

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


ERROR = b'{"type":"error","code":"unknown_agent","message":"no task for \'r1\'","agent":"r1"}'


def test_a_signed_error_verifies_for_its_own_key_nonce_and_payload_only(
    pair: tuple[ReplySigner, ReplyVerifier],
) -> None:
    signer, verifier = pair
    nonce = new_nonce()
    signed = signer.error(KEY, nonce, ERROR)
    # still one JSON object a non-verifying client decodes as before (the member is extra)
    decoded = msgspec.json.decode(signed, type=ErrorReply)
    assert decoded == msgspec.json.decode(ERROR, type=ErrorReply)
    assert msgspec.json.decode(signed)["sig"] != ""
    assert verifier.error(KEY, nonce, signed) == ERROR
    assert verifier.error(KEY, new_nonce(), signed) is None  # a genuine refusal replayed to another query
    assert verifier.error("planner/agents/r2/next", nonce, signed) is None  # for another key
    assert verifier.error(KEY, nonce, ERROR) is None  # unsigned
    tampered = signed.replace(b"unknown_agent", b"limit_exceeded")
    assert verifier.error(KEY, nonce, tampered) is None
    flipped = signed[:-3] + (b"0" if signed[-3:-2] != b"0" else b"1") + signed[-2:]
    assert verifier.error(KEY, nonce, flipped) is None
    assert verifier.error(KEY, nonce, signed[:-10] + b"zzzzzzzz" + signed[-2:]) is None  # not hex
    assert verifier.error(KEY, nonce, b"{}") is None and verifier.error(KEY, nonce, b"") is None
    # an answer's or a publication's signature is no error's
    att = signer.reply(KEY, nonce, ERROR)
    as_member = ERROR[:-1] + b',"sig":"' + att[len(TAG) :].hex().encode() + b'"}'
    assert verifier.error(KEY, nonce, as_member) is None
    other = ReplySigner(make_keys()[0])
    assert verifier.error(KEY, nonce, other.error(KEY, nonce, ERROR)) is None
    with pytest.raises(InvalidRequest):
        signer.error(KEY, nonce, b"[1]")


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


def test_publications_carry_an_id_that_counts_up_per_signer(pair: tuple[ReplySigner, ReplyVerifier]) -> None:
    signer, verifier = pair
    key = "planner/agents/r1/updates"
    private, public = make_keys()
    fresh = ReplySigner(private)
    ids = [verifier.publication_id(key, PAYLOAD, signer.publication(key, PAYLOAD)) for _ in range(2)]
    assert ids[0] is not None and ids[1] == (signer.epoch, ids[0][1] + 1)
    att = fresh.publication(key, PAYLOAD)
    assert ReplyVerifier(public).publication_id(key, PAYLOAD, att) == (fresh.epoch, 1)
    other = ReplySigner(make_keys()[0])
    assert other.epoch != signer.epoch  # (8 random bytes per signer: one per service process)
    att = signer.publication(key, PAYLOAD)
    # the id is signed: a forger cannot renumber a captured update to pass as a new one
    renumbered = att[: len(TAG) + 8] + (10**9).to_bytes(8, "big") + att[len(TAG) + 16 :]
    assert verifier.publication_id(key, PAYLOAD, renumbered) is None
    assert verifier.publication_id(key, PAYLOAD, att[: len(TAG) + 16]) is None
    assert verifier.publication_id(key, PAYLOAD, TAG) is None


def test_the_replay_guard_takes_each_id_once_and_late_ones_within_its_window() -> None:
    g = ReplayGuard(window=8, epochs=2)
    e = b"epoch--1"
    assert [g.fresh(e, s) for s in (1, 2, 3)] == [True, True, True]
    assert not g.fresh(e, 3) and not g.fresh(e, 1)  # replays
    assert g.fresh(e, 10)  # a gap: 4..9 were another agent's
    assert g.fresh(e, 5) and not g.fresh(e, 5)  # late, within the window: once
    assert g.fresh(e, 4) and g.fresh(e, 9)  # late but new
    assert not g.fresh(e, 3)  # 7 behind the newest: still in the bit map, a replay
    assert not g.fresh(e, 2)  # 8 behind: too old to tell, refused
    assert g.fresh(e, 100) and not g.fresh(e, 10)  # a jump clears the old bits; 10 is far behind
    # epochs are separate (a service restart or another replica numbers from 1 again)
    f = b"epoch--2"
    assert g.fresh(f, 1) and not g.fresh(f, 1) and not g.fresh(e, 100)
    # bounded: a third epoch pushes out the one last taken from least recently (e: its refused
    # replay does not count)
    assert g.fresh(b"epoch--3", 1)
    assert g.fresh(e, 100)  # e was forgotten: its replay is taken once (the documented price)
    assert not g.fresh(e, 100)


def test_the_replay_guard_stays_bounded_under_many_epochs_and_a_full_window() -> None:
    g = ReplayGuard()
    for i in range(REPLAY_EPOCHS * 4):
        assert g.fresh(i.to_bytes(8, "big"), 1)
    assert len(g._seen) == REPLAY_EPOCHS
    e = b"\xff" * 8
    assert all(g.fresh(e, s) for s in range(1, 3 * REPLAY_WINDOW))
    newest, bits = g._seen[e]
    assert newest == 3 * REPLAY_WINDOW - 1 and bits.bit_length() <= REPLAY_WINDOW
    assert not any(g.fresh(e, s) for s in range(1, 3 * REPLAY_WINDOW))
    with pytest.raises(ValueError):
        ReplayGuard(window=0)
