"""Field trials (adapters over the pure core).

- :mod:`.fleetsim`: simulated agents in a hidden world, in simulated time, through a port
  (in memory, or zenoh: :mod:`.zport`);
- :mod:`.harness`: a trial on a live service (router, replicas, agents as zenoh clients);
- :mod:`.report`, :mod:`.plot`: the trial's report (JSON, text) and picture (PNG).

The commands ``planner-svc trial`` and ``planner-svc voi`` are :mod:`planner_svc.cli.trial`;
one service replica in its own process is :mod:`planner_svc.cli.replica`; the value of
information itself is :mod:`planner_svc.fleet.voi` (pure).
"""
