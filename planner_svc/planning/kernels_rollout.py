"""Numba kernels for the sampling planners: Dijkstra on the key graph, optimistic walks, UCT.

Every function here is plain Python over NumPy arrays; numba compiles it (``NUMBA_DISABLE_JIT=1``
runs the same code uncompiled, slowly).  The kernels never draw random numbers: callers pass
sampled worlds in, so results depend only on the arguments.

Array conventions (built by :class:`planner_svc.planning.rollout.KeyArrays`):

- ``n`` key vertices; arcs in CSR form: key ``i`` has forward arcs ``fptr[i]:fptr[i+1]`` to
  ``fto[k]`` with weight ``fw[k]`` through switch ``fsw[k]`` (``-1``: a certain segment), and
  reverse arcs ``rptr/rfrom/rw/rsw`` (arcs *into* ``i``); ``iptr/isw`` list the switches observed
  at each key.
- ``status[s]`` is ``-1`` (unknown), ``0`` (off) or ``1`` (on); a *world* is a status array with
  no ``-1``.  A switch is usable when on, or, in the optimistic graph, when not known off.

Ties: Dijkstra settles the lowest key index among equal distances and relaxes arcs in CSR order
with strict ``<``; greedy walks take the first arc in CSR order that attains the minimum.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np

F = TypeVar("F", bound=Callable[..., Any])

INF = math.inf
REL_TOL = 1e-9
UNKNOWN = -1


def _jit(fn: F, *, cache: bool = True) -> F:
    """``numba.njit`` with an on-disk cache where one can be written (read-only installs compile;
    ``cache=False`` never writes one).  Numba's own ``NUMBA_CACHE_DIR`` says where the cache is.
    Every kernel runs without the GIL (``nogil``), so another thread can set a cancel flag, and
    the main thread handle a signal, while one runs."""
    if cache:
        try:
            return cast(F, numba.njit(cache=True, nogil=True)(fn))
        except RuntimeError:  # numba found no writable cache location
            pass
    return cast(F, numba.njit(nogil=True)(fn))


@_jit
def usable(status: Any, s: int, optimistic: bool) -> bool:
    if s < 0:
        return True
    st = status[s]
    return st == 1 or (optimistic and st == UNKNOWN)


@_jit
def nearest(dist: Any, done: Any, n: int) -> int:
    """The dense Dijkstra step every key-graph search here shares: the unsettled vertex nearest
    the source (the first of equals), or -1 when every vertex left is unreachable.  (The same
    step as :func:`planner_svc.planning.kernels.nearest`: each compiled group keeps its own copy,
    because numba's cache does not notice a change in a function of another file.)"""
    u = -1
    du = INF
    for j in range(n):
        if not done[j] and dist[j] < du:
            du = dist[j]
            u = j
    return u


@_jit
def dist_to_goal(
    n: int, goal: int, rptr: Any, rfrom: Any, rw: Any, rsw: Any, status: Any, optimistic: bool, dist: Any
) -> None:
    """Fill ``dist[i]`` with the shortest distance from key ``i`` to ``goal``: :func:`dist_from`
    over the reversed arrays (``rptr``, ``rfrom``, ...)."""
    dist_from(n, goal, rptr, rfrom, rw, rsw, status, optimistic, dist)


@_jit
def dist_to_goal_biased(
    n: int, goal: int, rptr: Any, rfrom: Any, rw: Any, rsw: Any, rmul: Any, status: Any, dist: Any
) -> None:
    """Like :func:`dist_to_goal` in the optimistic graph, with unknown switches' weights multiplied
    by ``rmul`` (the rollout bias: unlikely connections look longer)."""
    done = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        dist[i] = INF
    dist[goal] = 0.0
    for _ in range(n):
        u = nearest(dist, done, n)
        du = INF if u < 0 else dist[u]
        if u < 0:
            break
        done[u] = True
        for k in range(rptr[u], rptr[u + 1]):
            s = rsw[k]
            if usable(status, s, True):
                w = rw[k] * rmul[k] if s >= 0 and status[s] == UNKNOWN else rw[k]
                nd = du + w
                v = rfrom[k]
                if nd < dist[v]:
                    dist[v] = nd


@_jit
def dist_from(
    n: int, src: int, fptr: Any, fto: Any, fw: Any, fsw: Any, status: Any, optimistic: bool, dist: Any
) -> None:
    """Fill ``dist[j]`` with the shortest distance from key ``src`` to key ``j``."""
    done = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        dist[i] = INF
    dist[src] = 0.0
    for _ in range(n):
        u = nearest(dist, done, n)
        du = INF if u < 0 else dist[u]
        if u < 0:
            break
        done[u] = True
        for k in range(fptr[u], fptr[u + 1]):
            if usable(status, fsw[k], optimistic):
                nd = du + fw[k]
                v = fto[k]
                if nd < dist[v]:
                    dist[v] = nd


@_jit
def dist_from_stopping(
    n: int, src: int, fptr: Any, fto: Any, fw: Any, fsw: Any, iptr: Any, isw: Any, status: Any, dist: Any
) -> None:
    """:func:`dist_from` in the pessimistic graph, never passing *through* a key other than ``src``
    with unknown switches (such keys are reached but not left): the walks an agent can make
    without walking past something it would see."""
    done = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        dist[i] = INF
    dist[src] = 0.0
    for _ in range(n):
        u = nearest(dist, done, n)
        du = INF if u < 0 else dist[u]
        if u < 0:
            break
        done[u] = True
        if u != src and has_unknown(u, iptr, isw, status):
            continue
        for k in range(fptr[u], fptr[u + 1]):
            if usable(status, fsw[k], False):
                nd = du + fw[k]
                v = fto[k]
                if nd < dist[v]:
                    dist[v] = nd


@_jit
def has_unknown(v: int, iptr: Any, isw: Any, status: Any) -> bool:
    for k in range(iptr[v], iptr[v + 1]):  # noqa: SIM110 (numba compiles loops, not generators)
        if status[isw[k]] == UNKNOWN:
            return True
    return False


@_jit
def reveal(v: int, iptr: Any, isw: Any, status: Any, world: Any) -> tuple[int, int]:
    """Observe at key ``v``: copy the world's statuses of its unknown switches into ``status``.

    Returns ``(revealed, code)``: how many switches were revealed, and a code of their on/off
    pattern (exact bits up to 60 switches, a mixing hash beyond)."""
    count = 0
    code = 0
    for k in range(iptr[v], iptr[v + 1]):
        s = isw[k]
        if status[s] == UNKNOWN:
            st = world[s]
            status[s] = st
            code = code * 2 + st if count < 60 else (code * 1000003 + st + 1) % 2305843009213693951
            count += 1
    return count, code


@_jit
def greedy_arc(v: int, h: Any, fptr: Any, fto: Any, fw: Any, fsw: Any, status: Any, optimistic: bool) -> int:
    """The first arc out of ``v`` (CSR order) minimising ``weight + h[head]``; -1 if none is finite."""
    best = -1
    bv = INF
    for k in range(fptr[v], fptr[v + 1]):
        if usable(status, fsw[k], optimistic):
            val = fw[k] + h[fto[k]]
            if val < bv:
                bv = val
                best = k
    return best


@_jit
def greedy_arc_biased(v: int, h: Any, fptr: Any, fto: Any, fw: Any, fsw: Any, fmul: Any, status: Any) -> int:
    """:func:`greedy_arc` in the optimistic graph with unknown switches' weights times ``fmul``."""
    best = -1
    bv = INF
    for k in range(fptr[v], fptr[v + 1]):
        s = fsw[k]
        if usable(status, s, True):
            w = fw[k] * fmul[k] if s >= 0 and status[s] == UNKNOWN else fw[k]
            val = w + h[fto[k]]
            if val < bv:
                bv = val
                best = k
    return best


@_jit
def walk(
    n: int,
    goal: int,
    pos: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    h: Any,
    optimistic: bool,
    arcs_out: Any,
) -> int:
    """Follow ``h`` downhill from ``pos``; stop at the goal or (optimistic walks) at the first key
    with unknown switches.  Writes the arcs taken to ``arcs_out``; returns their number."""
    m = 0
    v = pos
    while v != goal and m < arcs_out.shape[0]:
        k = greedy_arc(v, h, fptr, fto, fw, fsw, status, optimistic)
        if k < 0:
            return -1
        arcs_out[m] = k
        m += 1
        v = fto[k]
        if optimistic and has_unknown(v, iptr, isw, status):
            break
    return m


@_jit
def optimistic_episode(
    n: int,
    goal: int,
    pos: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    world: Any,
    ho: Any,
    hp: Any,
    bias: Any,
    safe: bool = False,
) -> tuple[float, bool]:
    """``(cost, reached)`` of the optimistic policy from the controlled configuration
    ``(pos, status)`` in ``world`` (cost as objective A: until the goal is reached or proven
    unreachable).  ``status`` is updated in place; ``ho``/``hp`` are scratch arrays.

    At each decision point: bad terminal -> stop; good terminal -> walk the pessimistic path;
    otherwise walk the optimistic path to the first key with unknown switches and observe there,
    exactly as :class:`~planner_svc.planning.optimistic.OptimisticPolicy` decides.

    ``bias`` is ``(fmul, rmul, hb)``: per-arc weight multipliers for unknown switches (forward and
    reverse CSR) and a scratch array.  With ``fmul`` empty the walk is the optimistic policy's;
    otherwise it walks the shortest path under the multiplied weights (terminals unchanged).

    ``reached`` is False when the walk stops at a bad terminal: on a map with one-way
    connections that can be a dead end the walk itself entered (the safe objective counts it as
    a failure when the goal was reachable in ``world`` where the walk began).  With ``safe`` each
    round's walk goes through :func:`safe_move` (the safe optimistic policy)."""
    fmul, rmul, hb = bias
    biased = fmul.shape[0] > 0
    cost = 0.0
    v = pos
    for _ in range(4 * n + status.shape[0] + 4):
        dist_to_goal(n, goal, rptr, rfrom, rw, rsw, status, True, ho)
        if ho[v] == INF:
            return cost, False
        dist_to_goal(n, goal, rptr, rfrom, rw, rsw, status, False, hp)
        if hp[v] <= ho[v] * (1.0 + REL_TOL):
            return cost + float(hp[v]), True
        if biased:
            dist_to_goal_biased(n, goal, rptr, rfrom, rw, rsw, rmul, status, hb)
        # walk downhill (on ho, or the biased distances) to the first key with unknown switches
        here = v
        before = cost
        while True:
            if biased:
                k = greedy_arc_biased(v, hb, fptr, fto, fw, fsw, fmul, status)
            else:
                k = greedy_arc(v, ho, fptr, fto, fw, fsw, status, True)
            cost += float(fw[k])
            v = fto[k]
            if v == goal or has_unknown(v, iptr, isw, status):
                break
        if safe and v != goal:
            t, c = safe_move(
                n, goal, here, v, fptr, fto, fw, fsw, rptr, rfrom, rw, rsw, iptr, isw, status, ho, hp
            )
            if t != v:
                v = t
                cost = before + c
        if v == goal:
            return cost, True
        reveal(v, iptr, isw, status, world)
    return INF, False  # unreachable in a correct graph: every round reveals a switch


@_jit
def safe_move(
    n: int,
    goal: int,
    here: int,
    end: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    ho: Any,
    hp: Any,
) -> tuple[int, float]:
    """The safe optimistic policy's move from key ``here``, whose optimistic walk ends at key ``end``
    (``ho``/``hp``: optimistic/pessimistic distances to the goal; ``hp`` is overwritten).

    The walk is kept when it cannot lose the goal: the pessimistic graph leads from ``end`` to
    the goal or back to ``here`` (then every world in which the goal is reachable from ``here``
    still has it reachable).  Otherwise: commit to the goal if the pessimistic graph reaches it
    (``(goal, cost)``); else walk the pessimistic shortest path to the key with unknown switches
    that has such a way back and the least ``walk + optimistic distance`` (lowest index on ties);
    else (no move is known to be safe) keep the walk.  Returns ``(target, walk cost)``; ``target
    == end`` means "keep the walk"."""
    if hp[end] < INF:
        return end, 0.0
    commit = hp[here]
    if commit < INF:
        return goal, commit
    back = hp  # reuse: distances *to* ``here`` over the reversed arcs
    dist_from(n, here, rptr, rfrom, rw, rsw, status, False, back)
    if back[end] < INF:
        return end, 0.0
    dp = np.empty(n)
    dist_from(n, here, fptr, fto, fw, fsw, status, False, dp)
    best = -1
    score = INF
    for u in range(n):
        if u != here and dp[u] < INF and back[u] < INF and has_unknown(u, iptr, isw, status):
            val = dp[u] + ho[u]
            if val < score:
                score = val
                best = u
    if best < 0:
        return end, 0.0
    return best, float(dp[best])


@_jit
def optimistic_rollout(
    n: int,
    goal: int,
    pos: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    world: Any,
    ho: Any,
    hp: Any,
    bias: Any,
) -> float:
    """The cost of :func:`optimistic_episode` (objective A: until the goal is reached or proven
    unreachable)."""
    cost, _ = optimistic_episode(
        n, goal, pos, fptr, fto, fw, fsw, rptr, rfrom, rw, rsw, iptr, isw, status, world, ho, hp, bias, False
    )
    return cost


@_jit
def rollouts_from(
    n: int,
    goal: int,
    pos: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    worlds: Any,
    out: Any,
    reached: Any,
    safe: bool,
    stop: Any,
) -> int:
    """``out[i]``: optimistic-policy cost from ``pos`` in ``worlds[i]``, observing at ``pos`` first;
    ``reached[i]``: whether that walk reached the goal (``safe``: the safe optimistic policy).
    Returns the number of worlds done: fewer than ``len(worlds)`` once ``stop[0]`` is set
    (polled before every world)."""
    ho = np.empty(n)
    hp = np.empty(n)
    work = np.empty_like(status)
    nobias = (np.empty(0), np.empty(0), np.empty(0))
    for i in range(worlds.shape[0]):
        if stop[0] != 0:
            return i
        work[:] = status
        reveal(pos, iptr, isw, work, worlds[i])
        out[i], reached[i] = optimistic_episode(
            n,
            goal,
            pos,
            fptr,
            fto,
            fw,
            fsw,
            rptr,
            rfrom,
            rw,
            rsw,
            iptr,
            isw,
            work,
            worlds[i],
            ho,
            hp,
            nobias,
            safe,
        )
    return worlds.shape[0]


@_jit
def reachable_in_worlds(
    n: int, goal: int, pos: int, fptr: Any, fto: Any, fsw: Any, worlds: Any, out: Any
) -> None:
    """``out[i]``: the goal is reachable from ``pos`` in ``worlds[i]`` (depth-first search)."""
    seen = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    for i in range(worlds.shape[0]):
        seen[:] = False
        seen[pos] = True
        stack[0] = pos
        top = 1
        found = pos == goal
        while top > 0 and not found:
            top -= 1
            v = stack[top]
            for k in range(fptr[v], fptr[v + 1]):
                s = fsw[k]
                w = fto[k]
                if (s < 0 or worlds[i, s] == 1) and not seen[w]:
                    seen[w] = True
                    if w == goal:
                        found = True
                        break
                    stack[top] = w
                    top += 1
        out[i] = found


@_jit
def hindsight_q(
    n: int,
    goal: int,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    worlds: Any,
    weights: Any,
    targets: Any,
    costs: Any,
    out: Any,
    succ: Any,
    stop: Any,
) -> int:
    """HOP: ``out[a]`` = weighted mean over worlds of ``costs[a] + SD_world(targets[a], goal)``
    (the distance counts 0 where the goal is unreachable); ``succ[a]`` = the weight of the worlds
    in which the goal is reachable from ``targets[a]`` (hindsight: nothing is lost after ``a``).
    Returns the number of worlds done (fewer once ``stop[0]`` is set; polled per world)."""
    d = np.empty(n)
    for a in range(targets.shape[0]):
        out[a] = 0.0
        succ[a] = 0.0
    for i in range(worlds.shape[0]):
        if stop[0] != 0:
            return i
        dist_to_goal(n, goal, rptr, rfrom, rw, rsw, worlds[i], False, d)
        for a in range(targets.shape[0]):
            t = d[targets[a]]
            out[a] += weights[i] * (costs[a] + (t if t < INF else 0.0))
            if t < INF:
                succ[a] += weights[i]
    return worlds.shape[0]


@_jit
def rollout_q(
    n: int,
    goal: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    worlds: Any,
    weights: Any,
    targets: Any,
    costs: Any,
    commit: Any,
    fmul: Any,
    rmul: Any,
    out: Any,
    succ: Any,
    safe: bool,
    stop: Any,
) -> int:
    """ORO: ``out[a]`` = weighted mean over worlds of ``costs[a]`` plus the optimistic policy's cost after
    walking to ``targets[a]`` and observing there (``commit[a]``: the walk ends at the goal);
    ``succ[a]`` = the weight of the worlds in which that walk reaches the goal.
    ``fmul``/``rmul``: the rollout bias of :func:`optimistic_episode` (empty: none); ``safe``: roll
    out the safe optimistic policy.  Returns the number of worlds done (fewer once ``stop[0]``
    is set; polled per world)."""
    ho = np.empty(n)
    hp = np.empty(n)
    bias = (fmul, rmul, np.empty(n))
    work = np.empty_like(status)
    for a in range(targets.shape[0]):
        out[a] = 0.0
        succ[a] = 0.0
    for i in range(worlds.shape[0]):
        if stop[0] != 0:
            return i
        for a in range(targets.shape[0]):
            if commit[a]:
                out[a] += weights[i] * costs[a]
                succ[a] += weights[i]
                continue
            work[:] = status
            u = targets[a]
            reveal(u, iptr, isw, work, worlds[i])
            tail, ok = optimistic_episode(
                n,
                goal,
                u,
                fptr,
                fto,
                fw,
                fsw,
                rptr,
                rfrom,
                rw,
                rsw,
                iptr,
                isw,
                work,
                worlds[i],
                ho,
                hp,
                bias,
                safe,
            )
            out[a] += weights[i] * (costs[a] + tail)
            if ok:
                succ[a] += weights[i]
    return worlds.shape[0]


@_jit
def actions_at(
    n: int,
    goal: int,
    pos: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    prune_by_goal_distance: bool,
    targets: Any,
    costs: Any,
    ho: Any,
    dp: Any,
) -> tuple[int, float]:
    """The action set of the controlled configuration ``(pos, status)``.

    Returns ``(m, terminal)``: ``m == -1`` for a terminal (``terminal`` is its value: 0 for a bad
    one, the pessimistic distance for a good one); otherwise ``m`` actions are written to
    ``targets``/``costs``: first *commit* (target ``goal``) when the pessimistic graph reaches the
    goal, then *explore v* for every key ``v != pos`` with unknown switches that the pessimistic
    graph reaches, in key order.  Walks never pass through a key with unknown switches
    (:func:`dist_from_stopping`): an action ends where something new can be seen.  An explore
    action is dropped when its walk alone costs at least the commit cost, or
    (``prune_by_goal_distance``, for worlds known to be solvable without traps) when walk plus
    optimistic distance from ``v`` does."""
    dist_to_goal(n, goal, rptr, rfrom, rw, rsw, status, True, ho)
    if ho[pos] == INF:
        return -1, 0.0
    dist_from_stopping(n, pos, fptr, fto, fw, fsw, iptr, isw, status, dp)
    dg = dp[goal]
    if dg <= ho[pos] * (1.0 + REL_TOL):
        return -1, dg
    m = 0
    if dg < INF:
        targets[0] = goal
        costs[0] = dg
        m = 1
    for v in range(n):
        dv = dp[v]
        if v == pos or dv == INF or not has_unknown(v, iptr, isw, status):
            continue
        bound = dv + ho[v] if prune_by_goal_distance else dv
        if dg < INF and bound >= dg * (1.0 - REL_TOL):
            continue
        targets[m] = v
        costs[m] = dv
        m += 1
    return m, 0.0


@_jit
def base_gap(
    n: int,
    goal: int,
    fptr: Any,
    fto: Any,
    fw: Any,
    fsw: Any,
    rptr: Any,
    rfrom: Any,
    rw: Any,
    rsw: Any,
    iptr: Any,
    isw: Any,
    status: Any,
    worlds: Any,
    u: int,
    u_cost: float,
    b: int,
    b_cost: float,
    goal_walks: Any,
    stop: Any,
) -> tuple[float, float, int]:
    """Paired differences, world by world, of "walk to ``u``, then the optimistic policy" minus
    "walk to ``b``, then the optimistic policy" (a walk ending at the goal costs its length);
    returns their sum, the sum of their squares and the number of worlds done (fewer once
    ``stop[0]`` is set; polled per world).  ``goal_walks`` = (u ends at the goal, b does)."""
    ho = np.empty(n)
    hp = np.empty(n)
    bias = (np.empty(0), np.empty(0), np.empty(n))
    work = np.empty_like(status)
    s = 0.0
    sq = 0.0
    for i in range(worlds.shape[0]):
        if stop[0] != 0:
            return s, sq, i
        d = 0.0
        for side in range(2):
            t = u if side == 0 else b
            c = u_cost if side == 0 else b_cost
            if not goal_walks[side]:
                work[:] = status
                reveal(t, iptr, isw, work, worlds[i])
                tail, _ = optimistic_episode(
                    n, goal, t, fptr, fto, fw, fsw, rptr, rfrom, rw, rsw, iptr, isw, work,
                    worlds[i], ho, hp, bias, False,
                )  # fmt: skip
                c += tail
            d += c if side == 0 else -c
        s += d
        sq += d * d
    return s, sq, worlds.shape[0]
