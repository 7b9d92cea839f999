"""The map file format: frozen msgspec Structs, exactly what a map file holds.

A map is a U-graph (Qi & Poole): vertices, certain ``edges`` and uncertain ``switches``.  Every
connection is undirected unless ``directed`` is true; an undirected connection is one physical
connection with one status, usable both ways.  Weights are costs (> 0, finite); ``p_open`` is
the prior probability that a switch is traversable.

The JSON Schema in ``schemas/map.schema.json`` is generated from these Structs
(``python -m planner_svc.schemas``); a test fails if it is out of date.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

MAP_FORMAT = "planner-svc/map@1"


class Vertex(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A place.  ``id`` is the stable key used everywhere; ``name`` and ``x``/``y`` are optional."""

    id: Annotated[str, msgspec.Meta(min_length=1)]
    name: str | None = None
    x: float | None = None
    y: float | None = None


class Edge(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A certain connection: always traversable at cost ``weight``."""

    source: str = msgspec.field(name="from")
    target: str = msgspec.field(name="to")
    weight: float = 1.0
    directed: bool = False
    id: str | None = None


class Switch(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """An uncertain connection (a door, a bridge): open with probability ``p_open``.

    Its status is learnt by standing at either end of it, and never changes once learnt.
    """

    id: Annotated[str, msgspec.Meta(min_length=1)]
    source: str = msgspec.field(name="from")
    target: str = msgspec.field(name="to")
    p_open: float = 0.5
    weight: float = 1.0
    directed: bool = False
    name: str | None = None


class MapSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A whole map file."""

    vertices: list[Vertex]
    edges: list[Edge] = []
    switches: list[Switch] = []
    name: str | None = None
    version: str | None = None
    format: str = MAP_FORMAT


MAP_ENCODER = msgspec.json.Encoder(order="deterministic")
