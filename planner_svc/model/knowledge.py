"""Knowledge of switch statuses as two bit sets, and configurations.

Knowledge is ``(known, on)``: bit ``i`` of ``known`` is set once switch ``i`` has been
observed, and bit ``i`` of ``on`` is set if it was observed open (``on`` is always a subset of
``known``).  A *configuration* (the paper's ``<G', n_c, n_g>``, with the goal fixed by the task)
is a position plus knowledge; it is a plain tuple so it can key caches cheaply.
"""

from __future__ import annotations

from typing import NamedTuple

from planner_svc.model.ugraph import UGraph


class Knowledge(NamedTuple):
    """What is known about the switches: ``known`` and ``on`` bit masks (``on ⊆ known``)."""

    known: int = 0
    on: int = 0

    @property
    def off(self) -> int:
        return self.known & ~self.on

    def with_status(self, switch: int, is_open: bool) -> Knowledge:
        bit = 1 << switch
        return Knowledge(self.known | bit, (self.on | bit) if is_open else (self.on & ~bit))

    def observe(self, graph: UGraph, vertex: int, world_on: int) -> Knowledge:
        """Knowledge after standing at ``vertex`` in a world whose open switches are ``world_on``."""
        mask = graph.incident[vertex] & ~self.known
        return Knowledge(self.known | mask, self.on | (world_on & mask))

    def consistent_with(self, world_on: int) -> bool:
        return (world_on & self.known) == self.on


class Config(NamedTuple):
    """A configuration: position (vertex index) and knowledge bit masks."""

    pos: int
    known: int
    on: int

    @property
    def knowledge(self) -> Knowledge:
        return Knowledge(self.known, self.on)
