"""What the sampling planners share: key-graph arrays, knowledge arrays, worlds, seeds, decisions.

:class:`KeyArrays` packs a :class:`~planner_svc.planning.keygraph.KeyGraph` into the arrays the
numba kernels of :mod:`~planner_svc.planning.kernels_rollout` take, samples *worlds* (a status for
every switch) consistent with what is known, and turns the kernels' answers back into
:class:`~planner_svc.planning.base.Decision` objects with map paths.

Certain segments are kept only when *direct* (no other key vertex lies on a shortest certain
path between their ends), so a walk through the arrays visits, and can observe at, every key
vertex its map path passes.  Maps with more than :data:`DIRECT_LIMIT` key vertices keep every
segment (the walks then observe only at the ends of segments, which the policy contract allows).

Objectives (``objective="safe"``, the default, or ``"A"``, the paper's): on a map where an agent
can strand itself (not :func:`~planner_svc.planning.exact.trap_free`), the safe objective counts
an estimate that ends in a dead end as a **failure**, not as cost 0, and the sampling planners
compare actions by estimated P(success) first and cost second (:func:`lex_best` for HOP and ORO;
UCTO adds :func:`failure_penalty` per failure).  On trap-free maps P(success) is the same for
every policy that stops only on a proof, so both objectives run the objective-A code unchanged:
same worlds, same decisions, same numbers.  On maps that are not trap-free every planner
announces as P(success) its own estimate of how often *its* policy reaches the goal (from its
rollouts; for HOP the hindsight estimate), not the probability that the goal is reachable.

Randomness: every draw comes from a ``numpy`` PCG64 generator seeded by :func:`mix_seed`, a
blake2b hash of integers and strings, so the same seed and configuration give the same worlds on
every run and for any ``PYTHONHASHSEED``.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import numpy.typing as npt

from planner_svc.errors import InvalidRequest, LimitExceeded
from planner_svc.model.knowledge import Config
from planner_svc.model.ugraph import UGraph
from planner_svc.planning import kernels_rollout as K
from planner_svc.planning.base import (
    BudgetExceeded,
    CancelFlag,
    Decision,
    Plan,
    PlanOutcome,
    Policy,
    Task,
    check_stop,
    decide_with,
)
from planner_svc.planning.exact import trap_free
from planner_svc.planning.keygraph import INF, KeyGraph

DIRECT_LIMIT = 500
CONDITIONS = ("none", "solvable")
OBJECTIVES = ("safe", "A")
P_TOL = 1e-9  # estimated P(success) within this are equal (lex_best)
MEMO_LIMIT = 1 << 16  # decisions a search policy remembers
PLAN_DECISIONS = 64
"""A sampling planner's plan job does at most this many decisions' worth of work: at most
``PLAN_DECISIONS * budget`` work units (:func:`plan_by_decisions` asks at most 64 first
decisions; :func:`plan_by_episodes` stops with :class:`BudgetExceeded` there)."""
WORLD_CHUNK = 1 << 16  # sampled worlds drawn per round, at most (bounds the float scratch memory)
SCRATCH_BYTES = 1 << 25  # the sampler's scratch per round, at most (32 MiB; 9 bytes per switch)


def world_chunk(k: int) -> int:
    """Worlds drawn per round on a map of ``k`` switches: :data:`WORLD_CHUNK`, fewer where that
    many rows of floats and flags (9 bytes per switch) would exceed :data:`SCRATCH_BYTES`,
    never fewer than one.  Any chunking draws the same stream (rows are consecutive)."""
    return max(1, min(WORLD_CHUNK, SCRATCH_BYTES // (9 * max(k, 1))))


I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]
I8 = npt.NDArray[np.int8]


def mix_seed(*parts: int | str) -> int:
    """A 63-bit seed from integers and strings (stable across runs, platforms and hash seeds)."""
    h = hashlib.blake2b(digest_size=8, person=b"planner-svc")
    for p in parts:
        h.update(f"{type(p).__name__}:{p};".encode())
    return int.from_bytes(h.digest(), "little") >> 1


def rng_for(*parts: int | str) -> np.random.Generator:
    return np.random.Generator(np.random.PCG64(mix_seed(*parts)))


def check_condition(condition: str) -> str:
    if condition not in CONDITIONS:
        raise InvalidRequest(f"condition must be one of {list(CONDITIONS)}, got {condition!r}")
    return condition


def check_objective(objective: object) -> str:
    if objective not in OBJECTIVES:
        raise InvalidRequest(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")
    assert isinstance(objective, str)
    return objective


def failure_penalty(graph: UGraph) -> float:
    """The cost UCTO charges for one failure under the safe objective: ``(k + 2) * W + 1`` for
    ``k`` switches and total connection weight ``W``.

    Every walk of a planner's episode (its first action, each optimistic-rollout round, the
    final pessimistic path) follows a shortest path of some graph over the map, hence a simple
    map path costing at most ``W``; each round but the last observes a new switch, so an episode
    costs at most ``(k + 2) * W``.  One failure therefore outweighs any episode's cost."""
    spec = graph.spec
    total = math.fsum(e.weight for e in spec.edges) + math.fsum(
        c.weight for s in spec.switches for c in s.connections()
    )
    return (graph.n_switches + 2) * total + 1.0


def lex_best(q: F64, succ: F64) -> int:
    """The safe choice among actions with estimated costs ``q`` and P(success) ``succ``: the highest
    ``succ`` (values within :data:`P_TOL` count as equal), then :func:`argmin_first` of ``q``
    among those, i.e. the first index on ties."""
    top = float(succ.max())
    keep = np.flatnonzero(succ >= top - P_TOL)
    return int(keep[argmin_first(q[keep])])


def check_bias(value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value <= 10.0:
        raise InvalidRequest(f"rollout_bias must be a number in [0, 10], got {value!r}")
    return float(value)


def work_cap(option: int, budget: int | None) -> int:
    """The work per decision of an option that sets it (``samples``, ``rollouts``, ...): the
    option, clamped by the job's ``budget`` (no option can make a decision exceed it)."""
    return option if budget is None else min(option, budget)


def check_positive_int(name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InvalidRequest(f"{name} must be a positive integer, got {value!r}")
    return value


@dataclass(frozen=True, slots=True)
class Worlds:
    """Worlds (rows: status of every switch, 0/1) with weights summing to 1, and P(goal reachable)
    (estimated when sampled, exact when enumerated)."""

    rows: npt.NDArray[np.int8]
    weights: F64
    p_reach: float
    conditioned: bool


class KeyArrays:
    """The key graph of one task as arrays, plus conversions between Python and kernel data."""

    def __init__(self, task: Task, max_world_bytes: int = 0) -> None:
        """``max_world_bytes``: the bound on the worlds one sampling round or enumeration
        holds (:meth:`check_worlds`; the service's ``max_search_bytes``; 0: none)."""
        graph = task.graph
        kg = KeyGraph(graph, task.start, task.goal)
        self.task = task
        self.max_world_bytes = max_world_bytes
        self.graph = graph
        self.kg = kg
        self.n = kg.n
        self.k = graph.n_switches
        self.goal = kg.goal
        self.start = kg.start
        self.p: F64 = np.array([s.p_open for s in graph.switches], dtype=np.float64)
        self.directed = any(s.directed for s in graph.switches) or any(e.directed for e in graph.spec.edges)
        self.trap_free = not self.directed or trap_free(graph)
        certain = np.array(kg.certain, dtype=np.float64).reshape(self.n, self.n)
        direct = _direct_segments(certain) if self.n <= DIRECT_LIMIT else np.isfinite(certain)
        fwd: list[list[tuple[int, float, int]]] = [[] for _ in range(self.n)]
        for i in range(self.n):
            for j in range(self.n):
                if i != j and direct[i, j]:
                    fwd[i].append((j, float(certain[i, j]), -1))
            fwd[i].extend(kg.switch_adj[i])
        rev: list[list[tuple[int, float, int]]] = [[] for _ in range(self.n)]
        for i in range(self.n):
            for j, w, s in fwd[i]:
                rev[j].append((i, w, s))
        self.fptr, self.fto, self.fw, self.fsw = _csr(fwd)
        self.rptr, self.rfrom, self.rw, self.rsw = _csr(rev)
        inc = [[(s, 0.0, s) for s in range(self.k) if kg.incident[i] >> s & 1] for i in range(self.n)]
        self.iptr, self.isw, _, _ = _csr(inc)
        self._segments: dict[tuple[int, int], list[int]] = {}

    def bias_multipliers(self, bias: float) -> tuple[F64, F64]:
        """Per-arc weight multipliers ``p_open ** -bias`` for unknown switches in rollouts
        (forward and reverse arcs); empty arrays for ``bias == 0`` (the optimistic policy)."""
        if bias == 0.0:
            return np.empty(0), np.empty(0)
        pf = np.maximum(self.p, 1e-6)
        fmul = np.where(self.fsw >= 0, pf[np.maximum(self.fsw, 0)] ** -bias, 1.0) if self.k else np.ones(0)
        rmul = np.where(self.rsw >= 0, pf[np.maximum(self.rsw, 0)] ** -bias, 1.0) if self.k else np.ones(0)
        if len(fmul) == 0:  # no arcs at all: keep the arrays non-empty so the bias stays on
            fmul, rmul = np.ones(1), np.ones(1)
        return fmul.astype(np.float64), rmul.astype(np.float64)

    # ---- knowledge and worlds -----------------------------------------------------------------

    def check_worlds(self, rows: int, what: str) -> None:
        """Refuse to hold ``rows`` worlds (one byte per switch each) over ``max_world_bytes``:
        :class:`~planner_svc.errors.LimitExceeded` naming ``max_search_bytes``, before the
        array is allocated (a request's samples times a large map's switches is its memory)."""
        need = rows * self.k  # (a map without switches holds no world bytes)
        if 0 < self.max_world_bytes < need:
            raise LimitExceeded(
                "max_search_bytes",
                need,
                self.max_world_bytes,
                f"{what}: {rows} worlds x {self.k} switch{'es' if self.k != 1 else ''}, one byte each",
            )

    def status(self, known: int, on: int) -> I8:
        """The kernels' status array (-1 unknown, 0 off, 1 on) of knowledge ``(known, on)``."""
        st = np.full(self.k, K.UNKNOWN, dtype=np.int8)
        if self.k:
            kb = _bits(known, self.k)
            st[kb] = _bits(on, self.k)[kb].astype(np.int8)
        return st

    def key(self, config: Config) -> int:
        pos = self.kg.key_of.get(config.pos)
        if pos is None:
            raise InvalidRequest(
                f"{self.graph.vertex_ids[config.pos]!r} is not a decision point of this plan"
                " (decisions are made at the start, the goal and switch ends)"
            )
        return pos

    def sample_worlds(
        self,
        rng: np.random.Generator,
        status: I8,
        m: int,
        pos: int,
        condition: str,
        stop: CancelFlag | None = None,
    ) -> Worlds:
        """``m`` worlds consistent with ``status``; with ``condition == "solvable"``, only worlds in
        which the goal is reachable from key ``pos`` (rejection sampling, at most ``50 m`` draws;
        if none is found the unconditioned sample is used and ``conditioned`` is False)."""
        known = status >= 0
        drawn = 0
        hits = 0
        kept: list[npt.NDArray[np.int8]] = []
        first: npt.NDArray[np.int8] | None = None
        want = m
        while True:
            self.check_worlds(want, "sampled worlds")
            rows = np.empty((want, self.k), dtype=np.int8)
            step = world_chunk(self.k)
            for lo in range(0, want, step):  # the same stream as one draw, in less memory
                check_stop(stop, "sampling worlds")
                hi = min(want, lo + step)
                rows[lo:hi] = rng.random((hi - lo, self.k)) < self.p
            rows[:, known] = status[known]
            reach = np.empty(want, dtype=np.bool_)
            K.reachable_in_worlds(self.n, self.goal, pos, self.fptr, self.fto, self.fsw, rows, reach)
            drawn += want
            hits += int(reach.sum())
            if first is None:
                first = rows
            if condition != "solvable":
                return Worlds(rows, np.full(want, 1.0 / want), hits / drawn, False)
            kept.append(rows[reach])
            got = sum(len(x) for x in kept)
            if got >= m or drawn >= 50 * m:
                break
            rate = max(hits / drawn, 1.0 / (50 * m))
            want = min(50 * m - drawn, max(16, math.ceil((m - got) / rate * 1.1)))
        got = sum(len(x) for x in kept)
        if got == 0:
            return Worlds(first, np.full(len(first), 1.0 / len(first)), 0.0, False)
        rows = np.concatenate(kept)[:m]
        return Worlds(rows, np.full(len(rows), 1.0 / len(rows)), hits / drawn, True)

    def enumerate_worlds(self, status: I8, pos: int, condition: str, limit: int) -> Worlds | None:
        """Every world consistent with ``status`` with its probability, when at most ``limit``
        unknown switches are uncertain (``0 < p_open < 1``); else ``None``.  With
        ``condition == "solvable"`` the worlds where key ``pos`` cannot reach the goal are dropped
        and the weights renormalised (if none is left, all are kept: ``conditioned`` False)."""
        unknown = np.flatnonzero(status < 0)
        free = [int(s) for s in unknown if 0.0 < self.p[s] < 1.0]
        if len(free) > limit:
            return None
        base = status.copy()
        for u in unknown:
            base[u] = 1 if self.p[u] >= 1.0 else 0
        count = 1 << len(free)
        self.check_worlds(count, "enumerated worlds")
        rows = np.repeat(base[None, :], count, axis=0)
        weights = np.ones(count)
        for j, s in enumerate(free):
            bit = (np.arange(count) >> j) & 1
            rows[:, s] = bit
            weights *= np.where(bit == 1, self.p[s], 1.0 - self.p[s])
        reach = np.empty(count, dtype=np.bool_)
        K.reachable_in_worlds(self.n, self.goal, pos, self.fptr, self.fto, self.fsw, rows, reach)
        p_reach = float(weights[reach].sum())
        if condition == "solvable" and p_reach > 0.0:
            return Worlds(rows[reach], weights[reach] / p_reach, p_reach, True)
        return Worlds(rows, weights, p_reach, False)

    def worlds_for(
        self,
        rng: np.random.Generator,
        status: I8,
        m: int,
        pos: int,
        condition: str,
        enumerate_up_to: int,
        cap: int | None = None,
        stop: CancelFlag | None = None,
    ) -> Worlds:
        """Enumerated worlds when few switches are uncertain (see :meth:`enumerate_worlds`), else
        ``m`` sampled ones.  ``cap``: the decision's work budget; enumeration then stops at
        ``2 ** k <= cap`` worlds (an enumeration is work too)."""
        if cap is not None:
            enumerate_up_to = min(enumerate_up_to, max(0, cap.bit_length() - 1))
        if enumerate_up_to > 0:
            w = self.enumerate_worlds(status, pos, condition, enumerate_up_to)
            if w is not None:
                return w
        return self.sample_worlds(rng, status, m, pos, condition, stop)

    # ---- paths --------------------------------------------------------------------------------

    def segment(self, i: int, j: int) -> list[int]:
        """Map vertices of the certain segment from key ``i`` to key ``j``, excluding ``i``."""
        hit = self._segments.get((i, j))
        if hit is None:
            pred: list[tuple[int, int]] = [(-1, -1)] * self.n
            pred[j] = (i, -1)
            hit = self.kg.expand(pred, i, j)[0][1:]
            self._segments[(i, j)] = hit
        return hit

    def arcs_to_path(self, pos: int, arcs: I64, m: int) -> tuple[tuple[int, ...], float]:
        """The map path and cost of ``m`` kernel arcs walked from key ``pos``."""
        path = [self.kg.keys[pos]]
        cost = 0.0
        v = pos
        for a in arcs[:m]:
            j = int(self.fto[a])
            if self.fsw[a] < 0:
                path.extend(self.segment(v, j))
            else:
                path.append(self.kg.keys[j])
            cost += float(self.fw[a])
            v = j
        return tuple(path), cost

    def pessimistic_path(
        self, pos: int, target: int, on: int, known: int | None = None
    ) -> tuple[tuple[int, ...], float]:
        """A shortest known-traversable map path from key ``pos`` to key ``target`` and its cost;
        with ``known``, one that passes through no key with switches outside ``known``."""
        dist, pred = self.kg.shortest(pos, on, self.kg.to_local(known) if known is not None else None)
        if dist[target] == INF:
            raise AssertionError("target is not reachable in the pessimistic graph")
        path, _ = self.kg.expand(pred, pos, target)
        return tuple(path), dist[target]

    def decision_for(
        self, pos: int, config: Config, target: int, commit: bool, expected: float, p_success: float
    ) -> Decision:
        """The decision to walk a pessimistic shortest path to key ``target`` (the goal if
        ``commit``) that passes no vertex with unknown switches (a decision ends where something
        new can be seen).  If every such path to ``target`` does, the walk stops at the first of
        them (an ``explore`` decision), and the policy decides again there, knowing more."""
        local = self.kg.to_local(config.known)
        dist, pred = self.kg.shortest(pos, config.on, local)
        if dist[target] < INF:
            path, _ = self.kg.expand(pred, pos, target)
            return Decision("goal" if commit else "explore", tuple(path), dist[target], expected, p_success)
        dist, pred = self.kg.shortest(pos, config.on)
        if dist[target] == INF:
            raise AssertionError("target is not reachable in the pessimistic graph")
        full, _ = self.kg.expand(pred, pos, target)
        g = self.graph
        cut = next(i for i in range(1, len(full)) if g.incident[full[i]] & ~config.known)
        end = self.kg.key_of[full[cut]]  # a switch end: a key, and a prefix of a shortest path
        return Decision("explore", tuple(full[: cut + 1]), dist[end], expected, p_success)

    def terminal_decision(self, pos: int, config: Config, value: float) -> Decision | None:
        """The decision at a terminal (arrived / unreachable / good terminal), else ``None``."""
        status = self.status(config.known, config.on)
        ho = np.empty(self.n)
        K.dist_to_goal(self.n, self.goal, self.rptr, self.rfrom, self.rw, self.rsw, status, True, ho)
        here = self.kg.keys[pos]
        if ho[pos] == INF:
            return Decision("unreachable", (here,), 0.0, 0.0, 0.0)
        if pos == self.goal:
            return Decision("arrived", (here,), 0.0, 0.0, 1.0)
        return None


def _bits(mask: int, k: int) -> npt.NDArray[np.bool_]:
    raw = np.frombuffer(mask.to_bytes((k + 7) // 8, "little"), dtype=np.uint8)
    return np.unpackbits(raw, bitorder="little")[:k].astype(np.bool_)


def _csr(rows: list[list[tuple[int, float, int]]]) -> tuple[I64, I64, F64, I64]:
    ptr = np.zeros(len(rows) + 1, dtype=np.int64)
    for i, r in enumerate(rows):
        ptr[i + 1] = ptr[i] + len(r)
    flat = [x for r in rows for x in r]
    to = np.array([x[0] for x in flat], dtype=np.int64)
    w = np.array([x[1] for x in flat], dtype=np.float64)
    s = np.array([x[2] for x in flat], dtype=np.int64)
    return ptr, to, w, s


def _direct_segments(certain: F64) -> npt.NDArray[np.bool_]:
    """``direct[i, j]``: a finite certain distance with no third key vertex on a shortest path."""
    n = certain.shape[0]
    direct = np.isfinite(certain)
    np.fill_diagonal(direct, False)
    with np.errstate(invalid="ignore"):
        for i in range(n):
            via = certain[i][:, None] + certain  # via[m, j] = c(i, m) + c(m, j)
            via[i, :] = INF
            np.fill_diagonal(via, INF)
            best = via.min(axis=0)
            direct[i] &= ~(best <= certain[i] * (1.0 + 1e-12))
    return direct


class ActionPolicy:
    """Shared shape of the search policies (HOP, ORO, UCTO): terminals, then a choice among actions.

    In a controlled configuration: ``unreachable`` if the optimistic graph misses the goal,
    ``arrived`` at the goal, ``goal`` (pessimistic path) at a good terminal; otherwise the actions
    of :func:`~planner_svc.planning.kernels_rollout.actions_at` (commit first, then explore in key
    order) go to :meth:`choose`, whose answer becomes the decision.  Subclasses implement
    :meth:`choose`; everything they draw is seeded by ``(name, seed, configuration)``.

    ``safe``: the safe objective is in force (``objective == "safe"`` on a map that is not
    trap-free): :meth:`choose` ranks by estimated P(success) first.  ``own_p``: the map is not
    trap-free, so decisions announce the policy's own P(success) estimate (:meth:`own_p_success`)
    rather than P(goal reachable), which a correct policy attains only on trap-free maps.
    """

    name = "search"

    def __init__(self, arrays: KeyArrays, seed: int, condition: str, objective: str = "safe") -> None:
        self.arrays = arrays
        self.seed = seed
        self.condition = condition
        self.objective = objective
        self.safe = objective == "safe" and not arrays.trap_free
        self.own_p = not arrays.trap_free
        self.prune = condition == "solvable" and not arrays.directed
        self.memo: dict[Config, Decision] = {}
        self.work_done = 0  # sampled worlds simulated so far, over every decision
        self.cap: int | None = None  # the job's budget: no decision's work exceeds it

    cancellable = True

    def decide(self, config: Config, *, stop: CancelFlag | None = None) -> Decision:
        """The decision at ``config`` (memoised: decisions are a function of the configuration;
        at most :data:`MEMO_LIMIT` are kept).  ``stop``: polled by the search's kernels; once
        set, raises ``Cancelled`` (and nothing is memoised)."""
        hit = self.memo.get(config)
        if hit is None:
            hit = self._decide(config, stop)
            if len(self.memo) < MEMO_LIMIT:
                self.memo[config] = hit
        return hit

    @staticmethod
    def own_p_success(worlds: Worlds, succ: float) -> float:
        """P(success) from ``succ``, the weight of the worlds in which the policy's estimate reached
        the goal: scaled by P(goal reachable) when the worlds are conditioned on it."""
        return succ * worlds.p_reach if worlds.conditioned else succ

    def _decide(self, config: Config, stop: CancelFlag | None = None) -> Decision:
        from planner_svc.planning.base import require_observed

        check_stop(stop, self.name)
        a = self.arrays
        require_observed(a.graph, config)
        pos = a.key(config)
        st = a.status(config.known, config.on)
        targets = np.empty(a.n + 1, dtype=np.int64)
        costs = np.empty(a.n + 1)
        ho = np.empty(a.n)
        dp = np.empty(a.n)
        m, terminal = K.actions_at(
            a.n, a.goal, pos, a.fptr, a.fto, a.fw, a.fsw, a.rptr, a.rfrom, a.rw, a.rsw,
            a.iptr, a.isw, st, self.prune, targets, costs, ho, dp,
        )  # fmt: skip
        here = a.kg.keys[pos]
        if m < 0:
            if ho[pos] == INF:
                return Decision("unreachable", (here,), 0.0, 0.0, 0.0)
            if pos == a.goal:
                return Decision("arrived", (here,), 0.0, 0.0, 1.0)
            return a.decision_for(pos, config, a.goal, True, terminal, 1.0)
        rng = rng_for(self.name, self.seed, config.pos, config.known, config.on)
        best, expected, p_success = self.choose(rng, pos, st, targets[:m], costs[:m], stop)
        target = int(targets[best])  # only commit targets the goal (exploring it is pruned)
        return a.decision_for(pos, config, target, target == a.goal, expected, p_success)

    def choose(
        self,
        rng: np.random.Generator,
        pos: int,
        status: I8,
        targets: I64,
        costs: F64,
        stop: CancelFlag | None = None,
    ) -> tuple[int, float, float]:
        """``(action index, estimated remaining cost, estimated P(success))``; adds the worlds
        it simulates to :attr:`work_done`; raises ``Cancelled`` once ``stop`` is set."""
        raise NotImplementedError


def argmin_first(values: F64) -> int:
    """The first index whose value is within the tie tolerance of the minimum."""
    best = 0
    for i in range(1, len(values)):
        b = float(values[best])
        if float(values[i]) < b - K.REL_TOL * max(1.0, abs(b)):
            best = i
    return best


def plan_by_decisions(
    name: str,
    task: Task,
    policy: Policy,
    work_per_decision: int,
    condition: str,
    objective: str,
    stop: CancelFlag | None = None,
) -> Plan:
    """A plan whose value estimate averages the policy's first decisions' estimates over the
    start's outcomes (estimator ``NAME first-decision estimate``: what the planner chose by, not
    its policy's value; cheap, no standard error).

    Up to 64 outcomes are enumerated exactly; beyond, 64 sampled worlds stand for them.  The plan
    names ``objective`` (``safe`` or ``A``), or ``B`` with ``condition="solvable"``."""
    from planner_svc.planning.base import start_outcomes

    outcomes = start_outcomes(task.graph, task.start, task.knowledge)
    weighted: list[tuple[float, Config]] = []
    if len(outcomes) <= 64:
        weighted = [(q, Config(task.start, k.known, k.on)) for q, k in outcomes]
    else:
        rng = rng_for("start-outcomes", name, task.start, task.knowledge.known, task.knowledge.on)
        arrays = getattr(policy, "arrays", None)  # (its bound on worlds, if it has one)
        a = KeyArrays(task, arrays.max_world_bytes if isinstance(arrays, KeyArrays) else 0)
        st = a.status(task.knowledge.known, task.knowledge.on)
        rows = a.sample_worlds(rng, st, 64, a.start, "none").rows
        mask = task.graph.incident[task.start]
        for r in rows:
            on = task.knowledge.on | (_mask_of(r) & mask & ~task.knowledge.known)
            weighted.append((1.0 / len(rows), Config(task.start, task.knowledge.known | mask, on)))
    ev = 0.0
    ps = 0.0
    ev_solvable = 0.0
    for q, cfg in weighted:
        d = decide_with(policy, cfg, stop)
        ev += q * d.expected_cost
        ps += q * d.p_success
        ev_solvable += q * d.p_success * d.expected_cost
    if condition == "solvable":  # decisions report estimates conditioned on solvability (B)
        objective = "B"
        ev = ev_solvable / ps if ps > 0 else ev
    return Plan(
        task, policy, ev, ps, name, False, work_per_decision * len(weighted), objective,
        estimator=f"{name} first-decision estimate",
    )  # fmt: skip


def plan_by_episodes(
    name: str,
    task: Task,
    policy: MemoPolicy,
    work_per_decision: int,
    condition: str,
    objective: str,
    episodes: int,
    budget: int | None = None,
    stop: CancelFlag | None = None,
) -> PlanOutcome:
    """A plan whose announced value is an estimate of ``policy``'s own value: the policy is
    simulated from the initial configuration (observing at the start and at every decision's
    end, as an agent would) in every world when at most ``log2(episodes)`` unknown switches are
    uncertain (the estimator ``own-policy exact over N worlds``: exact, standard errors 0), else
    in ``episodes`` worlds sampled with a seed of ``(name, seed, task)`` (``own-policy N
    episodes``, with standard errors).  With ``condition="solvable"`` the worlds are those where
    the goal is reachable, the cost is objective B's (the plan names ``B``) and P(success) is
    the rate in those worlds times P(goal reachable).  Decisions are memoised by the policy, so
    an evaluation that follows reuses them.  ``states_expanded`` is ``work_per_decision`` times
    the number of distinct decisions made.

    ``budget`` (the job's): ``episodes`` is clamped to it, and once the decisions have simulated
    more than :data:`PLAN_DECISIONS` ``* budget`` worlds the evaluation stops with
    :class:`BudgetExceeded`.  ``stop``: polled at every decision (and by the kernels)."""
    if budget is not None:
        episodes = min(episodes, budget)
    a: KeyArrays = policy.arrays
    graph = task.graph
    k0, o0 = task.knowledge.known, task.knowledge.on
    st = a.status(k0, o0)
    limit = max(0, int(math.log2(episodes))) if episodes >= 1 else 0
    worlds = a.enumerate_worlds(st, a.start, condition, limit) if limit > 0 else None
    exact = worlds is not None
    if worlds is None:
        rng = rng_for("announce", name, policy.seed, task.start, k0, o0)
        worlds = a.sample_worlds(rng, st, episodes, a.start, condition)
    before = len(policy.memo)
    costs = np.empty(len(worlds.rows))
    reached = np.empty(len(worlds.rows))
    start_work = policy.work_done
    work_limit = None if budget is None else start_work + PLAN_DECISIONS * budget
    try:
        for i, row in enumerate(worlds.rows):
            costs[i], reached[i] = _episode(graph, task, policy, _mask_of(row), stop, work_limit)
    except _OutOfWork:
        spent = policy.work_done - start_work
        note = f"the evaluation of {episodes} episodes needs more than {PLAN_DECISIONS} x budget worlds"
        return BudgetExceeded(task, name, budget or 0, spent, notes=[note])
    w = worlds.weights
    mean = float(np.dot(w, costs))
    rate = float(np.dot(w, reached))
    n = len(costs)
    if exact or n < 2:
        se = p_se = 0.0
        label = f"own-policy exact over {n} worlds" if exact else f"own-policy {n} episodes"
    else:
        se = float(costs.std(ddof=1)) / math.sqrt(n)
        p_se = agresti_coull_se(rate, n)
        label = f"own-policy {n} episodes"
    if worlds.conditioned:
        objective = "B"
        rate, p_se = rate * worlds.p_reach, p_se * worlds.p_reach
    elif condition == "solvable":
        objective = "B"
    work = work_per_decision * max(1, len(policy.memo) - before)
    return Plan(
        task, policy, mean, rate, name, False, work, objective,
        estimator=label, std_error=se, p_std_error=p_se,
    )  # fmt: skip


class MemoPolicy(Protocol):
    """A sampling planner's policy: its arrays, its seed and its memo of decisions."""

    arrays: KeyArrays
    seed: int
    memo: dict[Config, Decision]
    work_done: int

    def decide(self, config: Config) -> Decision: ...


def agresti_coull_se(rate: float, n: int) -> float:
    """A standard error for a success rate from ``n`` episodes that is not 0 when every episode
    agreed (Agresti & Coull's adjusted estimate, two extra successes and failures)."""
    adj = (rate * n + 2.0) / (n + 4.0)
    return math.sqrt(adj * (1.0 - adj) / (n + 4.0))


class _OutOfWork(Exception):
    """An evaluation's decisions reached the plan job's work limit."""


def _episode(
    graph: UGraph,
    task: Task,
    policy: MemoPolicy,
    world_on: int,
    stop: CancelFlag | None = None,
    work_limit: int | None = None,
) -> tuple[float, bool]:
    """``(cost, reached the goal)`` of ``policy`` from ``task``'s start in the world ``world_on``;
    raises :class:`_OutOfWork` once ``policy.work_done`` exceeds ``work_limit``."""
    known = task.knowledge.known | graph.incident[task.start]
    on = task.knowledge.on | (world_on & graph.incident[task.start] & ~task.knowledge.known)
    pos = task.start
    cost = 0.0
    for _ in range(graph.n_vertices * (graph.n_switches + 1) + 1):
        if work_limit is not None and policy.work_done > work_limit:
            raise _OutOfWork
        d = decide_with(policy, Config(pos, known, on), stop)
        cost += d.cost
        pos = d.path[-1]
        if d.kind != "explore":
            return cost, d.kind in ("goal", "arrived")
        new = graph.incident[pos] & ~known
        known |= new
        on |= world_on & new
    raise AssertionError("the policy loops: every explore decision must observe something new")


def _mask_of(row: npt.NDArray[np.int8]) -> int:
    packed = np.packbits(row.astype(np.uint8), bitorder="little")
    return int.from_bytes(packed.tobytes(), "little")
