"""The Foxglove live view (``serve --foxglove-port``): a WebSocket client speaking the Foxglove
WebSocket protocol (subprotocol ``foxglove.sdk.v1``: serverInfo, advertise, subscribe, binary message
data) receives ``foxglove.SceneUpdate`` messages that validate against Foxglove's own published
schema (``@foxglove/schemas``, through Node as in ``test_record_js``), showing what the engine's
own outputs say.  Skipped without the optional SDK (``planner-svc[foxglove]``)."""

from __future__ import annotations

import asyncio
import json
import struct
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from planner_svc.messages import Action, PlanUpdate, SendReply, SendUpdate
from planner_svc.record.scene import SCENE_SCHEMA, SCENE_TOPIC
from tests.integration.test_record_js import foxglove_schema, js_dir  # noqa: F401 (a fixture)
from tests.unit.record.test_record_writer import fleet_run

pytest.importorskip("foxglove", reason="the live view needs planner-svc[foxglove] (foxglove-sdk)")
websockets = pytest.importorskip("websockets", reason="the test's client needs websockets")

SUBPROTOCOL = "foxglove.sdk.v1"  # (the SDK 0.30 subprotocol; Lichtblick and Foxglove offer it)


async def _subscribe_and_receive(port: int, feed: Any, done: Any) -> tuple[dict[str, Any], list[bytes]]:
    """Connect, find the scene channel in the server's advertise, subscribe, then ``feed()``
    the events; the advertised channel and the payloads received until ``done(payloads)``."""
    from websockets.asyncio.client import connect

    async with connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        channel = None
        while channel is None:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if msg.get("op") == "advertise":
                for ch in msg["channels"]:
                    if ch["topic"] == SCENE_TOPIC:
                        channel = ch
        sub = {"op": "subscribe", "subscriptions": [{"id": 7, "channelId": channel["id"]}]}
        await ws.send(json.dumps(sub))
        await asyncio.sleep(0.3)  # (the subscription reaches the server before the events start)
        await asyncio.get_running_loop().run_in_executor(None, feed)
        payloads: list[bytes] = []
        while not done(payloads):
            data = await asyncio.wait_for(ws.recv(), 20)
            if isinstance(data, bytes) and data[0] == 0x01:  # MessageData
                sub_id, _t = struct.unpack_from("<IQ", data, 1)
                assert sub_id == 7
                payloads.append(data[13:])
        return channel, payloads


def _last_actions(d: Any, n: int) -> dict[str, Action]:
    """Each agent's latest action among the first ``n`` events' outputs (the engine's own)."""
    last: dict[str, Action] = {}
    for outs in d.outputs[:n]:
        for o in outs:
            if isinstance(o, SendReply) and isinstance(o.answer, Action):
                last[o.answer.agent] = o.answer
            elif isinstance(o, SendUpdate) and isinstance(o.update, PlanUpdate):
                last[o.update.agent] = o.update.action
    return last


def _state(payloads: list[bytes]) -> dict[str, dict[str, Any]]:
    seen: dict[str, dict[str, Any]] = {}
    for p in payloads:
        for e in json.loads(p)["entities"]:
            seen[e["id"]] = e
    return seen


def _shows(payloads: list[bytes], last: dict[str, Action]) -> bool:
    """Whether the updates so far show every agent where its latest action put it."""
    seen = _state(payloads)
    for agent, a in last.items():
        e = seen.get(f"agent/{agent}")
        if e is None or {kv["key"]: kv["value"] for kv in e["metadata"]}.get("at") != a.at:
            return False
    return "map/office" in seen


def test_a_viewer_subscribes_and_sees_the_fleet(js_dir: Path) -> None:  # noqa: F811
    """Events applied while a viewer watches, in two halves: after each, the updates received
    show every agent where the engine's answers so far put it; each validates."""
    from planner_svc.bus.foxglove_live import LiveScene

    official = foxglove_schema(js_dir, "SceneUpdate")
    validator = jsonschema.Draft202012Validator(official)
    d = fleet_run()
    half = len(d.events) // 2
    pairs = list(zip(d.events, d.outputs, strict=True))
    live = LiveScene(0)
    got: list[bytes] = []
    try:
        assert live.port > 0

        def feed() -> None:
            for ev, outs in pairs[:half]:
                live(ev, outs, None)

        def first_half(payloads: list[bytes]) -> bool:
            return _shows(payloads, _last_actions(d, half))

        channel, payloads = asyncio.run(_subscribe_and_receive(live.port, feed, first_half))
        got += payloads
        assert channel["schemaName"] == SCENE_SCHEMA and channel["encoding"] == "json"
        assert channel["schemaEncoding"] == "jsonschema"

        def feed2() -> None:
            for ev, outs in pairs[half:]:
                live(ev, outs, None)

        def everything(payloads: list[bytes]) -> bool:
            return _shows(payloads, _last_actions(d, len(pairs)))

        _channel, payloads = asyncio.run(_subscribe_and_receive(live.port, feed2, everything))
        got += payloads
        ours = json.loads(channel["schema"])
        for p in got:
            doc = json.loads(p)
            errors = [e.message for e in validator.iter_errors(doc)]
            assert not errors, errors[:3]
            jsonschema.validate(doc, ours)
        seen = _state(got)
        assert {"map/office", "map/office/switches", "map/figure2"} <= set(seen)
    finally:
        live.close()


def test_a_late_viewer_gets_the_whole_state_first(js_dir: Path) -> None:  # noqa: F811
    """Events applied before anyone watched: a viewer that subscribes then receives the whole
    state at once (every map and every agent, as the engine's last answers put them)."""
    from planner_svc.bus.foxglove_live import LiveScene

    d = fleet_run()
    last = _last_actions(d, len(d.events))
    live = LiveScene(0)
    try:
        for ev, outs in zip(d.events, d.outputs, strict=True):
            live(ev, outs, None)
        _channel, (first,) = asyncio.run(
            _subscribe_and_receive(live.port, lambda: None, lambda payloads: len(payloads) >= 1)
        )
        doc = json.loads(first)
        ids = [e["id"] for e in doc["entities"]]
        assert {"map/office", "map/figure2"} <= set(ids)
        for agent, a in last.items():
            (e,) = [e for e in doc["entities"] if e["id"] == f"agent/{agent}"]
            assert {kv["key"]: kv["value"] for kv in e["metadata"]}["at"] == a.at
        official = jsonschema.Draft202012Validator(foxglove_schema(js_dir, "SceneUpdate"))
        assert not list(official.iter_errors(doc))
    finally:
        live.close()


def test_the_server_binds_loopback_only() -> None:
    import socket

    from planner_svc.bus.foxglove_live import HOST, LiveScene

    live = LiveScene(0)
    try:
        assert HOST == "127.0.0.1"
        # reachable on loopback; the address it is bound to is not the wildcard
        with socket.create_connection(("127.0.0.1", live.port), timeout=5):
            pass
        import subprocess

        out = subprocess.run(["ss", "-ltn"], capture_output=True, text=True, check=False).stdout
        mine = [line for line in out.splitlines() if f":{live.port} " in line]
        if mine:  # (ss is there: the listening socket is 127.0.0.1 only)
            assert all("127.0.0.1:" in line for line in mine), mine
    finally:
        live.close()


def test_bad_or_taken_ports_are_typed_errors() -> None:
    """``--foxglove-port`` out of range: a usage error before anything starts; a port in use:
    ``error [io]`` from the live view, exit 2 (the SDK's own error is named)."""
    import socket

    from planner_svc.bus.foxglove_live import LiveScene
    from planner_svc.cli import main

    for bad in ("70000", "-1", "http"):
        assert main(["serve", "--foxglove-port", bad, "--no-record"]) == 2
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        with pytest.raises(OSError, match=r"cannot serve the Foxglove live view on 127\.0\.0\.1"):
            LiveScene(s.getsockname()[1])
