"""One switch governing several connections (``Switch.lanes``: one Open-RMF door on several
lane pairs): one status for all its lanes, observed at an end of any of them.

The references here are written for this file, from the map document alone:
:func:`joint_optimum` is an expectimax over the paper's generic transitions (walk through known
connections to a vertex with unknown switches, observe, recurse) with its own Dijkstra; it
shares nothing with the planners nor with ``tests/reference.py``'s single-edge DP.  The planners
must equal it on random maps with multi-lane switches (python twin, compiled kernels, both
objectives), and their policies, simulated world by world by ``reference.evaluate_policy``
(whose map reading takes the lanes), must be worth what they claim.  A hand-made map checks the
joint reading against a value computed by hand, different from the value of independent
switches.
"""

from __future__ import annotations

import copy
import functools
import heapq
import json
import math
import random
from typing import Any

import msgspec
import pytest

from planner_svc.errors import MapError
from planner_svc.model import UGraph, nav2, rmf, validate
from planner_svc.model.export import to_geojson, to_rmf
from planner_svc.model.importopts import ImportOptions
from planner_svc.model.spec import MAP_ENCODER, MapSpec
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.exact import ExactPlanner
from planner_svc.planning.registry import get_planner
from tests.randmaps import random_map
from tests.reference import evaluate_policy, hindsight_bound

INF = math.inf
TOL = 1e-9
N_CASES = 120


def close(a: float, b: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, abs(a), abs(b))


# ---------------------------------------------------------------------------------------------
# random maps whose switches govern several connections


def lane_map(seed: int, one_way: float = 0.0) -> tuple[dict[str, Any], int, int]:
    """A random map of ``tests.randmaps`` whose switches get 0-2 more lanes each (between
    random vertex pairs that no certain edge joins), and ``(start, goal)``."""
    rng = random.Random(10_000 + seed)
    raw, start, goal = random_map(rng, one_way=one_way)
    ids = [v["id"] for v in raw["vertices"]]
    covered = {(e["from"], e["to"]) for e in raw["edges"]} | {
        (e["to"], e["from"]) for e in raw["edges"] if not e["directed"]
    }
    for s in raw["switches"]:
        lanes = []
        for _ in range(rng.choice((0, 1, 1, 2))):
            a, b = rng.sample(ids, 2)
            directed = rng.random() < one_way
            if (a, b) in covered or (not directed and (b, a) in covered):
                continue
            lanes.append(
                {"from": a, "to": b, "weight": rng.choice((0.5, 1.0, 2.0, 3.0, 5.0)), "directed": directed}
            )
        if lanes:
            s["lanes"] = lanes
    return raw, start, goal


# ---------------------------------------------------------------------------------------------
# the independent reference: expectimax over generic transitions, lanes read jointly


class JointMap:
    """The map document read here: arcs ``(a, b, weight, switch or -1)``; standing at ``v``
    observes ``observe[v]``: every switch with an end of *any* of its connections at ``v``."""

    def __init__(self, spec: MapSpec) -> None:
        index = {v.id: i for i, v in enumerate(spec.vertices)}
        self.n = len(index)
        self.arcs: list[list[tuple[int, float, int]]] = [[] for _ in range(self.n)]
        self.rarcs: list[list[tuple[int, float, int]]] = [[] for _ in range(self.n)]
        self.observe = [0] * self.n
        self.p = [s.p_open for s in spec.switches]
        conns: list[tuple[str, str, float, bool, int]] = [
            (e.source, e.target, e.weight, e.directed, -1) for e in spec.edges
        ]
        for i, s in enumerate(spec.switches):
            conns.append((s.source, s.target, s.weight, s.directed, i))
            conns += [(ln.source, ln.target, ln.weight, ln.directed, i) for ln in s.lanes]
        for a_id, b_id, w, directed, sw in conns:
            a, b = index[a_id], index[b_id]
            for x, y in [(a, b)] + ([] if directed else [(b, a)]):
                self.arcs[x].append((y, w, sw))
                self.rarcs[y].append((x, w, sw))
            if sw >= 0:
                self.observe[a] |= 1 << sw
                self.observe[b] |= 1 << sw

    def dijkstra(self, src: int, usable: int, reverse: bool = False, stop_at: int = -1) -> list[float]:
        """Distances from (or with ``reverse``, to) ``src`` over certain arcs and the switches in
        ``usable``; vertices with switches outside ``stop_at`` (other than ``src``) are entered,
        never left (``stop_at`` -1: no such vertex)."""
        adj = self.rarcs if reverse else self.arcs
        dist = [INF] * self.n
        dist[src] = 0.0
        heap = [(0.0, src)]
        while heap:
            d, v = heapq.heappop(heap)
            if d > dist[v] or (v != src and self.observe[v] & ~stop_at):
                continue
            for w, c, sw in adj[v]:
                if (sw < 0 or usable >> sw & 1) and d + c < dist[w]:
                    dist[w] = d + c
                    heapq.heappush(heap, (d + c, w))
        return dist

    def outcomes(self, mask: int) -> list[tuple[float, int]]:
        """``(probability, opened)`` for each status combination of the switches in ``mask``."""
        bits = [i for i in range(mask.bit_length()) if mask >> i & 1]
        out = []
        for combo in range(1 << len(bits)):
            q, opened = 1.0, 0
            for j, i in enumerate(bits):
                q *= self.p[i] if combo >> j & 1 else 1.0 - self.p[i]
                opened |= (combo >> j & 1) << i
            if q > 0.0:
                out.append((q, opened))
        return out


def joint_optimum(spec: MapSpec, start: int, goal: int) -> float:
    """The optimal expected cost (objective A; on an undirected map also the safe objective's),
    by expectimax over generic transitions from a controlled configuration ``(pos, known, on)``:
    a good terminal (pessimistic distance = optimistic, finite) costs the pessimistic distance,
    a bad one (optimistic distance infinite) 0; otherwise the best of walking through known
    connections, never past a vertex with unknown switches, to such a vertex (observe there,
    recurse) or to the goal."""
    m = JointMap(spec)
    every = (1 << len(m.p)) - 1

    @functools.cache
    def value(pos: int, known: int, on: int) -> float:
        opt = m.dijkstra(goal, every & ~(known & ~on), reverse=True)[pos]
        pess = m.dijkstra(goal, on, reverse=True)[pos]
        if opt == INF:
            return 0.0
        if pess <= opt * (1 + 1e-12):
            return pess
        d = m.dijkstra(pos, on, stop_at=known)
        best = d[goal]
        for w in range(m.n):
            new = m.observe[w] & ~known
            if w != pos and d[w] < INF and new:
                best = min(best, d[w] + arrive(w, known, on))
        assert best < INF, "a configuration that is no terminal has a way forward"
        return best

    def arrive(w: int, known: int, on: int) -> float:
        new = m.observe[w] & ~known
        return sum(q * value(w, known | new, on | opened) for q, opened in m.outcomes(new))

    return arrive(start, 0, 0)


# ---------------------------------------------------------------------------------------------
# the planners against it


def _plan(planner: Any, task: Task) -> Plan:
    out = planner.plan(task)
    assert isinstance(out, Plan), out
    return out


@pytest.mark.parametrize("seed", range(N_CASES), ids=lambda s: f"seed={s}")
def test_exact_equals_the_joint_brute_force(seed: int) -> None:
    raw, s, t = lane_map(seed)
    g = UGraph(validate(raw))
    why = f"seed={seed} start={s} goal={t} map={json.dumps(raw)}"
    want = joint_optimum(g.spec, s, t)
    # (with a door that is never open the safe objective stops at once: P(success) is the same
    # for every policy there, and 0 costs least; objective A still pays to prove it)
    objectives = ("safe", "A") if all(sw.p_open > 0 for sw in g.switches) else ("A",)
    for objective in objectives:
        for jit in (False, True):
            plan = _plan(ExactPlanner(objective, jit=jit), Task(g, s, t))
            assert close(plan.expected_cost, want), (
                f"{objective} jit={jit}: {plan.expected_cost} != {want}: {why}"
            )
            ev = evaluate_policy(plan, check_decision_values=True)
            assert close(ev.expected_cost, plan.expected_cost), why
            assert close(ev.p_success, plan.p_success), why


@pytest.mark.parametrize("seed", range(40), ids=lambda s: f"seed={s}")
def test_one_way_lanes_the_exact_policy_is_worth_its_claim(seed: int) -> None:
    raw, s, t = lane_map(seed, one_way=0.3)
    g = UGraph(validate(raw))
    why = f"seed={seed} start={s} goal={t} map={json.dumps(raw)}"
    for jit in (False, True):
        plan = _plan(ExactPlanner("safe", jit=jit), Task(g, s, t))
        ev = evaluate_policy(plan, check_decision_values=True)
        assert close(ev.expected_cost, plan.expected_cost) and close(ev.p_success, plan.p_success), why
        a = _plan(ExactPlanner("A", jit=jit), Task(g, s, t))
        if a.optimal:  # (on a trap-free map objective A's search is optimal: the joint DP holds)
            assert close(a.expected_cost, joint_optimum(g.spec, s, t)), why


@pytest.mark.parametrize("name", ["optimistic", "hop", "oro", "ucto"])
def test_sampling_planners_and_hindsight_respect_the_joint_optimum(name: str) -> None:
    """Rollout planners (the compiled rollout kernels; ``hop`` is hindsight optimisation) on
    multi-lane maps: their policies, evaluated world by world, are never better than the joint
    optimum and reach the goal as often; the hindsight bound is below it."""
    opts = {"optimistic": {}, "hop": {"samples": 32}, "oro": {"samples": 32}, "ucto": {"rollouts": 400}}[name]
    for seed in range(12):
        raw, s, t = lane_map(seed)
        g = UGraph(validate(raw))
        why = f"{name} seed={seed} map={json.dumps(raw)}"
        best = joint_optimum(g.spec, s, t)
        exact = _plan(ExactPlanner("A"), Task(g, s, t))
        plan = _plan(get_planner(name, seed=seed, objective="A", **opts), Task(g, s, t))
        ev = evaluate_policy(plan)
        assert ev.expected_cost >= best - 1e-9 * max(1.0, best), why
        assert close(ev.p_success, exact.p_success), why
        assert hindsight_bound(g, s, t) <= best + 1e-9 * max(1.0, best), why


def test_a_door_seen_at_one_lane_is_known_on_the_other() -> None:
    """S-G costs 10; S-M 2; the door governs M-G (1) and S-Z (100, a dead end), so standing at S
    shows whether M-G is open.  Jointly: p (2 + 1) + (1 - p) 10 = 6.5 at p = 0.5.  Were the two
    connections independent switches, the agent would have to walk to M to look:
    min(10, 2 + p 1 + (1 - p)(2 + 10)) = 8.5."""
    doc = {
        "vertices": [{"id": i} for i in ("S", "M", "G", "Z")],
        "edges": [{"from": "S", "to": "G", "weight": 10}, {"from": "S", "to": "M", "weight": 2}],
        "switches": [
            {
                "id": "door",
                "from": "M",
                "to": "G",
                "weight": 1,
                "p_open": 0.5,
                "lanes": [{"from": "S", "to": "Z", "weight": 100}],
            }
        ],
    }
    g = UGraph(validate(doc))
    for jit in (False, True):
        assert close(_plan(ExactPlanner(jit=jit), Task(g, 0, 2)).expected_cost, 6.5)
    split = copy.deepcopy(doc)
    split["switches"] = [
        {"id": "door", "from": "M", "to": "G", "weight": 1, "p_open": 0.5},
        {"id": "door#2", "from": "S", "to": "Z", "weight": 100, "p_open": 0.5},
    ]
    assert close(_plan(ExactPlanner(), Task(UGraph(validate(split)), 0, 2)).expected_cost, 8.5)
    assert close(joint_optimum(g.spec, 0, 2), 6.5)


# ---------------------------------------------------------------------------------------------
# the map file: validation, digests, export round trips


def test_lane_problems_are_reported_at_their_paths() -> None:
    doc = {
        "vertices": [{"id": "a"}, {"id": "b"}, {"id": "c"}],
        "edges": [{"from": "b", "to": "c"}],
        "switches": [
            {
                "id": "d",
                "from": "a",
                "to": "b",
                "lanes": [
                    {"from": "a", "to": "nowhere"},
                    {"from": "c", "to": "c"},
                    {"from": "a", "to": "c", "weight": -1},
                    {"from": "c", "to": "b"},
                ],
            }
        ],
    }
    with pytest.raises(MapError) as info:
        validate(doc)
    got = [(p.path, p.message) for p in info.value.problems]
    assert ("$.switches[0].lanes[0].to", "switch 'd' lane 0: unknown vertex 'nowhere'") in got
    assert ("$.switches[0].lanes[1]", "switch 'd' lane 1: connects vertex 'c' to itself") in got
    assert any(p == "$.switches[0].lanes[2].weight" for p, _ in got)
    assert any(p == "$.switches[0].lanes[3]" and "is also an edge" in m for p, m in got)


def test_maps_without_lanes_keep_their_bytes_and_digests() -> None:
    """The digests recorded in tests/data/recordings before lanes existed (planner-replay info)."""
    from planner_svc.model import load_map

    assert load_map("planner_svc/examples/figure2.json").digest == (
        "89f6e0e10c8fc8479933df6a1d6e4b735f9e80d48e087fadc30a8ce34d7ba5dd"
    )
    assert load_map("planner_svc/examples/office.json").digest == (
        "1eea53facc289bfb36358a342257664e66187fa65b69318dd74de264501a9a09"
    )
    assert b"lanes" not in MAP_ENCODER.encode(load_map("planner_svc/examples/office.json").spec)


def _with_positions(raw: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(raw)
    for k, v in enumerate(out["vertices"]):
        v["x"], v["y"] = float(k % 3) * 4.0, float(k // 3) * 4.0 + (k % 2)
    return out


def _structure(spec: MapSpec) -> list[tuple[Any, ...]]:
    """Every usable direction of every connection, with its switch's prior and its siblings:
    ``(from, to, weight, p_open, the set of (from, to) of its switch)``, sorted."""
    out = []
    for e in spec.edges:
        for a, b in [(e.source, e.target)] + ([] if e.directed else [(e.target, e.source)]):
            out.append((a, b, round(e.weight, 9), None, ()))
    for s in spec.switches:
        sibs = tuple(sorted((c.source, c.target) for c in s.connections()))
        for c in s.connections():
            for a, b in [(c.source, c.target)] + ([] if c.directed else [(c.target, c.source)]):
                out.append((a, b, round(c.weight, 9), s.p_open, sibs))
    return sorted(out, key=repr)


def test_export_round_trips_keep_a_door_of_several_lanes_one_switch() -> None:
    raw = {
        "vertices": [{"id": "A"}, {"id": "B"}, {"id": "C"}, {"id": "D"}],
        "edges": [{"from": "A", "to": "B", "weight": 9}, {"from": "A", "to": "C", "weight": 2}],
        "switches": [
            {
                "id": "door",
                "from": "C",
                "to": "D",
                "weight": 3,
                "p_open": 0.8,
                "lanes": [{"from": "D", "to": "B", "weight": 4}, {"from": "C", "to": "B", "weight": 6}],
            }
        ],
    }
    spec = validate(_with_positions(raw))
    back = nav2.parse_geojson(json.loads(json.dumps(to_geojson(spec, nav2=False))))
    assert _structure(back) == _structure(spec) and len(back.switches) == 1
    opts = ImportOptions(vehicle_speed=100.0, door_open_s=0.0, door_close_s=0.0)
    back = rmf.parse_nav_graph(to_rmf(spec, opts), options=opts)
    assert _structure(back) == _structure(spec) and len(back.switches) == 1
    # and the planner's answer on each is the same as on the original
    want = _plan(ExactPlanner(), Task(UGraph(spec), 0, 1)).expected_cost
    assert close(_plan(ExactPlanner(), Task(UGraph(back), 0, 1)).expected_cost, want)


@pytest.mark.parametrize("seed", range(20), ids=lambda s: f"seed={s}")
def test_random_lane_maps_round_trip_through_geojson(seed: int) -> None:
    raw, _, _ = lane_map(seed)
    spec = validate(_with_positions(raw))
    back = nav2.parse_geojson(json.loads(json.dumps(to_geojson(spec, nav2=False))))
    assert _structure(back) == _structure(spec)
    assert msgspec.json.encode(back.vertices) == msgspec.json.encode(spec.vertices)


def test_the_scene_draws_a_door_on_every_lane_and_colours_them_together() -> None:
    from planner_svc.messages import KnowledgeUpdate, Logged, MapLoaded, SendKnowledge, SwitchState
    from planner_svc.record.scene import COLORS, SceneBuilder

    spec = validate(
        {
            "vertices": [
                {"id": "a", "x": 0, "y": 0},
                {"id": "b", "x": 4, "y": 0},
                {"id": "c", "x": 0, "y": 4},
            ],
            "switches": [{"id": "door", "from": "a", "to": "b", "lanes": [{"from": "a", "to": "c"}]}],
        }
    )
    b = SceneBuilder()
    b.apply(MapLoaded(0, "m", spec), [Logged("map_loaded", "m")])

    def switch_lines() -> list[dict[str, Any]]:
        (ent,) = json.loads(b.render(["map/m/switches"], 0))["entities"]
        return list(ent["lines"])

    lines = switch_lines()
    ends = sorted(tuple((p["x"], p["y"]) for p in ln["points"]) for ln in lines)
    assert ends == [((0.0, 0.0), (0.0, 4.0)), ((0.0, 0.0), (4.0, 0.0))]
    unknown = {json.dumps(ln["color"], sort_keys=True) for ln in lines}
    assert len(unknown) == 1
    update = KnowledgeUpdate("m", 1, changed=(SwitchState("door", False, "a", 1, 0),))
    b.apply(MapLoaded(1, "x", spec), [SendKnowledge(update)])
    closed = [ln["color"] for ln in switch_lines()]
    r, g, bl, a = COLORS["closed"]
    assert closed == [{"r": r, "g": g, "b": bl, "a": a}] * 2


def test_an_imported_lanes_problem_is_reported_where_the_lane_came_from() -> None:
    from planner_svc.model.mapcheck import Arc, connections_document, remap_problems

    arcs = [
        (Arc("a", "b", 1.0, "$.lanes[0]", 0.5, "d", "door"), None),
        (Arc("b", "zz", 1.0, "$.lanes[7]", 0.5, None, "door"), None),
    ]
    edges, switches, origins = connections_document(arcs)
    assert len(switches) == 1 and len(switches[0]["lanes"]) == 1
    with pytest.raises(MapError) as info:
        validate({"vertices": [{"id": "a"}, {"id": "b"}], "edges": edges, "switches": switches})
    (p,) = remap_problems(info.value, origins, "f").problems
    assert (p.path, p.message) == ("$.lanes[7]", "switch 'd' lane 0: unknown vertex 'zz'")
