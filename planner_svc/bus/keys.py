"""The key-expression contract, under a configurable prefix ``P`` (default ``planner``).

==================================  =========  ==============================================
key expression                      how        payload (``planner_svc.messages``)
==================================  =========  ==============================================
``P/agents/{agent}/task``           get        ``AssignTask`` | ``CancelTask`` ->
                                               ``TaskAssigned`` | ``TaskCancelled``
``P/agents/{agent}/next``           get        ``NextAction`` -> ``Action``
``P/agents/{agent}/reports``        put        ``SwitchReport`` (agent -> fleet)
``P/agents/{agent}/updates``        sub        ``PlanUpdate`` | ``Notice`` (service -> agent)
``P/knowledge/{map}``               sub, get   ``KnowledgeUpdate`` (published) /
                                               ``KnowledgeSnapshot`` (get)
``P/maps/{map}``                    get        ``MapDocument``
``P/status``                        get        ``ServiceStatus``
``P/live/service/{service}``        token      liveliness of a service replica
``P/live/agents/{agent}``           token      liveliness of an agent (its client library)
``P/voi/{map}``                     get        ``VoiReport``: value of information of each
                                               unknown switch for the fleet
``P/@replica/append/{service}``     get        ``ReplicaEntry`` -> ``ReplicaInfo`` (leader to
                                               followers: one log entry, acknowledged)
``P/@replica/state/{service}``      get        ``ReplicaInfo`` (role, term, last seq)
``P/@replica/log/{service}?from=N`` get        ``ReplicaLog`` (up to 500 entries from seq N)
==================================  =========  ==============================================

Errors on gets come back with ``reply_err`` and an ``ErrorReply`` payload (a stable ``code``).
All payloads are JSON (``application/json``).  ``{agent}``, ``{map}`` and ``{service}`` are
ids (:mod:`planner_svc.names`): 1 to 64 characters from ``A-Z a-z 0-9 - _ . : ~ + =``, so one
key chunk, never starting with ``@``; the same check live, in records and in replication.
"""

from __future__ import annotations

from planner_svc.errors import InvalidRequest
from planner_svc.messages import check_name

DEFAULT_PREFIX = "planner"
OPS = ("task", "next")


class Keys:
    """Every key expression of the contract for one ``prefix``."""

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
        chunks = prefix.split("/")
        if not prefix or any(not c for c in chunks):
            raise InvalidRequest(f"bad key prefix {prefix!r}: no empty chunks, no leading or trailing '/'")
        for c in chunks:
            check_name(c, "key prefix chunk")
        self.prefix = prefix
        self.n = len(chunks)

    def agent(self, agent: str, op: str) -> str:
        check_name(agent, "agent id")
        return f"{self.prefix}/agents/{agent}/{op}"

    def task(self, agent: str) -> str:
        return self.agent(agent, "task")

    def next(self, agent: str) -> str:
        return self.agent(agent, "next")

    def reports(self, agent: str) -> str:
        return self.agent(agent, "reports")

    def updates(self, agent: str) -> str:
        return self.agent(agent, "updates")

    def knowledge(self, map_id: str) -> str:
        check_name(map_id, "map id")
        return f"{self.prefix}/knowledge/{map_id}"

    def map(self, map_id: str) -> str:
        check_name(map_id, "map id")
        return f"{self.prefix}/maps/{map_id}"

    @property
    def status(self) -> str:
        return f"{self.prefix}/status"

    def live_service(self, service: str) -> str:
        check_name(service, "service id")
        return f"{self.prefix}/live/service/{service}"

    def live_agent(self, agent: str) -> str:
        check_name(agent, "agent id")
        return f"{self.prefix}/live/agents/{agent}"

    # patterns the service declares
    def all_agents(self, op: str) -> str:
        return f"{self.prefix}/agents/*/{op}"

    @property
    def all_knowledge(self) -> str:
        return f"{self.prefix}/knowledge/*"

    @property
    def all_maps(self) -> str:
        return f"{self.prefix}/maps/*"

    @property
    def live_agents(self) -> str:
        return f"{self.prefix}/live/agents/*"

    @property
    def live_services(self) -> str:
        return f"{self.prefix}/live/service/*"

    def chunk(self, key: str, index: int) -> str:
        """Chunk ``index`` after the prefix of the concrete key ``key`` (raises InvalidRequest)."""
        parts = key.split("/")
        if "/".join(parts[: self.n]) != self.prefix or len(parts) <= self.n + index:
            raise InvalidRequest(f"key {key!r} is not under prefix {self.prefix!r}")
        name = parts[self.n + index]
        check_name(name, "key chunk")
        return name
