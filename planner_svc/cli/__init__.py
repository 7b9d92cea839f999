"""The command-line layer: every ``planner-svc`` command, and the one wrapper that owns exit codes.

The outermost layer of the package (``tests/unit/test_layers.py``): it may import every other
unit, none imports it, and it is the only unit that imports :mod:`argparse` (with
``planner_replay.cli``, the parser of the separate ``planner-replay`` tool, built on
:class:`.common.Parser` and :func:`.common.run`).

- :mod:`.common`: the parser class with typed usage errors, :func:`.common.run` (``error
  [code]: message`` and the exit codes), output-path checks, the bundled examples;
- :mod:`.app`: the ``planner-svc`` entry point (:func:`main`) and its dispatch;
- one module per command group: :mod:`.plan` (``plan``, ``validate``, ``warmup``),
  :mod:`.maps` (map import options, ``export``), :mod:`.serve` (``serve``, ``demo``),
  :mod:`.trial` (``trial``, ``voi``), :mod:`.evaluate`, :mod:`.draw`, :mod:`.security`;
- process entry points: :mod:`.replica` (``python -m planner_svc.cli.replica``, one service
  replica of ``trial --processes``) and :mod:`.schemas` (``python -m planner_svc.cli.schemas``).

Only :mod:`.app` and :mod:`.common` are imported by ``planner-svc --help``; a command's module
is imported when that command runs.
"""

from __future__ import annotations

from typing import Any

from planner_svc.cli.app import main

_MOVED = {"plan_report": "plan", "DEFAULT_PLAN_BUDGET": "plan", "dispatch": "app", "COMMANDS": "app"}


def __getattr__(name: str) -> Any:
    """The names ``planner_svc.cli`` had as a single module, from the module that holds them now."""
    if name in _MOVED:
        from importlib import import_module

        return getattr(import_module(f"planner_svc.cli.{_MOVED[name]}"), name)
    raise AttributeError(f"module 'planner_svc.cli' has no attribute {name!r}")


__all__ = ["main"]
