"""Pictures (:mod:`planner_svc.viz`, ``planner-svc draw``, the evaluate and trial plots).

Pixels are not pinned: the checks are that every map draws to a valid file, that layouts are
the same under different ``PYTHONHASHSEED``s (identical SVG bytes), that the geometry matches
distances computed by hand, that the plan boxes carry the paper's numbers, and that bad
arguments are refused with a typed error before any work and without writing anything.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")

from planner_svc.cli import main
from planner_svc.model.mapfile import load_map, loads_map
from planner_svc.planning.base import Task
from planner_svc.planning.registry import planner_from_spec
from planner_svc.viz.layout import infer_levels, layout, levels_from_file, stress_layout
from planner_svc.viz.planview import unroll
from tests.paths import EXAMPLES as EXAMPLE_DIR
from tests.paths import MAPS as DATA
from tests.paths import ROOT

EXAMPLES = sorted(EXAMPLE_DIR.glob("*.json"))
GOOD_MAPS = [
    *EXAMPLES,
    DATA / "office_doors.yaml",
    DATA / "rmf_figure2.yaml",
    DATA / "nav2_figure2.geojson",
    *sorted((DATA / "ctp").glob("*.graph")),
]
PNG = b"\x89PNG\r\n\x1a\n"


def run_cli(*args: str | Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "planner_svc.cli", *map(str, args)]
    full = {**os.environ, **(env or {})}
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False, env=full, cwd=ROOT)


@pytest.mark.parametrize("path", GOOD_MAPS, ids=lambda p: p.name)
def test_every_map_draws_to_png_and_svg(path: Path, tmp_path: Path) -> None:
    png, svg = tmp_path / "m.png", tmp_path / "m.svg"
    assert main(["draw", str(path), "-o", str(png)]) == 0
    assert main(["draw", str(path), "-o", str(svg)]) == 0
    assert png.read_bytes()[:8] == PNG and png.stat().st_size > 5_000
    text = svg.read_text()
    assert text.startswith("<?xml") and "</svg>" in text
    g = load_map(path)
    assert all(v in text for v in g.vertex_ids[:5])  # labels are text in the SVG


def test_the_plan_is_drawn_with_the_papers_numbers(tmp_path: Path) -> None:
    g = load_map(EXAMPLE_DIR / "figure2.json")
    plan = planner_from_spec("exact").plan(Task.by_ids(g, "A", "B"))
    root = unroll(plan)
    # Figure 2: go C (d2 = 2), then C-D open (p 0.8): d4 + d3 = 4; closed: d2 + d1 = 11
    assert (root.kind, root.path, root.cost) == ("explore", ["A", "C"], 2.0)
    assert root.expected_cost == pytest.approx(2 + 0.8 * 4 + 0.2 * 11)
    kids = [(k.label, round(k.probability, 9), k.path, k.expected_cost) for k in root.kids]
    assert kids == [("C-D open", 0.8, ["C", "D", "B"], 4.0), ("C-D closed", 0.2, ["C", "A", "B"], 11.0)]
    svg = tmp_path / "p.svg"
    assert main(["draw", str(EXAMPLE_DIR / "figure2.json"), "--from", "A", "--to", "B",
                 "-o", str(svg)]) == 0  # fmt: skip
    text = svg.read_text()
    assert "C-D open, p=0.8" in text and "E[cost] 7.4" in text and "E[cost] 11" in text


def test_the_tree_keeps_the_likeliest_outcomes_and_stays_small() -> None:
    g = load_map(DATA / "ctp" / "test00_5.graph")
    plan = planner_from_spec("exact").plan(Task.by_ids(g, "1", g.vertex_ids[-1]))
    seen = []

    def walk(b: object) -> None:
        seen.append(b)
        for k in getattr(b, "kids", []):
            walk(k)

    root = unroll(plan, depth=3, max_boxes=12)
    walk(root)
    assert len(seen) <= 12 + 1 + 4  # the budget, the root, and "more" markers
    for b in seen:
        ps = [k.probability for k in b.kids if k.kind != "more" and k.label]
        assert ps == sorted(ps, reverse=True)


def _svg_under_hash_seed(seed: str, tmp_path: Path, *args: str) -> bytes:
    out = tmp_path / f"h{seed}.svg"
    r = run_cli("draw", *args, "-o", out, env={"PYTHONHASHSEED": seed})
    assert r.returncode == 0, r.stderr
    return out.read_bytes()


@pytest.mark.parametrize(
    "args",
    [
        (str(EXAMPLE_DIR / "figure2.json"), "--from", "A", "--to", "B"),  # stress layout
        (str(EXAMPLE_DIR / "office.json"), "--from", "lobby", "--to", "lab"),  # coordinates
        (str(DATA / "rmf_figure2.yaml"),),  # levels
    ],
    ids=["layout", "coordinates", "levels"],
)
def test_same_svg_bytes_for_any_hash_seed(args: tuple[str, ...], tmp_path: Path) -> None:
    assert _svg_under_hash_seed("0", tmp_path, *args) == _svg_under_hash_seed("12345", tmp_path, *args)


def test_the_stress_layout_keeps_travel_costs_as_lengths() -> None:
    # a triangle with sides 3, 4, 5 can be drawn exactly: the layout must find it
    g = loads_map(
        '{"vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}],'
        ' "edges": [{"from": "a", "to": "b", "weight": 3}, {"from": "b", "to": "c", "weight": 4}],'
        ' "switches": [{"id": "s", "from": "a", "to": "c", "weight": 5}]}'
    )
    pos = stress_layout(g)
    assert math.dist(pos["a"], pos["b"]) == pytest.approx(3, rel=1e-3)
    assert math.dist(pos["b"], pos["c"]) == pytest.approx(4, rel=1e-3)
    assert math.dist(pos["a"], pos["c"]) == pytest.approx(5, rel=1e-3)


def test_levels_are_side_by_side_and_never_overprinted() -> None:
    path = DATA / "rmf_figure2.yaml"
    g = load_map(path)
    exact = levels_from_file(path)
    assert exact is not None and exact["D"] == "L1" and exact["D2"] == "L2" and exact["L2:2"] == "L2"
    inferred = infer_levels(g)
    assert inferred is not None and inferred["D"] != inferred["D2"]
    assert levels_from_file(EXAMPLE_DIR / "office.json") is None
    lay = layout(g, exact)
    # D and D2 share coordinates in the file; in the picture they are a level apart
    assert g.spec.vertices[3].x == 3.0 and lay.pos["D"] != lay.pos["D2"]
    l1, l2 = lay.frames
    assert l1.x1 < l2.x0  # the frames do not overlap


def test_bad_arguments_are_refused_before_any_work(tmp_path: Path) -> None:
    fig2 = str(EXAMPLE_DIR / "figure2.json")
    cases = [
        (["draw", "nosuch.json", "-o", str(tmp_path / "x.txt")], "invalid_request", "must end in"),
        (["draw", "nosuch.json", "-o", str(tmp_path / "no" / "x.png")], "invalid_request", "does not exist"),
        (["draw", fig2, "-o", str(tmp_path)], "invalid_request", "must end in"),
        (["draw", fig2, "-o", str(tmp_path / "x.png"), "--budget", "0"], "invalid_request", "--budget"),
        (["draw", fig2, "-o", str(tmp_path / "x.png"), "--from", "A"], "invalid_request", "both --from"),
        (["draw", fig2, "-o", str(tmp_path / "x.png"), "--from", "A", "--to", "Z"], "unknown_vertex", "'Z'"),
        (["draw", fig2, "-o", str(tmp_path / "x.png"), "--planner", "nosuch"], "", "nosuch"),
        (["draw", "nosuch.json", "-o", str(tmp_path / "x.png")], "io", "nosuch.json"),
        (["draw", str(DATA / "many_problems.json"), "-o", str(tmp_path / "x.png")], "map_invalid", "$."),
    ]
    for argv, code, needle in cases:
        r = run_cli(*argv)
        assert r.returncode == 2, (argv, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr and r.stderr.startswith(f"error [{code}"), (argv, r.stderr)
        assert needle in r.stderr, (argv, r.stderr)
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_budget_exceeded_draws_nothing(tmp_path: Path) -> None:
    out = tmp_path / "x.png"
    r = run_cli("draw", DATA / "ctp" / "test00_20_T.graph", "--from", "1", "--to", "20", "--budget", "5",
                "-o", out)  # fmt: skip
    assert r.returncode == 3 and r.stderr.startswith("error [budget_exceeded]") and "--budget" in r.stderr
    assert not out.exists()


BLOCK_MPL = (
    "import sys; sys.modules['matplotlib'] = None; from planner_svc.cli import main;"
    " sys.exit(main(sys.argv[1:]))"
)


def test_without_matplotlib_draw_refuses_first(tmp_path: Path) -> None:
    out = tmp_path / "x.png"
    cmd = [sys.executable, "-c", BLOCK_MPL, "draw", "nosuch.json", "-o", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False, cwd=ROOT)
    assert r.returncode == 2 and r.stderr.startswith("error [missing_extra]: draw needs matplotlib"), r.stderr
    assert "planner-svc[plot]" in r.stderr and not out.exists()
    cmd = [sys.executable, "-c", BLOCK_MPL, "evaluate", "nosuch.graph", "--plot", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False, cwd=ROOT)
    assert r.returncode == 2 and r.stderr.startswith("error [missing_extra]"), r.stderr


def test_evaluate_checks_the_plot_path_before_the_work(tmp_path: Path) -> None:
    r = run_cli("evaluate", "nosuch.graph", "--plot", tmp_path / "no" / "eval.png")
    assert (
        r.returncode == 2 and r.stderr.startswith("error [invalid_request]") and "does not exist" in r.stderr
    )


def test_evaluate_plot_has_error_bars_and_planning_time(tmp_path: Path) -> None:
    from planner_svc.viz.evalplot import _points, plot_evaluation

    res = {
        "decisions": 10, "decision_seconds_mean": 0.001, "plan_seconds": 2.0,
    }  # fmt: skip
    report = {
        "distribution": "prior", "episodes": 5, "seed": 0, "instances": ["i1", "i2"],
        "planners": ["exact", "ucto:rollouts=10"],
        "results": {"exact": {"i1": res, "i2": res}, "ucto:rollouts=10": {"i1": res, "i2": res}},
        "sums": {"exact": {"A": {"mean": 10.0, "se": 0.5}},
                 "ucto:rollouts=10": {"A": {"mean": 11.0, "se": 1}}},
        "exact_sum": 9.8,
    }  # fmt: skip
    (spec, per_decision, per_instance, mean, se), _ = _points(report, "A")
    # per instance: the up-front plan (2 s) plus 10 decisions of 1 ms each
    assert spec == "exact" and per_decision == pytest.approx(0.001) and per_instance == pytest.approx(2.01)
    assert (mean, se) == (10.0, 0.5)
    out = plot_evaluation(report, tmp_path / "e.svg")
    assert "exact optimum" in out.read_text()
