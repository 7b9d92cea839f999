"""Where numba's cache goes (never into the package), and the one-time compile notice."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from planner_svc import _jit

ROOT = Path(__file__).resolve().parents[2]
# Figure 2 with a one-way dead end at A: the safe objective then runs its own search, which has
# no Python twin, so ``plan`` needs the kernels even for this 5-vertex map (on Figure 2 itself
# it plans in Python without loading numba: tests/unit/cli/test_startup.py).
ONE_WAY = {
    "vertices": [{"id": v} for v in ("A", "B", "C", "D", "T")],
    "edges": [
        {"from": "A", "to": "B", "weight": 9},
        {"from": "A", "to": "C", "weight": 2},
        {"from": "D", "to": "B", "weight": 1},
        {"from": "A", "to": "T", "weight": 1, "directed": True},
    ],
    "switches": [{"id": "C-D", "from": "C", "to": "D", "p_open": 0.8, "weight": 3}],
}


def test_user_cache_dir_follows_the_platform_rules(tmp_path: Path) -> None:
    home = {"HOME": "/home/u"}
    assert _jit.user_cache_dir(home, "linux") == Path("/home/u/.cache/planner-svc")
    assert _jit.user_cache_dir({**home, "XDG_CACHE_HOME": "/x"}, "linux") == Path("/x/planner-svc")
    assert _jit.user_cache_dir({**home, "XDG_CACHE_HOME": "rel"}, "linux") == Path(
        "/home/u/.cache/planner-svc"
    )
    assert _jit.user_cache_dir(home, "darwin") == Path("/home/u/Library/Caches/planner-svc")
    assert _jit.user_cache_dir({**home, "LOCALAPPDATA": "C:/L"}, "win32") == Path("C:/L/planner-svc")
    assert _jit.user_cache_dir({**home, "PLANNER_SVC_CACHE_DIR": str(tmp_path)}, "linux") == tmp_path


def test_configure_respects_numba_cache_dir_and_falls_back_when_unwritable(tmp_path: Path) -> None:
    env = {"NUMBA_CACHE_DIR": "/given"}
    assert _jit.configure(env) == Path("/given") and env["NUMBA_CACHE_DIR"] == "/given"
    (tmp_path / "f").write_text("x")
    env = {"HOME": "/nonexistent", "PLANNER_SVC_CACHE_DIR": str(tmp_path / "f" / "c")}  # under a file
    got = _jit.configure(env)
    assert env["NUMBA_CACHE_DIR"] == str(got) and got.is_dir()
    assert not str(got).startswith(str(ROOT)) and "planner-svc-" in str(got)


def _fresh_env(cache: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "PLANNER_SVC_"))}
    env["PLANNER_SVC_CACHE_DIR"] = str(cache)
    return env


def _nbi_in_package() -> set[Path]:
    return set((ROOT / "planner_svc").rglob("*.nbi")) | set((ROOT / "planner_svc").rglob("*.nbc"))


@pytest.mark.slow
def test_first_plan_compiles_into_the_user_cache_says_so_once_and_times_planning_alone(
    tmp_path: Path,
) -> None:
    before = _nbi_in_package()
    one_way = tmp_path / "one_way.json"
    one_way.write_text(json.dumps(ONE_WAY))
    cmd = [sys.executable, "-m", "planner_svc", "plan", str(one_way), "--from", "A", "--to", "B", "--json"]
    first = subprocess.run(
        cmd, capture_output=True, text=True, env=_fresh_env(tmp_path), timeout=600, check=True
    )
    assert first.stderr.startswith("compiling the planner's kernels, once: about ")
    assert "kernels ready in" in first.stderr
    second = subprocess.run(
        cmd, capture_output=True, text=True, env=_fresh_env(tmp_path), timeout=600, check=True
    )
    assert second.stderr == ""  # compiled once: nothing more to say
    for run in (first, second):
        assert json.loads(run.stdout)["seconds"] < 0.5  # a 5-vertex plan: compiling was not counted
    cached = [p.name for p in (tmp_path / "numba").rglob("*.nbi")]
    assert cached, "numba cached nothing in the user cache"
    # the bundled examples plan their map-wide Dijkstras in Python; the compiled one is cached too
    assert any("map_dijkstra" in name for name in cached), cached
    assert _nbi_in_package() == before, "numba wrote into the package folder"
