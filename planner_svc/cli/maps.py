"""Map-file options of the commands, and ``planner-svc export`` (an adapter: files, argparse).

:func:`add_import_arguments` gives ``plan``, ``validate`` and ``serve`` the importers' options
(see :mod:`planner_svc.model.importopts`); :func:`import_overrides` reads them back;
:func:`export_main` is the ``export`` command.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from planner_svc.cli.common import Parser, output_file, run
from planner_svc.errors import InvalidRequest, Problem
from planner_svc.model.importopts import import_options_help, parse_assignments
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits
from planner_svc.model.mapfile import FORMATS, import_options_for, load_map

# yaml and the exporters are imported by ``export`` alone: ``plan`` starts without them.


def add_import_arguments(p: argparse.ArgumentParser) -> None:
    """``--door-p-open``, ``--vehicle-speed`` and ``--import-option KEY=VALUE`` (repeatable)."""
    g = p.add_argument_group("map import options (Nav2, Open-RMF; they win over the map's sidecar)")
    g.add_argument("--door-p-open", type=float, help="prior of a door that the file gives none (default 0.9)")
    g.add_argument("--vehicle-speed", type=float, help="Open-RMF: the vehicle's speed in m/s (default 1)")
    g.add_argument(
        "--import-option", action="append", default=[], metavar="KEY=VALUE", help=import_options_help()
    )
    lim = p.add_argument_group("map limits (a map over one is refused before it is built: limit_exceeded)")
    d = DEFAULT_LIMITS
    for flag, field, what in (
        ("--max-map-bytes", "max_map_bytes", "bytes of the map file"),
        ("--max-map-vertices", "max_map_vertices", "vertices"),
        ("--max-map-connections", "max_map_connections", "edges plus switches (Nav2 edges, RMF lanes)"),
        ("--max-yaml-aliases", "max_yaml_aliases", "nodes that YAML aliases add when expanded; 0: none"),
    ):
        lim.add_argument(
            flag, type=_count, dest=field, metavar="N", help=f"{what} (default {getattr(d, field):,})"
        )


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text[:40]!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, not {value}")
    return value


def map_limits(args: argparse.Namespace) -> MapLimits:
    """The map limits: the defaults with the command line's ``--max-*`` flags applied."""
    names = ("max_map_bytes", "max_map_vertices", "max_map_connections", "max_yaml_aliases")
    return DEFAULT_LIMITS.updated(**{k: getattr(args, k, None) for k in names})


def import_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The import options given on the command line (explicit values only)."""
    out = parse_assignments(list(getattr(args, "import_option", []) or []))
    for key in ("door_p_open", "vehicle_speed"):
        value = getattr(args, key, None)
        if value is not None:
            out[key] = value
    return out


def print_warnings(warnings: list[Problem], source: str) -> None:
    for w in warnings:
        print(f"warning: {source}: {w}", file=sys.stderr)


def load_with_options(path: str, fmt: str | None, args: argparse.Namespace) -> Any:
    """Load a map for a command: its sidecar, then the command line's options; warnings to stderr."""
    warnings: list[Problem] = []
    g = load_map(path, warnings=warnings, overrides=import_overrides(args), fmt=fmt, limits=map_limits(args))
    print_warnings(warnings, path)
    return g


def _status(items: list[str]) -> dict[str, bool]:
    out = {}
    for item in items:
        sid, sep, value = item.rpartition("=")
        if not sep or value not in ("open", "closed"):
            raise InvalidRequest(f"--status expects SWITCH=open|closed, got {item!r}")
        out[sid] = value == "open"
    return out


def export_main(argv: list[str] | None = None) -> int:
    """``planner-svc export MAP --to nav2|rmf|geojson -o FILE``; exit 0, or 2 with ``error [code]``."""
    return run(_export, argv)


def _export(argv: list[str]) -> int:
    import yaml

    from planner_svc.model.export import TARGETS, to_geojson, to_rmf

    ap = Parser(prog="planner-svc export", description="Write a map in a robot stack's format.")
    ap.add_argument("map", help="any map file planner-svc reads")
    ap.add_argument("--format", choices=FORMATS, help="format of MAP (default: from suffix and content)")
    ap.add_argument(
        "--to", required=True, choices=TARGETS, help="nav2 route graph, Open-RMF nav graph, GeoJSON"
    )
    ap.add_argument("-o", "--output", required=True, help="file to write ('-' for stdout)")
    ap.add_argument(
        "--status", action="append", default=[], metavar="SWITCH=open|closed", help="a learnt status"
    )
    add_import_arguments(ap)
    args = ap.parse_args(argv)
    if args.output != "-":
        output_file(args.output, "-o file")
    graph = load_with_options(args.map, args.format, args)
    statuses = _status(args.status)
    if args.to == "rmf":
        opts = import_options_for(args.map).updated(import_overrides(args), "command line")
        text = yaml.safe_dump(to_rmf(graph.spec, opts, statuses), sort_keys=False, default_flow_style=None)
    else:
        text = json.dumps(to_geojson(graph.spec, nav2=args.to == "nav2", statuses=statuses), indent=1) + "\n"
    if args.output == "-":
        sys.stdout.write(text)
    else:
        Path(args.output).write_text(text)
        print(f"{args.output}: {args.to} ({graph.n_vertices} vertices, {graph.n_switches} switches)")
    return 0


def describe_map(spec: Any) -> list[str]:
    """What ``validate`` prints under its ``ok`` line: the connections, switches and lanes of a
    map (a door on several lanes is one switch), its levels, and what the importer joined (two
    opposite lanes or edges of the file made one undirected connection, a door's lane pairs
    made one switch, a lift's waypoints joined by edges), counted from the map itself."""
    sw = spec.switches
    lanes = sum(len(s.lanes) for s in sw)
    conns = [*spec.edges, *(c for s in sw for c in s.connections())]
    directed = sum(1 for c in conns if c.directed)
    out = [
        f"  connections: {len(conns)} ({len(spec.edges)} certain, {len(sw) + lanes} behind"
        f" {len(sw)} switches; {directed} one-way)",
    ]
    multi = [s for s in sw if s.lanes]
    out.append(
        f"  switches: {len(sw)}, {len(multi)} of them on several lanes ({len(sw) + lanes} lanes in all)"
    )
    levels = sorted({v.level for v in spec.vertices if v.level is not None})
    if levels:
        per = {lv: sum(1 for v in spec.vertices if v.level == lv) for lv in levels}
        out.append("  levels: " + ", ".join(f"{lv} ({per[lv]} vertices)" for lv in levels))
    with_origin = [c for c in conns if c.origin is not None]
    drawn = [c for c in with_origin if not c.origin.lift]  # (a lift's moves are not the file's lanes)
    if drawn:
        pairs = sum(1 for c in drawn if c.origin.ids and c.origin.back)
        many = sum(1 for c in drawn if len(c.origin.ids) > 1 or len(c.origin.back) > 1)
        file_ids = sum(len(c.origin.ids) + len(c.origin.back) for c in drawn)
        out.append(
            f"  joined: {file_ids} connections of the file into {len(drawn)}"
            f" ({pairs} opposite pairs made one undirected connection"
            + (f", {many} with parallel duplicates" if many else "")
            + ")"
        )
    for s in multi:
        ends = ", ".join(f"{c.source}-{c.target}" for c in s.connections())
        out.append(f"  joined: door {s.id}: one switch on {len(s.lanes) + 1} lanes ({ends})")
    lifts: dict[str, int] = {}
    for c in with_origin:
        if c.origin.lift:
            lifts[c.origin.lift] = lifts.get(c.origin.lift, 0) + 1
    for name in sorted(lifts):
        n = lifts[name]
        out.append(f"  joined: lift {name}: {n} connection{'s' if n != 1 else ''} between its levels")
    return out
