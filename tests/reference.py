"""Reference computations that check planners independently of them (tests only).

Nothing here imports ``planner_svc.planning``: the map is rebuilt from its ``MapSpec`` (not from
the compiled adjacency of :class:`~planner_svc.model.UGraph`), distances come from a Dijkstra
written here, and the semantics are those of ``shared/notes/semantics.md`` restated below.

- Switch ``i`` is ``spec.switches[i]`` and bit ``1 << i`` of every knowledge mask; its
  ``lanes`` are more connections with the same status, observed at each of their ends too.
- Standing at a vertex reveals every switch with an end there (both ends, directed ones too);
  this includes the start.
- Good terminal: ``SD_opt == SD_pess`` and finite: cost ``SD_pess``.  Bad terminal: the goal is
  unreachable in the optimistic graph (certain edges, known-open and unknown switches): cost 0.
  Anywhere else the agent must keep moving (``SD_pess = inf`` with ``SD_opt`` finite is *not* a
  terminal).

The tools:

- :func:`brute_force_value`: the optimum of objective A by a DP over (vertex, full status vector)
  with single-edge moves, observing at every vertex entered (the paper's MDP).
- :func:`evaluate_policy`: the exact value of *any* planner's policy by simulating it in every
  world (2^k status vectors), checking every step against the map.  It reads only
  ``plan.task`` and ``plan.policy``.
- :func:`p_goal_reachable`, :func:`hindsight_bound`: world-enumeration facts that every correct
  policy respects on a :func:`trap_free` map.

One-way connections can strand the agent where the goal is unreachable although the start
reaches it; objective A then charges 0 from there, which can make walking into a dead end
"optimal".  :func:`trap_free` tells such maps apart, and ``trap_moves`` in
:func:`brute_force_value` selects between the two readings of the texts.
"""

from __future__ import annotations

import heapq
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

from planner_svc.model import Config, UGraph

INF = math.inf
TOL = 1e-9


class PolicyViolation(AssertionError):
    """The policy did something the semantics forbid (or claimed something false)."""


@dataclass(frozen=True, slots=True)
class Arc:
    """One usable direction of a connection: ``src -> dst`` at ``weight``; ``switch`` is -1 if certain."""

    src: int
    dst: int
    weight: float
    switch: int


class Net:
    """The map rebuilt from ``graph.spec`` alone: arcs, observation masks, probabilities."""

    def __init__(self, graph: UGraph) -> None:
        spec = graph.spec
        index = {v.id: i for i, v in enumerate(spec.vertices)}
        if index != graph.index:
            raise AssertionError("UGraph.index does not follow the map-file order")
        self.n = len(spec.vertices)
        self.k = len(spec.switches)
        self.all_mask = (1 << self.k) - 1
        self.out: list[list[Arc]] = [[] for _ in range(self.n)]
        self.into: list[list[Arc]] = [[] for _ in range(self.n)]
        self.observe = [0] * self.n
        self.p_open = tuple(s.p_open for s in spec.switches)

        def add(a: int, b: int, w: float, s: int) -> None:
            arc = Arc(a, b, w, s)
            self.out[a].append(arc)
            self.into[b].append(arc)

        for e in spec.edges:
            a, b = index[e.source], index[e.target]
            add(a, b, e.weight, -1)
            if not e.directed:
                add(b, a, e.weight, -1)
        for i, s in enumerate(spec.switches):
            for c in s.connections():  # every connection of the switch: one status for all of them
                a, b = index[c.source], index[c.target]
                add(a, b, c.weight, i)
                if not c.directed:
                    add(b, a, c.weight, i)
                self.observe[a] |= 1 << i
                self.observe[b] |= 1 << i

    @staticmethod
    def usable(arc: Arc, open_mask: int) -> bool:
        return arc.switch < 0 or bool(open_mask >> arc.switch & 1)

    def optimistic(self, known: int, on: int) -> int:
        """Switches usable in the optimistic graph: all but the known-closed ones."""
        return self.all_mask & ~(known & ~on)

    def dist_to(self, goal: int, open_mask: int) -> list[float]:
        """Shortest distance from every vertex to ``goal`` using certain arcs and ``open_mask``."""
        dist = [INF] * self.n
        dist[goal] = 0.0
        heap = [(0.0, goal)]
        while heap:
            d, v = heapq.heappop(heap)
            if d > dist[v]:
                continue
            for arc in self.into[v]:
                if self.usable(arc, open_mask) and d + arc.weight < dist[arc.src]:
                    dist[arc.src] = d + arc.weight
                    heapq.heappush(heap, (dist[arc.src], arc.src))
        return dist

    def cheapest_arc(self, a: int, b: int, open_mask: int) -> Arc | None:
        best: Arc | None = None
        for arc in self.out[a]:
            if arc.dst == b and self.usable(arc, open_mask) and (best is None or arc.weight < best.weight):
                best = arc
        return best


def _bits(mask: int) -> list[int]:
    return [i for i in range(mask.bit_length()) if mask >> i & 1]


def _outcomes(net: Net, mask: int, known: int, on: int) -> Iterator[tuple[float, int, int]]:
    """Every status combination of the switches in ``mask`` (probability > 0): ``(q, known, on)``."""
    bits = _bits(mask)
    for combo in range(1 << len(bits)):
        q = 1.0
        opened = 0
        for j, i in enumerate(bits):
            if combo >> j & 1:
                q *= net.p_open[i]
                opened |= 1 << i
            else:
                q *= 1.0 - net.p_open[i]
        if q > 0.0:
            yield q, known | mask, on | opened


def worlds(graph: UGraph, known: int = 0, on: int = 0) -> Iterator[tuple[int, float]]:
    """Every world (mask of open switches) consistent with ``(known, on)``, with its probability > 0."""
    net = Net(graph)
    for q, _, world_on in _outcomes(net, net.all_mask & ~known, known, on):
        yield world_on, q


def _reach(net: Net, src: int, open_mask: int) -> list[bool]:
    seen = [False] * net.n
    seen[src] = True
    stack = [src]
    while stack:
        v = stack.pop()
        for arc in net.out[v]:
            if not seen[arc.dst] and net.usable(arc, open_mask):
                seen[arc.dst] = True
                stack.append(arc.dst)
    return seen


def trap_free(graph: UGraph, start: int, goal: int) -> bool:
    """No vertex the agent can reach can be cut off from a goal that the start reaches.

    Checked in every status vector, zero-probability ones included (a bad terminal is a proof
    about the optimistic graph, not about likely worlds): if the goal is reachable from the
    start, it is reachable from every vertex reachable from the start.  Undirected maps are
    always trap-free.  On a trap-free map a bad terminal means the task itself is impossible, so
    objective A has no cheap "dead-end" exits; there every correct policy succeeds with
    :func:`p_goal_reachable` and costs at least :func:`hindsight_bound`.  On other maps (one-way
    connections into dead ends) objective A can reward walking into a dead end, since a bad
    terminal costs 0: see ``trap_moves`` in :func:`brute_force_value`.
    """
    net = Net(graph)
    for world in range(1 << net.k):
        seen = _reach(net, start, world)
        if not seen[goal]:
            continue
        to_goal = net.dist_to(goal, world)
        if any(seen[v] and to_goal[v] == INF for v in range(net.n)):
            return False
    return True


def p_goal_reachable(graph: UGraph, start: int, goal: int, known: int = 0, on: int = 0) -> float:
    """P(the goal is reachable from the start in the realised world).

    An upper bound on every policy's P(success), attained by every correct policy on a
    :func:`trap_free` map (it stops only on a proof that the goal is unreachable).
    """
    net = Net(graph)
    return sum(q for w, q in worlds(graph, known, on) if _reach(net, start, w)[goal])


def hindsight_bound(graph: UGraph, start: int, goal: int, known: int = 0, on: int = 0) -> float:
    """E[shortest start-goal distance in the realised world; 0 if none].

    A lower bound on the objective-A value of every policy on a :func:`trap_free` map (the
    agent pays at least the realised shortest distance in every solvable world).
    """
    net = Net(graph)
    total = 0.0
    for w, q in worlds(graph, known, on):
        d = net.dist_to(goal, w)[start]
        if d < INF:
            total += q * d
    return total


# --------------------------------------------------------------------------------------------
# Brute force
# --------------------------------------------------------------------------------------------


def brute_force_value(
    graph: UGraph, start: int, goal: int, known: int = 0, on: int = 0, *, trap_moves: bool = False
) -> tuple[float, float]:
    """``(optimal objective-A value, P(success) of that optimum)`` from ``start`` before observing.

    The state is (vertex, status of every switch: unknown / on / off).  For one knowledge state
    the vertices whose switches are all known are *controlled*: terminals have fixed values,
    the others take ``min(weight + value after the move)`` over single arcs usable with what is
    known.  Entering a vertex with unknown switches observes them (a larger knowledge state:
    recursion); otherwise the move stays in the same knowledge state, so the values of one
    knowledge state are a shortest-path fixpoint, solved by a multi-source Dijkstra backwards
    from the terminals and the observing vertices.

    As in the paper's MDP (whose generic transitions end at the first uncontrolled configuration
    or terminal), the agent cannot pass a vertex with unknown switches without observing them,
    and stops at the first terminal it reaches.

    ``trap_moves`` settles a question the texts answer differently on maps with one-way
    connections: may the agent step into a vertex already known to be cut off from the goal (a
    bad terminal it creates itself, costing 0 from there)?  ``semantics.md`` lists the generic
    successors as "a vertex with unknown incident switches, or the goal", which forbids it
    (``False``, the default: the project's reading).  The paper's generic successors include
    every terminal, so its MDP allows it (``True``).  On :func:`trap_free` maps both readings
    give the same value.
    """
    net = Net(graph)
    memo: dict[tuple[int, int], tuple[list[float], list[float]]] = {}

    def arrive(w: int, kn: int, kon: int) -> tuple[float, float]:
        """Value of standing at ``w`` before observing there."""
        new = net.observe[w] & ~kn
        ev = 0.0
        ps = 0.0
        for q, k2, o2 in _outcomes(net, new, kn, kon):
            vals, probs = level(k2, o2)
            ev += q * vals[w]
            ps += q * probs[w]
        return ev, ps

    def level(kn: int, kon: int) -> tuple[list[float], list[float]]:
        hit = memo.get((kn, kon))
        if hit is not None:
            return hit
        opt = net.dist_to(goal, net.optimistic(kn, kon))
        pess = net.dist_to(goal, kon)
        n = net.n
        controlled = [not (net.observe[v] & ~kn) for v in range(n)]
        value = [INF] * n
        prob = [0.0] * n
        fixed = [False] * n
        free = [False] * n  # controlled, not terminal: value still to find
        bad = [False] * n  # controlled bad terminal
        for v in range(n):
            if not controlled[v]:
                continue
            if opt[v] == INF:
                value[v], prob[v], fixed[v], bad[v] = 0.0, 0.0, True, True
            elif pess[v] < INF and pess[v] - opt[v] <= 1e-12 * max(1.0, opt[v]):
                value[v], prob[v], fixed[v] = pess[v], 1.0, True
            else:
                free[v] = True
        # Observing vertices that a free vertex can step into with what is known.
        for v in range(n):
            if not free[v]:
                continue
            for arc in net.out[v]:
                w = arc.dst
                if not controlled[w] and not fixed[w] and net.usable(arc, kon):
                    value[w], prob[w] = arrive(w, kn, kon)
                    fixed[w] = True
        heap = [(value[v], v) for v in range(n) if fixed[v]]
        heapq.heapify(heap)
        done = [False] * n
        while heap:
            d, x = heapq.heappop(heap)
            if done[x] or d > value[x]:
                continue
            done[x] = True
            if bad[x] and not trap_moves:
                continue  # nobody may step into a known dead end
            for arc in net.into[x]:
                u = arc.src
                if free[u] and net.usable(arc, kon) and d + arc.weight < value[u]:
                    value[u] = d + arc.weight
                    prob[u] = prob[x]
                    heapq.heappush(heap, (value[u], u))
        for v in range(n):
            if free[v] and value[v] == INF:
                raise AssertionError("a non-terminal configuration with no way forward")
        memo[(kn, kon)] = (value, prob)
        return value, prob

    return arrive(start, known, on)


def brute_force_safe(
    graph: UGraph, start: int, goal: int, known: int = 0, on: int = 0
) -> tuple[float, float]:
    """``(P(success), expected cost)`` of the safe objective's optimum, by brute force.

    The safe objective (``semantics.md``): first the highest probability of reaching the goal,
    then the lowest expected travel cost among the policies that reach it.  The policies are
    *all* policies of single-edge moves that may stop anywhere: the state is (vertex, status of
    every switch), the agent observes at every vertex it enters (the start included), and at
    every vertex whose switches it knows it may stop (P 0, cost 0 from there), or take any arc
    usable with what it knows.  Nothing here knows of terminals, key vertices or actions.

    For one knowledge state the moves through vertices whose switches are known form a plain
    graph; each such vertex's best is an *exit* it reaches through them: the goal (P 1, cost 0),
    a vertex with unknown switches (observe there: the expectation over the outcomes, a larger
    knowledge state, by recursion), or stopping where it stands.  Its value is the highest exit
    P and, among the exits with that P (to ``TOL``), the lowest walking distance plus exit cost.
    """
    net = Net(graph)
    memo: dict[tuple[int, int], list[tuple[float, float]]] = {}

    def arrive(w: int, kn: int, kon: int) -> tuple[float, float]:
        if w == goal:
            return 1.0, 0.0
        ps = 0.0
        ev = 0.0
        for q, k2, o2 in _outcomes(net, net.observe[w] & ~kn, kn, kon):
            p, c = level(k2, o2)[w]
            ps += q * p
            ev += q * c
        return ps, ev

    def level(kn: int, kon: int) -> list[tuple[float, float]]:
        hit = memo.get((kn, kon))
        if hit is not None:
            return hit
        n = net.n
        controlled = [not (net.observe[v] & ~kn) for v in range(n)]
        exit_value: dict[int, tuple[float, float]] = {}
        out: list[tuple[float, float]] = []
        for v in range(n):
            if not controlled[v] or v == goal:
                out.append((1.0, 0.0) if v == goal else (0.0, 0.0))
                continue
            # Dijkstra from v through controlled vertices; goal and observing vertices are exits.
            dist = [INF] * n
            dist[v] = 0.0
            heap = [(0.0, v)]
            exits: list[tuple[int, float]] = []
            while heap:
                d, x = heapq.heappop(heap)
                if d > dist[x]:
                    continue
                if x != v and (x == goal or not controlled[x]):
                    exits.append((x, d))
                    continue
                for arc in net.out[x]:
                    if net.usable(arc, kon) and d + arc.weight < dist[arc.dst]:
                        dist[arc.dst] = d + arc.weight
                        heapq.heappush(heap, (dist[arc.dst], arc.dst))
            options = [(0.0, 0.0)]  # stop here
            for x, d in exits:
                if x not in exit_value:
                    exit_value[x] = arrive(x, kn, kon)
                p, c = exit_value[x]
                options.append((p, d + c))
            best_p = max(p for p, _ in options)
            out.append((best_p, min(c for p, c in options if p >= best_p - TOL)))
        memo[(kn, kon)] = out
        return out

    return arrive(start, known, on)


# --------------------------------------------------------------------------------------------
# Policy evaluation by world enumeration
# --------------------------------------------------------------------------------------------


class _Decision(Protocol):
    @property
    def kind(self) -> str: ...
    @property
    def path(self) -> tuple[int, ...]: ...
    @property
    def cost(self) -> float: ...
    @property
    def expected_cost(self) -> float: ...
    @property
    def p_success(self) -> float: ...


class _Policy(Protocol):
    def decide(self, config: Config) -> Any: ...


class WorldRun(NamedTuple):
    """One simulated world: its open switches, probability, cost paid, outcome, decisions taken."""

    on: int
    probability: float
    cost: float
    reached: bool
    decisions: int


class Evaluation(NamedTuple):
    expected_cost: float
    p_success: float
    worlds: list[WorldRun]


def _close(a: float, b: float, tol: float = TOL) -> bool:
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


def evaluate_policy(
    plan: Any,
    *,
    strict: bool = True,
    check_decision_values: bool = False,
    observe_en_route: bool = False,
    zero_closed: bool = False,
) -> Evaluation:
    """Simulate ``plan.policy`` from ``plan.task`` in every world; its exact objective-A value.

    In each world (probability > 0, consistent with ``task.knowledge``) the agent observes at the
    start, then repeatedly asks ``policy.decide(Config(pos, known, on))``, walks the decision's
    path hop by hop (each hop's weight taken from the map: the cheapest arc usable for it), and
    observes at the path's end only.  Raises :class:`PolicyViolation` when:

    - the path does not start at the agent, or a hop is not traversable in that world (with
      ``strict``: not traversable with what the agent knows, i.e. certain or known open);
    - ``d.cost`` differs from the walked cost;
    - ``goal`` does not end at the goal, ``arrived`` is not at the goal, ``arrived`` and
      ``unreachable`` move the agent;
    - ``unreachable`` is claimed while the goal is reachable in that world (with ``strict``: while
      the optimistic graph of the agent's knowledge still reaches it, i.e. it is not proven);
    - a configuration repeats within one world (a deterministic policy then loops forever).

    With ``check_decision_values``, every visited configuration's ``d.expected_cost`` and
    ``d.p_success`` must equal the conditional expectation over the worlds that visit it (they are
    exactly the worlds consistent with its knowledge).

    With ``observe_en_route`` the agent also learns the switches at every vertex it passes (as a
    real robot would) and asks the policy about that richer knowledge at the path's end: the
    plan's value assumes less, so this checks that the policy's answers stay good when the agent
    knows more than the plan expected.  Decision values are not comparable then.
    """
    if observe_en_route and check_decision_values:
        raise ValueError("decision values assume observation at path ends only")
    task = plan.task
    policy: _Policy = plan.policy
    graph: UGraph = task.graph
    net = Net(graph)
    start, goal = task.start, task.goal
    k0, o0 = task.knowledge.known, task.knowledge.on
    runs: list[WorldRun] = []
    # config -> [sum q, sum q * remaining cost, sum q * reached, claimed cost, claimed p]
    visits: dict[Config, list[float]] = {}
    limit = net.n * (net.k + 1) + 1

    for world_on, q in worlds(graph, k0, o0):
        known = k0 | net.observe[start]
        on = o0 | (world_on & net.observe[start] & ~k0)
        pos = start
        cost = 0.0
        seen: list[tuple[Config, float, float, float]] = []
        reached = False
        where = f"world on={world_on:#x}"
        while True:
            cfg = Config(pos, known, on)
            if any(c == cfg for c, _, _, _ in seen) or len(seen) > limit:
                raise PolicyViolation(f"{where}: configuration {cfg} repeats: the policy loops")
            d: _Decision = policy.decide(cfg)
            seen.append((cfg, cost, d.expected_cost, d.p_success))
            path = tuple(d.path)
            if not path or path[0] != pos:
                raise PolicyViolation(f"{where}: decision at {cfg} has path {path} not starting at {pos}")
            walked = 0.0
            for a, b in itertools.pairwise(path):
                arc = net.cheapest_arc(a, b, on if strict else world_on)
                if arc is None:
                    raise PolicyViolation(
                        f"{where}: hop {a}->{b} of {d.kind} path {path} at {cfg} is not traversable"
                        + (" with what is known" if strict else "")
                    )
                if not net.usable(arc, world_on):
                    raise PolicyViolation(f"{where}: hop {a}->{b} uses switch {arc.switch}, closed here")
                walked += arc.weight
            if not _close(walked, d.cost):
                raise PolicyViolation(
                    f"{where}: decision at {cfg} claims cost {d.cost}, path {path} costs {walked}"
                )
            cost += walked
            pos = path[-1]
            if d.kind == "explore":
                for v in path[1:] if observe_en_route else path[-1:]:
                    new = net.observe[v] & ~known
                    known |= new
                    on |= world_on & new
                continue
            if d.kind in ("arrived", "unreachable") and len(path) != 1:
                raise PolicyViolation(f"{where}: {d.kind} at {cfg} moves the agent along {path}")
            if d.kind in ("goal", "arrived"):
                if pos != goal:
                    raise PolicyViolation(f"{where}: {d.kind} at {cfg} ends at {pos}, not the goal {goal}")
                reached = True
            elif d.kind == "unreachable":
                if net.dist_to(goal, world_on)[pos] < INF:
                    raise PolicyViolation(f"{where}: unreachable claimed at {cfg}, but the goal is reachable")
                usable = net.optimistic(known, on)
                if zero_closed:
                    never = [i for i, p in enumerate(net.p_open) if p == 0.0 and not known >> i & 1]
                    usable &= ~sum(1 << i for i in never)
                if strict and net.dist_to(goal, usable)[pos] < INF:
                    raise PolicyViolation(f"{where}: unreachable claimed at {cfg} before it is proven")
            else:
                raise PolicyViolation(f"{where}: unknown decision kind {d.kind!r}")
            break
        runs.append(WorldRun(world_on, q, cost, reached, len(seen)))
        for cfg, before, claimed_cost, claimed_p in seen:
            acc = visits.setdefault(cfg, [0.0, 0.0, 0.0, claimed_cost, claimed_p])
            if (acc[3], acc[4]) != (claimed_cost, claimed_p):
                raise PolicyViolation(f"decision at {cfg} differs between worlds: not a function of it")
            acc[0] += q
            acc[1] += q * (cost - before)
            acc[2] += q * reached

    if check_decision_values:
        for cfg, (mass, rest, succ, claimed_cost, claimed_p) in visits.items():
            if not _close(rest / mass, claimed_cost) or not _close(succ / mass, claimed_p):
                raise PolicyViolation(
                    f"decision at {cfg} claims expected cost {claimed_cost}, P(success) {claimed_p};"
                    f" simulation gives {rest / mass}, {succ / mass}"
                )
    total = sum(r.probability * r.cost for r in runs)
    p_success = sum(r.probability for r in runs if r.reached)
    return Evaluation(total, p_success, runs)
