"""The first moves of a conditional plan, unrolled breadth first for a picture.

The same tree as :func:`planner_svc.planning.plantree.plan_tree` (a decision in each
configuration the policy reaches, an observation at the end of each exploring walk, one branch
per outcome), with two differences that a picture needs: it is unrolled **breadth first** (the
first moves of every likely branch before the depths of one), and an observation keeps only its
:data:`MAX_BRANCHES` likeliest outcomes (ties in the tree's own order), the others summed into
one "... more outcomes" branch.  So only the configurations shown are asked of the policy (at
most ``max_boxes`` decisions: cheap even for planners that search at each decision, such as
``ucto``).  Nothing here is cached, timed or random: the tree is a function of the plan.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.planning.base import Plan, outcome_list

MAX_BRANCHES = 4
MAX_BOXES = 24


@dataclass(slots=True)
class Box:
    """One box of the picture's plan tree: a decision (``kind`` explore, goal, arrived or
    unreachable, its walk ``path`` and ``cost``), the observation at the start (``look``), a
    cut (``more``: outcomes or depths not shown).  ``label`` and ``probability`` describe the
    outcome that leads here from the parent ("" and 1 for the root or a walk without anything to
    observe at its end); ``expected_cost`` and ``p_success`` are the plan's from here."""

    kind: str
    at: str
    label: str = ""
    probability: float = 1.0
    path: list[str] = field(default_factory=list)
    cost: float = 0.0
    expected_cost: float = 0.0
    p_success: float = 1.0
    observe: list[str] = field(default_factory=list)
    kids: list[Box] = field(default_factory=list)


def unroll(plan: Plan, depth: int = 4, max_boxes: int = MAX_BOXES) -> Box:
    """The plan's first moves (module doc): at most ``depth`` decisions along any branch and
    ``max_boxes`` boxes in all (a node whose children would not fit gets one ``more`` child)."""
    g = plan.task.graph
    names = g.vertex_ids

    def ids(mask: int) -> list[str]:
        return [g.switches[i].id for i in range(g.n_switches) if mask >> i & 1]

    def outcomes(at: int, k: Knowledge) -> list[tuple[str, float, Config | None]]:
        mask = g.incident[at] & ~k.known
        if not mask:
            return [("", 1.0, Config(at, k.known, k.on))]
        ranked = sorted(reversed(outcome_list(g, mask, k)), key=lambda o: -o[0])  # most open first on ties
        keep = ranked if len(ranked) <= MAX_BRANCHES + 1 else ranked[:MAX_BRANCHES]
        out: list[tuple[str, float, Config | None]] = []
        for q, k2 in keep:
            opened = k2.on & mask
            out.append((_outcome_label(ids(opened), ids(mask & ~opened)), q, Config(at, k2.known, k2.on)))
        rest = ranked[len(keep) :]
        if rest:
            out.append((f"{len(rest)} more outcomes", sum(q for q, _ in rest), None))
        return out

    def after(box: Box, k: Knowledge) -> list[tuple[str, float, Config | None]]:
        """What is observed at the end of ``box``'s walk (nothing unless it explores)."""
        return outcomes(g.index[box.path[-1]], k) if box.kind == "explore" else []

    count = [0]

    def decision(c: Config, label: str, q: float) -> Box:
        count[0] += 1
        d = plan.policy.decide(c)
        return Box(
            d.kind, names[c.pos], label, q, [names[v] for v in d.path], d.cost, d.expected_cost, d.p_success
        )

    task = plan.task
    start_mask = g.incident[task.start] & ~task.knowledge.known
    frontier: list[tuple[Box, list[tuple[str, float, Config | None]], int]]
    if start_mask:
        root = Box("look", names[task.start], observe=ids(start_mask))
        count[0] += 1
        frontier = [(root, outcomes(task.start, task.knowledge), 0)]
    else:
        root = decision(Config(task.start, task.knowledge.known, task.knowledge.on), "", 1.0)
        frontier = [(root, after(root, task.knowledge), 1)]
    while frontier:
        nxt: list[tuple[Box, list[tuple[str, float, Config | None]], int]] = []
        for box, kids, used in frontier:
            if not kids:
                continue
            if used >= depth or count[0] + len(kids) > max_boxes:
                box.kids.append(Box("more", box.at))
                continue
            for label, q, cfg in kids:
                if cfg is None:
                    box.kids.append(Box("more", box.at, label, q))
                    count[0] += 1
                    continue
                child = decision(cfg, label, q)
                box.kids.append(child)
                nxt.append((child, after(child, cfg.knowledge), used + 1))
        frontier = nxt
    return root


def _outcome_label(opened: list[str], closed: list[str]) -> str:
    """``C-D open``, or ``open a, b; closed c`` (each list cut after three ids)."""
    if len(opened) + len(closed) == 1:
        return f"{(opened or closed)[0]} {'open' if opened else 'closed'}"

    def some(xs: list[str]) -> str:
        return ", ".join(xs) if len(xs) <= 3 else f"{', '.join(xs[:3])} +{len(xs) - 3}"

    return "; ".join(
        ([f"open {some(opened)}"] if opened else []) + ([f"closed {some(closed)}"] if closed else [])
    )
