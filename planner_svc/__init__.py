"""planner-svc: optimal navigation plans on maps with uncertain connections (U-graphs)."""

__version__ = "0.1.0"
