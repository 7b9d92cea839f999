"""Signed requests: the service can tell agent X's requests from anyone else's (issue 16).

Why signatures and not the transport's identity: in eclipse-zenoh 1.10 (Python) a
``Query`` or ``Sample`` tells its receiver nothing authenticated about who sent it.
``Query.source_info`` / ``Sample.source_info`` (unstable) are whatever the *sender* passed as
``source_info=`` to ``get``/``put`` (``None`` by default): a claim, not an identity.
``Session.info().links()`` does give each link's ``auth_identifier`` (the TLS certificate's or
the user name of a *directly connected* node), but the service is a client of a router: its one
link is the router's, and a query crosses that link whoever asked it.  So the only identity
check the service can make of its own is cryptographic: an agent signs what it sends with the
ECDSA key ``planner-svc security init`` gave it (``DIR/agent-{name}/key.pem``), and a service
run as ``serve --require-signed DIR`` refuses (``unauthenticated``) any request on
``P/agents/X/{task,next}`` or report on ``P/agents/X/reports`` not signed by X's key -- whose
certificate (``DIR/agent-X/cert.pem``) must be issued by the deployment's CA (``DIR/ca.pem``)
to ``agent:X``.  The router's access list (mutual TLS, per-agent rules) stops the same
forgeries earlier; this holds on a router that is not ours.

What is signed: ``DOMAIN || "q" || u32 len(key) || key || u32 len(id) || id || payload`` where
``key`` is the key expression asked or put on and ``id`` is ``nonce || epoch || u64 sequence``:
the query's 16-byte nonce (empty for a report), the signer's random 8-byte epoch (one per
client process) and its request count.  The attachment: a query's is ``nonce || REQ_TAG ||
epoch || sequence || DER signature`` (the nonce first, so that the service's signed answer
binds it as before: :func:`planner_svc.bus.signing.query_nonce`); a report's the same without
the nonce.  The service takes each ``(epoch, sequence)`` of an agent once
(:class:`~planner_svc.bus.signing.ReplayGuard`): a captured request sent again is refused.

Limits: a request replayed from an epoch the service never heard of or has forgotten (16 per
agent; 4096 agents) is taken once, as is one after a service restart or a failover (each
replica keeps its own memory of request ids, and followers do not see the queries).  The certificate's
validity dates are not checked here (no clock: mutual TLS checks them at connect).
Revocation is removing ``DIR/agent-X/`` and restarting the service (keys are cached).
Needs the ``cryptography`` package.
"""

from __future__ import annotations

import os
import struct
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

from planner_svc.bus.signing import DOMAIN, EPOCH_BYTES, NONCE_BYTES, REQ_TAG, ReplayGuard, _serialization
from planner_svc.errors import InvalidRequest, Unauthenticated

MAX_AGENTS = 4096
"""Agents whose public key and replay state the service keeps (least recently heard out)."""
_ID = EPOCH_BYTES + 8


def _message(key: str, ident: bytes, payload: bytes) -> bytes:
    k = key.encode()
    return b"".join(
        (DOMAIN, b"q", struct.pack(">I", len(k)), k, struct.pack(">I", len(ident)), ident, payload)
    )


def agent_key_path(directory: str | Path, agent: str) -> Path:
    """Where ``security init`` puts ``agent``'s private key."""
    return Path(directory) / f"agent-{agent}" / "key.pem"


class RequestSigner:
    """Signs one agent's requests and reports with its ECDSA key (module doc)."""

    def __init__(self, private_pem: bytes) -> None:
        ser = _serialization()
        from cryptography.hazmat.primitives.asymmetric import ec

        try:
            key = ser.load_pem_private_key(private_pem, password=None)
        except (ValueError, TypeError) as exc:
            raise InvalidRequest(f"not a usable agent key: {exc}") from None
        if not isinstance(key, ec.EllipticCurvePrivateKey):
            raise InvalidRequest("the agent key is not an ECDSA key (use the one security init writes)")
        self._key = key
        self.epoch = os.urandom(EPOCH_BYTES)
        self._seq = 0
        self._lock = threading.Lock()

    @classmethod
    def from_file(cls, path: str | Path) -> RequestSigner:
        try:
            return cls(Path(path).read_bytes())
        except OSError as exc:
            raise InvalidRequest(f"cannot read the agent key {str(path)!r}: {exc.strerror or exc}") from None

    def attachment(self, key: str, nonce: bytes, payload: bytes) -> bytes:
        """The attachment of a query (``nonce``: its 16 bytes) or report (``b""``) on ``key``."""
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec

        if len(nonce) not in (0, NONCE_BYTES):
            raise InvalidRequest(f"a request nonce has {NONCE_BYTES} bytes")
        with self._lock:
            self._seq += 1
            ident = self.epoch + struct.pack(">Q", self._seq)
        sig = self._key.sign(_message(key, nonce + ident, payload), ec.ECDSA(hashes.SHA256()))
        return nonce + REQ_TAG + ident + bytes(sig)


class AgentAuthority:
    """The service's check of signed requests (module doc): agents' certificates from a
    ``security init`` directory, read when an agent is first heard from."""

    def __init__(self, directory: str | Path) -> None:
        _serialization()  # (a typed error without the cryptography package)
        from cryptography import x509

        self.directory = Path(directory)
        try:
            self._ca = x509.load_pem_x509_certificate((self.directory / "ca.pem").read_bytes())
        except OSError as exc:
            raise InvalidRequest(f"cannot read {self.directory / 'ca.pem'}: {exc.strerror or exc}") from None
        except ValueError as exc:
            raise InvalidRequest(f"{self.directory / 'ca.pem'} is not a certificate: {exc}") from None
        self._agents: OrderedDict[str, tuple[Any, ReplayGuard]] = OrderedDict()
        self._lock = threading.Lock()
        self.refused = 0
        """Requests and reports refused as not signed by the agent they name."""

    def _agent(self, agent: str) -> tuple[Any, ReplayGuard]:
        with self._lock:
            known = self._agents.get(agent)
            if known is not None:
                self._agents.move_to_end(agent)
                return known
        fresh: tuple[Any, ReplayGuard] = (self._public_key(agent), ReplayGuard())
        with self._lock:
            known = self._agents.setdefault(agent, fresh)  # (another thread may have been first)
            while len(self._agents) > MAX_AGENTS:
                self._agents.popitem(last=False)
        return known

    def _public_key(self, agent: str) -> Any:
        from cryptography import x509
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import NameOID

        path = self.directory / f"agent-{agent}" / "cert.pem"
        try:
            cert = x509.load_pem_x509_certificate(path.read_bytes())
            cert.verify_directly_issued_by(self._ca)
        except OSError:
            raise Unauthenticated(f"agent {agent!r} has no certificate in the deployment") from None
        except (ValueError, TypeError, InvalidSignature) as exc:
            raise Unauthenticated(
                f"agent {agent!r}'s certificate is not the deployment CA's: {exc}"
            ) from None
        names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
        if names != [f"agent:{agent}"]:
            raise Unauthenticated(f"the certificate for agent {agent!r} names {names!r}")
        key = cert.public_key()
        if not isinstance(key, ec.EllipticCurvePublicKey):
            raise Unauthenticated(f"agent {agent!r}'s certificate has no ECDSA key")
        return key

    def check(self, agent: str, key: str, attachment: Any, payload: bytes | None, *, query: bool) -> None:
        """Raise ``Unauthenticated`` unless ``payload`` on ``key`` is signed by ``agent`` and
        its id was not seen before (module doc); ``attachment``: the query's or sample's (zenoh
        ``ZBytes``, bytes or ``None``); ``query``: a get (with a nonce) or a report."""
        att = (
            attachment
            if attachment is None or isinstance(attachment, bytes)
            else bytes(attachment.to_bytes())
        )
        try:
            self._check(agent, key, att, payload or b"", query)
        except Unauthenticated:
            with self._lock:
                self.refused += 1
            raise

    def _check(self, agent: str, key: str, att: bytes | None, payload: bytes, query: bool) -> None:
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec

        nonce_len = NONCE_BYTES if query else 0
        head = nonce_len + len(REQ_TAG)
        if att is None or len(att) <= head + _ID or att[nonce_len:head] != REQ_TAG:
            raise Unauthenticated(f"not signed by agent {agent!r} (this service requires signed requests)")
        public, guard = self._agent(agent)
        nonce, ident, sig = att[:nonce_len], att[head : head + _ID], att[head + _ID :]
        try:
            public.verify(sig, _message(key, nonce + ident, payload), ec.ECDSA(hashes.SHA256()))
        except (InvalidSignature, ValueError):
            raise Unauthenticated(f"not signed by agent {agent!r}") from None
        if not guard.fresh(ident[:EPOCH_BYTES], struct.unpack(">Q", ident[EPOCH_BYTES:])[0]):
            raise Unauthenticated(f"a request of agent {agent!r} sent again (a replay)")
