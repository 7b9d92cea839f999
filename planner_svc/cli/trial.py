"""``planner-svc trial`` and ``planner-svc voi``: :func:`trial_main` and :func:`voi_main`.

``trial --agents N --map MAP --seed S`` runs a field trial (:mod:`planner_svc.trial.harness`): N simulated
agents as zenoh clients of a live service (``--replicas R``, in this process or
``--processes``), in a hidden world drawn from the priors with the seed, once with sharing and
once without; it writes ``report.json``, ``report.txt``, ``trial.png`` and the MCAP
recordings (``recordings/REPLICA/``, unless ``--no-record``) into ``--out`` and prints the
report.  ``--memory`` runs the engine in memory instead (no zenoh, no recording).  Exit 0, or
2 with ``error [code]: message``.

``voi MAP`` prints the value of information of every unknown switch (:mod:`planner_svc.fleet.voi`) for agents
``--agent FROM:TO`` (their current vertex and goal) and statuses ``--known SWITCH=open|closed``;
``voi --live MAP_ID`` asks a running service instead (the ``P/voi/{map}`` key; ``--connect``,
``--prefix``).  ``--json`` prints one JSON object.

``MAP`` is a bundled map name (``office``, ``figure2``) or a map file.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import msgspec

from planner_svc import _jit
from planner_svc.cli.common import Parser, example_path, output_dir, positive_int, require, run
from planner_svc.errors import InvalidRequest
from planner_svc.fleet.jobs import EngineConfig
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.mapfile import load_map
from planner_svc.model.ugraph import UGraph


def resolve_map(text: str) -> tuple[UGraph, str]:
    """A bundled example by name, else a map file; returns ``(graph, name)``."""
    bundled = example_path(text)
    if "/" not in text and "." not in text and bundled.is_file():
        return load_map(bundled), text
    return load_map(text), Path(text).stem


# --------------------------------------------------------------------------- trial


def trial_parser() -> argparse.ArgumentParser:
    ap = Parser(prog="planner-svc trial", description="a field trial with shared discoveries")
    ap.add_argument("--agents", type=int, default=20, help="simulated agents (default 20)")
    ap.add_argument("--map", default="office", help="bundled map name or map file (default office)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the hidden world and the tasks")
    ap.add_argument("--out", type=Path, help="output directory (default trial-MAP-sSEED)")
    ap.add_argument("--replicas", type=int, default=1, help="service replicas (default 1)")
    ap.add_argument("--processes", action="store_true", help="run each replica in its own process")
    ap.add_argument(
        "--kill-leader-at",
        type=int,
        metavar="TURN",
        help="kill the leading replica at this turn (shared run)",
    )
    ap.add_argument(
        "--policy",
        choices=("first", "latest", "witness"),
        default=EngineConfig().conflict_policy,
        help="conflict policy (default: witness, as serve's)",
    )
    ap.add_argument("--workers", type=int, default=2, help="planning workers per replica")
    ap.add_argument("--no-record", action="store_true", help="do not record to MCAP")
    ap.add_argument("--no-plot", action="store_true", help="do not draw trial.png")
    ap.add_argument("--memory", action="store_true", help="engine in memory, no zenoh (the reference)")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    return ap


def trial_main(argv: list[str] | None = None) -> int:
    """``planner-svc trial``; returns the exit code (errors: ``error [code]: message``, 2)."""
    return run(_trial, argv)


def _trial(argv: list[str]) -> int:
    from planner_svc.trial.harness import TrialOptions, memory_report, run_trial
    from planner_svc.trial.report import render

    args = trial_parser().parse_args(argv)
    # every check comes before the output folder is made
    if not args.no_plot:
        require("matplotlib", "plot", "the trial's picture (trial.png; --no-plot skips it)")
    graph, name = resolve_map(args.map)
    out: Path = args.out or Path(f"trial-{name}-s{args.seed}")
    opts = TrialOptions(
        agents=args.agents,
        seed=args.seed,
        replicas=args.replicas,
        processes=args.processes,
        record=None if args.no_record or args.memory else out / "recordings",
        kill_leader_at=args.kill_leader_at,
        workers=args.workers,
        policy=args.policy,
    ).check()
    output_dir(out, "trial output folder")
    _jit.ensure_compiled(_jit.groups_for("exact"))
    if args.memory:
        rep = memory_report(graph, name, opts)
        if not args.no_plot:
            from planner_svc.trial.plot import plot_trial

            rep = msgspec.structs.replace(rep, plot=str(plot_trial(graph, rep, out / "trial.png")))
    else:
        from planner_svc.progress import WorkMeter

        with WorkMeter(f"trial ({args.agents} agents)", "turns") as meter:

            def progress(run_name: str, turn: int) -> None:
                meter.label = f"trial ({args.agents} agents, {run_name} run)"
                meter.update(turn)

            rep = run_trial(
                graph,
                name,
                opts,
                out=out,
                plot=not args.no_plot,
                progress=progress if meter.enabled else None,
            )
    (out / "report.json").write_bytes(msgspec.json.format(msgspec.json.encode(rep), indent=2) + b"\n")
    text = render(rep)
    (out / "report.txt").write_text(text + "\n")
    if args.json:
        print(msgspec.json.format(msgspec.json.encode(rep), indent=2).decode())
    else:
        print(text)
        print(f"written: {out / 'report.json'}, {out / 'report.txt'}")
    return 0


# --------------------------------------------------------------------------- voi


def voi_parser() -> argparse.ArgumentParser:
    ap = Parser(
        prog="planner-svc voi", description="value of information of every unknown switch, for the fleet"
    )
    ap.add_argument("map", help="bundled map name or map file; with --live: the service's map id")
    ap.add_argument(
        "--agent", action="append", default=[], metavar="FROM:TO", help="an agent's vertex and goal"
    )
    ap.add_argument(
        "--known",
        action="append",
        default=[],
        metavar="SWITCH=open|closed",
        help="a switch status the fleet already knows (repeatable)",
    )
    ap.add_argument("--planner", default="exact", help="planner spec NAME[:key=value,...]")
    ap.add_argument("--budget", type=positive_int, default=200_000, help="work budget per plan")
    ap.add_argument("--live", action="store_true", help="ask a running service (key P/voi/MAP)")
    ap.add_argument("--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint (with --live)")
    ap.add_argument("--prefix", default="planner", help="key prefix (with --live)")
    ap.add_argument(
        "--timeout", type=float, default=30.0, help="seconds to wait for the service (with --live)"
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def voi_main(argv: list[str] | None = None) -> int:
    """``planner-svc voi``; returns the exit code (errors: ``error [code]: message``, 2)."""
    return run(_voi, argv)


def _voi(argv: list[str]) -> int:
    from planner_svc.fleet.voi import fleet_voi, render
    from planner_svc.messages import VoiReport

    args = voi_parser().parse_args(argv)
    if args.live:
        report = live_voi(args.map, args.connect, args.prefix, args.timeout)
    else:
        graph, name = resolve_map(args.map)
        k = Knowledge()
        for text in args.known:
            sw, _, state = text.partition("=")
            if state not in ("open", "closed"):
                raise InvalidRequest(f"--known {text!r}: expected SWITCH=open or SWITCH=closed")
            try:
                k = k.with_status(graph.switch_index(sw), state == "open")
            except KeyError:
                raise InvalidRequest(f"--known {text!r}: no switch {sw!r} in the map") from None
        tasks = []
        for i, text in enumerate(args.agent):
            start, sep, goal = text.partition(":")
            if not sep:
                raise InvalidRequest(f"--agent {text!r}: expected FROM:TO")
            tasks.append((f"agent{i + 1}", graph.vertex(start, "agent vertex"), graph.vertex(goal, "goal")))
        if not tasks:
            raise InvalidRequest("give at least one --agent FROM:TO")
        from planner_svc.planning.registry import planner_from_spec

        planner_from_spec(args.planner)  # a bad spec is refused before anything compiles
        _jit.ensure_compiled(_jit.groups_for(args.planner))
        report = fleet_voi(graph, k, tasks, map_id=name, planner=args.planner, budget=args.budget)
    assert isinstance(report, VoiReport)
    if args.json:
        print(msgspec.json.format(msgspec.json.encode(report), indent=2).decode())
    else:
        print(render(report))
    return 0


def live_voi(map_id: str, connect: list[str] | None, prefix: str, timeout: float) -> object:
    """Ask a running service for ``map_id``'s value of information (raises PlannerError)."""
    import zenoh

    from planner_svc.bus.config import close_session, make_config, open_session
    from planner_svc.bus.keys import Keys
    from planner_svc.bus.service import ReplicaKeys
    from planner_svc.errors import Unavailable, remote
    from planner_svc.messages import VOI_DECODER, ErrorReply, decode

    key = ReplicaKeys(Keys(prefix)).voi(map_id)
    session = open_session(make_config(mode="client", connect=connect))
    try:
        try:
            replies = list(session.get(key, timeout=timeout))
        except zenoh.ZError as exc:
            raise Unavailable(f"voi: {exc}") from None
        if not replies:
            raise Unavailable(f"voi: no planner service answers {key}")
        sample = replies[0].ok if replies[0].ok is not None else replies[0].err
        data = b"" if sample is None else bytes(sample.payload.to_bytes())
        if b"Timeout" in data[:64] and not data.startswith(b"{"):
            raise Unavailable(f"voi: no answer within {timeout} s")
        answer = decode(VOI_DECODER, data, "voi")
        if isinstance(answer, ErrorReply):
            raise remote(answer.code, answer.message)
        return answer
    finally:
        close_session(session)
