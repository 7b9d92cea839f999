"""Planners: one module per planner, all behind the same :mod:`~planner_svc.planning.base` types."""
