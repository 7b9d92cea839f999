"""docker-compose.yml, checked without Docker: its structure, its zenoh configs, and the same
configs working with a Python router-mode session standing in for zenohd."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path
from typing import Any

import pytest
import yaml
import zenoh

from planner_svc.bus.commands import demo_main, demo_parser, serve_parser
from planner_svc.bus.config import close_session
from planner_svc.bus.service import PlannerService
from planner_svc.client import status

from .conftest import OFFICE, endpoint, free_port, wait_for_service

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = yaml.safe_load((ROOT / "docker-compose.yml").read_text())


def mounts(service: str) -> dict[str, Path]:
    """container path -> host file, for every bind mount of ``service``."""
    out = {}
    for v in COMPOSE["services"][service].get("volumes", []):
        host, container, *_ = v.split(":")
        out[container] = (ROOT / host).resolve()
    return out


def config_file(service: str) -> Path:
    (path,) = [p for c, p in mounts(service).items() if c.endswith(".json5")]
    return path


def test_compose_structure() -> None:
    s = COMPOSE["services"]
    assert set(s) == {"router", "planner", "agents"}
    version = importlib.metadata.version("eclipse-zenoh")
    assert s["router"]["image"] == f"eclipse/zenoh:{version}"
    cmd = s["router"]["command"]
    assert isinstance(cmd, list) and cmd[0].startswith("-") and not any("zenohd" in c for c in cmd)
    assert cmd[cmd.index("-c") + 1] in mounts("router")
    assert all(p.startswith("127.0.0.1:") for p in s["router"]["ports"])  # host loopback only
    assert s["planner"]["build"] == "." and (ROOT / "Dockerfile").is_file()
    assert s["agents"]["image"] == s["planner"]["image"]
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["planner-svc"]' in dockerfile
    assert f"ARG ZENOH_VERSION={version}" in dockerfile  # the binding matches the router
    serve = s["planner"]["command"]
    assert serve[0] == "serve"
    args = serve_parser().parse_args(serve[1:])  # the container command is a valid invocation
    assert args.config in mounts("planner")
    demo = s["agents"]["command"]
    assert demo[0] == "demo"
    dargs = demo_parser().parse_args(demo[1:])
    assert dargs.no_service and dargs.config in mounts("agents") and dargs.prefix == args.prefix
    for name in s:
        for path in mounts(name).values():
            assert path.is_file(), path


@pytest.mark.parametrize("service", ["router", "planner", "agents"])
def test_mounted_configs_parse_as_zenoh_configs(service: str) -> None:
    c = zenoh.Config.from_file(config_file(service))
    assert c.get_json("scouting/multicast/enabled") == "false"
    mode = c.get_json("mode").strip('"')
    assert mode == ("router" if service == "router" else "client")
    if service != "router":
        assert c.get_json("connect/endpoints") == '["tcp/router:7447"]'
        assert c.get_json("listen/endpoints") == "[]"


def rewritten(service: str, tmp: Path, port: int) -> Path:
    """The mounted config with its endpoints moved to a free loopback port."""
    text = config_file(service).read_text()
    for old in ("tcp/0.0.0.0:7447", "tcp/router:7447"):
        text = text.replace(old, endpoint(port))
    path = tmp / f"{service}.json5"
    path.write_text(text)
    return path


def test_the_configs_work_with_a_python_router(tmp_path: Path, capsys: Any) -> None:
    port = free_port()
    prefix = COMPOSE["services"]["planner"]["command"][
        COMPOSE["services"]["planner"]["command"].index("--prefix") + 1
    ]
    router = zenoh.open(zenoh.Config.from_file(rewritten("router", tmp_path, port)))
    service_session = None
    svc = None
    try:
        service_session = zenoh.open(zenoh.Config.from_file(rewritten("planner", tmp_path, port)))
        svc = PlannerService(service_session, prefix=prefix).start()
        svc.load_map("office", OFFICE.spec)
        wait_for_service(service_session, prefix)
        demo = list(COMPOSE["services"]["agents"]["command"][1:])
        demo[demo.index("--config") + 1] = str(rewritten("agents", tmp_path, port))
        assert demo_main(demo) == 0  # the agents container's command, against this router
        out = capsys.readouterr().out
        assert out.count("arrived") >= 3 and "announced" in out
        assert len(status(service_session, prefix=prefix).fleet.agents) == 3
    finally:
        if svc is not None:
            svc.close()
        if service_session is not None:
            close_session(service_session)
        close_session(router)
