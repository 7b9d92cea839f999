"""The README's main-job command through the real console entry point: `planner-svc demo`
(service and three agents on loopback zenoh), with a recording that `planner-replay check`
replays identically."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path


def test_demo_records_and_the_recording_replays(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    demo = subprocess.run(
        [sys.executable, "-m", "planner_svc.cli", "demo", "--record", str(rec)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert demo.returncode == 0, demo.stdout + demo.stderr
    assert "announced" in demo.stdout and "arrived" in demo.stdout
    check = subprocess.run(
        [sys.executable, "-m", "planner_replay", "check", str(rec)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert check.returncode == 0, check.stdout + check.stderr
    assert "every output identical" in check.stdout
