"""Value of information: what learning one unknown switch now would save the fleet.

For the fleet's current knowledge ``K`` and the agents with live tasks (each at its last
reported vertex, with its goal), the fleet's expected cost is the sum of each agent's optimal
expected remaining cost, objective A, planning with ``K``:  ``C(K) = sum_i V_i(K)``.  For an
unknown switch ``s`` with prior ``p``:

    value(s) = C(K) - (p * C(K + s open) + (1 - p) * C(K + s closed))

is how much a free, immediate report of ``s``'s status (a scout sent there, a camera) would
save in expectation.  It is never negative for optimal plans (more knowledge cannot make an
optimal plan worse in expectation; rounding aside, values below 1e-9 are reported as 0), and 0
for a switch no agent's plan could use.  An operator sends the scout to the switch with the
largest value.

What it does not count: discoveries the agents will share with each other later (each agent
is valued alone, with ``K`` plus its own observations), and the scout's own travel.  It is an
estimate of the value of a report *now*, not of a fleet-optimal exploration plan.

Pure: plans come from the registry (``exact`` by default, within ``budget`` work units per
plan; plans are cached per (start, goal, knowledge) within one call).  ``2k + 1`` plans per
agent for ``k`` unknown switches.
"""

from __future__ import annotations

from collections.abc import Sequence

from planner_svc.errors import WorkBudgetExceeded
from planner_svc.messages import AgentValue, SwitchValue, VoiReport
from planner_svc.model.knowledge import Knowledge
from planner_svc.model.ugraph import UGraph
from planner_svc.planning.base import BudgetExceeded, Task
from planner_svc.planning.registry import planner_from_spec

ZERO = 1e-9
DEFAULT_BUDGET = 200_000


VoiBudgetExceeded = WorkBudgetExceeded
"""A plan needed for the value of information exceeded its budget (the declared
``budget_exceeded`` error)."""


def fleet_voi(
    graph: UGraph,
    knowledge: Knowledge,
    tasks: Sequence[tuple[str, int, int]],
    *,
    map_id: str = "",
    version: int = 0,
    planner: str = "exact",
    budget: int = DEFAULT_BUDGET,
) -> VoiReport:
    """The value of information of every unknown switch (module doc) for agents ``tasks``
    (``(agent, vertex, goal)``, vertex indices) planning with ``knowledge``.

    Switches are listed by value, largest first, ties in map order; switches with a prior of 0
    or 1 are left out (their status is no news).  Raises :class:`VoiBudgetExceeded`, or the
    planner's :class:`~planner_svc.errors.PlannerError`.
    """
    p = planner_from_spec(planner)
    cache: dict[tuple[int, int, int, int], float] = {}

    def value(start: int, goal: int, k: Knowledge) -> float:
        key = (start, goal, k.known, k.on)
        hit = cache.get(key)
        if hit is None:
            out = p.plan(Task(graph, start, goal, k), budget)
            if isinstance(out, BudgetExceeded):
                raise VoiBudgetExceeded(
                    f"planning {graph.vertex_ids[start]!r} -> {graph.vertex_ids[goal]!r} exceeded the"
                    f" budget of {budget} states"
                )
            hit = cache[key] = out.expected_cost
        return hit

    base = [value(v, goal, knowledge) for _, v, goal in tasks]
    total = sum(base)
    values: list[SwitchValue] = []
    for sw in graph.switches:
        s = sw.index
        if knowledge.known >> s & 1 or sw.p_open in (0.0, 1.0):
            continue
        opened = [value(v, goal, knowledge.with_status(s, True)) for _, v, goal in tasks]
        closed = [value(v, goal, knowledge.with_status(s, False)) for _, v, goal in tasks]
        expected = sw.p_open * sum(opened) + (1.0 - sw.p_open) * sum(closed)
        gain = total - expected
        moved = sum(
            1
            for b, o, c in zip(base, opened, closed, strict=True)
            if abs(b - (sw.p_open * o + (1.0 - sw.p_open) * c)) > ZERO * max(1.0, b)
        )
        values.append(
            SwitchValue(
                switch=sw.id,
                p_open=sw.p_open,
                value=gain if abs(gain) > ZERO * max(1.0, total) else 0.0,
                cost_if_open=sum(opened),
                cost_if_closed=sum(closed),
                agents=moved,
            )
        )
    order = sorted(range(len(values)), key=lambda i: (-values[i].value, i))
    return VoiReport(
        map=map_id,
        knowledge_version=version,
        planner=planner,
        fleet_expected_cost=total,
        agents=tuple(
            AgentValue(a, graph.vertex_ids[v], graph.vertex_ids[goal], c)
            for (a, v, goal), c in zip(tasks, base, strict=True)
        ),
        switches=tuple(values[i] for i in order),
    )


def render(report: VoiReport) -> str:
    """A table of ``report`` for people."""
    lines = [
        f"map {report.map or '-'}, knowledge version {report.knowledge_version}, planner {report.planner}"
        f" (objective {report.objective})",
        f"fleet expected cost: {report.fleet_expected_cost:.4f} ({len(report.agents)} agents)",
        "",
        f"{'switch':20} {'p_open':>6} {'value':>10} {'if open':>10} {'if closed':>10} {'agents':>6}",
    ]
    for s in report.switches:
        lines.append(
            f"{s.switch:20} {s.p_open:6.3f} {s.value:10.4f} {s.cost_if_open:10.4f}"
            f" {s.cost_if_closed:10.4f} {s.agents:6d}"
        )
    if not report.switches:
        lines.append("(no unknown switch)")
    lines.append("value = expected saving of the fleet if the switch's status were reported now")
    return "\n".join(lines)
