"""The example Nav2 agent (``examples/nav2_agent.py``, issue 18 item 2) over a real zenoh session.

The robot's side reads the Nav2 file as plain JSON and drives only through doors that are
open in its world; the expected value comes from the world, not from the planner: over every
world of the office map (exported to Nav2), the probability-weighted mean of the cost driven
must be the expected cost the service announced before the robot saw anything (the exact
planner's value is the expectation of what its policy costs), and every robot arrives.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import sys
from pathlib import Path
from types import ModuleType

from planner_svc.model import load_map
from tests.paths import ROOT


def agent_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("nav2_agent", ROOT / "examples" / "nav2_agent.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["nav2_agent"] = mod  # (dataclasses look their module up)
    spec.loader.exec_module(mod)
    return mod


def test_mean_cost_driven_through_nav2_over_every_world_is_the_announced_cost(tmp_path: Path) -> None:
    nav = agent_module()
    path = nav.office_as_nav2(tmp_path)
    doors = sorted({e.door for e in nav.RouteServer.from_geojson(path, {}).edges if e.door is not None})
    p_open = {s.id: s.p_open for s in load_map(nav.OFFICE).spec.switches}
    assert sorted(p_open) == doors  # the export kept every door under its name
    worlds = [
        dict(zip(doors, bits, strict=True)) for bits in itertools.product((True, False), repeat=len(doors))
    ]
    drives = nav.run(path, "0", "5", worlds)  # lobby -> lab
    mean = 0.0
    for world, d in zip(worlds, drives, strict=True):
        assert "at 5: arrived" in d.lines, d.lines
        weight = math.prod(p_open[k] if v else 1 - p_open[k] for k, v in world.items())
        mean += weight * d.driven
    announced = {d.announced for d in drives}
    assert len(announced) == 1
    assert math.isclose(mean, announced.pop(), rel_tol=1e-9)
    # the robot never met a closed door on a route (unknown doors were closed in Nav2, so every
    # route ran through certain edges and doors seen open), and with every door shut it paid at
    # least the certain corridor (lobby, halls, stairs, workshop, lab: 10 + 20 + 10 + 20 + 10)
    assert not [line for d in drives for line in d.lines if "blocked at" in line]
    assert all(not v for v in worlds[-1].values()) and drives[-1].driven >= 70
