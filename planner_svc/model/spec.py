"""The map file format: frozen msgspec Structs, exactly what a map file holds.

A map is a U-graph (Qi & Poole): vertices, certain ``edges`` and uncertain ``switches``.  Every
connection is undirected unless ``directed`` is true; an undirected connection is one physical
connection with one status, usable both ways.  Weights are costs (> 0, finite); ``p_open`` is
the prior probability that a switch is traversable.

The constraints that a JSON Schema can express (non-empty ids, at least one vertex, weights > 0,
``p_open`` in [0, 1], the format tag) are declared here with ``msgspec.Meta``, so they appear in
the generated schema and in every ``msgspec`` decode.  The rest (unknown or duplicate ids,
finiteness, self-loops, an edge that is also a switch) is checked by
:func:`planner_svc.model.mapfile.validate`.

The JSON Schema in ``schemas/map.schema.json`` is generated from these Structs
(``python -m planner_svc.cli.schemas``); a test fails if it is out of date.  It is stricter than
the loader in one respect: an optional field is written by leaving it out, and the schema
(shaped for Foxglove, which has no ``null`` type) rejects an explicit ``null`` that the loader
reads as "absent".
"""

from __future__ import annotations

from typing import Annotated, Final, Literal

import msgspec

MAP_FORMAT: Final = "planner-svc/map@1"

Id = Annotated[str, msgspec.Meta(min_length=1)]
"""A vertex or connection id: any non-empty string."""

Weight = Annotated[float, msgspec.Meta(gt=0.0, description="cost of traversing the connection: finite, > 0")]
Probability = Annotated[
    float, msgspec.Meta(ge=0.0, le=1.0, description="prior probability that the switch is open")
]


class Vertex(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A place.  ``id`` is the stable key used everywhere; ``name`` and ``x``/``y`` are optional.

    ``level`` is the building level (Open-RMF) or coordinate frame (Nav2) that ``x``/``y`` are
    in, when the source file has one; ``None`` means the map's one frame.
    """

    id: Id
    name: str | None = None
    x: float | None = None
    y: float | None = None
    level: str | None = None


class Origin(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """Where an imported connection came from, so that a plan can name the robot's own edges.

    ``ids`` are the source file's edge or lane ids that the connection stands for, walked from
    ``from`` to ``to`` (a Nav2 edge id, an Open-RMF lane index); ``back`` those walked from
    ``to`` to ``from`` (undirected connections only).  ``door`` names the door the connection
    passes (Open-RMF ``door_name``, a Nav2 ``open_door`` operation), ``lift`` the lift it rides.
    """

    ids: list[str] = []
    back: list[str] = []
    door: str | None = None
    lift: str | None = None


class Edge(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A certain connection: always traversable at cost ``weight``."""

    source: Id = msgspec.field(name="from")
    target: Id = msgspec.field(name="to")
    weight: Weight = 1.0
    directed: bool = False
    id: Id | None = None
    origin: Origin | None = None


class Lane(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """One more connection governed by a switch (:attr:`Switch.lanes`): open exactly when the
    switch is open, at its own cost ``weight``."""

    source: Id = msgspec.field(name="from")
    target: Id = msgspec.field(name="to")
    weight: Weight = 1.0
    directed: bool = False
    origin: Origin | None = None


class Switch(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """An uncertain connection (a door, a bridge): open with probability ``p_open``.

    Its status is learnt by standing at either end of it, and never changes once learnt.

    ``lanes`` are further connections that the same switch governs (one Open-RMF door crossed
    by several lane pairs): all open or all closed together, with one status learnt by standing
    at an end of any of them.  The switch's own ``from``/``to`` is its first connection.
    """

    id: Id
    source: Id = msgspec.field(name="from")
    target: Id = msgspec.field(name="to")
    p_open: Probability = 0.5
    weight: Weight = 1.0
    directed: bool = False
    name: str | None = None
    origin: Origin | None = None
    lanes: list[Lane] = []

    def connections(self) -> tuple[Switch | Lane, ...]:
        """Every connection the switch governs, its own first: ``(self, *lanes)`` (each has
        ``source``, ``target``, ``weight``, ``directed`` and ``origin``)."""
        return (self, *self.lanes)


class MapSpec(msgspec.Struct, frozen=True, forbid_unknown_fields=True, omit_defaults=True):
    """A whole map file."""

    vertices: Annotated[list[Vertex], msgspec.Meta(min_length=1)]
    edges: list[Edge] = []
    switches: list[Switch] = []
    name: str | None = None
    version: str | None = None
    format: Literal["planner-svc/map@1"] = MAP_FORMAT


MAP_ENCODER = msgspec.json.Encoder(order="deterministic")
