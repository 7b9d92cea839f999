"""Signed answers: an agent can tell the real service's replies and updates from a forger's.

The access list of a secure deployment (:mod:`planner_svc.security.configs`) already stops
any identity but the service's from declaring the agent queryables or publishing on agent
keys -- *at a router we run*.  The signature is the end-to-end check that holds whatever the
routers in between do (a deployment whose router is not ours, a router misconfigured or
compromised):

- ``planner-svc security init`` writes an Ed25519 key pair: ``signing/key.pem`` (secret, for
  the service replicas: ``planner-svc serve --sign-key``) and ``signing/public.pem`` (for the
  agents: ``PlannerClient(..., verify=ReplyVerifier.from_file(...))``).
- Every successful reply carries, in its zenoh **attachment**, a signature over the reply's key
  expression, the query's **nonce** (16 random bytes the client sends as the query's
  attachment) and the payload: a forged answer does not verify, and a recorded genuine answer
  does not verify for another query.  Every publication (plan updates, notices, knowledge)
  carries a signature over its key, its payload and a **publication id**: the signer's
  *epoch* (8 random bytes drawn when it is made: one per service process) and a *sequence
  number* (1, 2, ... per signer, over all its publications).  A subscriber cannot send a nonce,
  so freshness is the subscriber's count instead: :class:`ReplayGuard` accepts each id once,
  in order or up to :data:`REPLAY_WINDOW` behind the newest of its epoch, for the
  :data:`REPLAY_EPOCHS` epochs last heard (module doc of :mod:`planner_svc.bus.client`).
- **Error replies** are signed too.  Zenoh 1.10's ``Query.reply_err`` carries no attachment,
  so the signature travels *inside* the error's JSON payload: the service appends one member,
  ``,"sig":"<128 hex digits>"`` before the closing brace, signed over the query's key
  expression, its nonce and the error's JSON *without* that member (:meth:`ReplySigner.error`).
  A verifying client takes an error only if it verifies (:meth:`ReplyVerifier.error`), so a
  forger can no longer refuse on the service's behalf (deny service); a client that does not
  verify decodes it as before (an unknown member is ignored).
- Liveliness tokens carry no payload and are not signed.

Signed bytes: ``DOMAIN || kind || u32 len(key) || key || u32 len(nonce) || nonce || payload``
with ``kind`` ``r`` (reply), ``e`` (error reply) or ``p`` (publication); the attachment is
``TAG || signature``, for a publication ``TAG || epoch || u64 sequence || signature`` (the
nonce of its signed bytes is ``epoch || u64 sequence``).
Needs the ``cryptography`` package (``pip install 'planner-svc[security]'``), imported only
when a key is loaded.
"""

from __future__ import annotations

import os
import struct
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

from planner_svc.errors import InvalidRequest

DOMAIN = b"planner-svc signed answer v1\0"
TAG = b"ps1:"
NONCE_BYTES = 16
MAX_NONCE = 64
"""Longer query attachments are not used as a nonce (the reply is signed with none)."""
SIG_MEMBER = b',"sig":"'
"""How a signed error reply's signature is appended to its JSON object (module doc)."""
_SIG_TAIL = len(SIG_MEMBER) + 128 + len(b'"}')
EPOCH_BYTES = 8
REQ_TAG = b"as1:"
"""Marks an agent's request signature in a query's attachment, after the nonce."""
_PUB_ID = EPOCH_BYTES + 8
REPLAY_WINDOW = 1024
"""How far behind the newest publication id of its epoch a late one is still taken once."""
REPLAY_EPOCHS = 16
"""Publisher epochs (service processes) whose ids a :class:`ReplayGuard` remembers."""


def _message(kind: bytes, key: str, nonce: bytes, payload: bytes) -> bytes:
    k = key.encode()
    return b"".join(
        (DOMAIN, kind, struct.pack(">I", len(k)), k, struct.pack(">I", len(nonce)), nonce, payload)
    )


def _serialization() -> Any:
    try:
        from cryptography.hazmat.primitives import serialization
    except ImportError:
        raise InvalidRequest(
            "signed answers need the 'cryptography' package: pip install 'planner-svc[security]'"
        ) from None
    return serialization


def _read(path: str | Path, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise InvalidRequest(f"cannot read the {what} {str(path)!r}: {exc.strerror or exc}") from None


def query_nonce(attachment: bytes | None) -> bytes:
    """The nonce a query's attachment carries: all of it, or its first :data:`NONCE_BYTES` if
    a request signature follows (:mod:`planner_svc.bus.agentauth`); empty if none, or if it is
    too long to be one."""
    if attachment is None:
        return b""
    if attachment[NONCE_BYTES : NONCE_BYTES + len(REQ_TAG)] == REQ_TAG:
        return attachment[:NONCE_BYTES]
    return attachment if len(attachment) <= MAX_NONCE else b""


def _attachment(query: Any) -> bytes | None:
    att = query.attachment
    return None if att is None else bytes(att.to_bytes())


def new_nonce() -> bytes:
    """A fresh nonce for one query (it only has to be unpredictable to a forger)."""
    return os.urandom(NONCE_BYTES)


def make_keys() -> tuple[bytes, bytes]:
    """A new Ed25519 key pair as PEM: ``(private, public)``."""
    ser = _serialization()
    from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

    key = Ed25519PrivateKey.generate()
    private = key.private_bytes(ser.Encoding.PEM, ser.PrivateFormat.PKCS8, ser.NoEncryption())
    public = key.public_key().public_bytes(ser.Encoding.PEM, ser.PublicFormat.SubjectPublicKeyInfo)
    return private, public


class ReplySigner:
    """Signs the service's replies and publications (module doc)."""

    def __init__(self, private_pem: bytes) -> None:
        ser = _serialization()
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

        try:
            key = ser.load_pem_private_key(private_pem, password=None)
        except (ValueError, TypeError) as exc:
            raise InvalidRequest(f"not a usable signing key: {exc}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise InvalidRequest("the signing key is not an Ed25519 key (use the one security init writes)")
        self._key = key
        self.epoch = os.urandom(EPOCH_BYTES)
        """This signer's publication epoch (module doc)."""
        self._seq = 0
        self._seq_lock = threading.Lock()
        self._verifier: ReplyVerifier | None = None

    @classmethod
    def from_file(cls, path: str | Path) -> ReplySigner:
        return cls(_read(path, "signing key"))

    def verifier(self) -> ReplyVerifier:
        """The verifier of this key's signatures (replicas, which share the key, check each
        other's replication traffic with it: :mod:`planner_svc.bus.replication`)."""
        if self._verifier is None:
            ser = _serialization()
            pem = self._key.public_key().public_bytes(ser.Encoding.PEM, ser.PublicFormat.SubjectPublicKeyInfo)
            self._verifier = ReplyVerifier(pem)
        return self._verifier

    def reply(self, key: str, nonce: bytes | None, payload: bytes) -> bytes:
        """The attachment of a reply on ``key`` to a query whose attachment was ``nonce``."""
        return TAG + bytes(self._key.sign(_message(b"r", key, query_nonce(nonce), payload)))

    def error(self, key: str, nonce: bytes | None, payload: bytes) -> bytes:
        """The payload of a signed error reply: ``payload`` (one JSON object, as the service
        encodes an ``ErrorReply``) with the signature member appended (module doc)."""
        if not payload.endswith(b"}") or len(payload) < 2:
            raise InvalidRequest("only a JSON object can carry a signature member")
        sig = bytes(self._key.sign(_message(b"e", key, query_nonce(nonce), payload)))
        return payload[:-1] + SIG_MEMBER + sig.hex().encode() + b'"}'

    def error_for_query(self, query: Any, payload: bytes) -> bytes:
        """:meth:`error` for a zenoh ``Query``: signed over its key expression and nonce."""
        return self.error(str(query.key_expr), _attachment(query), payload)

    def publication(self, key: str, payload: bytes) -> bytes:
        """The attachment of a publication on ``key``, with the next publication id."""
        with self._seq_lock:
            self._seq += 1
            pub_id = self.epoch + struct.pack(">Q", self._seq)
        return TAG + pub_id + bytes(self._key.sign(_message(b"p", key, pub_id, payload)))

    def for_query(self, query: Any, key: str, payload: bytes) -> bytes:
        """:meth:`reply` for a zenoh ``Query`` (its attachment is the nonce)."""
        return self.reply(key, _attachment(query), payload)


class ReplyVerifier:
    """Checks signatures with the service's public key (module doc).  Never raises for a bad
    signature: the checks answer ``False``."""

    def __init__(self, public_pem: bytes) -> None:
        ser = _serialization()
        from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

        try:
            key = ser.load_pem_public_key(public_pem)
        except (ValueError, TypeError) as exc:
            raise InvalidRequest(f"not a usable public key: {exc}") from None
        if not isinstance(key, Ed25519PublicKey):
            raise InvalidRequest("the public key is not an Ed25519 key (use the one security init writes)")
        self._key = key

    @classmethod
    def from_file(cls, path: str | Path) -> ReplyVerifier:
        return cls(_read(path, "service public key"))

    def _check(self, message: bytes, attachment: bytes | None) -> bool:
        from cryptography.exceptions import InvalidSignature

        if attachment is None or not attachment.startswith(TAG):
            return False
        try:
            self._key.verify(attachment[len(TAG) :], message)
        except InvalidSignature:
            return False
        return True

    def reply(self, key: str, nonce: bytes, payload: bytes, attachment: bytes | None) -> bool:
        """Whether a reply on ``key`` to the query with ``nonce`` is the service's."""
        return self._check(_message(b"r", key, nonce, payload), attachment)

    def error(self, key: str, nonce: bytes, payload: bytes) -> bytes | None:
        """The error's JSON without its signature member if ``payload`` is an error reply the
        service signed for the query on ``key`` with ``nonce``; else ``None``."""
        if len(payload) <= _SIG_TAIL or not payload.endswith(b'"}'):
            return None
        head, tail = payload[:-_SIG_TAIL], payload[-_SIG_TAIL:]
        if not tail.startswith(SIG_MEMBER):
            return None
        try:
            sig = bytes.fromhex(tail[len(SIG_MEMBER) : -2].decode("ascii"))
        except (ValueError, UnicodeDecodeError):
            return None
        original = head + b"}"
        return original if self._check(_message(b"e", key, nonce, original), TAG + sig) else None

    def publication(self, key: str, payload: bytes, attachment: bytes | None) -> bool:
        """Whether a publication on ``key`` is the service's (fresh or not: :class:`ReplayGuard`)."""
        return self.publication_id(key, payload, attachment) is not None

    def publication_id(self, key: str, payload: bytes, attachment: bytes | None) -> tuple[bytes, int] | None:
        """``(epoch, sequence)`` of a publication on ``key`` the service signed; else ``None``."""
        if attachment is None or len(attachment) <= len(TAG) + _PUB_ID or not attachment.startswith(TAG):
            return None
        pub_id = attachment[len(TAG) : len(TAG) + _PUB_ID]
        sig = attachment[len(TAG) + _PUB_ID :]
        if not self._check(_message(b"p", key, pub_id, payload), TAG + sig):
            return None
        return pub_id[:EPOCH_BYTES], struct.unpack(">Q", pub_id[EPOCH_BYTES:])[0]

    def sample(self, sample: Any, nonce: bytes | None = None) -> bool:
        """Check a zenoh ``Sample``: a reply's (with the query's ``nonce``) or a publication's."""
        if nonce is None:
            return self.sample_id(sample) is not None
        return self.reply(str(sample.key_expr), nonce, bytes(sample.payload.to_bytes()), _attachment(sample))

    def sample_id(self, sample: Any) -> tuple[bytes, int] | None:
        """:meth:`publication_id` of a zenoh ``Sample``."""
        return self.publication_id(
            str(sample.key_expr), bytes(sample.payload.to_bytes()), _attachment(sample)
        )


class ReplayGuard:
    """Accepts each publication id ``(epoch, sequence)`` once (module doc).

    Per epoch: the newest sequence number and a bit map of the :data:`REPLAY_WINDOW` before it
    (an id further behind is refused: too old to tell); at most :data:`REPLAY_EPOCHS` epochs,
    the one heard from least recently forgotten first.  Memory is bounded; the price: an id of
    an epoch this guard never heard of, or has forgotten, is taken (once).  Thread-safe.
    """

    def __init__(self, window: int = REPLAY_WINDOW, epochs: int = REPLAY_EPOCHS) -> None:
        if window < 1 or epochs < 1:
            raise ValueError("a replay guard needs a window and at least one epoch")
        self.window = window
        self.epochs = epochs
        self._seen: OrderedDict[bytes, tuple[int, int]] = OrderedDict()  # epoch -> (newest, bits)
        self._lock = threading.Lock()

    def fresh(self, epoch: bytes, seq: int) -> bool:
        """Whether ``(epoch, seq)`` is new (it is then remembered)."""
        with self._lock:
            known = self._seen.get(epoch)
            if known is None:
                self._seen[epoch] = (seq, 1)
                while len(self._seen) > self.epochs:
                    self._seen.popitem(last=False)
                return True
            newest, bits = known
            if seq > newest:
                bits = ((bits << (seq - newest)) | 1) & ((1 << self.window) - 1)
                newest = seq
            else:
                back = newest - seq
                if back >= self.window or bits >> back & 1:
                    return False  # a duplicate, or too far behind to tell
                bits |= 1 << back
            self._seen[epoch] = (newest, bits)
            self._seen.move_to_end(epoch)
            return True
