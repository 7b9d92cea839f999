"""Where recording's latency goes: service variants side by side; prints a markdown table.

Each variant is a planner service in its own process (peer session on a free 127.0.0.1 port,
multicast scouting off) with a different recorder in place:

- ``off``: no recorder;
- ``noop``: a recorder that does nothing (the service still encodes each answer once for it);
- ``spin:N``: a recorder that busy-waits N microseconds (what any N us before the reply costs);
- ``encode``: one that only builds the records' bytes (``Recorder._encode``), writes nothing;
- ``record``: the real recorder, default policy (flushed before every answer), files in a
  temporary directory;
- ``record10``: the real recorder with ``flush_every=10``;
- ``write``: one that only writes 780 bytes (a recorded walk step's size) with one ``write``
  system call per event: what the system call itself costs;
- ``onerecord``: what a recording format with one record per event would cost (not a format
  this project has): the event and its outputs as one JSON message, the replies' answers
  embedded as given, one msgspec encode, one header, one ``write``, in a temporary file.

A variant given twice needs a tag (``off off#2``: an A/A pair, the noise floor).

One client walks the office map (the decision points of a known plan, re-assigning at each
arrival) and re-asks on a route, in alternating blocks over all variants, so that each sees the
same machine load; the table gives each variant's medians and their ratios to the first one.
``--pin`` puts the services on CPU 1 and this client on CPU 0 (Linux ``taskset``), which
removes most of the process-placement noise between variants (A/A within 2 % here); run it with
``PYTHONHASHSEED=0`` for the same reason.  For the recording target itself, use
``bench_record.py`` (real ``serve`` processes, unpinned).

    PYTHONHASHSEED=0 python benchmarks/probe_recording.py off off#2 noop spin:2 spin:5 encode record --pin
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import msgspec
import zenoh
from bench_record import alternate  # (this folder: the same walks)

from planner_svc.bus.config import close_session, free_port, make_config
from planner_svc.bus.service import PlannerService
from planner_svc.client import PlannerClient, wait_for_service
from planner_svc.fleet.sim import sample_world
from planner_svc.messages import Event, Output, SendReply
from planner_svc.model import load_map
from planner_svc.record import Recorder, RecordOptions
from planner_svc.record.format import CANONICAL

ROOT = Path(__file__).resolve().parents[1]
OFFICE = ROOT / "planner_svc" / "examples" / "office.json"
PREFIX = "probe/planner"


Answers = Sequence[bytes | None] | None


class Stand:
    """A stand-in recorder: like the real one it takes the replies' JSON (``takes_answers``),
    so the service encodes each answer once for it; ``work`` is what it does with an event."""

    takes_answers = True

    def __init__(self, work: Callable[[Event, list[Output], Answers], object]) -> None:
        self.work = work

    def __call__(self, event: Event, outputs: list[Output], answers: Answers = None) -> None:
        self.work(event, outputs, answers)


class Step(msgspec.Struct):
    """The ``onerecord`` variant's record: an event and its outputs in one message."""

    seq: int
    event: Event
    outputs: list[Any]


class OneRecord:
    """The ``onerecord`` variant (module doc); single-threaded use is enough here (the
    service calls its recorder under the engine lock)."""

    header = struct.Struct("<BQHIQQ")  # an MCAP Message record's opcode ... publish time

    def __init__(self, path: Path) -> None:
        self.file = open(path, "xb", buffering=0)  # noqa: SIM115 (lives as long as the child)
        self.seq = 0
        self.last = 0

    def __call__(self, event: Event, outputs: list[Output], answers: Answers) -> None:
        encode = CANONICAL.encode
        outs: list[Any] = []
        for i, o in enumerate(outputs):
            a = None if answers is None else answers[i]
            if type(o) is SendReply and a is not None:  # (SendReply's fields in order)
                reply = b'{"type":"reply","rid":%d,"agent":%b,"answer":%b}' % (o.rid, encode(o.agent), a)
                outs.append(msgspec.Raw(reply))
            else:
                outs.append(o)
        self.seq += 1
        t = max(event.time_ns, self.last)
        body = encode(Step(self.seq, event, outs))
        self.file.write(self.header.pack(5, 22 + len(body), 1, self.seq, t, event.time_ns) + body)
        self.last = t


def make_recorder(variant: str, svc: PlannerService, tmp: Path) -> Any:
    """The recorder a variant puts in the service (``None`` for ``off``)."""
    variant = variant.split("#")[0]
    if variant == "off":
        return None
    if variant == "noop":
        return Stand(lambda event, outputs, answers: None)
    if variant.startswith("spin:"):
        seconds = float(variant[5:]) * 1e-6
        clock = time.perf_counter

        def spin(event: Event, outputs: list[Output], answers: Answers) -> None:
            end = clock() + seconds
            while clock() < end:
                pass

        return Stand(spin)
    if variant == "encode":
        encode = Recorder._encode
        return Stand(lambda event, outputs, answers: encode(event, outputs, 1, 1, answers))
    if variant == "write":
        fd = os.open(tmp / "write.bin", os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        blob = b"x" * 780
        return Stand(lambda event, outputs, answers: os.write(fd, blob))
    if variant == "onerecord":
        return Stand(OneRecord(tmp / "onerecord.bin"))
    if variant in ("record", "record10"):
        every = 10 if variant == "record10" else 1
        return Recorder(tmp, svc.engine.config, options=RecordOptions(flush_every=every, compact=False))
    raise SystemExit(f"unknown variant {variant!r}")


def child(port: int, variant: str) -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sys.setswitchinterval(0.001)  # as planner-svc serve does
    tmp = Path(tempfile.mkdtemp(prefix="probe-recording-"))
    session = zenoh.open(make_config(mode="peer", listen=[f"tcp/127.0.0.1:{port}"]))
    svc = PlannerService(session, prefix=PREFIX, workers=2)
    svc.recorder = make_recorder(variant, svc, tmp)
    svc.load_map("office", load_map(OFFICE).spec)
    svc.start()
    print("READY", flush=True)
    while not stop.wait(0.2):
        pass
    svc.close()
    if isinstance(svc.recorder, Recorder):
        svc.recorder.close()
    close_session(session)
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


VARIANTS = ("off", "noop", "encode", "record", "record10", "write", "onerecord")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = ["off", "off#2", "noop", "spin:2", "spin:5", "encode", "record"]
    ap.add_argument("variants", nargs="*", default=default, help=f"default: {' '.join(default)}")
    ap.add_argument("--blocks", type=int, default=20, help="alternating blocks (default 20)")
    ap.add_argument("--block", type=int, default=100, help="samples per block and kind (default 100)")
    ap.add_argument("--pin", action="store_true", help="services on CPU 1, this client on CPU 0")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return child(args.port, args.child)
    for v in args.variants:
        kind = v.split("#")[0]
        if kind not in VARIANTS and not kind.startswith("spin:"):
            ap.error(f"unknown variant {v!r}")
    if len(set(args.variants)) != len(args.variants):
        ap.error("a variant twice: tag the second one, e.g. off#2 (an A/A pair)")
    pin = ["taskset", "-c", "1"] if args.pin else []
    if args.pin:
        os.sched_setaffinity(0, {0})
    ports = {v: free_port() for v in args.variants}
    procs = {
        v: subprocess.Popen(
            [*pin, sys.executable, __file__, "--child", v, "--port", str(ports[v])],
            stdout=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        for v in args.variants
    }
    sessions: dict[str, zenoh.Session] = {}
    try:
        for v, p in procs.items():
            assert p.stdout is not None
            if p.stdout.readline().strip() != "READY":
                print(f"variant {v}: the service did not start", file=sys.stderr)
                return 1
            sessions[v] = zenoh.open(make_config(mode="client", connect=[f"tcp/127.0.0.1:{ports[v]}"]))
            wait_for_service(sessions[v], prefix=PREFIX, timeout=30)
        clients = {v: PlannerClient(s, "probe", prefix=PREFIX, timeout=10) for v, s in sessions.items()}
        world = sample_world(load_map(OFFICE), random.Random(11))
        walk, reask = alternate(clients, world, args.blocks, args.block, warm=300)
        for c in clients.values():
            c.close()
    finally:
        for s in sessions.values():
            close_session(s)
        for p in procs.values():
            p.send_signal(signal.SIGTERM)
        for p in procs.values():
            p.wait(30)
            if p.stdout is not None:
                p.stdout.close()
    base = args.variants[0]
    mw, mr = statistics.median(walk[base]), statistics.median(reask[base])
    print(f"recording probe ({os.cpu_count()} cores{', pinned' if args.pin else ''})\n")
    print("| variant | walk median | ratio | re-ask median | ratio |")
    print("|---|---:|---:|---:|---:|")
    for v in args.variants:
        w, r = statistics.median(walk[v]), statistics.median(reask[v])
        print(f"| {v} | {w * 1e6:.1f} us | {w / mw:.3f} | {r * 1e6:.1f} us | {r / mr:.3f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
