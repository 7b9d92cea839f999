"""Restart without loss: ``planner-svc serve --record DIR --resume`` in its own process,
SIGKILLed twice mid-trial and started again each time; the agents finish exactly as in an
uninterrupted run (the in-memory reference), and the recording, now three runs of one
process joined into one run of three segments, replays with zero mismatches."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import zenoh

from planner_svc.bus.config import close_session, make_config
from planner_svc.model.spec import MAP_ENCODER
from planner_svc.record import open_recordings
from planner_svc.trial.fleetsim import AgentRun, draw, memory_trial, simulate
from planner_svc.trial.zport import ZenohPort
from replay.check import check

from .conftest import OFFICE, endpoint, free_port, serve_process, wait_for_service

ROOT = Path(__file__).resolve().parents[2]
KILL_AT = (9, 23)


def _walks(runs: list[AgentRun]) -> list[tuple[str, list[str], float, int, str]]:
    return [(r.agent, r.visited, r.cost, r.updates, r.outcome) for r in runs]


def test_a_service_killed_mid_trial_resumes_from_its_recording_and_the_trial_ends_the_same(
    prefix: str, tmp_path: Path
) -> None:
    world, tasks = draw(OFFICE, 5, 12)
    ref_shared, ref_solo, _ = memory_trial(OFFICE.spec, world, tasks)
    mapfile = tmp_path / "office.json"
    mapfile.write_bytes(MAP_ENCODER.encode(OFFICE.spec))
    rec_dir = tmp_path / "rec"
    args = ("--no-examples", "--map", f"trial={mapfile}", "--map", f"trial-solo={mapfile}")
    args += ("--record", str(rec_dir), "--resume")  # (the first start finds nothing to resume)
    port = free_port()
    router = zenoh.open(make_config(mode="router", listen=[endpoint(port)]))
    procs = [serve_process(port, prefix, *args)]
    agents = zport = None
    killed: list[int] = []
    try:
        agents = zenoh.open(make_config(mode="client", connect=[endpoint(port)]))
        wait_for_service(agents, prefix, timeout=30)
        zport = ZenohPort(agents, prefix, [a for a, _, _ in tasks], timeout=5)

        def on_turn(turn: int) -> None:
            if turn in KILL_AT:
                assert zport is not None and agents is not None
                zport.settle()  # (as the replica trial does: nothing in flight when it dies)
                procs[-1].kill()  # SIGKILL
                procs[-1].wait(10)
                killed.append(turn)
                procs.append(serve_process(port, prefix, *args))
                wait_for_service(agents, prefix, timeout=60)

        shared = simulate(zport, "trial", world, tasks, share=True, on_turn=on_turn)
        solo = simulate(zport, "trial-solo", world, tasks, share=False)
        zport.settle()
    finally:
        if zport is not None:
            zport.close()
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(30)
        if agents is not None:
            close_session(agents)
        close_session(router)
    assert killed == list(KILL_AT)
    assert procs[-1].returncode == 0  # the last one stopped cleanly (SIGTERM)
    assert _walks(shared) == _walks(ref_shared) and _walks(solo) == _walks(ref_solo)
    assert all(r.outcome == "arrived" for r in (*shared, *solo))
    assert sum(r.cost for r in shared) == sum(r.cost for r in ref_shared)
    assert sum(r.cost for r in solo) == sum(r.cost for r in ref_solo)
    (rec,) = open_recordings([rec_dir])  # one run, continued: segments 0, 1, 2
    assert [s.run.segment for s in rec.segments] == [0, 1, 2]
    assert len({s.run.run_id for s in rec.segments}) == 1
    report = check(rec)
    assert report.ok and report.incomplete is None, "\n".join(report.lines())
    assert all(s.finished for s in rec.segments)
    assert not list(rec_dir.glob("*.rewriting"))


def test_resume_refuses_a_damaged_recording_before_it_serves(tmp_path: Path) -> None:
    from tests.unit.record.test_record_writer import fleet_run, record

    rec = record(fleet_run(), tmp_path / "rec")
    (path,) = rec.paths
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10  # one bit, mid-file
    path.write_bytes(bytes(data))
    cmd = [sys.executable, "-m", "planner_svc.cli", "serve", "--listen", "tcp/127.0.0.1:1"]
    p = subprocess.run(
        [*cmd, "--record", str(tmp_path / "rec"), "--resume"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert p.returncode == 2 and p.stderr.startswith("error [recording_invalid]: "), p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
