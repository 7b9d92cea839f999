"""``planner-svc security``: generate a secure zenoh deployment (CA, certificates, configs).

::

    planner-svc security init --agents r1,r2 --out DIR [--replicas svc-1,svc-2] [--prefix P]
        [--router-host HOST ...] [--listen ENDPOINT ...] [--path-in-config PATH]
    planner-svc security add-agent NAME --out DIR

``DIR`` receives ``ca.pem`` and ``ca.key`` (keep the key offline once the deployment is made),
``router/``, ``service-{id}/``, ``agent-{name}/`` and with ``--fleet NAME`` ``fleet-NAME/``
(each ``cert.pem`` + ``key.pem``), the zenoh configs ``router.json5``, ``service-{id}.json5``,
``agent-{name}.json5`` (and ``fleet-NAME.json5``),
``signing/key.pem`` and ``signing/public.pem`` (the service signs its answers with the key,
``serve --sign-key``; agents verify them with the public key: :mod:`planner_svc.bus.signing`) and
``deployment.json`` (what ``add-agent`` needs to regenerate the router's access list).
Errors: ``error [code]: message``, exit 2.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any

from planner_svc.bus import signing
from planner_svc.cli.common import Parser, run
from planner_svc.errors import InvalidRequest
from planner_svc.names import check_id
from planner_svc.security import configs, pki

MANIFEST = "deployment.json"


def _split(text: str, what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    for n in names:
        check_id(n, what)
    if len(set(names)) != len(names):
        raise InvalidRequest(f"duplicate {what} in {text!r}")
    return names


def _write(path: Path, data: bytes, *, secret: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _write_json(path: Path, obj: Any) -> None:
    _write(path, (json.dumps(obj, indent=2) + "\n").encode())


def _leaf(out: Path, ca: pki.Pem, who: str, cn: str, **kw: Any) -> None:
    pem = pki.issue(ca, cn, **kw)
    _write(out / who / "cert.pem", pem.cert)
    _write(out / who / "key.pem", pem.key, secret=True)


def _write_configs(out: Path, m: dict[str, Any]) -> None:
    base = m["path_in_config"]
    _write_json(
        out / "router.json5",
        configs.router_config(base, m["listen"], m["prefix"], m["agents"], m["replicas"], m.get("fleet")),
    )
    for s in m["replicas"]:
        _write_json(out / f"service-{s}.json5", configs.client_config(base, f"service-{s}", m["connect"]))
    for a in m["agents"]:
        _write_json(out / f"agent-{a}.json5", configs.client_config(base, f"agent-{a}", m["connect"]))
    if m.get("fleet"):
        f = m["fleet"]
        _write_json(out / f"fleet-{f}.json5", configs.client_config(base, f"fleet-{f}", m["connect"]))


def init(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if (out / MANIFEST).exists() and not args.force:
        raise InvalidRequest(f"{out} already holds a deployment (use add-agent, or --force to replace it)")
    agents = _split(args.agents, "agent id") if args.agents else []
    replicas = _split(args.replicas, "service id")
    if not replicas:
        raise InvalidRequest("--replicas names no service replica")
    hosts = args.router_host or ["127.0.0.1", "localhost"]
    port = args.port
    listen = args.listen or [f"tls/127.0.0.1:{port}"]
    connect = [f"tls/{hosts[0]}:{port}"]
    m = {
        "prefix": args.prefix,
        "agents": agents,
        "replicas": replicas,
        "listen": listen,
        "connect": connect,
        "router_hosts": hosts,
        "path_in_config": args.path_in_config or str(out.resolve()),
        "fleet": check_id(args.fleet, "fleet id") if args.fleet else None,
    }
    from planner_svc.bus.keys import Keys

    Keys(args.prefix)  # validates the prefix
    ca = pki.make_ca("planner-svc deployment CA")
    _write(out / "ca.pem", ca.cert)
    _write(out / "ca.key", ca.key, secret=True)
    ips = [h for h in hosts if h.replace(".", "").isdigit() or ":" in h]
    dns = [h for h in hosts if h not in ips]
    _leaf(out, ca, "router", configs.ROUTER_CN, dns=dns, ips=ips)
    for s in replicas:
        _leaf(out, ca, f"service-{s}", configs.service_cn(s))
    for a in agents:
        _leaf(out, ca, f"agent-{a}", configs.agent_cn(a))
    if m["fleet"]:
        _leaf(out, ca, f"fleet-{m['fleet']}", configs.fleet_cn(m["fleet"]))
    private, public = signing.make_keys()
    _write(out / "signing" / "key.pem", private, secret=True)
    _write(out / "signing" / "public.pem", public)
    _write_configs(out, m)
    _write_json(out / MANIFEST, m)
    print(f"wrote a deployment for {len(agents)} agent(s) and {len(replicas)} replica(s) to {out}")
    return 0


def add_agent(args: argparse.Namespace) -> int:
    out = Path(args.out)
    try:
        m = json.loads((out / MANIFEST).read_text())
        ca = pki.Pem((out / "ca.pem").read_bytes(), (out / "ca.key").read_bytes())
    except FileNotFoundError as exc:
        raise InvalidRequest(
            f"{out} holds no deployment ({exc.filename} missing): run security init"
        ) from None
    except ValueError as exc:
        raise InvalidRequest(f"{out / MANIFEST} is not valid JSON: {exc}") from None
    name = args.name
    check_id(name, "agent id")
    if name in m["agents"]:
        raise InvalidRequest(f"agent {name!r} is already in the deployment")
    _leaf(out, ca, f"agent-{name}", configs.agent_cn(name))
    m["agents"] = [*m["agents"], name]
    _write_configs(out, m)
    _write_json(out / MANIFEST, m)
    print(f"added agent {name}; restart the router with the new {out / 'router.json5'}")
    return 0


def parser() -> Parser:
    ap = Parser(
        prog="planner-svc security",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.HelpFormatter,  # its help texts state their defaults themselves
    )
    sub = ap.add_subparsers(dest="action", required=True, parser_class=Parser)
    plain = argparse.HelpFormatter
    i = sub.add_parser(
        "init", help="a CA, certificates and zenoh configs (mTLS + access control)", formatter_class=plain
    )
    i.add_argument("--agents", default="", help="comma-separated agent ids")
    i.add_argument("--replicas", default="svc-1", help="comma-separated service replica ids (default svc-1)")
    i.add_argument("--out", required=True, help="output directory")
    i.add_argument("--prefix", default="planner", help="key prefix P (default planner)")
    i.add_argument("--port", type=int, default=7447, help="router port (default 7447)")
    i.add_argument(
        "--router-host",
        action="append",
        help="name or address clients dial (repeatable; the first is used in the client configs;"
        " default 127.0.0.1 and localhost)",
    )
    i.add_argument("--listen", action="append", help="router listen endpoint (default tls/127.0.0.1:PORT)")
    i.add_argument(
        "--path-in-config",
        help="where DIR is seen by the processes using the configs (for example a container mount)",
    )
    i.add_argument(
        "--fleet",
        metavar="NAME",
        help="also a certificate fleet-NAME that may speak for every agent (a simulator such as"
        " `planner-svc demo`, which runs all agents on one session; not for real robots)",
    )
    i.add_argument("--force", action="store_true", help="replace an existing deployment in DIR")
    i.set_defaults(func=init)
    a = sub.add_parser(
        "add-agent", help="a certificate, config and access rules for one more agent", formatter_class=plain
    )
    a.add_argument("name")
    a.add_argument("--out", required=True, help="the deployment directory")
    a.set_defaults(func=add_agent)
    return ap


def security_main(argv: list[str] | None = None) -> int:
    """``planner-svc security ARGV``; returns the exit code (errors: ``error [code]: message``, 2)."""
    return run(_security, argv)


def _security(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    return int(args.func(args))
