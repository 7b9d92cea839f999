"""The zenoh :class:`~planner_svc.trial.fleetsim.Port`: simulated agents as real clients.

Each agent is a :class:`~planner_svc.client.PlannerClient` (its own queriers, updates
subscriber and liveliness token) on a client session.  A request that no replica answers
(the leader stopped or was killed and the next one is taking over, typically for a few
milliseconds) is asked again until ``retry_for`` seconds have passed: assigning and asking for
the next action at the same vertex are safe to repeat.  :meth:`ZenohPort.settle` asks every
replica's status (query target *all*) and waits until the leader runs no planning job.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

import zenoh

from planner_svc.bus.client import PlannerClient
from planner_svc.errors import PlannerError, RequestTimeout, ServiceError, Unavailable
from planner_svc.messages import (
    STATUS_DECODER,
    Action,
    FleetStatus,
    ServiceStatus,
    SwitchObs,
    TaskAssigned,
    Update,
    decode,
)

from ..bus.keys import Keys

_T = TypeVar("_T")
RETRYABLE = ("unavailable",)


class ZenohPort:
    """Agents ``agents`` on ``session`` under ``prefix`` (module doc)."""

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        agents: list[str],
        *,
        timeout: float = 10.0,
        retry_for: float = 30.0,
    ) -> None:
        self.session = session
        self.keys = Keys(prefix)
        self.timeout = timeout
        self.retry_for = retry_for
        self.retries = 0
        self.clients = {a: PlannerClient(session, a, prefix=prefix, timeout=timeout) for a in agents}

    def _retry(self, what: str, call: Callable[[], _T]) -> _T:
        end = time.monotonic() + self.retry_for
        while True:
            try:
                return call()
            except (Unavailable, RequestTimeout, ServiceError) as exc:
                if isinstance(exc, ServiceError) and exc.code not in RETRYABLE:
                    raise
                if time.monotonic() > end:
                    raise Unavailable(
                        f"{what}: no replica answered for {self.retry_for} s: {exc.message}"
                    ) from None
                self.retries += 1
                time.sleep(0.05)

    def assign(self, agent: str, map_id: str, start: str, goal: str, share: bool) -> TaskAssigned:
        c = self.clients[agent]
        return self._retry(f"assign {agent}", lambda: c.assign(map_id, start, goal, share=share))

    def next_action(self, agent: str, at: str, observations: tuple[SwitchObs, ...]) -> Action:
        c = self.clients[agent]
        return self._retry(f"next action of {agent}", lambda: c.next_action(at, observations))

    def updates(self, agent: str) -> list[Update]:
        return self.clients[agent].updates()

    def leader_status(self) -> ServiceStatus | None:
        try:
            replies = list(
                self.session.get(
                    self.keys.status,
                    target=zenoh.QueryTarget.ALL,
                    consolidation=zenoh.ConsolidationMode.NONE,
                    timeout=self.timeout,
                )
            )
        except zenoh.ZError:
            return None
        for r in replies:
            if r.ok is None:
                continue
            try:
                s: ServiceStatus = decode(STATUS_DECODER, r.ok.payload.to_bytes(), "status")
            except PlannerError:
                continue
            if s.role in (None, "single", "leader") and s.state == "serving":
                return s
        return None

    def settle(self) -> None:
        end = time.monotonic() + self.retry_for
        while True:
            s = self.leader_status()
            if s is not None and s.fleet.jobs_running == 0:
                time.sleep(0.002)  # the updates went out before this status; let them land
                return
            if time.monotonic() > end:
                raise RequestTimeout(f"the service did not settle within {self.retry_for} s")
            time.sleep(0.002)

    def status(self) -> FleetStatus:
        end = time.monotonic() + self.retry_for
        while True:
            s = self.leader_status()
            if s is not None:
                return s.fleet
            if time.monotonic() > end:
                raise Unavailable("no leader answers the status key")
            time.sleep(0.02)

    def leader(self) -> str | None:
        """The id of the replica that answers agents now."""
        s = self.leader_status()
        return None if s is None else s.service

    def close(self) -> None:
        for c in self.clients.values():
            c.close()
