"""``planner-svc serve`` and ``planner-svc demo``: :func:`serve_main` and :func:`demo_main`.

``serve`` runs the planning service on an embedded zenoh session: a peer listening on
``tcp/127.0.0.1:7447`` by default (multicast scouting off), or whatever ``--config`` /
``ZENOH_CONFIG`` / ``--mode`` / ``--listen`` / ``--connect`` say.  It loads the bundled
example maps (``office``, ``figure2``) unless ``--no-examples``, plus every ``--map``, and
stops cleanly on SIGINT or SIGTERM (requests still waiting are answered ``unavailable``,
workers joined, session closed), exiting 0.

``demo`` is the main job on a small scale: a service (embedded, unless ``--no-service``) and a
few simulated agents on a bundled map with doors, in a hidden world drawn with ``--seed``.
Agents move one hop per turn, report what they see, follow the service's answers and plan
updates, and the demo prints what each does and what it costs against what was announced.

Recording (both commands): ``--record DIR`` writes every event the engine acts on and every
output to MCAP files in ``DIR`` (:mod:`planner_svc.record`; replay them with
``planner-replay check DIR``).  ``serve`` records into ``$PLANNER_SVC_RECORD`` when that is
set and ``--record`` is not given; ``--no-record`` turns recording off whatever else says.
``--record-max-mb`` and ``--record-max-seconds`` rotate files (by size; by event time),
``--record-flush-every N`` is the flush policy (1, the default: flushed before every answer
leaves, so a kill loses nothing that was answered; N > 1: at most N - 1 answered events lost,
and the others pay almost nothing; 0: every 1024 events),
``--record-fsync`` also syncs to disk; finished files are compacted (indexed, compressed with
``--record-compression``) unless ``--record-no-compact``.

``serve --record DIR --resume`` continues the run recorded in ``DIR`` (:mod:`planner_svc.record.resume`):
the engine is rebuilt by replaying the recording (refused, exit 2, if it is damaged, too new,
written by a live process, or recorded with another engine configuration than the flags give),
recording continues the same run in a new segment, and planning jobs that never finished are
started again.  With no recording in ``DIR`` yet it starts a new run (a first start).  With
``--replicate`` each replica resumes from its own recording, which is its replicated log: it
serves that log to the others again, the elected leader first fetches what another holds beyond
its own, and restarts the unfinished jobs (:mod:`planner_svc.bus.replication`).

Run either as ``planner-svc serve|demo ...`` or ``python -m planner_svc.cli serve|demo ...``.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import random
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import zenoh

from planner_svc import __version__, _jit
from planner_svc.bus.agentauth import AgentAuthority
from planner_svc.bus.client import PlannerClient, map_document, status, wait_for_service
from planner_svc.bus.config import close_session, describe, free_port, make_config, open_session
from planner_svc.bus.keys import DEFAULT_PREFIX
from planner_svc.bus.procpool import DEFAULT_KIND, KINDS
from planner_svc.bus.service import PlannerService, ServiceLimits
from planner_svc.bus.signing import ReplySigner, ReplyVerifier
from planner_svc.bus.wiring import Serving, serve_until, stop_on_signals
from planner_svc.bus.workers import default_workers, serving_process
from planner_svc.cli.common import (
    Parser,
    add_max_search_bytes,
    check_max_search_bytes,
    example_path,
    output_dir,
    run,
)
from planner_svc.cli.maps import add_import_arguments, load_with_options
from planner_svc.errors import InvalidRequest
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.fleet.sim import World, sample_world
from planner_svc.messages import Action, PlanUpdate, TaskAssigned
from planner_svc.model.mapfile import load_map
from planner_svc.model.spec import MapSpec
from planner_svc.model.ugraph import UGraph
from planner_svc.names import EscapingFormatter
from planner_svc.record.format import canonical_config
from planner_svc.record.resume import ResumePoint, has_recording, resume
from planner_svc.record.writer import MIB, Recorder, RecordOptions

if TYPE_CHECKING:
    from planner_svc.bus.foxglove_live import LiveScene

EXAMPLES = ("office", "figure2")
RECORD_ENV = "PLANNER_SVC_RECORD"
"""``serve`` records into this directory when it is set (unless ``--record`` or ``--no-record``)."""
Say = Callable[[str], None]
OFFICE_TASKS = (("lobby", "lab"), ("storage", "workshop"), ("hall_e", "yard"), ("workshop", "lobby"))


def _zenoh_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--config", help="zenoh config file (default: $ZENOH_CONFIG, else a loopback default)")
    ap.add_argument("--mode", choices=("peer", "client", "router"), help="zenoh mode (overrides the config)")
    ap.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="listen endpoint, e.g. tcp/127.0.0.1:7447"
    )
    ap.add_argument("--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to")
    ap.add_argument(
        "--prefix", default=DEFAULT_PREFIX, help=f"key-expression prefix (default {DEFAULT_PREFIX!r})"
    )


def _record_args(ap: argparse.ArgumentParser, env_default: bool) -> None:
    d = RecordOptions()
    g = ap.add_argument_group("recording (MCAP; replay with planner-replay check DIR)")
    more = f" (default: ${RECORD_ENV} if set, else off)" if env_default else " (default: off)"
    g.add_argument("--record", metavar="DIR", help="record every event and output into DIR" + more)
    g.add_argument("--no-record", action="store_true", help="do not record")
    g.add_argument(
        "--record-max-mb",
        type=float,
        default=d.max_bytes / MIB,
        metavar="MB",
        help=f"start a new file at this size (default {d.max_bytes / MIB:g}; 0: never)",
    )
    g.add_argument(
        "--record-max-seconds",
        type=float,
        default=d.max_seconds,
        metavar="S",
        help="start a new file when a file's events span this long (default 0: never)",
    )
    g.add_argument(
        "--record-flush-every",
        type=int,
        default=d.flush_every,
        metavar="N",
        help="flush after every N answered events (default 1: before every answer leaves, so a kill"
        " loses nothing answered; 0: every 1024 events)",
    )
    g.add_argument(
        "--record-fsync", action="store_true", help="also fsync at each flush (survives power loss)"
    )
    g.add_argument(
        "--record-compression",
        choices=("zstd", "lz4", "none"),
        default=d.compression,
        help="compression of finished files (default zstd)",
    )
    g.add_argument(
        "--record-no-compact",
        action="store_true",
        help="leave finished files as written (unchunked, unindexed) instead of compacting them",
    )
    g.add_argument(
        "--record-no-scene",
        action="store_true",
        help="write no Foxglove scene channel (/planner/scene) as it records (less work per answer;"
        " planner-replay compact can add it later)",
    )


def record_dir(args: argparse.Namespace, env: dict[str, str] | None = None) -> str | None:
    """The directory to record into, or ``None`` (module doc: ``--record``, the environment,
    ``--no-record``)."""
    if args.no_record:
        return None
    if args.record:
        return str(args.record)
    if env is not None:
        return env.get(RECORD_ENV) or None
    return None


def make_recorder(
    directory: str | None,
    args: argparse.Namespace,
    config: EngineConfig,
    *,
    seeds: dict[str, int | str] | None = None,
    service_id: str | None = None,
) -> Recorder | None:
    """A recorder for ``directory`` with the options of ``args`` (``None`` without a directory).
    Raises :class:`PlannerError` for bad options, ``OSError`` for a directory it cannot make."""
    if directory is None:
        return None
    return Recorder(directory, config, options=record_options(args), seeds=seeds, service_id=service_id)


def record_options(args: argparse.Namespace) -> RecordOptions:
    """The recording options of ``args``, checked (raises :class:`PlannerError`)."""
    if not math.isfinite(args.record_max_mb):
        raise InvalidRequest(f"recording: --record-max-mb must be a number of MB, not {args.record_max_mb}")
    return RecordOptions(
        max_bytes=int(args.record_max_mb * MIB),
        max_seconds=args.record_max_seconds,
        flush_every=args.record_flush_every,
        fsync=args.record_fsync,
        compression=args.record_compression,
        compact=not args.record_no_compact,
        scene=not getattr(args, "record_no_scene", False),
    ).check()


def _port(text: str) -> int:
    """argparse type: a TCP port number, 0 (any free one) to 65535."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 0..65535, not {value}")
    return value


def _live_view(port: int | None) -> LiveScene | None:
    """The Foxglove live view (``--foxglove-port``), started; ``None`` without the option."""
    if port is None:
        return None
    from planner_svc.bus.foxglove_live import LiveScene

    live = LiveScene(port)
    print(live.describe(), flush=True)
    return live


def _close_recorder(rec: Recorder | None) -> None:
    if rec is None:
        return
    rec.close()
    files = ", ".join(str(p) for p in rec.paths) or "no file (nothing happened)"
    print(f"recorded {rec.events} events, {rec.outputs} outputs: {files}", flush=True)
    if rec.failed is not None:
        print(
            f"warning: recording stopped early: {rec.failed} ({rec.lost} events not recorded)",
            file=sys.stderr,
        )


def _map_arg(text: str) -> tuple[str, str]:
    map_id, eq, path = text.partition("=")
    if not eq:
        path = text
        map_id = Path(text).stem
    return map_id, path


# --------------------------------------------------------------------------- serve


def serve_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="planner-svc serve", description="run the planning service on zenoh")
    _zenoh_args(ap)
    ap.add_argument("--map", action="append", default=[], metavar="[ID=]PATH", help="load a map (repeatable)")
    add_import_arguments(ap)
    ap.add_argument("--no-examples", action="store_true", help="do not load the bundled example maps")
    ap.add_argument(
        "--workers",
        type=int,
        default=default_workers(),
        help=f"planning worker threads (default: the cores but one, here {default_workers()})",
    )
    ap.add_argument(
        "--workers-kind",
        choices=KINDS,
        default=DEFAULT_KIND,
        help="where plan jobs run: in the worker threads, or each worker thread's own process,"
        f" which holds no GIL of the service (default {DEFAULT_KIND}; README 'Scheduling')",
    )
    ap.add_argument("--planner", default="exact", help="default planner spec for tasks that name none")
    ap.add_argument("--budget", type=int, default=EngineConfig().default_budget, help="default work budget")
    ap.add_argument(
        "--max-budget",
        type=int,
        default=EngineConfig().max_budget,
        help="the most work units a task may ask for, by its budget or a planner option (rollouts,"
        " samples, ...); more is refused (limit_exceeded)",
    )
    add_max_search_bytes(ap, EngineConfig().max_search_bytes)
    ap.add_argument(
        "--objective",
        choices=("safe", "A"),
        default="safe",
        help="objective of tasks that name none: safe (default; the highest P(success), then the lowest"
        " cost) or A (the paper's; may strand agents on maps with one-way traps)",
    )
    ap.add_argument(
        "--conflict-policy",
        choices=("witness", "first", "latest"),
        default=EngineConfig().conflict_policy,
        help="what a report contradicting the fleet's knowledge does: witness (default; an agent at"
        " the door outranks a remote report, contradicted sources lose weight), first (the first"
        " stands: the default before witness existed; to --resume such a recording) or latest",
    )
    ap.add_argument(
        "--sign-key",
        metavar="PEM",
        help="sign every reply and publication with this Ed25519 key (security init writes"
        " signing/key.pem; agents verify with signing/public.pem); needs planner-svc[security]",
    )
    ap.add_argument(
        "--require-signed",
        metavar="DIR",
        help="refuse an agent's request or report not signed by that agent's key (its certificate"
        " DIR/agent-NAME/cert.pem, issued by DIR/ca.pem: the security init directory; agents sign"
        " with PlannerClient(sign=...)); needs planner-svc[security]",
    )
    ap.add_argument("--service-id", help="this replica's id (default: svc-<zenoh id>)")
    ap.add_argument(
        "--replicate",
        action="store_true",
        help="run as one replica of a replicated service (active/standby; give each a --service-id)",
    )
    ap.add_argument("-v", "--verbose", action="store_true", help="log every map and planning event")
    _limit_args(ap)
    _record_args(ap, env_default=True)
    ap.add_argument(
        "--foxglove-port",
        type=_port,
        default=None,
        metavar="N",
        help="also serve the scene live to Foxglove / Lichtblick on ws://127.0.0.1:N (0: a free port;"
        " needs planner-svc[foxglove])",
    )
    ap.add_argument(
        "--resume",
        action="store_true",
        help="continue the run recorded in the --record directory: rebuild the state by replaying it",
    )
    return ap


def _limit_args(ap: argparse.ArgumentParser) -> None:
    """The service's bounds (README, "Limits"; :class:`ServiceLimits`)."""
    d = ServiceLimits()
    g = ap.add_argument_group("limits (README: Limits)")
    g.add_argument(
        "--max-queued-jobs",
        type=int,
        default=d.max_queued_jobs,
        help=f"planning jobs waiting; a fresh assign beyond is refused (default {d.max_queued_jobs})",
    )
    g.add_argument(
        "--max-jobs-per-agent",
        type=int,
        default=d.max_jobs_per_agent,
        help=f"one agent's jobs queued or running (default {d.max_jobs_per_agent})",
    )
    g.add_argument(
        "--max-payload-bytes",
        type=int,
        default=d.max_payload_bytes,
        help=f"largest request or report payload, checked before decoding (default {d.max_payload_bytes})",
    )
    g.add_argument(
        "--max-live-agents",
        type=int,
        default=d.max_live_agents,
        help=f"agents' liveliness tokens tracked (default {d.max_live_agents})",
    )
    g.add_argument(
        "--max-queued-voi",
        type=int,
        default=d.max_queued_voi,
        help=f"value-of-information requests waiting (default {d.max_queued_voi})",
    )
    g.add_argument(
        "--status-share",
        type=float,
        default=d.status_share,
        help=f"largest share of the engine's time spent on status requests (default {d.status_share})",
    )
    g.add_argument(
        "--stop-timeout",
        type=float,
        default=d.stop_timeout,
        help=f"seconds a stop waits for running jobs after cancelling them (default {d.stop_timeout})",
    )
    g.add_argument(
        "--max-queue-wait",
        type=float,
        default=d.max_queue_wait,
        help="seconds a job someone waits for may wait to start; then its requests get"
        f" limit_exceeded (0: no bound; default {d.max_queue_wait})",
    )
    g.add_argument(
        "--preempt-after",
        type=float,
        default=d.preempt_after,
        help="seconds a running job keeps its worker before a waited-for job of another map may"
        f" run in its place (default {d.preempt_after}; README 'Scheduling')",
    )
    g.add_argument(
        "--max-preempted",
        type=int,
        default=None,
        help="express jobs running at once in preempted jobs' places (default: one per worker;"
        " 0: no preemption)",
    )


def _limits(args: argparse.Namespace) -> ServiceLimits:
    return ServiceLimits(
        max_queued_jobs=args.max_queued_jobs,
        max_jobs_per_agent=args.max_jobs_per_agent,
        max_payload_bytes=args.max_payload_bytes,
        max_live_agents=args.max_live_agents,
        max_queued_voi=args.max_queued_voi,
        status_share=args.status_share,
        stop_timeout=args.stop_timeout,
        max_queue_wait=args.max_queue_wait,
        preempt_after=args.preempt_after,
        max_preempted=args.max_preempted,
    ).check()


def _resume(directory: str | None, args: argparse.Namespace, config: EngineConfig) -> ResumePoint | None:
    """The state recorded in ``directory`` (``None``: nothing recorded yet); raises
    :class:`PlannerError` (``--resume`` without a recording directory, or with another
    configuration than the recorded one; a recording that cannot be resumed).  With
    ``--replicate`` the point keeps every event: a replica's recording is its log."""
    if directory is None:
        raise InvalidRequest("--resume needs a recording: --record DIR (or $PLANNER_SVC_RECORD)")
    if not has_recording(directory):
        return None
    point = resume(directory, keep_events=args.replicate)  # (a replica serves its log again)
    if point.run.config_json != canonical_config(config).decode():
        raise InvalidRequest(
            f"--resume: {directory} was recorded with the engine configuration {point.run.config_json};"
            f" these flags give {canonical_config(config).decode()}: resume with the same options"
        )
    return point


def _continue(svc: PlannerService, rec: Recorder | None, point: ResumePoint) -> None:
    """Set up ``svc`` (before it starts) and ``rec`` to go on from ``point``."""
    if rec is not None:
        rec.continue_at(
            segment=point.segment,
            events=point.events,
            outputs=point.outputs,
            last_time=point.last_time,
            maps=point.maps,
            scene=point.scene,
        )
    svc.continue_after(point.max_rid)  # request ids go on after the recorded ones
    svc.replication.restore(point.log)  # (a replica's recording is its log: empty unless --replicate)


def load_maps(
    specs: list[str], examples: bool, args: argparse.Namespace | None = None
) -> list[tuple[str, MapSpec]]:
    out = [(name, load_map(example_path(name)).spec) for name in (EXAMPLES if examples else ())]
    for text in specs:
        map_id, path = _map_arg(text)
        out.append((map_id, load_with_options(path, None, args).spec if args else load_map(path).spec))
    return out


def serve_main(argv: list[str] | None = None) -> int:
    """``planner-svc serve``; returns the exit code (errors: ``error [code]: message``, 2)."""
    return run(_serve, argv)


def _serve(argv: list[str]) -> int:
    args = serve_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(message)s"
    )
    for h in logging.getLogger().handlers:  # no raw control or bidi characters in the log
        h.setFormatter(EscapingFormatter("%(levelname)s %(message)s"))
    if args.workers < 1 or args.budget < 1 or args.max_budget < args.budget:
        raise InvalidRequest("need --workers >= 1 and 1 <= --budget <= --max-budget")
    check_max_search_bytes(args.max_search_bytes)
    serving_process()  # (bus/workers.py: the GIL's switch interval)
    limits = _limits(args)
    maps = load_maps(args.map, not args.no_examples, args)
    cfg = make_config(mode=args.mode, listen=args.listen, connect=args.connect, config_file=args.config)
    engine = Engine(
        EngineConfig(
            args.planner,
            args.budget,
            args.max_budget,
            conflict_policy=args.conflict_policy,
            objective=args.objective,
            max_search_bytes=args.max_search_bytes,
        )
    )
    signer = None if args.sign_key is None else ReplySigner.from_file(args.sign_key)
    authority = None if args.require_signed is None else AgentAuthority(args.require_signed)
    recording = record_dir(args, dict(os.environ))
    record_options(args)
    if recording is not None:
        output_dir(recording, "recording folder")
    point = _resume(recording, args, engine.config) if args.resume else None
    if point is not None:
        engine = point.engine
        print(point.describe(), flush=True)
        for note in point.notes:
            print(f"  note: {note}", flush=True)
    _jit.ensure_compiled(_jit.groups_for(args.planner))  # before the first request, not during it
    stop = threading.Event()
    stop_on_signals(stop)
    sys.setswitchinterval(0.001)  # answer quickly even while a pure-Python plan runs

    def recorder(svc: PlannerService) -> Recorder | None:
        try:
            if point is None:
                rec = make_recorder(recording, args, engine.config, service_id=svc.service_id)
            else:
                rec = Recorder(
                    recording,
                    engine.config,
                    options=record_options(args),
                    seeds=point.run.seeds,
                    service_id=svc.service_id,
                    run_id=point.run.run_id,
                )
                _continue(svc, rec, point)
        except OSError as exc:
            raise OSError(f"cannot record into {recording}: {exc}") from None
        if rec is not None:
            print(rec.describe(), flush=True)
        return rec

    def resume_jobs(svc: PlannerService) -> None:
        if point is not None and point.pending_jobs and not args.replicate:  # (a leader runs them)
            svc._start_jobs([engine.job(j) for j in point.pending_jobs])

    def serving_line(svc: PlannerService) -> None:
        role = f", replica ({svc.role})" if args.replicate else ""
        print(
            f"planner-svc {__version__} serving: prefix {args.prefix!r}, service {svc.service_id}{role},"
            f" {describe(cfg)}",
            flush=True,
        )

    serving = Serving(
        engine,
        args.prefix,
        args.workers,
        args.service_id,
        args.replicate,
        limits,
        signer,
        maps,
        authority,
        workers_kind=args.workers_kind,
    )
    live = _live_view(args.foxglove_port)
    session = open_session(cfg)
    try:
        serve_until(
            session,
            serving,
            stop,
            recorder=recorder,
            close_recorder=_close_recorder,
            before_start=live.attach if live is not None else None,
            after_start=resume_jobs,
            on_serving=serving_line,
            on_stopping=lambda svc: print("planner-svc stopping", flush=True),
            say=lambda message: print(message, flush=True),
        )
    finally:
        close_session(session)
        if live is not None:
            live.close()
    print("planner-svc stopped cleanly", flush=True)
    return 0


# --------------------------------------------------------------------------- demo


def demo_parser() -> argparse.ArgumentParser:
    ap = Parser(
        prog="planner-svc demo", description="a planning service and simulated agents on a map with doors"
    )
    _zenoh_args(ap)
    ap.add_argument("--map", default="office", help="a loaded map id (default office)")
    ap.add_argument("--agents", type=int, default=3, help="simulated agents (default 3)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the hidden world and of extra tasks")
    ap.add_argument(
        "--no-service", action="store_true", help="use a running service instead of an embedded one"
    )
    ap.add_argument(
        "--wait", type=float, default=30.0, help="seconds to wait for a service (with --no-service)"
    )
    ap.add_argument("--max-turns", type=int, default=200, help="stop the agents after this many turns")
    ap.add_argument(
        "--verify-key",
        metavar="PEM",
        help="with --no-service: accept only answers and updates signed by the service with this"
        " public key (security init writes signing/public.pem; the service runs with --sign-key)",
    )
    _record_args(ap, env_default=False)
    return ap


@dataclass
class _Agent:
    name: str
    client: PlannerClient
    start: str
    goal: str
    at: str = ""
    route: tuple[str, ...] = ()
    announced: float | None = None
    cost: float = 0.0
    decisions: int = 0
    updates: int = 0
    outcome: str = ""
    log: list[str] = field(default_factory=list)


def _tasks(g: UGraph, n: int, rng: random.Random, map_id: str) -> list[tuple[str, str]]:
    fixed = list(OFFICE_TASKS) if map_id == "office" else []
    ids = list(g.vertex_ids)
    while len(fixed) < n:
        a, b = rng.sample(ids, 2)
        fixed.append((a, b))
    return fixed[:n]


def _describe_action(a: Action) -> str:
    if a.kind == "move":
        what = "explore" if a.purpose == "explore" else "go to the goal"
        return (
            f"{what} via {' -> '.join(a.path[1:])} (cost {a.path_cost:g});"
            f" expects {a.expected_cost or 0:.2f} more (decision {a.decision}, plan {a.plan})"
        )
    return f"{a.kind} (decision {a.decision})"


def _wait_idle(
    session: zenoh.Session, prefix: str, timeout: float = 10.0, verify: ReplyVerifier | None = None
) -> None:
    """Until the service runs no planning job (so plan updates have been published)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if status(session, prefix=prefix, verify=verify).fleet.jobs_running == 0:
            time.sleep(0.02)  # let the last publications arrive
            return
        time.sleep(0.01)


def run_demo(session: zenoh.Session, args: argparse.Namespace, out: list[str]) -> int:
    def say(line: str) -> None:
        out.append(line)
        print(line, flush=True)

    key = getattr(args, "verify_key", None)
    verify = None if key is None else ReplyVerifier.from_file(key)
    doc = map_document(session, args.map, prefix=args.prefix, verify=verify)
    g = UGraph(doc.spec)
    rng = random.Random(args.seed)
    world = sample_world(g, rng)
    hidden = ", ".join(f"{s.id} {'open' if world.on >> s.index & 1 else 'closed'}" for s in g.switches)
    say(
        f"map {args.map!r} ({g.n_vertices} vertices, {g.n_switches} doors);"
        f" hidden world (seed {args.seed}): {hidden}"
    )
    agents = []
    for i, (start, goal) in enumerate(_tasks(g, args.agents, rng, args.map)):
        name = f"r{i + 1}"
        c = PlannerClient(session, name, prefix=args.prefix, verify=verify)
        a = c.assign(args.map, start, goal)
        _print_assigned(say, name, goal, a)
        agents.append(_Agent(name, c, start, goal, at=start, announced=a.summary.expected_cost))
    try:
        for _turn in range(args.max_turns):
            active = [a for a in agents if not a.outcome]
            if not active:
                break
            for ag in active:
                _turn_of(ag, world, say)
                _wait_idle(session, args.prefix, verify=verify)
        _summary(say, agents)
    finally:
        for ag in agents:
            ag.client.close()
    return 0 if all(a.outcome in ("arrived", "unreachable") for a in agents) else 1


def _print_assigned(say: Say, name: str, goal: str, a: TaskAssigned) -> None:
    s = a.summary
    text = (
        f"{name}: task {s.origin} -> {goal} (task {a.task}): expected cost {s.expected_cost:.2f}, P(success)"
        f" {s.p_success:.2f} ({s.planner}, {'optimal' if s.optimal else 'approximate'})"
        if s.status == "solved"
        else f"{name}: no plan ({s.status})"
    )
    say(text)


def _turn_of(ag: _Agent, world: World, say: Say) -> None:
    """One turn: take updates, then ask at a decision point or walk one hop."""
    for u in ag.client.updates():
        if isinstance(u, PlanUpdate):
            ag.updates += 1
            say(
                f"{ag.name}: plan update ({u.reason}, someone's discovery):"
                f" from {u.action.at}, {_describe_action(u.action)}"
            )
            ag.route = ()  # ask again here
        else:
            say(f"{ag.name}: notice {u.code}: {u.message}")
    if not ag.route or ag.at == ag.route[-1]:
        seen = world.observe(ag.at)
        a = ag.client.next_action(ag.at, seen)
        ag.decisions += 1
        sees = ", ".join(f"{o.switch} {'open' if o.open else 'closed'}" for o in seen) or "no doors"
        say(f"{ag.name}: at {ag.at} (sees {sees}): {_describe_action(a)}")
        if a.kind != "move":
            ag.outcome = a.kind
            return
        ag.route = a.path
    i = ag.route.index(ag.at)
    nxt = ag.route[i + 1]
    ag.cost += world.hop(ag.at, nxt)
    ag.at = nxt


def _summary(say: Say, agents: list[_Agent]) -> None:
    say("")
    say(f"{'agent':6} {'task':22} {'announced':>10} {'realised':>9} {'decisions':>9} {'updates':>7}  outcome")
    for a in agents:
        ann = "-" if a.announced is None else f"{a.announced:.2f}"
        say(
            f"{a.name:6} {a.start + ' -> ' + a.goal:22} {ann:>10} {a.cost:9.2f} {a.decisions:9d}"
            f" {a.updates:7d}  {a.outcome or 'unfinished'}"
        )
    say("announced = expected cost (objective A) when the task was assigned; realised = this world")


def demo_main(argv: list[str] | None = None) -> int:
    """``planner-svc demo``; returns the exit code (errors: ``error [code]: message``, 2)."""
    return run(_demo, argv)


def _demo(argv: list[str]) -> int:
    args = demo_parser().parse_args(argv)
    if args.agents < 1:
        raise InvalidRequest("--agents must be >= 1")
    recording = record_dir(args)
    if recording is not None and args.no_service:
        raise InvalidRequest(
            "--record records the embedded service; with --no-service record"
            " on the service (planner-svc serve --record DIR)"
        )
    if recording is not None:
        output_dir(recording, "recording folder")
    if args.verify_key is not None and not args.no_service:
        raise InvalidRequest(
            "--verify-key is for a running service (--no-service): the embedded one does not sign"
        )
    if not args.no_service:
        _jit.ensure_compiled(_jit.groups_for("exact"))
    svc_session = None
    svc = None
    rec = None
    try:
        if args.no_service:
            cfg = make_config(
                mode=args.mode,
                listen=args.listen,
                connect=args.connect,
                config_file=args.config,
                default_mode="client",
            )
        else:
            port = free_port()
            listen = args.listen or [f"tcp/127.0.0.1:{port}"]
            scfg = make_config(mode="peer", listen=listen, config_file=args.config)
            svc_session = open_session(scfg)
            engine = Engine()
            svc = PlannerService(svc_session, engine, prefix=args.prefix)
            rec = make_recorder(recording, args, engine.config, seeds={"demo_world": args.seed})
            svc.recorder = rec  # (before start: no event has been applied yet)
            if rec is not None:
                print(rec.describe())
            for map_id, spec in load_maps([], True):
                svc.load_map(map_id, spec)
            svc.start()
            print(f"planner-svc {__version__} demo: embedded service on {listen[0]}, prefix {args.prefix!r}")
            cfg = make_config(mode="client", connect=[listen[0].replace("0.0.0.0", "127.0.0.1")], listen=[])
        session = open_session(cfg)
        try:
            wait_for_service(
                session, prefix=args.prefix, timeout=args.wait if args.no_service else 5.0, poll=0.5
            )
            return run_demo(session, args, [])
        finally:
            close_session(session)
    finally:
        if svc is not None:
            svc.close()
        if svc_session is not None:
            close_session(svc_session)
        _close_recorder(rec)
        if rec is not None and rec.paths:
            print(f"replay it: planner-replay check {rec.directory}")
