"""Zenoh config defaults and the key-expression contract."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planner_svc.bus.config import make_config
from planner_svc.bus.keys import Keys
from planner_svc.errors import BusConfigError, InvalidRequest


def get(c: object, key: str) -> object:
    return json.loads(c.get_json(key))  # type: ignore[attr-defined]


@pytest.mark.parametrize("mode", ["peer", "router", "client"])
def test_defaults_are_loopback_without_multicast(mode: str) -> None:
    c = make_config(mode=mode, env={})
    assert get(c, "mode") == mode
    assert get(c, "scouting/multicast/enabled") is False
    assert get(c, "transport/shared_memory/enabled") is False
    if mode == "client":
        assert get(c, "listen/endpoints") == []
        assert get(c, "connect/endpoints") == ["tcp/127.0.0.1:7447"]
    else:
        assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
        assert get(c, "connect/endpoints") == []


def test_a_config_file_or_zenoh_config_is_used_as_written(tmp_path: Path) -> None:
    f = tmp_path / "z.json5"
    f.write_text(
        '{mode: "peer", listen: {endpoints: ["tcp/127.0.0.1:9999"]}, scouting: {multicast: {enabled: false}}}'
    )
    c = make_config(env={"ZENOH_CONFIG": str(f)})
    assert get(c, "listen/endpoints") == ["tcp/127.0.0.1:9999"]
    assert get(c, "transport/shared_memory/enabled") is True  # the file did not say: zenoh's default
    c = make_config(config_file=str(f), connect=["tcp/127.0.0.1:1"], env={})
    assert get(c, "connect/endpoints") == ["tcp/127.0.0.1:1"]


def test_bad_configs_are_typed_errors(tmp_path: Path) -> None:
    with pytest.raises(BusConfigError):
        make_config(config_file=str(tmp_path / "missing.json5"), env={})
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: 3")
    with pytest.raises(BusConfigError) as info:
        make_config(config_file=str(bad), env={})
    assert info.value.code == "bus_config"
    with pytest.raises(BusConfigError):
        make_config(mode="satellite", env={})
    with pytest.raises(BusConfigError):
        make_config(listen=["nonsense"], env={})


def test_key_contract() -> None:
    k = Keys("fleet/a")
    assert k.next("r1") == "fleet/a/agents/r1/next"
    assert k.task("r1") == "fleet/a/agents/r1/task"
    assert k.reports("r1") == "fleet/a/agents/r1/reports"
    assert k.updates("r1") == "fleet/a/agents/r1/updates"
    assert k.knowledge("office") == "fleet/a/knowledge/office"
    assert k.map("office") == "fleet/a/maps/office"
    assert k.status == "fleet/a/status"
    assert k.live_agent("r1") == "fleet/a/live/agents/r1"
    assert k.live_service("s") == "fleet/a/live/service/s"
    assert k.all_agents("next") == "fleet/a/agents/*/next"
    assert k.chunk("fleet/a/agents/r1/next", 1) == "r1"
    for bad in ("fleet/b/agents/r1/next", "fleet/a/agents/*/next", "fleet/a"):
        with pytest.raises(InvalidRequest):
            k.chunk(bad, 1)
    for prefix in ("", "/x", "x/", "a//b", "a/*", "@a"):
        with pytest.raises(InvalidRequest):
            Keys(prefix)
    with pytest.raises(InvalidRequest):
        k.next("a/b")
