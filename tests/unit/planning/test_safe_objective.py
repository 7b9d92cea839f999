"""The safe objective (the default) against independent references.

- On random maps with many one-way connections and dead-end sinks, the exact planner's
  announced P(success) and expected cost equal :func:`~tests.reference.brute_force_safe` (a DP
  over single-edge moves that may stop anywhere, knowing nothing of the planner's actions or
  terminals), and the world-by-world evaluation of its own policy (every decision's values too).
- Where no agent can strand itself and every switch can be open, the safe objective's values
  are objective A's, bit for bit, on random maps and on every public CTP instance the exact
  planner solves quickly.
- Objective A strands agents on some of those maps (the issue this objective fixes): shown, so
  that the comparison above can fail.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from planner_svc.model import validate
from planner_svc.model.mapfile import load_map
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import Plan, Task
from planner_svc.planning.exact import ExactPlanner, trap_free
from planner_svc.planning.registry import get_planner
from tests.paths import CTP_DIR
from tests.randmaps import random_case
from tests.reference import brute_force_safe, brute_force_value, evaluate_policy
from tests.reference import trap_free as ref_trap_free

N_ONE_WAY = 450
TOL = 1e-9
CTP = CTP_DIR


def close(a: float, b: float) -> bool:
    return abs(a - b) <= TOL * max(1.0, abs(a), abs(b))


def _plan(task: Task, objective: str = "safe") -> Plan:
    out = ExactPlanner(objective).plan(task)
    assert isinstance(out, Plan)
    return out


def one_way_case(seed: int):  # type: ignore[no-untyped-def]
    """Random maps where 60 % of the connections are one-way, with one or two dead-end sinks."""
    return random_case(seed, one_way=0.6, sinks=1 + seed % 2)


@pytest.mark.parametrize("seed", range(N_ONE_WAY), ids=lambda s: f"seed={s}")
def test_one_way_maps_match_the_brute_force_over_single_edge_moves(seed: int) -> None:
    case = one_way_case(seed)
    why = case.dump()
    task = Task(case.graph, case.start, case.goal)
    plan = _plan(task)
    p, cost = brute_force_safe(case.graph, case.start, case.goal)
    assert close(plan.p_success, p), f"P(success) {plan.p_success} != best achievable {p}: {why}"
    assert close(plan.expected_cost, cost), f"cost {plan.expected_cost} != brute force {cost}: {why}"
    ev = evaluate_policy(plan, check_decision_values=True, zero_closed=True)
    assert close(ev.p_success, p), why
    assert close(ev.expected_cost, cost), why
    assert plan.optimal and plan.objective == "safe"
    if plan.cost_if_success is not None:
        succ = sum(r.probability * r.cost for r in ev.worlds if r.reached)
        assert close(plan.cost_if_success * ev.p_success, succ), why


def test_the_one_way_cases_are_not_trivial() -> None:
    """Most cases can strand an agent, and objective A does strand it on some: otherwise the
    test above could not tell the objectives apart."""
    traps = stranded = 0
    for seed in range(N_ONE_WAY):
        case = one_way_case(seed)
        if not ref_trap_free(case.graph, case.start, case.goal):
            traps += 1
        task = Task(case.graph, case.start, case.goal)
        best_p, _ = brute_force_safe(case.graph, case.start, case.goal)
        if _plan(task, "A").p_success < best_p - 1e-6:
            stranded += 1
    assert traps >= 200
    assert stranded >= 3


def _same_objectives(seed: int) -> bool:
    """No one-way traps and no switch that is never open: the objectives must agree."""
    g = random_case(seed).graph
    return trap_free(g) and all(s.p_open > 0.0 for s in g.switches)


@pytest.mark.parametrize("seed", [s for s in range(400) if _same_objectives(s)], ids=lambda s: f"seed={s}")
def test_trap_free_maps_give_objective_a_values_bit_for_bit(seed: int) -> None:
    case = random_case(seed)
    g = case.graph
    task = Task(g, case.start, case.goal)
    safe, a = _plan(task), _plan(task, "A")
    assert (safe.expected_cost, safe.p_success) == (a.expected_cost, a.p_success)
    assert close(a.expected_cost, brute_force_value(g, case.start, case.goal)[0])


def _ctp_small() -> list[Path]:
    if not CTP.is_dir():
        return []
    size = {p: p.stem.rsplit("_", 1)[-1] for p in CTP.glob("*.graph")}
    return sorted(p for p, n in size.items() if n.isdigit() and int(n) <= 9)


@pytest.mark.skipif(not CTP.is_dir(), reason=f"the public CTP instances are not at {CTP}")
@pytest.mark.parametrize("path", _ctp_small(), ids=lambda p: p.stem)
def test_public_ctp_instances_keep_their_values(path: Path) -> None:
    g = load_map(path)
    assert trap_free(g)
    task = Task.by_ids(g, "1", str(g.n_vertices))
    safe, a = _plan(task), _plan(task, "A")
    assert safe.expected_cost == a.expected_cost and safe.p_success == a.p_success


def test_a_certain_path_beats_a_cheap_dead_end() -> None:
    """The issue's example in small: a certain road to the goal (cost 28), and a one-way ramp
    (cost 1) to a door that is usually locked.  Objective A takes the ramp and gives up cheaply
    when the door is locked; the safe objective takes the road."""
    g = UGraph(
        validate(
            {
                "name": "ramp",
                "vertices": [{"id": v} for v in ("s", "pit", "g")],
                "edges": [
                    {"from": "s", "to": "g", "weight": 28},
                    {"from": "s", "to": "pit", "weight": 1, "directed": True},
                ],
                "switches": [{"id": "door", "from": "pit", "to": "g", "p_open": 0.1, "weight": 1}],
            }
        )
    )
    task = Task.by_ids(g, "s", "g")
    a, safe = _plan(task, "A"), _plan(task)
    assert a.p_success == pytest.approx(0.1) and a.expected_cost == pytest.approx(1 + 0.1 * 1)
    assert not a.optimal  # only among the paper's actions: not a claim about every policy
    assert safe.p_success == 1.0 and safe.expected_cost == 28.0
    assert brute_force_safe(g, task.start, task.goal) == (1.0, 28.0)


def test_objective_is_chosen_by_name_and_checked() -> None:
    task = Task.by_ids(UGraph(validate({"name": "x", "vertices": [{"id": "a"}], "edges": []})), "a", "a")
    assert get_planner("exact").plan(task).objective == "safe"  # type: ignore[union-attr]
    assert get_planner("exact", objective="A").plan(task).objective == "A"  # type: ignore[union-attr]
    assert get_planner("exact", objective="safe").plan(task).objective == "safe"  # type: ignore[union-attr]
    from planner_svc.errors import InvalidRequest

    with pytest.raises(InvalidRequest):
        get_planner("exact", objective="cheapest")


# --------------------------------------------------------------------------------------------
# The engine: answers at every vertex of every world
# --------------------------------------------------------------------------------------------


def _driver(spec: object, **config: object):  # type: ignore[no-untyped-def]
    from planner_svc.fleet.driver import SyncDriver
    from planner_svc.fleet.jobs import EngineConfig

    d = SyncDriver(config=EngineConfig(**config))  # type: ignore[arg-type]
    d.load("m", spec)
    return d


@pytest.mark.parametrize("seed", range(0, N_ONE_WAY, 3), ids=lambda s: f"seed={s}")
def test_the_service_never_walks_an_agent_into_less_chance(seed: int) -> None:
    """Asked at every vertex of every world (the agent re-asks after every hop), the engine's
    moves never lower the best achievable P(success) (brute force, from what the agent knows
    there); its announced P(success) is the best achievable, realised over the worlds; an
    ``unreachable`` said to be so from the start is so in that world."""
    from planner_svc.fleet.sim import walk, worlds
    from planner_svc.messages import Action, AssignTask, NextAction, TaskAssigned

    case = one_way_case(seed)
    g, why = case.graph, case.dump()
    best, _ = brute_force_safe(g, case.start, case.goal)
    d = _driver(g.spec)
    reached = 0.0
    for i, (q, w) in enumerate(worlds(g)):
        agent = f"w{i}"
        a = d.request(agent, AssignTask("m", case.start_id, case.goal_id, share=False))
        assert isinstance(a, TaskAssigned), (a, why)
        assert close(a.summary.p_success, best), why
        known = on = 0
        last_p = best

        def ask(at: str, obs: tuple, agent: str = agent) -> Action:  # type: ignore[type-arg]
            nonlocal known, on, last_p
            v = g.vertex(at)
            before = brute_force_safe(g, v, case.goal, known, on)[0]  # stepping here, unobserved
            assert before >= last_p - 1e-9, f"a move into less chance at {at}: {before} < {last_p}: {why}"
            for o in obs:
                bit = 1 << g.switch_index(o.switch)
                known |= bit
                on |= bit if o.open else 0
            here = brute_force_safe(g, v, case.goal, known, on)[0]
            r = d.request(agent, NextAction(at, obs))
            assert isinstance(r, Action), (r, why)
            if r.kind == "move":
                assert close(r.p_success or 0.0, here), (r, here, why)
            else:
                assert r.kind == ("arrived" if v == case.goal else "unreachable"), (r, why)
                assert r.kind == "arrived" or here == 0.0, (r, here, why)
            last_p = here
            return r

        res = walk(ask, w, case.start_id, interrupt=lambda v: True)
        if res.outcome == "arrived":
            reached += q
        else:
            assert res.outcome == "unreachable", (res, why)
            last = res.actions[-1]
            assert last.reason in ("unreachable_from_start", "stranded_by_move"), last
            if last.reason == "unreachable_from_start":
                assert w.distance(case.start_id, case.goal_id) == float("inf"), why
    assert close(reached, best), why


def _junk_map() -> UGraph:
    """A certain road s-g (28), a door t-g that may shorten it, and a one-way lane s->m->x into
    a dead end whose only door ("junk", to y) leads nowhere.  Objective A walks the lane: once
    the goal is lost nothing more is charged, so 2 beats the road (28) and the door (29.5)."""
    return UGraph(
        validate(
            {
                "name": "junk",
                "vertices": [{"id": v} for v in ("s", "m", "x", "y", "t", "g")],
                "edges": [
                    {"from": "s", "to": "g", "weight": 28},
                    {"from": "s", "to": "t", "weight": 10},
                    {"from": "s", "to": "m", "weight": 1, "directed": True},
                    {"from": "m", "to": "x", "weight": 1},
                ],
                "switches": [
                    {"id": "junk", "from": "x", "to": "y", "p_open": 0.5, "weight": 1},
                    {"id": "door", "from": "t", "to": "g", "p_open": 0.5, "weight": 1},
                ],
            }
        )
    )


def test_mid_route_the_engine_says_unreachable_where_the_goal_is_lost() -> None:
    from planner_svc.messages import Action, AssignTask, NextAction

    g = _junk_map()
    d = _driver(g.spec)
    d.request("r", AssignTask("m", "s", "g", objective="A"))
    first = d.request("r", NextAction("s", ()))
    assert isinstance(first, Action) and first.path == ("s", "m", "x")  # objective A's dead end
    mid = d.request("r", NextAction("m", ()))
    assert isinstance(mid, Action)
    assert mid.kind == "unreachable" and mid.state == "unreachable", mid
    assert mid.reason == "stranded_by_move"
    # The default objective takes the road.
    d.request("q", AssignTask("m", "s", "g"))
    safe = d.request("q", NextAction("s", ()))
    assert isinstance(safe, Action) and safe.path == ("s", "g") and safe.p_success == 1.0


def test_unreachable_from_the_start_is_told_apart() -> None:
    from planner_svc.messages import Action, AssignTask, NextAction, SwitchObs

    g = UGraph(
        validate(
            {
                "name": "door",
                "vertices": [{"id": "s"}, {"id": "g"}],
                "edges": [],
                "switches": [{"id": "d", "from": "s", "to": "g", "p_open": 0.5, "weight": 1}],
            }
        )
    )
    d = _driver(g.spec)
    d.request("r", AssignTask("m", "s", "g"))
    a = d.request("r", NextAction("s", (SwitchObs("d", False),)))
    assert isinstance(a, Action) and a.kind == "unreachable" and a.reason == "unreachable_from_start"


def test_recordings_made_before_the_objective_existed_replay_as_objective_a() -> None:
    """A recorded configuration without the fields is read with the rules of its time."""
    import msgspec

    from planner_svc.fleet.jobs import EngineConfig
    from planner_svc.record.format import canonical_config, config_from_json

    new = canonical_config(EngineConfig())
    assert config_from_json(new.decode(), None, "x") == EngineConfig()
    old = msgspec.json.decode(new)
    del old["objective"], old["semantics"]
    text = msgspec.json.encode(old).decode()
    assert config_from_json(text, None, "x") == EngineConfig(objective="A", semantics=1)


def test_a_switch_that_is_never_open_opens_no_way() -> None:
    """The only way to C is switch B-C with ``p_open`` 0.  Objective A walks A-B (2) to see it
    closed (value 2, P 0); under the safe objective the agent stops at once (value 0, P 0), the
    optimum when stopping is allowed anywhere."""
    g = UGraph(
        validate(
            {
                "name": "never",
                "vertices": [{"id": v} for v in "ABC"],
                "edges": [{"from": "A", "to": "B", "weight": 2}],
                "switches": [{"id": "s", "from": "B", "to": "C", "p_open": 0.0, "weight": 1}],
            }
        )
    )
    task = Task.by_ids(g, "A", "C")
    a, safe = _plan(task, "A"), _plan(task)
    assert (a.expected_cost, a.p_success) == (2.0, 0.0)
    assert (safe.expected_cost, safe.p_success) == (0.0, 0.0)
    assert brute_force_safe(g, task.start, task.goal) == (0.0, 0.0)
    from planner_svc.model import Config

    assert safe.policy.decide(Config(task.start, 0, 0)).kind == "unreachable"


@pytest.mark.parametrize("seed", range(0, N_ONE_WAY, 5), ids=lambda s: f"seed={s}")
def test_the_python_solver_gives_the_compiled_answers(seed: int) -> None:
    """Beyond 62 switches (and with ``jit=False``) the safe objective runs ``SafeSolver``, whose
    step 1 is a threshold branch and bound: the same values as the compiled search and the
    brute force, and the same first decision."""
    from planner_svc.model import Config

    case = one_way_case(seed)
    task = Task(case.graph, case.start, case.goal)
    py = ExactPlanner(jit=False).plan(task)
    jit = ExactPlanner(jit=True).plan(task)
    assert isinstance(py, Plan) and isinstance(jit, Plan)
    p, cost = brute_force_safe(case.graph, case.start, case.goal)
    assert close(py.p_success, p) and close(py.expected_cost, cost), case.dump()
    assert close(py.p_success, jit.p_success) and close(py.expected_cost, jit.expected_cost), case.dump()
    if case.graph.incident[case.start] == 0:
        at = Config(case.start, 0, 0)
        assert py.policy.decide(at) == jit.policy.decide(at), case.dump()
