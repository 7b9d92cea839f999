"""Test-suite settings shared by every test package (the adapter that sets the core's knobs).

``PLANNER_SVC_NO_JIT=1 python -m pytest`` runs every test on the pure-Python exact solver: the
core never reads the environment, so it is read here and handed to
:func:`planner_svc.planning.exact.set_default_jit`.
"""

from __future__ import annotations

import os

from planner_svc.planning.exact import set_default_jit

if os.environ.get("PLANNER_SVC_NO_JIT") == "1":
    set_default_jit(False)
