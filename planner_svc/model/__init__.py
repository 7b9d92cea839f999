"""The U-graph model: map files, the compiled graph, knowledge and configurations."""

from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.model.mapfile import load_map, loads_map, validate
from planner_svc.model.spec import Edge, MapSpec, Switch, Vertex
from planner_svc.model.ugraph import SwitchInfo, UGraph

__all__ = [
    "Config",
    "Edge",
    "Knowledge",
    "MapSpec",
    "Switch",
    "SwitchInfo",
    "UGraph",
    "Vertex",
    "load_map",
    "loads_map",
    "validate",
]
