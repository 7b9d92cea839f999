"""Plans people can read: the policy unrolled into a conditional tree, as text or JSON.

The tree alternates *decision* nodes (walk a path) and *observe* nodes (the switches seen at the
end of that path, one branch per outcome).  Only configurations reachable under the policy
appear.  Trees of large plans are exponential, so unrolling stops after ``max_nodes`` decision
nodes and marks the cut (``"truncated": true`` in JSON, ``...`` in text).
"""

from __future__ import annotations

from typing import Any

from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.planning.base import Plan, outcome_list

Node = dict[str, Any]


def plan_tree(plan: Plan, max_nodes: int = 64) -> Node:
    """The plan as a JSON-ready tree (vertex and switch ids, costs rounded to 1e-9)."""
    g = plan.task.graph
    budget = [max_nodes]

    def ids(mask: int) -> list[str]:
        return [g.switches[i].id for i in range(g.n_switches) if mask >> i & 1]

    def observe(at: int, k: Knowledge) -> Node:
        mask = g.incident[at] & ~k.known
        if not mask:
            return decide(Config(at, k.known, k.on))
        branches = []
        for q, k2 in reversed(outcome_list(g, mask, k)):  # most switches open first
            opened = k2.on & mask
            branches.append(
                {
                    "open": ids(opened),
                    "closed": ids(mask & ~opened),
                    "probability": round(q, 12),
                    "then": decide(Config(at, k2.known, k2.on)),
                }
            )
        return {"at": g.vertex_ids[at], "observe": ids(mask), "branches": branches}

    def decide(c: Config) -> Node:
        if budget[0] <= 0:
            return {"truncated": True}
        budget[0] -= 1
        d = plan.policy.decide(c)
        node: Node = {
            "at": g.vertex_ids[c.pos],
            "kind": d.kind,
            "path": [g.vertex_ids[v] for v in d.path],
            "cost": round(d.cost, 9),
            "expected_cost": round(d.expected_cost, 9),
            "p_success": round(d.p_success, 12),
        }
        if d.kind == "explore":
            node["then"] = observe(d.target, c.knowledge)
        return node

    return observe(plan.task.start, plan.task.knowledge)


def _fmt(x: float) -> str:
    return f"{x:.4g}" if abs(x) < 1e4 else f"{x:.0f}"


def _branch_label(node: Node, b: Node) -> str:
    if len(node["observe"]) == 1:
        (sw,) = node["observe"]
        if len(node["branches"]) == 1:
            label = f"{sw} is {'open' if b['open'] else 'closed'}"
        else:
            label = f"if {sw} open" if b["open"] else "else"
    else:
        label = "if " + ", ".join([f"{s} open" for s in b["open"]] + [f"{s} closed" for s in b["closed"]])
    return f"{label} (p={b['probability']:.3g})"


def _decision_text(n: Node) -> str:
    if n.get("truncated"):
        return "... (raise --max-nodes)"
    if n["kind"] == "arrived":
        return "arrived"
    if n["kind"] == "unreachable":
        return "stop: the goal is unreachable"
    text = f"go {', '.join(n['path'][1:])} (cost {_fmt(n['cost'])})"
    return text + (": arrive" if n["kind"] == "goal" else "")


def render_text(tree: Node, indent: str = "  ") -> str:
    """Render :func:`plan_tree` output as an indented conditional plan.

    Example (the paper's Figure 2 bundled as ``figure2.json``: d1 = 9, d2 = 2, d4 + d3 = 4, p = 0.8)::

        go C (cost 2); observe C-D:
          if C-D open (p=0.8): go D, B (cost 4): arrive
          else (p=0.2): go A, B (cost 11): arrive
    """
    lines: list[str] = []

    def branches(node: Node, depth: int) -> None:
        for i, b in enumerate(node["branches"]):
            if b["then"].get("truncated"):
                rest = len(node["branches"]) - i
                lines.append(
                    indent * depth + f"... {rest} more branch{'es' if rest > 1 else ''} (raise --max-nodes)"
                )
                return
            decision(b["then"], depth, _branch_label(node, b) + ": ")

    def decision(n: Node, depth: int, prefix: str) -> None:
        text = indent * depth + prefix + _decision_text(n)
        then = n.get("then")
        if then is None:
            lines.append(text)
        elif "observe" in then:
            lines.append(text + f"; observe {', '.join(then['observe'])}:")
            branches(then, depth + 1)
        else:  # nothing to observe at the target (cannot happen for exact plans)
            lines.append(text + ";")
            decision(then, depth, "then ")

    if "observe" in tree:
        lines.append(f"at {tree['at']}, observe {', '.join(tree['observe'])}:")
        branches(tree, 1)
    else:
        decision(tree, 0, "")
    return "\n".join(lines)
