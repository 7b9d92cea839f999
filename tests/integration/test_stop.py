"""SIGTERM stops ``planner-svc serve`` within its documented time while a hard plan runs
(issue 15): queued jobs never start, running ones are asked to stop, a job that does not stop
within ``--stop-timeout`` is abandoned, the recording is closed and replays."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.client import status
from planner_svc.messages import AssignTask, encode

from .conftest import endpoint, free_port, serve_process, wait_for_service

ROOT = Path(__file__).resolve().parents[2]
STOP_TIMEOUT = 3.0


def hard_ctp_map(path: Path, seed: int = 3) -> None:
    """A CTP graph of 12 vertices and 30 uncertain edges: the exact planner spends its whole
    budget on it (300,000 expansions: about 30 s on a loaded 2-core machine)."""
    rng = random.Random(seed)
    edges: set[tuple[int, int]] = set()
    while len(edges) < 30:
        a, b = sorted(rng.sample(range(1, 13), 2))
        edges.add((a, b))
    lines = [f"p 12 {len(edges)}"]
    lines += [f"e {a} {b} {rng.uniform(0.3, 0.9):.3f} {rng.randint(2, 50)}" for a, b in sorted(edges)]
    path.write_text("\n".join(lines) + "\n")


def test_sigterm_stops_a_service_running_a_hard_plan(prefix: str, tmp_path: Path) -> None:
    hard = tmp_path / "hard.graph"
    hard_ctp_map(hard)
    rec = tmp_path / "rec"
    port = free_port()
    router = zenoh.open(make_config(mode="router", listen=[endpoint(port)]))
    lines: list[str] = []
    proc = serve_process(
        port,
        prefix,
        "--workers",
        "1",
        "--map",
        f"hard={hard}",
        "--record",
        str(rec),
        "-v",
        "--stop-timeout",
        str(STOP_TIMEOUT),
        output=True,
    )
    try:
        assert proc.stdout is not None
        reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)  # type: ignore[arg-type]
        reader.start()
        agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
        try:
            wait_for_service(agents, prefix, timeout=120)
            replies = [  # one hard plan runs, a second waits for the only worker
                agents.get(
                    f"{prefix}/agents/{a}/task",
                    payload=encode(AssignTask("hard", "1", "12", budget=300_000)),
                    timeout=60,
                )
                for a in ("h1", "h2")
            ]
            end = time.monotonic() + 90
            while status(agents, prefix=prefix, timeout=30).running_jobs < 1:
                assert time.monotonic() < end, "the hard plan never started:\n" + "".join(lines)
                time.sleep(0.05)
            time.sleep(0.5)
            t0 = time.monotonic()
            proc.send_signal(signal.SIGTERM)
            rc = proc.wait(timeout=60)
            stopped = time.monotonic() - t0
            answers = []
            for r in replies:
                for x in r:
                    answers.append(x.err.payload.to_bytes() if x.ok is None else x.ok.payload.to_bytes())
        finally:
            close_session(agents)
        reader.join(5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        if proc.stdout is not None:
            proc.stdout.close()
        close_session(router)
    text = "".join(lines)
    assert rc == 0 and "stopped cleanly" in text, text
    # the documented bound: --stop-timeout, plus closing the recording and the session
    assert stopped < STOP_TIMEOUT + 10.0, (stopped, text)
    assert len(answers) == 2 and all(b'"unavailable"' in a for a in answers), answers
    p = subprocess.run(
        [sys.executable, "-m", "planner_replay", "check", str(rec)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        check=False,
    )
    assert p.returncode == 0 and "OK:" in p.stdout, p.stdout + p.stderr
    print(f"SIGTERM with a hard plan running: stopped in {stopped:.2f} s")
    print(text)
