"""Without the optional Foxglove SDK, ``serve --foxglove-port`` is refused before anything
starts, with the extra to install (``missing_extra``, as for every optional dependency)."""

from __future__ import annotations

import sys

import pytest

from planner_svc.bus import foxglove_live
from planner_svc.errors import MissingExtra


def test_the_live_view_without_the_sdk_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # (import foxglove raises ImportError)
    with pytest.raises(MissingExtra, match=r"pip install 'planner-svc\[foxglove\]'"):
        foxglove_live.LiveScene(0)
