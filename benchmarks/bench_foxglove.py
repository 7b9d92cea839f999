"""Benchmark the Foxglove live view (``serve --foxglove-port``); prints a markdown table.

Two ``planner-svc serve`` processes at once (real command, loopback, multicast scouting off,
neither records): one plain, one with ``--foxglove-port`` and a viewer connected and
subscribed to ``/planner/scene`` (a WebSocket client speaking the Foxglove protocol, in this
process, counting the scene messages it receives).  One client walks the same task on each in
alternating blocks (``bench_record.alternate``), so both see the same machine load: next-action
latency (median, p90, p99) of each and the ratio of the medians, per round of fresh processes.

Needs ``planner-svc[foxglove]``.  Run with ``nice``:
``nice -n 10 .venv/bin/python benchmarks/bench_foxglove.py``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import random
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import zenoh
from bench_record import OFFICE, _serve, alternate, pct

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.client import PlannerClient, wait_for_service
from planner_svc.fleet.sim import sample_world
from planner_svc.model import load_map


def _connect(port: int) -> zenoh.Session:
    """A client session to a service starting up (a cold kernel cache takes a minute here)."""
    end = time.monotonic() + 180
    while True:
        try:
            return zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{port}"]))
        except zenoh.ZError:
            if time.monotonic() > end:
                raise
            time.sleep(0.5)


def _viewer(port: int, stop: threading.Event, got: list[int]) -> None:
    """Subscribe to the scene and count its messages until ``stop``."""
    from websockets.asyncio.client import connect

    async def run() -> None:
        for _ in range(100):  # (the service may still be starting)
            try:
                ws = await connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None)
                break
            except OSError:
                await asyncio.sleep(0.2)
        else:
            raise RuntimeError("the live view never came up")
        async with ws:
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("op") == "advertise":
                    (ch,) = [c for c in msg["channels"] if c["topic"] == "/planner/scene"]
                    break
            await ws.send(
                json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": ch["id"]}]})
            )
            while not stop.is_set():
                try:
                    data = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(data, bytes) and data[:1] == b"\x01":
                    got[0] += 1
                    got[1] += len(data)

    from websockets.exceptions import ConnectionClosed

    with contextlib.suppress(ConnectionClosed):  # (the service was stopped at the end of the round)
        asyncio.run(run())


def one_round(queries: int, block: int) -> dict[str, Any]:
    fox_port = free_port()
    extra = {"off": ["--no-record"], "fox": ["--no-record", "--foxglove-port", str(fox_port)]}
    ports = {m: free_port() for m in extra}
    procs = {m: _serve(ports[m], f"benchfox-{m}/planner", extra[m]) for m in extra}
    sessions = {}
    stop = threading.Event()
    got = [0, 0]
    viewer = threading.Thread(target=_viewer, args=(fox_port, stop, got), daemon=True)
    try:
        for m, port in ports.items():
            sessions[m] = _connect(port)
            wait_for_service(sessions[m], prefix=f"benchfox-{m}/planner", timeout=60)
        viewer.start()
        time.sleep(1.0)
        world = sample_world(load_map(OFFICE), random.Random(11))
        clients = {
            m: PlannerClient(s, "lat", prefix=f"benchfox-{m}/planner", timeout=10)
            for m, s in sessions.items()
        }
        walks, reasks = alternate(clients, world, max(1, queries // block), block, warm=50)
        for c in clients.values():
            c.close()
    finally:
        stop.set()
        for s in sessions.values():
            close_session(s)
        for p in procs.values():
            p.terminate()
        for p in procs.values():
            p.wait(30)
    viewer.join(5)
    return {"walk": walks, "reask": reasks, "messages": got[0], "bytes": got[1]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--queries", type=int, default=1000, help="samples per kind, service and round")
    ap.add_argument("--block", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)
    print(
        f"planner-svc Foxglove live view benchmark ({os.cpu_count()} cores,"
        f" Python {sys.version.split()[0]})\n"
    )
    lat: dict[str, list[float]] = {}
    per: dict[str, list[float]] = {"walk": [], "reask": []}
    msgs = size = 0
    for _ in range(args.rounds):
        r = one_round(args.queries, args.block)
        for kind in ("walk", "reask"):
            for m in ("off", "fox"):
                lat.setdefault(f"{kind}/{m}", []).extend(r[kind][m])
            per[kind].append(statistics.median(r[kind]["fox"]) / statistics.median(r[kind]["off"]))
        msgs += r["messages"]
        size += r["bytes"]
    print("| next-action | service | n | median | ratio to off | ratio per round | p90 | p99 |")
    print("|---|---|---:|---:|---:|---|---:|---:|")
    for kind, label in (("walk", "decision points of a walk"), ("reask", "re-ask on the route")):
        off, on = lat[f"{kind}/off"], lat[f"{kind}/fox"]
        mo = statistics.median(off)
        print(
            f"| {label} | plain | {len(off)} | {mo * 1e6:.0f} us | 1 | | {pct(off, 0.9) * 1e6:.0f} us"
            f" | {pct(off, 0.99) * 1e6:.0f} us |"
        )
        rounds = ", ".join(f"{x:.3f}" for x in per[kind])
        print(
            f"| | --foxglove-port, a viewer subscribed | {len(on)} | {statistics.median(on) * 1e6:.0f} us"
            f" | {statistics.median(on) / mo:.3f} | {rounds} | {pct(on, 0.9) * 1e6:.0f} us"
            f" | {pct(on, 0.99) * 1e6:.0f} us |"
        )
    print(f"\nthe viewer received {msgs} scene messages ({size / 1e6:.2f} MB) over {args.rounds} round(s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
