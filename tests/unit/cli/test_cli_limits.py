"""``planner-svc plan`` refuses a planner option worth more work than ``--max-budget`` (issue 15):
``error [limit_exceeded]`` naming ``max_budget`` and both values, exit 2, before the map is
planned; an option at the bound plans.  Real command in a subprocess."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.paths import EXAMPLES

FIGURE2 = EXAMPLES / "figure2.json"


def _plan(*args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "planner_svc.cli", "plan", str(FIGURE2), "--from", "A", "--to", "B", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=180, check=False)


def test_plan_refuses_an_option_over_the_default_max_budget() -> None:
    r = _plan("--planner", "auto:rollouts=20000000")
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert r.stderr == (
        "error [limit_exceeded]: max_budget exceeded (planner option rollouts=20000000 of 'auto'):"
        " 20000000 > 5000000\n"
    )


def test_plan_max_budget_sets_the_bound() -> None:
    over = _plan("--planner", "hop:samples=101", "--max-budget", "100")
    assert over.returncode == 2 and "Traceback" not in over.stderr, over.stderr
    assert over.stderr.startswith("error [limit_exceeded]: max_budget exceeded")
    assert over.stderr.rstrip().endswith(": 101 > 100")
    at = _plan("--planner", "hop:samples=100", "--max-budget", "100")
    assert at.returncode == 0, (at.stdout, at.stderr)


def test_plan_max_search_bytes_is_checked_and_reaches_the_planner() -> None:
    """A bound below 0 or above 2**63-1 (the compiled search's int64: 10**23 was an ``internal``
    OverflowError, exit 70) and a spec naming the bound are ``invalid_request`` (exit 2); the
    largest bound plans as no bound does; the smallest plans ``ucto`` (its full tree goes on
    searching: nothing is refused for memory), and differently."""
    for bad in (-1, 2**63, 10**23):
        r = _plan("--planner", "ucto", "--max-search-bytes", str(bad))
        assert r.returncode == 2, (bad, r.stdout, r.stderr)
        assert r.stderr == (
            "error [invalid_request]: --max-search-bytes must be an integer from 0 (no bound) to"
            f" 2**63-1 = 9223372036854775807, not {bad}\n"
        )
    spec = _plan("--planner", "ucto:max_search_bytes=0")
    assert spec.returncode == 2, (spec.stdout, spec.stderr)
    assert spec.stderr == (
        "error [invalid_request]: bad options for planner 'ucto': 'max_search_bytes' is not a planner"
        " option (the service's bound is used)\n"
    )
    # figure 2 has one switch: 500 rollouts sample 500 one-byte worlds, which the bound also covers
    over = _plan("--planner", "ucto:rollouts=500", "--max-search-bytes", "499")
    assert over.returncode == 2, (over.stdout, over.stderr)
    assert over.stderr == (
        "error [limit_exceeded]: max_search_bytes exceeded (sampled worlds: 500 worlds x 1 switch,"
        " one byte each): 500 > 499\n"
    )
    small = _plan("--planner", "ucto:rollouts=500", "--max-search-bytes", "500", "--json")
    free = _plan("--planner", "ucto:rollouts=500", "--json")  # (the default bound: never reached here)
    top = _plan("--planner", "ucto:rollouts=500", "--max-search-bytes", str(2**63 - 1), "--json")
    assert small.returncode == 0 == free.returncode == top.returncode, (small.stderr, free.stderr, top.stderr)
    assert json.loads(top.stdout)["expected_cost"] == json.loads(free.stdout)["expected_cost"]
    # a tree of its root alone (the least it keeps) estimates the plan otherwise: the bound got there
    assert json.loads(small.stdout)["expected_cost"] != json.loads(free.stdout)["expected_cost"]
