"""Run the README as a newcomer would, and compare what it prints with what the README shows.

1. In a fresh virtual environment (``--venv``, made if missing) and a fresh user cache (numba's
   kernels compile once, as on a new machine), the commands of "## Two commands", in order:
   ``pip install . && planner-svc demo``, then ``pip install -e ".[test]" && python -m pytest``
   (``--no-tests`` leaves out the pytest part; the install still runs, since that is what
   broke the tools in issue 13).
2. Then every command of "## A five-minute walkthrough": each ``$ command`` of a ``console``
   block, whose stdout must equal the block's lines (numbers after ``seconds:`` masked), and each
   line of a ``sh`` block, whose exit code must be 0 or the ``exit N`` its comment states.
   These run in a scratch folder that links to the checkout's ``planner_svc/`` and ``tests/``
   (so outputs such as ``trial-office-s1/`` and ``/tmp/rec`` land in scratch).

No command may print a traceback.  Exit 0 when everything matches, 1 otherwise, with a diff.
Standard library only; run with any Python >= 3.11: ``python3 .ci/readme_check.py``.
"""

from __future__ import annotations

import argparse
import difflib
import os
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 1800


@dataclass
class Step:
    command: str
    expected: list[str] | None  # stdout lines (console blocks), or None: only the exit code counts
    exit_code: int
    where: str


def section(text: str, title: str) -> str:
    m = re.search(rf"^## {re.escape(title)}\n(.*?)(?=^## )", text, re.S | re.M)
    if m is None:
        raise SystemExit(f"readme-check: README.md has no section '## {title}'")
    return m.group(1)


def blocks(text: str) -> list[tuple[str, list[str], int]]:
    """``(language, lines, line number)`` of every fenced block."""
    out = []
    for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M):
        out.append((m.group(1), m.group(2).splitlines(), text.count("\n", 0, m.start()) + 1))
    return out


def split_comment(line: str) -> tuple[str, str]:
    """``command  # comment`` -> (command, comment), with ``#`` inside quotes left alone."""
    in_single = in_double = False
    for i, ch in enumerate(line):
        if ch == "'" and not in_double:
            in_single = not in_single
        elif ch == '"' and not in_single:
            in_double = not in_double
        elif ch == "#" and not in_single and not in_double and (i == 0 or line[i - 1].isspace()):
            return line[:i].strip(), line[i + 1 :].strip()
    return line.strip(), ""


def steps_of(text: str, title: str) -> list[Step]:
    steps: list[Step] = []
    for lang, lines, lineno in blocks(section(text, title)):
        if lang == "console":
            i = 0
            while i < len(lines):
                if not lines[i].startswith("$ "):
                    i += 1
                    continue
                cmd = lines[i][2:]
                j = i + 1
                while j < len(lines) and not lines[j].startswith("$ "):
                    j += 1
                steps.append(Step(cmd, lines[i + 1 : j], 0, f"{title}, console block at line {lineno}"))
                i = j
        elif lang == "sh":
            for k, line in enumerate(lines):
                cmd, comment = split_comment(line)
                if not cmd:
                    continue
                m = re.search(r"\bexit (\d+)\b", comment)
                steps.append(
                    Step(cmd, None, int(m.group(1)) if m else 0, f"{title}, sh line {lineno + k + 1}")
                )
    return steps


MASKS = [
    (re.compile(r"^(seconds:\s+)\S+$"), r"\1<masked>"),
]


def mask(lines: list[str]) -> list[str]:
    out = []
    for line in lines:
        for rx, repl in MASKS:
            line = rx.sub(repl, line)
        out.append(line.rstrip())
    return out


def run(step: Step, env: dict[str, str], cwd: Path, log: Path | None = None) -> list[str]:
    """Problems found (empty: the step passed)."""
    t0 = time.monotonic()
    print(f"readme-check: $ {step.command}", flush=True)
    r = subprocess.run(
        ["bash", "-c", "set -o pipefail; " + step.command],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )
    print(f"readme-check:   exit {r.returncode} in {time.monotonic() - t0:.1f} s", flush=True)
    problems = []
    if r.returncode != step.exit_code:
        problems.append(f"exit code {r.returncode}, README says {step.exit_code}")
    if "Traceback (most recent call last)" in r.stderr + r.stdout:
        problems.append("a traceback")
    if step.expected is not None:
        got, want = mask(r.stdout.splitlines()), mask(step.expected)
        if got != want:
            diff = difflib.unified_diff(want, got, "README.md", "printed", lineterm="")
            problems.append("output differs from the README:\n" + "\n".join(diff))
    if problems:
        # stdout and stderr apart: pip's warnings on stderr must not hide pytest's summary.
        out = "\n".join(r.stdout.splitlines()[-40:])
        err = "\n".join(r.stderr.splitlines()[-12:])
        problems.append(f"its stdout (last 40 lines):\n{out}\nits stderr (last 12 lines):\n{err}")
        if log is not None:
            whole = f"$ {step.command}\n--- stdout\n{r.stdout}\n--- stderr\n{r.stderr}"
            log.write_text(whole, encoding="utf-8")
            problems.append(f"its whole output: {log}")
    return [f"{step.where}: `{step.command}`: {p}" for p in problems]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog=".ci/readme-check", description=__doc__.split("\n\n")[0])
    ap.add_argument("--venv", type=Path, help="virtual environment to use (made if missing; default: fresh)")
    ap.add_argument("--no-tests", action="store_true", help="leave out the README's pytest run")
    args = ap.parse_args(argv)
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    scratch = Path(tempfile.mkdtemp(prefix="readme-check-"))
    venv = args.venv or scratch / "venv"
    if not (venv / "bin" / "python").exists():
        subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PLANNER_SVC_", "PYTHON"))}
    env.update(
        VIRTUAL_ENV=str(venv),
        PATH=f"{venv / 'bin'}:{env.get('PATH', '/usr/bin:/bin')}",
        XDG_CACHE_HOME=str(scratch / "cache"),  # a new user: nothing compiled yet
        PIP_DISABLE_PIP_VERSION_CHECK="1",
    )
    problems: list[str] = []
    first = steps_of(readme, "Two commands")
    if len(first) != 2:
        problems.append(f"'## Two commands' should hold two commands, found {len(first)}")
    for step in first:
        if args.no_tests:
            step.command = re.sub(r"\s*&&\s*python -m pytest.*$", "", step.command)
        problems += run(step, env, ROOT, scratch / "two-commands.log")
        if problems:
            break
    if not problems:
        work = scratch / "work"
        work.mkdir()
        for name in ("planner_svc", "tests"):
            (work / name).symlink_to(ROOT / name)
        for i, step in enumerate(steps_of(readme, "A five-minute walkthrough"), 1):
            step.command = step.command.replace("/tmp/rec", str(scratch / "rec"))
            problems += run(step, env, work, scratch / f"walkthrough-{i}.log")
    for p in problems:
        print(f"\nreadme-check: FAIL {p}", file=sys.stderr)
    print(f"readme-check: {'FAILED' if problems else 'ok'} (scratch: {scratch})", flush=True)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
