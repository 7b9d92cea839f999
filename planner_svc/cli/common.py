"""What every command line of the project shares: one parser class, one error wrapper, path checks.

- :class:`Parser`: an ``argparse`` parser whose usage errors are typed (:class:`UsageError`,
  code ``usage``) instead of argparse's own exit, and whose help shows every default.
- :func:`run`: runs a command's ``main`` and turns every typed error into
  ``error [code]: message`` on stderr and an exit code; nothing else in the project prints an
  error line by hand.
- :func:`output_file`, :func:`output_dir` (from :mod:`planner_svc.outputs`, where the image
  writers' check shares them): check an output file (its folder must exist) or folder (made if
  missing) before any work starts, so that a long run never ends in a traceback and lost results.
- :func:`require`: an optional dependency (``pip install 'planner-svc[plot]'``), checked up front.
- :func:`example_path`: a bundled example map by name (``office``, ``figure2``).

Exit codes: 0 success, 1 a check found differences (replay), 2 bad input or an environment
that cannot be used, 3 budget exceeded (``plan``), 70 a bug in planner-svc (``internal``),
130 interrupted.  This module imports only the standard library, :mod:`planner_svc.errors` and
:mod:`planner_svc.outputs`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import textwrap
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, NoReturn

from planner_svc.errors import InternalError, InvalidRequest, MissingExtra, PlannerError
from planner_svc.outputs import output_dir as output_dir
from planner_svc.outputs import output_file as output_file

EXIT_OK = 0
EXIT_INPUT = 2
EXIT_BUG = 70
EXIT_INTERRUPTED = 130


class UsageError(InvalidRequest):
    """A command line that does not parse (unknown option, bad value, missing argument)."""

    code = "usage"


class HelpFormatter(argparse.HelpFormatter):
    """Help that shows every default that means something (``(default: X)``), and wraps a
    description paragraph by paragraph (a paragraph whose lines are indented is kept as it is)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if (
            "default" in text
            or action.default is None
            or action.default is argparse.SUPPRESS
            or action.nargs == 0  # a flag: --x / --no-x
            or (not action.option_strings and action.nargs in (argparse.ZERO_OR_MORE, argparse.ONE_OR_MORE))
        ):
            return text
        return text + " (default: %(default)s)"

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        paragraphs = text.strip("\n").split("\n\n")
        out = []
        for para in paragraphs:
            lines = para.split("\n")
            if any(line.startswith(" ") for line in lines):
                out.append("\n".join(indent + line for line in lines))
            else:
                out.append(
                    textwrap.fill(" ".join(lines), width, initial_indent=indent, subsequent_indent=indent)
                )
        return "\n\n".join(out)


class Parser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` that raises :class:`UsageError` instead of exiting."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{self.prog}: {message} (see: {self.prog} --help)")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {value}")
    return value


def add_max_search_bytes(ap: argparse.ArgumentParser, default: int) -> None:
    """``--max-search-bytes`` of ``plan`` and ``serve`` (``EngineConfig.max_search_bytes``,
    ``default``); :func:`check_max_search_bytes` refuses a value below 0 or above 2**63-1 as a typed error."""
    ap.add_argument(
        "--max-search-bytes",
        type=int,
        default=default,
        metavar="BYTES",
        help="the bytes one decision's search tree (ucto, auto's ucto fallback) may hold, and"
        " separately its sampled worlds (every sampling planner: over it, limit_exceeded); a full"
        " tree goes on searching without storing new nodes (no request is refused for it);"
        f" 0: no bound (default {default:,})",
    )


def check_max_search_bytes(value: int) -> None:
    """Refuse a ``--max-search-bytes`` below 0 or above 2**63-1 (``invalid_request``, exit 2)."""
    from planner_svc.planning.base import check_search_bytes

    check_search_bytes(value, "--max-search-bytes")


def require(module: str, extra: str, why: str) -> None:
    """Refuse up front if an optional dependency is missing (``pip install 'planner-svc[EXTRA]'``)."""
    from importlib.util import find_spec

    if find_spec(module) is None:
        raise MissingExtra(f"{why} needs {module}: pip install 'planner-svc[{extra}]'")


def example_path(name: str) -> Path:
    """Path of a bundled example map (``planner_svc/examples/NAME.json``; it may not exist)."""
    from importlib import resources

    return Path(str(resources.files("planner_svc") / "examples" / f"{name}.json"))


def _say(stream: IO[str], line: str) -> None:
    with contextlib.suppress(OSError, ValueError):  # stderr closed: nothing more can be said
        print(line, file=stream, flush=True)


def run(main: Callable[[list[str]], int], argv: Sequence[str] | None = None) -> int:
    """Run ``main(argv)`` and map every error to ``error [code]: message`` and an exit code.

    Typed errors (:class:`~planner_svc.errors.PlannerError`, usage included) and ``OSError``
    (code ``io``) exit 2; ``KeyboardInterrupt`` 130; a closed stdout (``| head``) 0.  Anything
    else is a bug: ``error [internal]`` and exit 70 (``PLANNER_SVC_DEBUG=1`` prints the
    traceback too).  ``SystemExit`` (``--help``, ``--version``) passes through."""
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        return int(main(args))
    except PlannerError as exc:
        _say(sys.stderr, f"error [{exc.code}]: {exc.message}")
        return EXIT_INPUT
    except BrokenPipeError:
        _quiet_stdout()
        return EXIT_OK
    except OSError as exc:
        _say(sys.stderr, f"error [io]: {_os_message(exc)}")
        return EXIT_INPUT
    except KeyboardInterrupt:
        _say(sys.stderr, "error [interrupted]: stopped by the user")
        return EXIT_INTERRUPTED
    except RecursionError as exc:  # a pathological input (e.g. a map nested too deep)
        _say(sys.stderr, f"error [{InvalidRequest.code}]: input too deeply nested: {exc}")
        return EXIT_INPUT
    except Exception as exc:
        if os.environ.get("PLANNER_SVC_DEBUG") == "1":
            traceback.print_exc()
        _say(
            sys.stderr,
            f"error [{InternalError.code}]: {type(exc).__name__}: {exc} (a bug in planner-svc;"
            " PLANNER_SVC_DEBUG=1 shows where)",
        )
        return EXIT_BUG


def _os_message(exc: OSError) -> str:
    if exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return str(exc)


def _quiet_stdout() -> None:
    # Python flushes stdout at exit and would complain about the closed pipe once more.
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
