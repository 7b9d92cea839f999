"""What signing costs per message: the service's answers, errors and publications (Ed25519),
an agent's signed requests (ECDSA P-256) and the replay checks, side by side in one run.

    python benchmarks/bench_signing.py [--rounds 2000]

Prints medians and p90s in microseconds (one process, no zenoh: the cryptography alone).
Keys come from a throw-away ``security init`` in a temporary directory.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from planner_svc.bus.agentauth import AgentAuthority, RequestSigner, agent_key_path
from planner_svc.bus.signing import ReplayGuard, ReplySigner, ReplyVerifier, new_nonce
from planner_svc.cli.security import security_main

KEY = "planner/agents/r1/next"
ANSWER = b'{"type":"action","agent":"r1","kind":"move","path":["lobby","hall_w","hall_e"]}'
ERROR = b'{"type":"error","code":"no_active_task","message":"no task","agent":"r1"}'


def _time(fn: Callable[[int], object], rounds: int) -> tuple[float, float]:
    out = []
    for i in range(rounds):
        t0 = time.perf_counter()
        fn(i)
        out.append((time.perf_counter() - t0) * 1e6)
    out.sort()
    return statistics.median(out), out[int(0.9 * (len(out) - 1))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=2000)
    rounds = ap.parse_args().rounds
    with tempfile.TemporaryDirectory() as tmp:
        dep = Path(tmp)
        security_main(["init", "--agents", "r1", "--out", str(dep)])
        signer = ReplySigner.from_file(dep / "signing" / "key.pem")
        verifier = ReplyVerifier.from_file(dep / "signing" / "public.pem")
        agent = RequestSigner.from_file(agent_key_path(dep, "r1"))
        authority = AgentAuthority(dep)
        nonce = new_nonce()
        att = signer.reply(KEY, nonce, ANSWER)
        err = signer.error(KEY, nonce, ERROR)
        pub = signer.publication(KEY, ANSWER)
        requests = [agent.attachment(KEY, new_nonce(), ANSWER) for _ in range(rounds)]
        guard = ReplayGuard()
        rows = [
            ("service: sign an answer (Ed25519)", lambda i: signer.reply(KEY, nonce, ANSWER)),
            ("client: verify an answer", lambda i: verifier.reply(KEY, nonce, ANSWER, att)),
            ("service: sign an error reply (in its JSON)", lambda i: signer.error(KEY, nonce, ERROR)),
            ("client: verify an error reply", lambda i: verifier.error(KEY, nonce, err)),
            ("service: sign a publication (with its id)", lambda i: signer.publication(KEY, ANSWER)),
            (
                "client: verify a publication, read its id",
                lambda i: verifier.publication_id(KEY, ANSWER, pub),
            ),
            ("client: replay guard, a new id", lambda i: guard.fresh(b"e" * 8, i + 1)),
            ("agent: sign a request (ECDSA P-256)", lambda i: agent.attachment(KEY, nonce, ANSWER)),
            (
                "service: check a signed request (cached key)",
                lambda i: authority.check("r1", KEY, requests[i], ANSWER, query=True),
            ),
        ]
        print(f"{'operation':<46} {'p50 (us)':>9} {'p90 (us)':>9}   ({rounds} rounds each)")
        for name, fn in rows:
            p50, p90 = _time(fn, rounds)
            print(f"{name:<46} {p50:>9.1f} {p90:>9.1f}")


if __name__ == "__main__":
    main()
