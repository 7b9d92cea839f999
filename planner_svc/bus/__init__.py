"""The zenoh adapter around the fleet engine: key expressions, configs, the service, commands.

- :mod:`.keys`: the key-expression contract (one place).
- :mod:`.config`: zenoh configs with safe defaults (loopback, no multicast scouting).
- :mod:`.service`: :class:`~planner_svc.bus.service.PlannerService`, the engine on a session.
- :mod:`.commands`: ``planner-svc serve`` and ``planner-svc demo``.

The agent side is :mod:`planner_svc.client`.
"""
