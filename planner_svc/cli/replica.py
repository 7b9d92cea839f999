"""One service replica in its own process: ``python -m planner_svc.cli.replica ...``.

Used by ``planner-svc trial --processes`` and by the tests that kill a replica with SIGKILL.
It connects as a zenoh client (``--connect``, loopback by default, multicast scouting off),
serves as one replica of a replicated service (:mod:`planner_svc.bus.service`) under
``--prefix`` with id ``--id``, records to ``--record DIR`` (MCAP, :mod:`planner_svc.record`),
loads ``--map ID=PATH`` if it leads, prints ``ready ROLE`` once it serves, and stops cleanly on
SIGTERM or SIGINT (exit 0).  Errors: ``error [code]: message`` on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import sys
import threading

from planner_svc.bus.config import close_session, make_config, open_session
from planner_svc.bus.wiring import Serving, serve_until, stop_on_signals
from planner_svc.cli.common import Parser, run
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.model.mapfile import load_map


def parser() -> argparse.ArgumentParser:
    ap = Parser(prog="python -m planner_svc.cli.replica", description=__doc__)
    ap.add_argument(
        "--connect", action="append", required=True, metavar="ENDPOINT", help="the trial's zenoh router"
    )
    ap.add_argument("--prefix", required=True, help="key prefix of the service")
    ap.add_argument("--id", required=True, help="this replica's id (unique, stable)")
    ap.add_argument("--map", action="append", default=[], metavar="ID=PATH", help="load a map (repeatable)")
    ap.add_argument("--record", metavar="DIR", help="record to MCAP files in DIR")
    ap.add_argument("--workers", type=int, default=2, help="planning worker threads")
    ap.add_argument(
        "--policy",
        default=EngineConfig().conflict_policy,
        help="conflict policy: first, latest or witness (default: witness, as serve's)",
    )
    ap.add_argument("--seed", type=int, default=0, help="the trial's seed (recorded)")
    return ap


def main(argv: list[str] | None = None) -> int:
    """One replica process; returns the exit code (errors: ``error [code]: message``, 2)."""
    return run(_main, argv)


def _main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    stop = threading.Event()
    stop_on_signals(stop)
    recorder = None
    config = EngineConfig(conflict_policy=args.policy)
    maps = []
    for text in args.map:
        map_id, _, path = text.partition("=")
        maps.append((map_id, load_map(path).spec))
    if args.record:
        from planner_svc.record.writer import Recorder

        recorder = Recorder(args.record, config, seeds={"trial": args.seed}, service_id=args.id)
    serving = Serving(Engine(config), args.prefix, args.workers, args.id, replicate=True, maps=maps)
    session = open_session(make_config(mode="client", connect=args.connect))
    try:
        serve_until(
            session,
            serving,
            stop,
            recorder=lambda svc: recorder,
            on_serving=lambda svc: print(f"ready {svc.role}", flush=True),
            poll=0.1,
        )
    finally:
        close_session(session)
        if recorder is not None:
            recorder.close()  # (idempotent: serve_until closed it, unless the service never started)
    return 0


if __name__ == "__main__":
    sys.exit(main())
