"""Paths the tests share, resolved from this file, never from the working directory.

``CTP_DIR`` is the public CTP benchmark set (``shared/benchmarks/ctp``, read-only, outside the
repository).  One variable names it: ``$PLANNER_SVC_CTP_DIR``; without it, the first ancestor
of the repository that holds ``shared/benchmarks/ctp`` (a worktree finds the same folder as
the main checkout).  Tests that need it skip when it is absent (the root ``conftest.py``'s
``ctp_dir`` fixture, or :func:`ctp_file`).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CTP_ENV = "PLANNER_SVC_CTP_DIR"
EXAMPLES = ROOT / "planner_svc" / "examples"
DATA = ROOT / "tests" / "data"
MAPS = DATA / "maps"
RECORDINGS = DATA / "recordings"


def _ctp_dir() -> Path:
    named = os.environ.get(CTP_ENV)
    if named:
        return Path(named)
    for base in ROOT.parents:
        if (base / "shared" / "benchmarks" / "ctp").is_dir():
            return base / "shared" / "benchmarks" / "ctp"
    return ROOT.parent / "shared" / "benchmarks" / "ctp"


CTP_DIR = _ctp_dir()


def ctp_file(name: str) -> Path:
    """``CTP_DIR / name``, or skip the calling test if the set (or that file) is absent."""
    path = CTP_DIR / name
    if not path.is_file():
        pytest.skip(f"the public CTP instances are not at {CTP_DIR} (set {CTP_ENV})")
    return path
