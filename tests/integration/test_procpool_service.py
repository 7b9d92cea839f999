"""``planner-svc serve --workers-kind process`` over real zenoh on loopback (issue 15, item 3).

- the answers are the bytes the thread pool gives for the same requests, and the recording
  replays with zero mismatches (replay plans in place: an independent computation of every
  recorded outcome);
- a superseded hard plan stops in its process (the next plan is answered long before the hard
  one could have ended);
- SIGTERM stops the service within ``--stop-timeout`` (plus closing) while a hard plan runs,
  and leaves no planning process behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.client import status
from planner_svc.messages import AssignTask, NextAction, SwitchObs, encode
from tests.paths import EXAMPLES, ROOT

from .conftest import endpoint, serve_process, wait_for_service
from .test_stop import hard_ctp_map

STOP_TIMEOUT = 3.0


def _payload(r: zenoh.Reply) -> bytes:
    sample = r.ok if r.ok is not None else r.err
    assert sample is not None
    return bytes(sample.payload.to_bytes())


def _get(s: zenoh.Session, key: str, payload: bytes, timeout: float = 120) -> bytes:
    for r in s.get(key, payload=payload, timeout=timeout):
        return _payload(r)
    raise AssertionError(f"no reply on {key}")


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(c) for c in f.read().split()]
        except OSError:
            pass
    return out


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


class Served:
    def __init__(self, tmp: Path, prefix: str, *args: str) -> None:
        self.port = free_port()
        self.prefix = prefix
        self.router = zenoh.open(make_config(mode="router", listen=[endpoint(self.port)]))
        self.proc = serve_process(self.port, prefix, *args, output=True)
        self.agents = zenoh.open(make_config(mode="client", connect=[endpoint(self.port)]))
        wait_for_service(self.agents, prefix, timeout=120)
        end = time.monotonic() + 60  # (the status answers before the agents' keys are declared)
        while not list(self.agents.get(f"{prefix}/agents/ready/next", payload=b"{}", timeout=10)):
            assert time.monotonic() < end, "the agents' keys were never declared"
            time.sleep(0.1)

    def get(self, agent: str, op: str, payload: bytes, timeout: float = 120) -> bytes:
        return _get(self.agents, f"{self.prefix}/agents/{agent}/{op}", payload, timeout)

    def stop(self) -> tuple[int, float, str]:
        close_session(self.agents)
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        try:
            out, _ = self.proc.communicate(timeout=60)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(10)
            close_session(self.router)
        return self.proc.returncode, time.monotonic() - t0, out


def _session(tmp: Path, prefix: str, kind: str, rec: Path) -> list[bytes]:
    """A fixed request sequence of two agents (assigns planned by jobs, next-actions answered
    from their plans), one request at a time; the raw reply payloads."""
    t8 = f"t8={EXAMPLES / 'test00_8.graph'}"
    s = Served(tmp, prefix, "--workers", "1", "--workers-kind", kind, "--record", str(rec), "--map", t8)
    try:
        out = [
            s.get("a", "task", encode(AssignTask("office", "lobby", "lab", seed=1))),
            s.get("b", "task", encode(AssignTask("t8", "1", "8", budget=100_000))),
            s.get("a", "next", encode(NextAction("lobby", (SwitchObs("yard-gate", True),)))),
            s.get("a", "next", encode(NextAction("lobby"))),
            s.get("b", "next", encode(NextAction("1"))),
            s.get("a", "task", encode(AssignTask("office", "lobby", "lab", seed=2, planner="optimistic"))),
            s.get("a", "next", encode(NextAction("lobby", (SwitchObs("yard-gate", False),)))),
        ]
    finally:
        rc, _, text = s.stop()
        print(text)  # (shown if the test fails)
    assert rc == 0, text
    return out


def test_the_process_pool_answers_the_same_bytes_and_its_recording_replays(
    prefix: str, tmp_path: Path
) -> None:
    threads = _session(tmp_path, prefix + "t", "thread", tmp_path / "rec-thread")
    procs = _session(tmp_path, prefix + "p", "process", tmp_path / "rec-process")
    assert procs == threads
    assert not [r for r in procs if b"internal" in r or b"limit_exceeded" in r], procs
    assert b"solved" in procs[0] and b"solved" in procs[1] and b"solved" in procs[5], procs
    p = subprocess.run(
        [sys.executable, "-m", "planner_replay", "check", str(tmp_path / "rec-process")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        check=False,
    )
    assert p.returncode == 0 and "OK:" in p.stdout, p.stdout + p.stderr


def test_a_superseded_hard_plan_stops_in_its_process(prefix: str, tmp_path: Path) -> None:
    hard = tmp_path / "hard.graph"
    hard_ctp_map(hard)
    s = Served(tmp_path, prefix, "--workers", "1", "--workers-kind", "process", "--map", f"hard={hard}")
    try:
        first = s.agents.get(
            f"{prefix}/agents/h/task",
            payload=encode(AssignTask("hard", "1", "12", budget=5_000_000)),
            timeout=120,
        )
        end = time.monotonic() + 60
        while status(s.agents, prefix=prefix, timeout=30).running_jobs < 1:
            assert time.monotonic() < end, "the hard plan never started"
            time.sleep(0.05)
        time.sleep(1.0)
        t0 = time.monotonic()  # supersede it: the hard job is cancelled, the new one runs next
        second = s.get("h", "task", encode(AssignTask("hard", "1", "12", budget=1)))
        took = time.monotonic() - t0
        answers = [_payload(r) for r in first]
    finally:
        rc, _, text = s.stop()
    assert b"budget_exceeded" in second, second
    assert len(answers) == 1 and (b"superseded" in answers[0] or b"no_active_task" in answers[0]), answers
    # 5M expansions take minutes here; stopped at the planner's next poll, the next job ran at once
    assert took < 20, took
    assert rc == 0, text


def test_sigterm_stops_a_process_pool_running_a_hard_plan(prefix: str, tmp_path: Path) -> None:
    hard = tmp_path / "hard.graph"
    hard_ctp_map(hard)
    s = Served(
        tmp_path,
        prefix,
        "--workers",
        "1",
        "--workers-kind",
        "process",
        "--map",
        f"hard={hard}",
        "--stop-timeout",
        str(STOP_TIMEOUT),
        "-v",
    )
    pending = s.agents.get(
        f"{prefix}/agents/h/task",
        payload=encode(AssignTask("hard", "1", "12", budget=5_000_000)),
        timeout=120,
    )
    end = time.monotonic() + 60
    while status(s.agents, prefix=prefix, timeout=30).running_jobs < 1:
        assert time.monotonic() < end, "the hard plan never started"
        time.sleep(0.05)
    time.sleep(0.5)
    kids = _children(s.proc.pid)
    assert kids, "the service has no planning process"
    answers = []
    rc, stopped, text = -1, 0.0, ""
    try:
        t0 = time.monotonic()
        s.proc.send_signal(signal.SIGTERM)
        answers = [_payload(r) for r in pending]
        out, _ = s.proc.communicate(timeout=60)
        stopped, rc, text = time.monotonic() - t0, s.proc.returncode, out
    finally:
        if s.proc.poll() is None:
            s.proc.kill()
            s.proc.wait(10)
        close_session(s.agents)
        close_session(s.router)
    assert rc == 0 and "stopped cleanly" in text, text
    assert stopped < STOP_TIMEOUT + 10.0, (stopped, text)
    assert answers and b'"unavailable"' in answers[0], answers
    time.sleep(0.5)
    assert not [k for k in kids if _alive(k)], "a planning process outlived the service"
    print(f"SIGTERM, process pool, hard plan running: stopped in {stopped:.2f} s")
