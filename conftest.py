"""Test-suite settings shared by every test package (the adapter that sets the core's knobs).

``PLANNER_SVC_NO_JIT=1 python -m pytest`` runs every test on the pure-Python exact solver: the
core never reads the environment, so it is read here and handed to
:func:`planner_svc.planning.exact.set_default_jit`.

The public CTP benchmark folder is named by one variable, ``$PLANNER_SVC_CTP_DIR``
(:mod:`tests.paths`); the ``ctp_dir`` fixture skips a test when it is absent.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from planner_svc.planning.exact import set_default_jit
from tests.paths import CTP_DIR, CTP_ENV

if os.environ.get("PLANNER_SVC_NO_JIT") == "1":
    set_default_jit(False)


@pytest.fixture
def ctp_dir() -> Path:
    """The public CTP benchmark folder (:data:`tests.paths.CTP_DIR`); skips the test if absent."""
    if not CTP_DIR.is_dir():
        pytest.skip(f"the public CTP instances are not at {CTP_DIR} (set {CTP_ENV})")
    return CTP_DIR
