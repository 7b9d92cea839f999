"""Every subcommand of ``planner-svc`` and ``planner-replay`` on bad input: ``error [code]: ...``,
exit 2, never a traceback and never the ``internal`` code (which :func:`planner_svc.cli.common.run`
reserves for bugs).

A small seeded generator builds the command lines: each case takes one *poison* that must be
refused before any work starts (a missing, garbage or unwritable path; an out-of-range value;
an unknown option), then adds random options of that subcommand with random values, some of
them bad too.  The seed is printed with every failure, so a failure can be replayed.
"""

from __future__ import annotations

import random
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from planner_replay import cli as replay_cli

from planner_svc.cli import app as cli
from planner_svc.cli.draw import draw_parser
from planner_svc.cli.plan import plan_parser, validate_parser, warmup_parser
from tests.paths import EXAMPLES

FIGURE2 = EXAMPLES / "figure2.json"

GARBAGE: dict[str, bytes] = {
    "garbage.json": b'{"vertices": [{"id": 1}], "edges": "no"}',
    "garbage.yaml": b"vertices: [\n  - {id: a\n",
    "garbage.graph": b"p 3 x\ne 1 2 1.5 -3\n",
    "garbage.geojson": b'{"type": "FeatureCollection", "features": [{"type": 7}]}',
    "binary.json": bytes(range(256)),
    "empty.json": b"",
    "garbage.mcap": b"\x89MCAP0\r\n" + b"\x00" * 40,
    "text.mcap": b"not a recording at all\n",
}


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("fuzz")
    out = {}
    for name, data in GARBAGE.items():
        (d / name).write_bytes(data)
        out[name] = d / name
    (d / "a_file").write_text("x")
    out["under_a_file"] = d / "a_file" / "sub" / "out.png"  # its folder cannot be made
    out["a_dir"] = d
    out["missing"] = d / "no" / "such.json"
    return out


def poisons(f: dict[str, Path]) -> dict[str, list[list[str]]]:
    """Per command, argument lists that must each be refused before any work."""
    maps = [str(f[n]) for n in GARBAGE if not n.endswith(".mcap")] + [str(f["missing"]), str(f["a_dir"])]
    recs = [str(f["garbage.mcap"]), str(f["text.mcap"]), str(f["missing"]), str(f["empty.json"])]
    fig = str(FIGURE2)
    return {
        "plan": [[m, "--from", "A", "--to", "B"] for m in maps]
        + [
            [fig, "--from", "A", "--to", "B", "--budget", "-5"],
            [fig, "--from", "A", "--to", "Z"],
            [fig, "--from", "A"],
            [fig, "--from", "A", "--to", "B", "--planner", "nosuch"],
            [fig, "--from", "A", "--to", "B", "--planner", "ucto:rollouts=-1"],
            [fig, "--from", "A", "--to", "B", "--max-nodes", "0"],
            [fig, "--format", "xml"],
            [],
        ],
        "validate": [[m] for m in maps] + [[], [fig, "--format", "nope"]],
        "evaluate": [[m] for m in maps]
        + [
            [fig, "--plot", str(f["under_a_file"])],
            [fig, "--json", str(f["a_dir"])],
            [fig, "--episodes", "1"],
            [fig, "--planner", "nosuch"],
            [fig, "--exact-budget", "-3"],
        ],
        "trial": [["--map", m, "--memory", "--out", str(f["a_dir"] / "t")] for m in maps]
        + [
            ["--memory", "--agents", "0", "--out", str(f["a_dir"] / "t0")],
            ["--memory", "--out", str(f["garbage.json"])],
            ["--memory", "--out", str(f["under_a_file"])],
            ["--memory", "--policy", "sometimes"],
        ],
        "voi": [[m, "--agent", "A:B"] for m in maps]
        + [["figure2", "--agent", "A"], ["figure2"], ["figure2", "--agent", "A:B", "--known", "C-D=ajar"]],
        "serve": [["--map", m, "--no-examples"] for m in maps] + [["--workers", "0"], ["--budget", "-1"]],
        "demo": [
            ["--agents", "0"],
            ["--record", str(f["garbage.json"])],
            ["--record", str(f["under_a_file"])],
        ],
        "warmup": [["--bogus"]],
        "draw": [[m, "-o", str(f["a_dir"] / "d.png")] for m in maps]
        + [[fig, "-o", str(f["under_a_file"])], [fig, "-o", str(f["a_dir"] / "d.txt")], [fig]],
        "export": [[m, "--to", "geojson", "-o", "-"] for m in maps]
        + [[fig, "--to", "nope", "-o", "-"], [fig, "--to", "rmf", "-o", str(f["under_a_file"])]],
        "replay check": [[r] for r in recs] + [[]],
        "replay info": [[r] for r in recs],
        "replay export": [[r] for r in recs] + [[recs[0], "--format", "xml"]],
        "replay recover": [[r] for r in recs[2:]] + [[recs[0], recs[1], "-o", str(f["a_dir"] / "x.mcap")]],
        "replay compact": [[r] for r in recs[2:]],
    }


NOISE = ["--seed", "--json", "--quiet", "--max-diffs", "--episodes", "--prefix", "-v", "--no-plot"]
VALUES = ["-1", "0", "nan", "", "x" * 300, "1e999", "A:B", "../..", "--", "é", "3"]


def case(rng: random.Random, table: dict[str, list[list[str]]]) -> tuple[str, list[str]]:
    command = rng.choice(sorted(table))
    argv = list(rng.choice(table[command]))
    for _ in range(rng.randrange(3)):
        extra = [rng.choice(NOISE)]
        if rng.random() < 0.6:
            extra.append(rng.choice(VALUES))
        argv += extra
    return command, argv


def invoke(command: str, argv: list[str]) -> Callable[[], int]:
    if command.startswith("replay "):
        return lambda: replay_cli.main([command.split()[1], *argv])
    return lambda: cli.main([command, *argv])


def check(capsys: pytest.CaptureFixture[str], command: str, argv: list[str], seed: object) -> None:
    code = invoke(command, argv)()
    out, err = capsys.readouterr()
    where = f"seed {seed}: {command} {argv!r}"
    assert code == 2, f"{where}: exit {code}\n{out}\n{err}"
    assert "Traceback" not in err + out, f"{where}\n{err}"
    assert err.startswith("error ["), f"{where}: stderr does not start with 'error [':\n{err}"
    assert "error [internal]" not in err, f"{where}: a bug\n{err}"


def test_every_poison_is_refused(files: dict[str, Path], capsys: pytest.CaptureFixture[str]) -> None:
    for command, cases in sorted(poisons(files).items()):
        for argv in cases:
            check(capsys, command, argv, "none")


@pytest.mark.parametrize("seed", range(6))
def test_random_bad_command_lines(
    seed: int, files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    rng = random.Random(seed)
    table = poisons(files)
    for _ in range(25):
        command, argv = case(rng, table)
        check(capsys, command, argv, seed)


def test_console_scripts_and_python_m_print_no_traceback(files: dict[str, Path]) -> None:
    """The real entry points, in fresh processes (what a user runs)."""
    for cmd in (
        [sys.executable, "-m", "planner_svc", "plan", str(files["garbage.graph"])],
        [sys.executable, "-m", "planner_svc", "nosuch"],
        [sys.executable, "-m", "planner_replay", "info", str(files["text.mcap"])],
        [
            sys.executable,
            "-m",
            "planner_svc.cli",
            "evaluate",
            str(FIGURE2),
            "--plot",
            str(files["under_a_file"]),
        ],
    ):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
        assert r.returncode == 2, (cmd, r.stdout, r.stderr)
        assert r.stderr.startswith("error [") and "Traceback" not in r.stderr, (cmd, r.stderr)


def test_no_arguments_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main([]) == 2
    err = capsys.readouterr().err
    assert "usage: planner-svc" in err and "error [usage]" in err
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: planner-svc") and "Optimal navigation plans" in out
    assert "command-line entry points" not in out  # not the module's docstring
    assert replay_cli.main([]) == 2


def test_every_argument_of_every_parser_has_help() -> None:
    import argparse

    from planner_replay.cli import parser as replay_parser

    from planner_svc.cli.evaluate import build_parser as evaluate_parser
    from planner_svc.cli.replica import parser as replica_parser
    from planner_svc.cli.serve import demo_parser, serve_parser
    from planner_svc.cli.trial import trial_parser, voi_parser

    parsers = {
        "draw": draw_parser(),
        "plan": plan_parser(),
        "validate": validate_parser(),
        "warmup": warmup_parser(),
        "serve": serve_parser(),
        "demo": demo_parser(),
        "trial": trial_parser(),
        "voi": voi_parser(),
        "evaluate": evaluate_parser(),
        "replica": replica_parser(),
    }
    for action in replay_parser()._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                parsers[f"replay {name}"] = sub
                assert sub.description, f"planner-replay {name} has no description"
    assert set(cli.COMMANDS) >= {n for n in parsers if " " not in n and n != "replica"}
    missing = [
        f"{name} {a.option_strings or a.dest}"
        for name, p in parsers.items()
        for a in p._actions
        if not a.help and not isinstance(a, argparse._SubParsersAction)
    ]
    assert missing == []
