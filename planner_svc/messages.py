"""The wire and record types: what agents send, what the service answers, what the engine logs.

Every type is a frozen msgspec Struct, JSON-encoded with omitted defaults.  Unions are
*tagged*: every object carries ``"type": TAG``, and a tag never changes once released.  Types
evolve by msgspec's rules (new fields get defaults; nothing is renamed or removed), so old
recordings decode with newer code.

Three families, by direction:

- **Requests** (agent -> service) are strict (``forbid_unknown_fields``): a misspelt field is a
  typed ``malformed`` error, never silently ignored.  The agent id is the key-expression chunk
  the request was sent on (see :mod:`planner_svc.bus.keys`), not a payload field.
- **Answers and publications** (service -> agent) are lenient: a client ignores fields added by
  a newer service.
- **Engine records**: the :data:`Event` values the fleet engine acts on (in the order it acts)
  and the :data:`Output` values it produces.  Feeding the recorded events of a run to a fresh
  :class:`~planner_svc.fleet.engine.Engine` reproduces every output byte for byte.

Vertex, switch and map names are the ids of the map file.  Costs are objective A (expected
total cost until the goal is reached or proven unreachable, see the semantics note).

One encoder (:data:`ENCODER`) and one decoder per union are built at import; use
:func:`encode` and the ``decode_*`` helpers, which turn msgspec's errors into
:class:`~planner_svc.errors.MalformedMessage`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, TypeVar

import msgspec

from planner_svc.errors import ERRORS, InternalError, InvalidRequest, MalformedMessage, PlannerError
from planner_svc.model.limits import DEFAULT_LIMITS, MapLimits, check_json
from planner_svc.model.spec import MapSpec
from planner_svc.names import MAX_ID, check_id

PROTOCOL = "planner-svc/bus@1"
"""The version of this message contract (the key expressions are in ``bus/keys.py``)."""

_BAD_CHUNK = frozenset("/*$?#")


def check_name(name: str, what: str) -> None:
    """Raise :class:`InvalidRequest` unless ``name`` is a valid id (:mod:`planner_svc.names`):
    one key chunk, the same limits live, in records and in replication."""
    check_id(name, what)


Name = Annotated[str, msgspec.Meta(min_length=1, max_length=256)]
Id = Annotated[str, msgspec.Meta(min_length=1, max_length=MAX_ID)]
"""An agent, map or service id in a record or a replication entry: the same length limit as
live (:data:`planner_svc.names.MAX_ID`), so that whatever the service accepts, its records and
followers accept too, and a longer id is refused live before anything is recorded."""
Budget = Annotated[int, msgspec.Meta(ge=1)]
Lifetime = Annotated[int, msgspec.Meta(ge=1)]
"""A time to live in nanoseconds (knowledge of a changeable switch expires after it)."""
TaskStateName = Literal["planning", "active", "replanning", "arrived", "unreachable", "failed", "cancelled"]
ActionKind = Literal["move", "arrived", "unreachable", "no_plan"]


class _Request(msgspec.Struct, frozen=True, omit_defaults=True, forbid_unknown_fields=True, tag_field="type"):
    """Base of the strict request types (agent -> service)."""


class _Answer(msgspec.Struct, frozen=True, omit_defaults=True, tag_field="type"):
    """Base of the lenient answer and publication types (service -> agent)."""


class _Record(msgspec.Struct, frozen=True, omit_defaults=True, forbid_unknown_fields=True, tag_field="type"):
    """Base of the engine's event and output records."""


class SwitchObs(msgspec.Struct, frozen=True, omit_defaults=True, forbid_unknown_fields=True):
    """The observed status of one switch: ``open`` true means traversable.

    ``ttl_ns``, if given, says the switch can change: the fleet forgets this status ``ttl_ns``
    after the event that reported it, unless it is seen again meanwhile (see
    :mod:`planner_svc.fleet.knowledge`).
    """

    switch: Name
    open: bool
    ttl_ns: Lifetime | None = None


# --------------------------------------------------------------------------- requests


class AssignTask(_Request, frozen=True, tag="assign"):
    """Give the agent a task (replacing any task it has): go from ``start`` to ``goal`` on ``map``.

    ``planner`` is a planner spec, ``name[:key=value,...]`` (see
    :mod:`planner_svc.planning.registry`; default: the service's, normally ``exact``), seeded
    with ``seed``.  ``observations`` are switch
    statuses already seen at ``start`` (optional: they can also come with the first
    :class:`NextAction`).  ``share`` false plans with the agent's own
    observations only, ignoring the fleet's.  ``budget`` caps the planner's work units
    (configurations expanded); the service clamps nothing: a budget above its maximum is an
    ``invalid_request``.  Answered with :class:`TaskAssigned`.
    """

    map: Name
    start: Name
    goal: Name
    planner: Name | None = None
    objective: Literal["safe", "A"] | None = None
    budget: Budget | None = None
    observations: tuple[SwitchObs, ...] = ()
    share: bool = True
    seed: int = 0


class CancelTask(_Request, frozen=True, tag="cancel"):
    """Cancel the agent's task.  Answered with :class:`TaskCancelled` (idempotent).

    ``release`` true also frees the agent's slot at once (see ``max_agents`` and
    ``agent_idle_ns`` in the README's limits): the service forgets the agent, whose next
    request other than an assign is ``unknown_agent``."""

    reason: str | None = None
    release: bool = False


class NextAction(_Request, frozen=True, tag="next"):
    """Ask what to do at vertex ``at``, with the statuses of the switches observed there.

    Every switch incident to ``at`` must be known after ``observations`` are applied (the
    service tells which are missing).  ``task``, if given, must be the current task id
    (guards against answers for a task that was replaced).  Answered with :class:`Action`.
    """

    at: Name
    observations: tuple[SwitchObs, ...] = ()
    task: int | None = None


class SwitchReport(_Request, frozen=True, tag="report"):
    """A switch status seen by the agent, published for the fleet (no answer; problems come
    back as a :class:`Notice` on the agent's updates key).

    ``at`` is the vertex it was seen from (an end of the switch); ``map`` defaults to the map of
    the agent's task; ``time_ns`` is the agent's own observation time (provenance, and the
    order of one source's reports under the ``latest`` policy); ``ttl_ns`` as in
    :class:`SwitchObs`.
    """

    switch: Name
    open: bool
    at: Name | None = None
    map: Name | None = None
    time_ns: int | None = None
    ttl_ns: Lifetime | None = None


TaskRequest = AssignTask | CancelTask
Request = AssignTask | CancelTask | NextAction | SwitchReport


# --------------------------------------------------------------------------- answers


class PlanSummary(msgspec.Struct, frozen=True, omit_defaults=True):
    """One planning outcome.  ``status`` ``solved``: ``expected_cost`` (objective A, from
    ``origin`` before its switches are observed) and ``p_success`` are set; ``budget_exceeded``:
    the planner stopped after ``states_expanded`` work units; ``failed``: the planner raised
    (``error`` holds the code)."""

    plan: int
    planner: str
    status: Literal["solved", "budget_exceeded", "failed"]
    origin: str
    knowledge_version: int
    optimal: bool = False
    expected_cost: float | None = None
    p_success: float | None = None
    objective: str = "A"
    states_expanded: int = 0
    budget: int | None = None
    error: str | None = None


class TaskAssigned(_Answer, frozen=True, tag="assigned"):
    """The answer to :class:`AssignTask`: the task id and the initial plan's summary."""

    agent: str
    task: int
    decision: int
    state: TaskStateName
    map: str
    map_digest: str
    knowledge_version: int
    summary: PlanSummary
    map_version: str | None = None


class VertexPose(msgspec.Struct, frozen=True, omit_defaults=True):
    """Where a vertex is in the source file: ``x``, ``y`` and its ``level`` (Open-RMF) or frame
    (Nav2) when the map gives one."""

    x: float
    y: float
    level: str | None = None


class Action(_Answer, frozen=True, tag="action"):
    """The answer to :class:`NextAction` (also carried by :class:`PlanUpdate`).

    ``kind``: ``move`` (walk ``path``, from ``at`` to the next decision point inclusive;
    ``next_hop`` is its second vertex; ``purpose`` ``explore`` means observe at the end,
    ``goal`` means the end is the goal), ``arrived``, ``unreachable`` (stop: the goal is proven
    unreachable) or ``no_plan`` (no plan within the budget: ``reason``).  ``expected_cost`` is
    the expected remaining cost from ``at`` (objective A), ``path_cost`` the cost of ``path``.

    For a map imported from a robot's own file (Nav2, Open-RMF), a ``move`` also names, in the
    file's own ids: ``edge_ids``, the edges or lanes that ``path`` walks, in order;
    ``closed_edge_ids``, those of every switch known closed, and ``unknown_edge_ids``, those of
    every switch not yet observed (in the knowledge the agent plans with).  A robot's route
    planner given ``path[0]`` -> ``path[-1]`` with both sets blocked keeps to the leg
    (README "Plans a robot can execute").  Empty (and left out of the JSON) otherwise.

    ``poses``: for a ``move`` on a map whose vertices all have ``x`` and ``y``, the pose of
    every vertex of ``path``, in order (``poses[i]`` is where ``path[i]`` is), so that a route
    request (Nav2 ``ComputeAndTrackRoute`` with ``use_poses``, an Open-RMF waypoint list) can be
    formed from the move alone.  Empty (and left out of the JSON) otherwise, and in runs
    replayed from recordings made before the field existed (``EngineConfig.action_poses``).
    """

    agent: str
    task: int
    decision: int
    kind: ActionKind
    at: str
    state: TaskStateName
    plan: int
    planner: str
    map: str
    knowledge_version: int
    next_hop: str | None = None
    path: tuple[str, ...] = ()
    purpose: Literal["explore", "goal"] | None = None
    path_cost: float = 0.0
    expected_cost: float | None = None
    p_success: float | None = None
    optimal: bool = False
    map_version: str | None = None
    reason: str | None = None
    edge_ids: tuple[str, ...] = ()
    closed_edge_ids: tuple[str, ...] = ()
    unknown_edge_ids: tuple[str, ...] = ()
    poses: tuple[VertexPose, ...] = ()


class TaskCancelled(_Answer, frozen=True, tag="cancelled"):
    """The answer to :class:`CancelTask`: the task's state afterwards."""

    agent: str
    task: int
    state: TaskStateName


class ErrorReply(_Answer, frozen=True, tag="error"):
    """A typed error (sent with ``reply_err``): ``code`` is stable, ``message`` is for people."""

    code: str
    message: str
    agent: str | None = None


def error_reply(exc: PlannerError, agent: str | None = None) -> ErrorReply:
    """The error reply for ``exc``: its code if :data:`~planner_svc.errors.ERRORS` declares it,
    else ``internal`` (an undeclared code is a bug; the message keeps the code), so that no
    reply carries a code the client library cannot raise as its class."""
    if exc.code in ERRORS:
        return ErrorReply(exc.code, exc.message, agent)
    return ErrorReply(InternalError.code, f"undeclared error code {exc.code!r}: {exc.message}", agent)


Answer = TaskAssigned | Action | TaskCancelled | ErrorReply


# --------------------------------------------------------------------------- publications


class PlanUpdate(_Answer, frozen=True, tag="plan_update"):
    """Published to an agent whose plan changed because of someone else's discovery.

    ``action`` is the new decision from ``action.at`` (the vertex of the agent's last request);
    ``supersedes`` is the decision it replaces; ``reason`` is ``route_changed``,
    ``cost_changed`` or ``no_plan``.  An agent that has already left ``action.at`` asks
    :class:`NextAction` at its current vertex.  An ``unreachable`` action ends the task
    (``action.state``) only when the goal cannot be reached from anywhere the agent may be;
    otherwise the task stays ``active`` and the agent's next request decides where it stands.
    """

    agent: str
    task: int
    supersedes: int
    reason: str
    action: Action


class Notice(_Answer, frozen=True, tag="notice"):
    """A problem with something that has no answer (a :class:`SwitchReport`), or a conflict."""

    code: str
    message: str
    agent: str | None = None


Update = PlanUpdate | Notice


class SwitchState(msgspec.Struct, frozen=True, omit_defaults=True):
    """A known switch status with its provenance (who, where, when, at which version);
    ``expires_ns``: when the fleet forgets it (event time; none: never)."""

    switch: str
    open: bool
    source: str
    version: int
    time_ns: int
    at: str | None = None
    expires_ns: int | None = None


class SwitchConflict(msgspec.Struct, frozen=True, omit_defaults=True):
    """A report that contradicted the fleet's knowledge, and what the conflict policy did.

    ``outcome``: ``kept`` (the known status stands), ``applied`` (the report replaced it),
    ``stale`` (the same source had reported a newer observation already) or ``contested``
    (policy ``witness``: two remote reports of equal weight disagree, and the status is
    forgotten); see :mod:`planner_svc.fleet.knowledge` for which policy does what.
    ``known_*`` describe the status it contradicted; ``version`` is the knowledge version
    after the report was handled.
    """

    switch: str
    reported: bool
    source: str
    time_ns: int
    outcome: Literal["kept", "applied", "stale", "contested"]
    known_source: str
    known_version: int
    version: int
    at: str | None = None


class KnowledgeUpdate(_Answer, frozen=True, tag="knowledge"):
    """Published on a map's knowledge key when the fleet's knowledge of it changes: switches
    learnt or changed (``changed``), statuses forgotten because their lifetime ended or (policy
    ``witness``) because they were contested (``expired``, switch ids)."""

    map: str
    version: int
    changed: tuple[SwitchState, ...]
    expired: tuple[str, ...] = ()


class KnowledgeSnapshot(_Answer, frozen=True, tag="knowledge_snapshot"):
    """Everything known about a map's switches (answer to a get on its knowledge key):
    ``conflicts`` counts every conflict so far, ``recent_conflicts`` are the latest ones
    (oldest first, at most :data:`planner_svc.fleet.knowledge.CONFLICT_LOG`); ``policy`` is
    the conflict policy; ``distrusted``: the sources that policy ``witness`` no longer trusts
    (sorted)."""

    map: str
    map_digest: str
    version: int
    switches: tuple[SwitchState, ...] = ()
    conflicts: int = 0
    policy: str = "first"
    recent_conflicts: tuple[SwitchConflict, ...] = ()
    distrusted: tuple[str, ...] = ()


class MapInfo(msgspec.Struct, frozen=True, omit_defaults=True):
    map: str
    digest: str
    vertices: int
    switches: int
    knowledge_version: int
    name: str | None = None
    version: str | None = None


class AgentStatus(msgspec.Struct, frozen=True, omit_defaults=True):
    agent: str
    task: int
    state: TaskStateName
    map: str
    at: str
    goal: str
    pending: int = 0
    plan: int | None = None
    decisions: int = 0
    replans: int = 0


class FleetStatus(msgspec.Struct, frozen=True, omit_defaults=True):
    """The engine's view: counters, maps (the first ``max_status_agents`` by id, of
    ``maps_total``), and one page of agents (sorted by id): ``agents``
    holds those from the ``agents_offset``-th on, ``agents_total`` is how many have a slot,
    ``by_state`` how many are in each task state.  The next page starts at ``agents_offset +
    len(agents)`` (a status request's ``offset`` and ``limit``, :func:`status_query`)."""

    events: int
    decisions: int
    jobs_started: int
    jobs_running: int
    conflicts: int
    maps: tuple[MapInfo, ...] = ()
    agents: tuple[AgentStatus, ...] = ()
    maps_total: int = 0
    agents_total: int = 0
    agents_offset: int = 0
    by_state: dict[str, int] = msgspec.field(default_factory=dict)


class ServiceStatus(_Answer, frozen=True, tag="status"):
    """Answer to a get on the status key: health plus the engine's :class:`FleetStatus`.

    Replicas (:mod:`planner_svc.bus.service`) also say their ``role``, the ``leader`` they
    follow (or are), the leader's ``term`` and the last event ``log_seq`` they applied.
    Scheduling (issue 15): planning jobs ``queued_jobs`` and ``running_jobs`` (cancelled ones
    included until they return), requests ``refused`` by a service bound (``limit_exceeded``)
    and liveliness tokens ``live_ignored`` over ``max_live_agents``."""

    service: str
    software: str
    protocol: str
    state: Literal["serving", "stopping"]
    fleet: FleetStatus
    live_agents: tuple[str, ...] = ()
    malformed: int = 0
    workers: int = 0
    role: Literal["single", "leader", "follower", "joining"] | None = None
    leader: str | None = None
    term: int = 0
    log_seq: int = 0
    queued_jobs: int = 0
    running_jobs: int = 0
    refused: int = 0
    live_ignored: int = 0


def status_query(parameters: str) -> tuple[int, int | None]:
    """The page a status request asks for: ``(offset, limit)`` from its selector parameters,
    ``offset=N;limit=M`` (both optional; ``&`` also separates).  Raises :class:`InvalidRequest`
    for anything else (the bound on ``limit`` is the engine's, ``max_status_agents``)."""
    offset, limit = 0, None
    for part in parameters.replace("&", ";").split(";"):
        if not part:
            continue
        name, _, value = part.partition("=")
        if name not in ("offset", "limit") or not (value.isascii() and value.isdigit()) or len(value) > 12:
            raise InvalidRequest(
                f"bad status parameter {part[:40]!r}: expected offset=N and limit=N (non-negative integers)"
            )
        if name == "offset":
            offset = int(value)
        else:
            limit = int(value)
    return offset, limit


class MapDocument(_Answer, frozen=True, tag="map"):
    """Answer to a get on a map's key: the map itself, so agents can plan their walks."""

    map: str
    digest: str
    spec: MapSpec


class AgentValue(msgspec.Struct, frozen=True, omit_defaults=True):
    """One agent's expected remaining cost (objective A) from its last reported vertex ``at``."""

    agent: str
    at: str
    goal: str
    expected_cost: float


class SwitchValue(msgspec.Struct, frozen=True, omit_defaults=True):
    """The value of learning one unknown switch's status now (objective A, the fleet's sum).

    ``value`` = fleet expected cost now - (``p_open`` * ``cost_if_open`` + (1 - ``p_open``) *
    ``cost_if_closed``): how much a free, immediate report of its status would save the fleet
    in expectation; ``agents`` is how many agents' expected costs it changes."""

    switch: str
    p_open: float
    value: float
    cost_if_open: float
    cost_if_closed: float
    agents: int = 0


class VoiReport(_Answer, frozen=True, tag="voi"):
    """Answer to a get on a map's value-of-information key: for the current knowledge
    (``knowledge_version``) and the agents with an active task on the map, the fleet's expected
    cost and each unknown switch's value of information, largest first (ties in map order)."""

    map: str
    knowledge_version: int
    planner: str
    fleet_expected_cost: float
    agents: tuple[AgentValue, ...] = ()
    switches: tuple[SwitchValue, ...] = ()
    objective: str = "A"


# --------------------------------------------------------------------------- engine records


class MapLoaded(_Record, frozen=True, tag="map_loaded"):
    """Engine event: load (or idempotently reload) ``spec`` as map ``map``."""

    time_ns: int
    map: Id
    spec: MapSpec


class Inbound(_Record, frozen=True, tag="inbound"):
    """Engine event: ``request`` arrived from ``agent``; ``rid`` correlates the reply (none for
    publications)."""

    time_ns: int
    agent: Id
    request: Request
    rid: int | None = None


class PlanFinished(_Record, frozen=True, tag="plan_finished"):
    """Engine event: planning job ``job`` has finished (its result is recomputed on replay:
    planning is a pure function of the job).  ``cancelled``: the runner stopped it before it
    finished (only a job the engine no longer wants, :meth:`Engine.wanted`): it has no result,
    and replay does not run it.  ``waited_ms`` > 0: the job *expired*: someone waited for it
    (its reason was ``assign``, ``next`` or ``answer``) and it had not started after
    ``waited_ms`` milliseconds, more than the service's ``max_wait_ms`` (``serve
    --max-queue-wait``).  It never runs (neither does replay); the engine answers the requests
    waiting for it ``limit_exceeded`` naming ``max_queue_wait`` and both values, and ends the task
    if the job was its first plan (the agent assigns again).  A recording made before this field
    existed has no expired job."""

    time_ns: int
    job: int
    cancelled: bool = False
    waited_ms: int = 0
    max_wait_ms: int = 0


SCHEDULING_LIMITS = ("max_queued_jobs", "max_jobs_per_agent")
"""The service's scheduling bounds (``serve --max-queued-jobs``, ``--max-jobs-per-agent``):
the bounds whose refusals are recorded as :class:`Refused` events."""


class Refused(_Record, frozen=True, tag="refused"):
    """Engine event: the service refused ``request`` of ``agent`` (request id ``rid``) before
    the engine saw it, because a scheduling bound was reached: ``limit`` (one of
    :data:`SCHEDULING_LIMITS`) is ``bound`` and the request would have made it ``value``;
    ``what`` says what the bound counts.  The engine changes nothing and answers the request
    ``limit_exceeded`` with the message of exactly that refusal, so a refusal is recorded,
    replicated and replayed like any answer (a recording made before this event existed has
    none: its refusals were not recorded)."""

    time_ns: int
    agent: Id
    request: Request
    limit: str
    value: int
    bound: int
    what: str = ""
    rid: int | None = None


Event = MapLoaded | Inbound | PlanFinished | Refused


class SendReply(_Record, frozen=True, tag="reply"):
    """Engine output: answer request ``rid`` (an :class:`ErrorReply` goes out with ``reply_err``)."""

    rid: int
    agent: str
    answer: Answer


class SendUpdate(_Record, frozen=True, tag="update"):
    """Engine output: publish ``update`` on the agent's updates key."""

    agent: str
    update: Update


class SendKnowledge(_Record, frozen=True, tag="knowledge_out"):
    """Engine output: publish ``update`` on the map's knowledge key."""

    update: KnowledgeUpdate


class StartPlan(_Record, frozen=True, tag="start_plan"):
    """Engine output: run job ``job`` (``Engine.job(job)`` gives the runnable job), then apply
    :class:`PlanFinished`.  ``kind`` ``plan``: plan from ``origin``; ``decide``: ask the
    current plan's policy for the decision at ``origin`` (for policies that search at every
    decision).  The knowledge is given as switch ids, in map order."""

    job: int
    agent: str
    task: int
    map: str
    origin: str
    goal: str
    planner: str
    budget: int
    knowledge_version: int
    reason: str
    known_open: tuple[str, ...] = ()
    known_closed: tuple[str, ...] = ()
    kind: Literal["plan", "decide"] = "plan"
    seed: int = 0


class PlanDone(_Record, frozen=True, tag="plan_done"):
    """Engine output: a planning outcome and what the engine did with it (``used`` false: the
    task moved on, or the knowledge changed meanwhile and a new job started)."""

    agent: str
    task: int
    summary: PlanSummary
    used: bool
    job: int | None = None
    cached: bool = False
    note: str | None = None


class Logged(_Record, frozen=True, tag="log"):
    """Engine output: something worth a log line that concerns no agent (a map event)."""

    code: str
    message: str


Output = SendReply | SendUpdate | SendKnowledge | StartPlan | PlanDone | Logged


# --------------------------------------------------------------------------- replication


class ReplicaEntry(_Record, frozen=True, tag="replica_entry"):
    """One event of the replicated event log: the ``seq``-th event the fleet's engines apply
    (numbered from 1 across leaders), applied first by ``leader`` in its ``term``."""

    seq: int
    term: int
    leader: Id
    event: Event


class ReplicaInfo(_Answer, frozen=True, tag="replica_info"):
    """A replica's view (answer on its state key): its role, the leader and term it follows,
    the last log entry it holds (``seq``), and the largest request id in its log."""

    replica: str
    role: Literal["single", "leader", "follower", "joining"]
    term: int
    seq: int
    leader: str | None = None
    max_rid: int = 0


class ReplicaLog(_Answer, frozen=True, tag="replica_log"):
    """Entries of a replica's event log (answer on its log key), in order; ``last`` is the last
    seq the replica holds (more may follow: ask again from ``entries[-1].seq + 1``)."""

    replica: str
    last: int
    entries: tuple[ReplicaEntry, ...] = ()


# --------------------------------------------------------------------------- codecs

ENCODER = msgspec.json.Encoder()
_T = TypeVar("_T")


def _decoder(tp: Any) -> msgspec.json.Decoder[Any]:
    return msgspec.json.Decoder(tp)


TASK_DECODER = _decoder(TaskRequest)
NEXT_DECODER = _decoder(NextAction)
REPORT_DECODER = _decoder(SwitchReport)
ANSWER_DECODER = _decoder(Answer)
UPDATE_DECODER = _decoder(Update)
EVENT_DECODER = _decoder(Event)
OUTPUT_DECODER = _decoder(Output)
KNOWLEDGE_DECODER = _decoder(KnowledgeUpdate | KnowledgeSnapshot)
STATUS_DECODER = _decoder(ServiceStatus)
MAP_DOCUMENT_DECODER = _decoder(MapDocument)
VOI_DECODER = _decoder(VoiReport | ErrorReply)
REPLICA_DECODER = _decoder(ReplicaEntry)
REPLICA_ANSWER_DECODER = _decoder(ReplicaInfo | ReplicaLog | ErrorReply)


def encode(msg: msgspec.Struct) -> bytes:
    """The JSON bytes of ``msg`` (deterministic: fields in declaration order, defaults omitted)."""
    return ENCODER.encode(msg)


_CARRIES_MAPS = frozenset(map(id, (EVENT_DECODER, MAP_DOCUMENT_DECODER, REPLICA_DECODER)))
"""Decoders of payloads that can hold a whole map: bounded by ``max_map_bytes``."""
_REQUESTS = frozenset(map(id, (TASK_DECODER, NEXT_DECODER, REPORT_DECODER)))
"""Decoders of an agent's requests: bounded by ``max_payload_bytes``.  The others (answers to
a client, a replica's log page that can hold several maps) have no byte bound beyond the
transport's; their depth is checked all the same."""


def decode(
    decoder: msgspec.json.Decoder[_T], data: bytes | None, what: str, limits: MapLimits = DEFAULT_LIMITS
) -> _T:
    """Decode ``data`` with ``decoder``: the one decoding path for payloads from the bus.

    The payload's size and nesting depth are checked against ``limits`` first, before msgspec
    builds anything (:func:`~planner_svc.model.limits.check_json`): an agent's requests against
    ``max_payload_bytes``, a replica entry or a map document against ``max_map_bytes``, every
    payload against ``max_json_depth``.  Raises :class:`~planner_svc.errors.LimitExceeded` over a bound
    and :class:`MalformedMessage` naming ``what`` for anything that does not decode.
    """
    if not data:
        raise MalformedMessage(f"{what}: empty payload (expected a JSON object)")
    key = id(decoder)
    bound = "max_payload_bytes" if key in _REQUESTS else "max_map_bytes" if key in _CARRIES_MAPS else None
    check_json(data, limits, what, bound)
    try:
        return decoder.decode(data)
    except msgspec.DecodeError as exc:  # ValidationError is a DecodeError
        raise MalformedMessage(f"{what}: {exc}") from None
    except RecursionError:  # not expected below max_json_depth; never a traceback
        raise MalformedMessage(f"{what}: nested too deeply to decode") from None
