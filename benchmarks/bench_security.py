"""The latency cost of mutual TLS + access control against plain tcp, side by side in one run.

Two deployments run at once on loopback, each a Python router-mode session (zenohd cannot be
installed here) with the service (in process, a client of its router) and one agent client:

- ``plain``: tcp, no authentication, no access control (the loopback demo);
- ``secure``: the configs of ``planner-svc security init`` (mTLS, default-deny ACL, size and
  report-rate limits).

Each round asks both deployments the same requests in alternating order (``status``: no planning;
``next``: one next-action of an assigned task), so drift of the shared machine hits both alike.
Prints a markdown table of medians and 90th percentiles in microseconds and the secure/plain
ratio of the medians.

    python benchmarks/bench_security.py [--rounds 300]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import zenoh

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.bus.service import PlannerService
from planner_svc.cli.security import security_main
from planner_svc.client import PlannerClient, status, wait_for_service
from planner_svc.model import load_map

OFFICE = load_map(Path(__file__).resolve().parents[1] / "planner_svc" / "examples" / "office.json")
PREFIX = "bench/planner"


class Deployment:
    def __init__(self, name: str, router: zenoh.Config, service: zenoh.Config, agent: zenoh.Config) -> None:
        self.name = name
        self.router = zenoh.open(router)
        self.ss = zenoh.open(service)
        self.svc = PlannerService(self.ss, prefix=PREFIX, workers=1).start()
        self.svc.load_map("office", OFFICE.spec)
        self.agent = zenoh.open(agent)
        wait_for_service(self.agent, prefix=PREFIX, timeout=30)
        self.client = PlannerClient(self.agent, "r1", prefix=PREFIX, timeout=30, liveliness=False)
        self.client.assign("office", "lobby", "lab")  # plans (and compiles) once, before timing

    def ops(self) -> dict[str, Callable[[], object]]:
        return {
            "status": lambda: status(self.agent, prefix=PREFIX, timeout=5),
            "next": lambda: self.client.next_action("lobby", [("yard-gate", True)]),
        }

    def close(self) -> None:
        self.client.close()
        self.svc.close()
        for s in (self.agent, self.ss, self.router):
            close_session(s)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=300)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        port = free_port()
        rc = security_main(["init", "--agents", "r1", "--out", tmp, "--port", str(port), "--prefix", PREFIX])
        if rc:
            return rc
        d = Path(tmp)
        pport = free_port()
        ep = f"tcp/127.0.0.1:{pport}"
        deps = [
            Deployment(
                "plain",
                make_config(mode="router", listen=[ep]),
                make_config(mode="client", connect=[ep]),
                make_config(mode="client", connect=[ep]),
            ),
            Deployment(
                "secure",
                zenoh.Config.from_file(str(d / "router.json5")),
                zenoh.Config.from_file(str(d / "service-svc-1.json5")),
                zenoh.Config.from_file(str(d / "agent-r1.json5")),
            ),
        ]
        try:
            times: dict[tuple[str, str], list[float]] = {}
            for i in range(args.rounds):
                order = deps if i % 2 == 0 else deps[::-1]
                for dep in order:
                    for op, f in dep.ops().items():
                        t0 = time.perf_counter()
                        f()
                        times.setdefault((dep.name, op), []).append((time.perf_counter() - t0) * 1e6)
        finally:
            for dep in deps:
                dep.close()
    print(f"latency per request, microseconds ({args.rounds} rounds, alternating order; loopback)\n")
    print("| request | plain p50 | secure p50 | secure/plain (p50) | plain p90 | secure p90 |")
    print("|---|---:|---:|---:|---:|---:|")
    for op in ("status", "next"):
        p, s = times[("plain", op)], times[("secure", op)]
        pm, sm = statistics.median(p), statistics.median(s)
        p90 = statistics.quantiles(p, n=10)[-1]
        s90 = statistics.quantiles(s, n=10)[-1]
        print(f"| {op} | {pm:.0f} | {sm:.0f} | {sm / pm:.2f} | {p90:.0f} | {s90:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
