"""Replication over zenoh: leader append, follower apply, join, election, promotion.

The zenoh-free bookkeeping (the log, the inbox, the report buffer, the election rule) is
:mod:`planner_svc.bus.replica`; the replica's role changes only through
:func:`~planner_svc.bus.roles.step_role`.  :class:`Replication` is the part of one
:class:`~planner_svc.bus.service.PlannerService` that speaks the protocol; the service keeps
the single-node adapter and calls in here (:class:`ReplicaHost` is what this part uses of it).

Replicas: who answers whom
--------------------------
With ``replicate=True`` several services on one zenoh network (same prefix, distinct
``service_id``) form one logical service, **active/standby**:

- exactly one replica, the **leader**, declares the agent keys (``task``, ``next``) and
  applies reports: *every agent request is answered by the leader*.  Zenoh's default query
  target sends every query to one matching queryable; with only the leader declaring them
  there is no ambiguity.  Status, knowledge, map and value-of-information gets are read-only
  and are answered by whichever replica zenoh picks (every replica holds the same state);
- the leader numbers every event it applies and sends it to every follower as a get on
  ``P/@replica/append/*`` (target all); a follower acknowledges as soon as it holds the entry,
  and the leader dispatches the event's answers only after the acknowledgements (at most
  ``replica_timeout`` seconds per event for a follower that does not answer).  Followers
  apply the entries in order to their own engine (planning in place) and record them like the
  leader: every replica's recording replays on its own;
- a replica that starts late asks the live replicas for their state
  (``P/@replica/state/*``), fetches the leader's log page by page (``P/@replica/log/{id}``)
  and applies it: it then has the current knowledge, tasks, plans and counters, exactly;
- when the leader's liveliness token (``P/live/service/{id}``) disappears (closed, killed,
  cut off: milliseconds for a closed or killed process), the live replica with the smallest
  id is elected; it first fetches any entries another follower holds and it does not, then
  takes a new term, declares the agent keys, runs the planning jobs that were pending, and
  applies the reports the old leader never logged.  A request in flight at the moment of the
  failure gets no answer (``unavailable``) and is asked again by the agent; asking
  ``next`` again at the same vertex is idempotent.  A plan update the old leader had not sent
  yet may be lost; the agent's next request gets the current plan.
- the first replica to start, with no other live replica, becomes leader (term 1).  Replicas
  started at the same moment elect the smallest id among those that see each other.  There
  is no quorum: replicas that cannot reach each other (a network partition) would each elect
  a leader; run replicas on one network (one zenoh router or mesh).

The log is kept in memory whole (a late replica replays all of it; events are small, about
200 bytes, so a million events is ~200 MB); compaction by snapshot is future work.

A replica's recording holds exactly its log's events, in order (the leader records what it
appends, a follower what it applies).  ``serve --replicate --record DIR --resume`` therefore
rebuilds the engine from the recording (:mod:`planner_svc.record.resume`) and the log from its
events (:meth:`Replication.restore`, term 0) before joining: replicas started together elect
one that first fetches whatever another holds beyond its own log; a resumed replica that finds a
leader with a shorter log refuses to follow it (``unavailable``: following would diverge).

Threads
-------
``_on_append``, ``_on_state`` and ``_on_log`` run on zenoh's threads and never take the engine
lock (the leader waits for their answers while it holds it); the role and term change under
``_electing_state``.  The follower's applier thread is the only one that changes a
follower's engine.  An election runs on its own thread (``planner-elect``).

Signed replica traffic (issue 16)
---------------------------------
When the service has a signing key (``serve --sign-key``), every replica uses it for replica
traffic too (the replicas of one service share the key):

- the leader signs each log entry it sends (the attachment of its get on
  ``P/@replica/append/*``, over that key and the entry's JSON, :mod:`.signing`'s publication
  form); a follower refuses an entry that is unsigned or not signed with the key
  (``unauthenticated``) before it looks at its term, so a forged entry with a high term
  cannot depose the leader;
- the answers on the state, log and append keys are signed like every reply (the query's
  nonce included: the asker sends one), and a replica that asks for states or log pages drops
  every answer that does not verify.

Whatever the key, an entry is refused (``refused_entry``) if it names a leader that is no live
replica, if its seq is more than :data:`MAX_AHEAD` past the follower's log (a forgery), or more
than :data:`~planner_svc.bus.replica.INBOX_LIMIT` past the last entry applied (the inbox holds
no more: such an entry is fetched from the leader once the follower gets there); nothing
changes before these checks pass.  Without a key, a forgery that passes them is taken (the
real leader's name, the next seq, a higher term): the router's access list (``security init``)
is then the only guard, as on every other key.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, Protocol

import msgspec
import zenoh

from planner_svc.errors import (
    Cancelled,
    InvalidRequest,
    PlannerError,
    RefusedEntry,
    StaleTerm,
    Unauthenticated,
    Unavailable,
)
from planner_svc.fleet.engine import Engine
from planner_svc.fleet.jobs import JobResult, PlanJob
from planner_svc.messages import (
    REPLICA_ANSWER_DECODER,
    REPLICA_DECODER,
    Event,
    Inbound,
    Output,
    PlanFinished,
    Refused,
    ReplicaEntry,
    ReplicaInfo,
    ReplicaLog,
    SwitchReport,
    decode,
    encode,
    error_reply,
)
from planner_svc.model.spec import MapSpec
from planner_svc.names import escape
from planner_svc.planning.base import CancelFlag
from planner_svc.record.sink import EventSink

from .keys import Keys
from .replica import LOG_PAGE, EventLog, Inbox, ReportBuffer, elect
from .roles import Lifecycle, Role, RoleTrigger, step_role
from .signing import ReplySigner, ReplyVerifier, new_nonce

log = logging.getLogger("planner_svc.bus.service")
JSON = zenoh.Encoding.APPLICATION_JSON
MAX_AHEAD = 100_000
"""How far past its last entry a follower accepts a log entry (a larger gap is a forgery)."""


class ReplicaKeys:
    """The key expressions of replication and value of information under ``keys.prefix``
    (``@`` chunks: never matched by agents' wildcards)."""

    def __init__(self, keys: Keys) -> None:
        self.keys = keys
        p = keys.prefix
        self.all_append = f"{p}/@replica/append/*"
        self.all_state = f"{p}/@replica/state/*"
        self.all_voi = f"{p}/voi/*"

    def append(self, replica: str) -> str:
        return f"{self.keys.prefix}/@replica/append/{replica}"

    def state(self, replica: str) -> str:
        return f"{self.keys.prefix}/@replica/state/{replica}"

    def log(self, replica: str) -> str:
        return f"{self.keys.prefix}/@replica/log/{replica}"

    def voi(self, map_id: str) -> str:
        self.keys.map(map_id)  # checks the name
        return f"{self.keys.prefix}/voi/{map_id}"


def _implausible(entry: ReplicaEntry, last: int, replicas: set[str]) -> str | None:
    """Why a follower refuses ``entry`` whatever its term: sent for a leader that is no live
    replica, or numbered out of range.  ``None``: plausible."""
    if entry.leader not in replicas:
        return f"log entry {entry.seq} names leader {escape(entry.leader)!r}, which is no live replica"
    if entry.seq > last + MAX_AHEAD:
        return f"log entry {entry.seq} is more than {MAX_AHEAD} past the last one ({last})"
    return None


class ReplicaHost(Protocol):
    """What :class:`Replication` uses of its service (:class:`~.service.PlannerService`)."""

    session: zenoh.Session
    engine: Engine
    keys: Keys
    service_id: str
    clock: Callable[[], int]
    signer: ReplySigner | None
    _lock: threading.Lock
    _declaring: threading.Lock
    _stop: threading.Event

    @property
    def state(self) -> Lifecycle: ...

    @property
    def recorder(self) -> EventSink | None: ...

    def _run(self, job: PlanJob, flag: CancelFlag) -> JobResult: ...

    def _send(self, q: zenoh.Query, key: str, answer: msgspec.Struct, data: bytes | None = None) -> None: ...

    def _declare_agents(self) -> None: ...

    def _start_jobs(self, jobs: list[PlanJob]) -> None: ...

    def _continue_rids(self, last: int) -> None: ...

    def load_map(self, map_id: str, spec: MapSpec) -> str: ...

    def submit(self, event: Event) -> list[Output]: ...


class Replication:
    """One replica's side of the protocol (module doc); ``host`` is its service.

    ``role``, ``term``, ``leader``, ``failovers`` and ``log`` are read by the service's status
    and by tests; everything else is internal."""

    def __init__(self, host: ReplicaHost, *, replica_timeout: float, join_timeout: float) -> None:
        self.host = host
        self.rkeys = ReplicaKeys(host.keys)
        self.replica_timeout = replica_timeout
        self.join_timeout = join_timeout
        self.role = Role.SINGLE
        self.term = 0
        self.leader: str | None = None
        self.failovers = 0
        self.log = EventLog()
        self.inbox = Inbox()
        self.reports = ReportBuffer()
        self.replicas: set[str] = set()
        self.max_rid = 0
        self.deferred_maps: list[tuple[str, MapSpec]] = []
        self._applier: threading.Thread | None = None
        self._electing = threading.Lock()
        self._electing_state = threading.Lock()  # role and term changes vs. incoming entries
        self._append_entity: Any = None
        self._follower_flag: CancelFlag | None = None  # the job a follower plans in place

    # ------------------------------------------------------------------ roles and lifecycle

    def _step(self, trigger: RoleTrigger) -> None:
        self.role = step_role(self.role, trigger)

    def declare(self) -> list[Any]:
        """Become a joining replica and declare the replication keys (raises ``zenoh.ZError``);
        returns the entities that the service undeclares on close (the append key is kept
        here: a new leader undeclares it)."""
        h, k = self.host, self.host.keys
        self._step(RoleTrigger.REPLICATE)
        s = h.session
        entities = [
            s.declare_queryable(self.rkeys.state(h.service_id), self._on_state),
            s.declare_queryable(self.rkeys.log(h.service_id), self._on_log),
            s.liveliness().declare_subscriber(k.live_services, self._on_replica, history=True),
        ]
        self._append_entity = s.declare_queryable(self.rkeys.append(h.service_id), self._on_append)
        return entities

    def restore(self, events: Sequence[Event]) -> None:
        """Before :meth:`start`: this replica's log is ``events``, the recording it resumes from
        (``serve --resume --replicate``; its engine holds their state already).  The entries get
        term 0: the first leader after the restart takes term 1."""
        sid = self.host.service_id
        for seq, event in enumerate(events, 1):
            self.log.append(ReplicaEntry(seq, 0, sid, event))
            self.track(event, False)

    def start(self) -> None:
        """Start the applier and join (find the leader and catch up, or be elected)."""
        self._applier = threading.Thread(target=self._apply_loop, name="planner-replica", daemon=True)
        self._applier.start()
        self._join()

    def undeclare(self) -> None:
        """(close(), holding the service's ``_declaring``.)"""
        if self._append_entity is not None:
            undeclare(self._append_entity)
            self._append_entity = None

    def stop(self, timeout: float) -> None:
        """Wake and stop the applier (close(), after the service's stop flag is set); a job the
        follower plans in place is asked to stop."""
        with self.inbox.cv:
            self.inbox.cv.notify_all()
        following = self._follower_flag
        if following is not None:
            following.set()
        if self._applier is not None:
            self._applier.join(timeout=timeout)

    def defer_map(self, map_id: str, spec: MapSpec) -> str | None:
        """A follower keeps a map to load if it leads (it has the leader's maps from the log);
        returns the message, or ``None`` if this replica answers agents (load it now)."""
        if self.role.answers_agents:
            return None
        with self.host._lock:
            if self.role.answers_agents:
                return None
            self.deferred_maps.append((map_id, spec))
            return f"map {map_id!r} deferred: this replica follows {self.leader!r}"

    def buffer_report(self, agent: str, req: SwitchReport) -> bool:
        """A follower keeps an agent's report until the leader's log shows it; ``False``: this
        replica answers agents (apply it now)."""
        if self.role.answers_agents:
            return False
        with self.host._lock:
            if self.role.answers_agents:
                return False
            self.reports.received(agent, req)
            return True

    def track(self, event: Event, follower: bool) -> None:
        if isinstance(event, Refused) and event.rid is not None and event.rid > self.max_rid:
            self.max_rid = event.rid  # (a refused request took a request id too)
        if isinstance(event, Inbound):
            if event.rid is not None and event.rid > self.max_rid:
                self.max_rid = event.rid
            if follower and isinstance(event.request, SwitchReport) and event.rid is None:
                self.reports.logged(event.agent, event.request)

    @property
    def verifier(self) -> ReplyVerifier | None:
        signer = self.host.signer
        return None if signer is None else signer.verifier()

    # ------------------------------------------------------------------ leader

    def replicate(self, event: Event) -> None:
        """Append ``event`` to the log and wait for the followers' acknowledgements (lock held)."""
        h = self.host
        entry = ReplicaEntry(self.log.last + 1, self.term, h.service_id, event)
        self.log.append(entry)
        self.track(event, False)
        data = encode(entry)
        att = None if h.signer is None else h.signer.publication(self.rkeys.all_append, data)
        try:  # (no follower: zero replies at once)
            replies = h.session.get(
                self.rkeys.all_append,
                payload=data,
                encoding=JSON,
                attachment=att,
                target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE,
                timeout=self.replica_timeout,
            )
            for r in replies:
                if r.ok is None:
                    log.warning("a follower refused log entry %s: %s", entry.seq, _err_text(r))
        except zenoh.ZError as exc:
            log.warning("could not replicate log entry %s: %s", entry.seq, exc)

    def _held(self) -> int:
        """The last seq this replica holds without a gap (applied, or waiting in the inbox)."""
        last = self.log.last
        return last + len(self.inbox.following(last))

    def _on_state(self, q: zenoh.Query) -> None:
        # no engine lock: a follower may be planning in place, and the leader waits for nobody
        h = self.host
        info = ReplicaInfo(h.service_id, self.role.wire, self.term, self._held(), self.leader, self.max_rid)
        h._send(q, self.rkeys.state(h.service_id), info)

    def _on_log(self, q: zenoh.Query) -> None:
        h = self.host
        try:
            first = int(q.parameters.get("from", "1") or "1")
        except ValueError:
            h._send(q, str(q.key_expr), error_reply(InvalidRequest("from= must be an integer")))
            return
        entries = self.log.page(first, LOG_PAGE)
        last = self.log.last
        if len(entries) < LOG_PAGE:  # entries held but not applied yet count too (a promotion needs them)
            more = [e for e in self.inbox.following(last) if e.seq >= first]
            entries = (*entries, *more[: LOG_PAGE - len(entries)])
        held = entries[-1].seq if entries else last
        h._send(q, self.rkeys.log(h.service_id), ReplicaLog(h.service_id, max(last, held), entries))

    # ------------------------------------------------------------------ follower

    def _on_append(self, q: zenoh.Query) -> None:
        h = self.host
        key = self.rkeys.append(h.service_id)
        try:
            payload = q.payload
            data = None if payload is None else bytes(payload.to_bytes())
            verifier = self.verifier
            if verifier is not None:  # checked first: an unsigned entry changes nothing (issue 16)
                att = q.attachment
                raw = None if att is None else bytes(att.to_bytes())
                if not verifier.publication(self.rkeys.all_append, data or b"", raw):
                    raise Unauthenticated("a log entry not signed with the service's key")
            entry = decode(REPLICA_DECODER, data, "log entry")
        except PlannerError as exc:
            h._send(q, key, error_reply(exc))
            return
        with self._electing_state:  # not the engine lock: the leader waits for this answer
            if self.role is Role.LEADER or entry.term < self.term:
                h._send(q, key, error_reply(StaleTerm(f"term {entry.term} < {self.term} ({self.role})")))
                return
            refused = _implausible(entry, self.log.last, self.replicas | {self.leader or ""})
            if refused is None and not self.inbox.fits(entry.seq, self.log.last):
                refused = (
                    f"log entry {entry.seq} is more than {self.inbox.limit} past the last one applied"
                    f" ({self.log.last}): fetched when this replica gets there"
                )
            if refused is not None:  # checked before anything changes (issue 16)
                h._send(q, key, error_reply(RefusedEntry(refused)))
                return
            if entry.term > self.term:
                self.term, self.leader = entry.term, entry.leader
            # held before the state lock is let go: a promotion (under it) then either sees the
            # entry and applies it before leading, or comes first and the entry is refused above
            self.inbox.put([entry], self.log.last)
        h._send(q, key, ReplicaInfo(h.service_id, self.role.wire, self.term, entry.seq, self.leader))

    def _apply_loop(self) -> None:
        """The follower's applier: entries in seq order; fetches a gap from a peer."""
        gap_since: float | None = None
        stop = self.host._stop
        while not stop.is_set() and self.role is not Role.LEADER:
            with self.inbox.cv:
                e = self.inbox.peek(self.log.last)
                if e is None:
                    gap = self.inbox.gap(self.log.last)
                    if gap is None:
                        gap_since = None
                        self.inbox.cv.wait(0.2)
                        continue
            if e is not None:
                self._apply_entry(e)
                continue
            now = time.monotonic()
            if gap_since is None:
                gap_since = now
            elif now - gap_since > 0.5 and self.leader is not None:
                self._fetch(self.leader, self.log.last + 1)
                gap_since = None
            time.sleep(0.02)

    def _apply_entry(self, e: ReplicaEntry) -> None:
        h = self.host
        outcome = self._follow_job(e.event)
        if isinstance(outcome, Cancelled):
            return  # stopping: close() set the flag
        with h._lock:
            if e.seq != self.log.last + 1 or self.role is Role.LEADER:
                return
            outs = h.engine.apply(e.event, outcome)
            self.log.append(e)
            self.track(e.event, True)
            sink = h.recorder
            if sink is not None:
                sink(e.event, outs, None)

    def _follow_job(self, event: Event) -> JobResult | None:
        """A follower plans a finished job of the log in place, but off the engine lock and
        with a cancel flag (so that close() is not held up by it); ``None``: not a job to run.
        (Only the applier thread changes a follower's engine, so the job cannot go away.)"""
        if not isinstance(event, PlanFinished) or event.cancelled or event.waited_ms:
            return None  # (a cancelled or expired job never ran)
        job = self.host.engine.jobs.get(event.job)
        if job is None:
            return None
        flag = self._follower_flag = CancelFlag()
        if self.host._stop.is_set():
            flag.set()
        try:
            return self.host._run(job, flag)
        finally:
            self._follower_flag = None

    def _ask(self, key: str, what: str, all_replicas: bool = False) -> list[ReplicaInfo | ReplicaLog]:
        """The decoded answers to a get on ``key`` (with a nonce); with a signing key, only
        those signed with it (the others are dropped with a warning)."""
        h = self.host
        verifier = self.verifier
        nonce = new_nonce()
        kw: dict[str, Any] = {}
        if all_replicas:
            kw = {"target": zenoh.QueryTarget.ALL, "consolidation": zenoh.ConsolidationMode.NONE}
        out: list[ReplicaInfo | ReplicaLog] = []
        try:
            replies = list(h.session.get(key, attachment=nonce, timeout=self.replica_timeout, **kw))
        except zenoh.ZError as exc:
            log.warning("cannot ask for the %s: %s", what, exc)
            return out
        for r in replies:
            ok = r.ok
            if ok is None:
                continue
            if verifier is not None and not verifier.sample(ok, nonce):
                where = escape(str(ok.key_expr))
                log.warning("an answer on %s not signed with the service's key: dropped", where)
                continue
            try:
                answer = decode(REPLICA_ANSWER_DECODER, ok.payload.to_bytes(), what)
            except PlannerError as exc:
                log.warning("%s", exc.message)
                continue
            if isinstance(answer, ReplicaInfo | ReplicaLog):
                out.append(answer)
        return out

    def _fetch(self, replica: str, first: int, upto: int | None = None) -> int:
        """Fetch log entries from ``replica`` from ``first`` on (up to ``upto`` or its end) into
        the inbox; returns the last seq received (``first - 1`` if none).  Entries beyond the
        inbox's reach are fetched once the applier has applied enough (the applier itself,
        fetching a gap, returns instead: it applies, and finds the rest later)."""
        got = first - 1
        stop = self.host._stop
        while not stop.is_set():
            if not self.inbox.fits(got + 1, self.log.last):
                if threading.current_thread() is self._applier:
                    return got
                time.sleep(0.02)  # the applier applies meanwhile (a stop ends the loop)
                continue
            pages = self._ask(f"{self.rkeys.log(replica)}?from={got + 1}", f"log of {replica}")
            page = next((p for p in pages if isinstance(p, ReplicaLog)), None)
            if page is None or not page.entries:
                return got
            taken = self.inbox.put(page.entries, self.log.last)
            if taken:
                got = max(got, page.entries[taken - 1].seq)
            if (upto is not None and got >= upto) or got >= page.last:
                return got
        return got

    def _catch_up(self) -> None:
        """Before leading, apply every entry this replica holds (it acknowledged them: the old
        leader may have answered agents with them).  Applying is local work, planning in place
        included, so there is no time limit; it stops only at a gap no live peer could fill."""
        while not self.host._stop.is_set():
            target = self.inbox.highest()
            if self.log.last >= target:
                return
            if not self.inbox.following(self.log.last):
                log.warning(
                    "replica %s leads from seq %s: entries after a gap (up to %s) are lost",
                    self.host.service_id,
                    self.log.last,
                    target,
                )
                return
            time.sleep(0.005)

    def _wait_applied(self, seq: int, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while self.log.last < seq:
            if time.monotonic() > end or self.host._stop.is_set():
                return False
            time.sleep(0.005)
        return True

    def _states(self) -> list[ReplicaInfo]:
        """Every other live replica's :class:`ReplicaInfo`."""
        sid = self.host.service_id
        answers = self._ask(self.rkeys.all_state, "replica state", all_replicas=True)
        out = [a for a in answers if isinstance(a, ReplicaInfo) and a.replica != sid]
        return sorted(out, key=lambda i: i.replica)

    def _join(self) -> None:
        """Find the leader and catch up with its log, or become the leader (module doc)."""
        h = self.host
        end = time.monotonic() + self.join_timeout
        while time.monotonic() < end and not h._stop.is_set():
            states = self._states()
            leaders = [s for s in states if Role(s.role) is Role.LEADER]
            if leaders:
                lead = max(leaders, key=lambda s: (s.term, s.seq))
                if lead.seq < self.log.last:  # (a resumed replica: following would diverge)
                    raise Unavailable(
                        f"replica {h.service_id} holds {self.log.last} log entries, the leader"
                        f" {lead.replica} only {lead.seq}: start the replica with the longest log"
                        " first (or all at once: the elected one fetches what the others hold)"
                    )
                with self._electing_state:
                    self.term = max(self.term, lead.term)
                    self.leader = lead.replica
                got = self._fetch(lead.replica, self.log.last + 1)
                if self._wait_applied(got, self.join_timeout):
                    with h._lock:
                        if self.role is Role.JOINING:
                            self._step(RoleTrigger.FOLLOW)
                    log.info("replica %s follows %s from seq %s", h.service_id, lead.replica, got)
                    return
                continue
            others = {s.replica for s in states} | (self.replicas - {h.service_id})
            if elect(others | {h.service_id}) == h.service_id:
                time.sleep(0.05)  # a replica that started at the same moment may be declaring
                if not any(Role(s.role) is Role.LEADER for s in self._states()):
                    self._promote(None)
                    return
            time.sleep(0.1)
        raise Unavailable(f"replica {h.service_id} found no leader and was not elected")

    def _on_replica(self, sample: zenoh.Sample) -> None:
        try:
            replica = self.host.keys.chunk(str(sample.key_expr), 2)
        except PlannerError:
            return
        if sample.kind == zenoh.SampleKind.PUT:
            self.replicas.add(replica)
            return
        self.replicas.discard(replica)
        if replica == self.leader and self.role is Role.FOLLOWER and self.host.state is Lifecycle.SERVING:
            threading.Thread(target=self._elect, args=(replica,), name="planner-elect", daemon=True).start()

    def _elect(self, dead: str) -> None:
        with self._electing:
            if self.role is not Role.FOLLOWER or self.leader != dead:
                return
            sid = self.host.service_id
            winner = elect(self.replicas | {sid}, {dead})
            log.info("leader %s is gone; %s is elected", dead, winner)
            if winner == sid:
                self._promote(dead)
            else:
                with self._electing_state:
                    self.leader = winner  # its first entry (a new term) confirms it

    def _promote(self, dead: str | None) -> None:
        """Become the leader: catch up with the most advanced peer, take a new term, serve."""
        h = self.host
        for s in self._states():
            if s.seq > self.log.last and s.replica != dead:
                self._fetch(s.replica, self.log.last + 1, s.seq)
        while True:
            self._catch_up()
            with h._declaring:  # close() either comes first (nothing is led) or undeclares after
                with h._lock, self._electing_state:
                    if h.state is not Lifecycle.SERVING:  # closed while this election ran: lead nothing
                        return
                    if self.inbox.following(self.log.last):  # acknowledged since: apply it first
                        continue
                    self._step(RoleTrigger.PROMOTE)
                    self.term += 1
                    self.leader = h.service_id
                    self.failovers += dead is not None
                    h._continue_rids(self.max_rid)
                    self.inbox.clear()  # (what is left lies after a gap: the old term's, never led)
                    pending = [h.engine.job(j) for j in sorted(h.engine.jobs)]
                    maps = [
                        (m, spec)
                        for m, spec in self.deferred_maps
                        if m not in h.engine.maps or h.engine.maps[m].graph.spec != spec
                    ]  # (the others came with the log)
                    self.deferred_maps = []
                    reports = self.reports.drain()
                self.undeclare()
                h._declare_agents()
            break
        if h.state is not Lifecycle.SERVING:
            return  # closed meanwhile: the jobs, maps and reports are not worth starting
        log.info(
            "replica %s leads (term %s) from seq %s: %s jobs resumed, %s reports applied",
            h.service_id,
            self.term,
            self.log.last,
            len(pending),
            len(reports),
        )
        h._start_jobs(pending)
        for map_id, spec in maps:
            try:
                h.load_map(map_id, spec)
            except PlannerError as exc:
                log.warning("deferred map %s: %s", map_id, exc.message)
        for agent, req in reports:
            h.submit(Inbound(h.clock(), agent, req))


def _err_text(r: zenoh.Reply) -> str:
    err = r.err
    return "" if err is None else bytes(err.payload.to_bytes()).decode("utf-8", "replace")


def undeclare(entity: Any) -> None:
    """Undeclare a zenoh entity, quietly if the session is closing already."""
    try:
        entity.undeclare()
    except zenoh.ZError as exc:  # the session may be closing already
        log.debug("undeclare: %s", exc)
