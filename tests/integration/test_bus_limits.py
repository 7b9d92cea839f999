"""Bus payloads over the bounds (issue 15, item 6) on a real service: a typed error reply that
names the bound, and the service keeps serving (before: a RecursionError, no reply)."""

from __future__ import annotations

import msgspec

from planner_svc.client import PlannerClient, status
from planner_svc.messages import ErrorReply
from planner_svc.model.limits import DEFAULT_LIMITS

from .conftest import running_service


def test_deep_and_large_requests_get_limit_exceeded_and_the_service_keeps_serving(prefix: str) -> None:
    deep = b"[" * 20_000 + b"]" * 20_000  # (under max_payload_bytes: the depth bound answers)
    with running_service(prefix) as r:
        s = r.agents

        def raw(k: str, payload: bytes) -> ErrorReply:
            (reply,) = list(s.get(k, payload=payload, timeout=10))
            assert reply.err is not None, reply.ok
            return msgspec.json.decode(reply.err.payload.to_bytes(), type=ErrorReply)

        e = raw(f"{prefix}/agents/r1/task", b'{"map":' + deep + b',"type":"assign"}')
        assert e.code == "limit_exceeded" and "max_json_depth" in e.message, e
        deeper = b"[" * 100_000 + b"]" * 100_000  # the reproducer: over both bounds
        e = raw(f"{prefix}/agents/r1/task", b'{"map":' + deeper + b',"type":"assign"}')
        assert e.code == "limit_exceeded" and "max_payload_bytes" in e.message, e
        big = b'{"type":"next","at":"' + b"a" * DEFAULT_LIMITS.max_payload_bytes + b'"}'
        e = raw(f"{prefix}/agents/r1/next", big)
        assert e.code == "limit_exceeded" and "max_payload_bytes" in e.message, e
        with PlannerClient(s, "r1", prefix=prefix, timeout=10) as c:
            assert c.assign("office", "lobby", "lab").summary.status == "solved"
        assert status(s, prefix=prefix).state == "serving"
