"""Simulated worlds and agents: an independent check of what the service announces.

A *world* fixes every switch's status.  :func:`walk` plays an agent in a world: at each
decision point it reports what it sees there (every switch incident to its vertex, as a real
robot would), asks for the next action, and walks the returned path hop by hop, paying the
world's cost of each hop.  A hop that the world does not allow is a :class:`SimError` (the
service sent the agent through a closed switch: a bug).  None of this uses the planner, so the
mean realised cost over all worlds, weighted by their probabilities, is an independent
evaluation of the service's policy.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

from planner_svc.messages import Action, SwitchObs
from planner_svc.model.ugraph import UGraph


class SimError(Exception):
    """The simulated agent was told to do something the world does not allow."""


@dataclass(frozen=True, slots=True)
class World:
    """``graph`` with every switch fixed: bit ``i`` of ``on`` set means switch ``i`` is open."""

    graph: UGraph
    on: int

    def observe(self, vertex: str) -> tuple[SwitchObs, ...]:
        """What an agent standing at ``vertex`` sees: every incident switch, in index order."""
        g = self.graph
        mask = g.incident[g.vertex(vertex)]
        return tuple(SwitchObs(s.id, bool(self.on >> s.index & 1)) for s in g.switches if mask >> s.index & 1)

    def hop(self, u: str, v: str) -> float:
        """The cost of the cheapest connection ``u -> v`` usable in this world."""
        g = self.graph
        a, b = g.vertex(u), g.vertex(v)
        best = math.inf
        for w, c in g.certain_out[a]:
            if w == b:
                best = min(best, c)
        for w, c, s in g.switch_out[a]:
            if w == b and self.on >> s & 1:
                best = min(best, c)
        if best == math.inf:
            raise SimError(f"no usable connection {u!r} -> {v!r} in this world")
        return best

    def distance(self, u: str, v: str) -> float:
        """Shortest distance in this world (``inf`` if unreachable): the clairvoyant cost."""
        g = self.graph
        src, dst = g.vertex(u), g.vertex(v)
        dist = [math.inf] * g.n_vertices
        dist[src] = 0.0
        heap = [(0.0, src)]
        while heap:
            d, x = heapq.heappop(heap)
            if d > dist[x]:
                continue
            arcs = [(w, c) for w, c in g.certain_out[x]]
            arcs += [(w, c) for w, c, s in g.switch_out[x] if self.on >> s & 1]
            for w, c in arcs:
                if d + c < dist[w]:
                    dist[w] = d + c
                    heapq.heappush(heap, (d + c, w))
        return dist[dst]


def worlds(graph: UGraph) -> Iterator[tuple[float, World]]:
    """Every world with probability > 0, with its probability (2^k of them for k switches)."""
    k = graph.n_switches
    for on in range(1 << k):
        p = 1.0
        for s in graph.switches:
            p *= s.p_open if on >> s.index & 1 else 1.0 - s.p_open
        if p > 0.0:
            yield p, World(graph, on)


def sample_world(graph: UGraph, rng: random.Random) -> World:
    """A world drawn from the switches' priors with ``rng`` (seed it, and print the seed)."""
    on = 0
    for s in graph.switches:
        if rng.random() < s.p_open:
            on |= 1 << s.index
    return World(graph, on)


Ask = Callable[[str, tuple[SwitchObs, ...]], Action]


@dataclass(slots=True)
class Walk:
    """What a simulated agent did: realised cost, vertices visited, answers received."""

    cost: float = 0.0
    outcome: str = "running"
    visited: list[str] = field(default_factory=list)
    actions: list[Action] = field(default_factory=list)


def walk(
    ask: Ask,
    world: World,
    start: str,
    *,
    max_decisions: int = 10_000,
    interrupt: Callable[[str], bool] | None = None,
) -> Walk:
    """Follow the answers of ``ask`` from ``start`` in ``world`` until a terminal answer.

    ``interrupt(vertex)``, if given, is called after every hop; true makes the agent ask again
    right there (mid-route), as it does after a plan update.
    """
    w = Walk(visited=[start])
    at = start
    for _ in range(max_decisions):
        a = ask(at, world.observe(at))
        w.actions.append(a)
        if a.kind != "move":
            w.outcome = a.kind
            return w
        if a.at != at or len(a.path) < 2:
            raise SimError(f"an answer at {at!r} must start there and go somewhere: {a.path}")
        for v in a.path[1:]:
            w.cost += world.hop(at, v)
            at = v
            w.visited.append(at)
            if interrupt is not None and v != a.path[-1] and interrupt(at):
                break
    raise SimError(f"no terminal answer after {max_decisions} decisions")
