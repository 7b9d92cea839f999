"""Zenoh configurations of a secure deployment: mutual TLS and a default-deny access list.

Identities are certificate common names (``cert_common_names`` in zenoh's access control):
``agent:{name}`` for each agent, ``service:{id}`` for each service replica.  Zenoh cannot
template a name into a rule, so every agent gets its own rules, generated here:

- an agent may get its own ``task`` and ``next``, put its own ``reports``, subscribe to its
  own ``updates``, hold its own liveliness token ``P/live/agents/{name}``; it may read (get,
  subscribe) ``maps``, ``status``, ``voi``, ``knowledge`` and see service liveliness;
- only service identities may declare the agent queryables, publish ``knowledge`` and agent
  ``updates``, answer ``maps``/``status``/``voi``, use ``P/@replica/**`` and hold
  ``P/live/service/**``: they are allowed everything under ``P``;
- everything else is denied (``default_permission: "deny"``).

The router also caps message sizes (``low_pass_filter``) and each agent's report rate
(``downsampling`` of ``P/agents/{name}/reports`` on ingress).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

Json = dict[str, Any]

MAX_MESSAGE = 256 * 1024
"""Largest put, query or reply the router forwards (bytes); a map document is the largest."""
MAX_AGENT_MESSAGE = 16 * 1024
"""Largest message an agent may send (a report or a next-action request is a few hundred bytes)."""
REPORT_RATE_HZ = 20.0
"""Reports per second the router forwards from one agent (on its own reports key)."""


def agent_cn(name: str) -> str:
    return f"agent:{name}"


def fleet_cn(name: str) -> str:
    return f"fleet:{name}"


def service_cn(name: str) -> str:
    return f"service:{name}"


ROUTER_CN = "router"

_NET = {
    "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
}


def _tls(dirpath: str, who: str, *, listen: bool) -> Json:
    ca = f"{dirpath}/ca.pem"
    cert, key = f"{dirpath}/{who}/cert.pem", f"{dirpath}/{who}/key.pem"
    tls: Json = {"root_ca_certificate": ca, "enable_mtls": True}
    if listen:
        tls |= {"listen_certificate": cert, "listen_private_key": key}
    else:
        tls |= {"connect_certificate": cert, "connect_private_key": key, "verify_name_on_connect": True}
    return {"link": {"protocols": ["tls"], "tls": tls}, "shared_memory": {"enabled": False}}


def client_config(dirpath: str, who: str, connect: Sequence[str]) -> Json:
    """A client of the router, authenticating with the certificate in ``dirpath/who``."""
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect), "timeout_ms": 30000, "exit_on_failure": True},
        "listen": {"endpoints": []},
        **_NET,
        "transport": _tls(dirpath, who, listen=False),
    }


def _rule(rid: str, messages: Sequence[str], flows: Sequence[str], keys: Sequence[str]) -> Json:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": list(flows),
        "permission": "allow",
        "key_exprs": list(keys),
    }


def access_control(
    prefix: str, agents: Sequence[str], services: Sequence[str], fleet: str | None = None
) -> Json:
    """The router's ``access_control`` block (module doc).  ``fleet``: one more identity that may
    speak for every agent (a simulator running all agents on one session, as the demo does)."""
    p = prefix
    rules: list[Json] = [
        _rule(
            "service-all",
            [
                "put",
                "delete",
                "declare_subscriber",
                "query",
                "declare_queryable",
                "reply",
                "liveliness_token",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            ["ingress", "egress"],
            [f"{p}/**", f"{p}/@replica/**"],
        ),
        # what every agent may read: gets out, replies back; publications and tokens back
        _rule(
            "agent-read-out",
            ["query", "declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            ["ingress"],
            [f"{p}/maps/*", f"{p}/status", f"{p}/voi/*", f"{p}/knowledge/*", f"{p}/live/service/*"],
        ),
        _rule(
            "agent-read-in",
            ["reply", "put", "declare_queryable", "liveliness_token"],
            ["egress"],
            [f"{p}/maps/*", f"{p}/status", f"{p}/voi/*", f"{p}/knowledge/*", f"{p}/live/service/*"],
        ),
        # the router tells a client which queryables exist: the service declares the agent
        # queryables with a wildcard (``P/agents/*/next``); without this declaration an agent's
        # querier stops reaching the service after its first query.  It reveals no data.
        _rule(
            "agent-see-service",
            ["declare_queryable"],
            ["egress"],
            [f"{p}/agents/*/task", f"{p}/agents/*/next"],
        ),
    ]
    subjects: list[Json] = [{"id": "services", "cert_common_names": [service_cn(s) for s in services]}]
    policies: list[Json] = [
        {"id": "services", "rules": ["service-all"], "subjects": ["services"]},
    ]
    for i, name in enumerate(agents):
        own = f"{p}/agents/{name}"
        out, back = f"agent{i}-out", f"agent{i}-in"
        rules.append(_rule(f"{out}-get", ["query"], ["ingress"], [f"{own}/task", f"{own}/next"]))
        rules.append(_rule(f"{out}-put", ["put"], ["ingress"], [f"{own}/reports"]))
        rules.append(_rule(f"{out}-sub", ["declare_subscriber"], ["ingress"], [f"{own}/updates"]))
        rules.append(_rule(f"{out}-live", ["liveliness_token"], ["ingress"], [f"{p}/live/agents/{name}"]))
        rules.append(
            _rule(f"{back}-reply", ["reply", "declare_queryable"], ["egress"], [f"{own}/task", f"{own}/next"])
        )
        rules.append(_rule(f"{back}-put", ["put"], ["egress"], [f"{own}/updates"]))
        cns = [agent_cn(name), *([fleet_cn(fleet)] if fleet else [])]
        subjects.append({"id": f"agent{i}", "cert_common_names": cns})
        policies.append(
            {
                "id": f"agent{i}",
                "rules": [
                    "agent-read-out",
                    "agent-read-in",
                    "agent-see-service",
                    *(f"{out}-{k}" for k in ("get", "put", "sub", "live")),
                    f"{back}-reply",
                    f"{back}-put",
                ],
                "subjects": [f"agent{i}"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def router_config(
    dirpath: str,
    listen: Sequence[str],
    prefix: str,
    agents: Sequence[str],
    services: Sequence[str],
    fleet: str | None = None,
) -> Json:
    """The router: mutual TLS only, the access list, size and report-rate limits."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        **_NET,
        "transport": _tls(dirpath, "router", listen=True),
        "adminspace": {"enabled": False},
        "access_control": access_control(prefix, agents, services, fleet),
        "low_pass_filter": [
            {
                "id": "all-messages",
                "messages": ["put", "query", "reply"],
                "flows": ["ingress", "egress"],
                "key_exprs": ["**", f"{prefix}/@replica/**"],
                "size_limit": MAX_MESSAGE,
            },
        ],
        "downsampling": [
            {
                "id": "agent-reports",
                "flows": ["ingress"],
                "messages": ["put"],
                "rules": [
                    {"key_expr": f"{prefix}/agents/{name}/reports", "freq": REPORT_RATE_HZ} for name in agents
                ],
            }
        ]
        if agents
        else [],
    }
