"""JIT-compiled inner loops of the exact planner (numba).

Two kinds of work dominate exact planning and are compiled here, nothing else:

- :func:`map_dijkstra`: certain-edge distances over the *whole map* from each key vertex (once
  per task; a 10,000-vertex map costs milliseconds, not seconds);
- :func:`solve`: the bounded search over configurations of the key-vertex graph, the same
  algorithm as :class:`planner_svc.planning.exact.PySolver` (which stays the readable
  reference and the fallback for maps with more than 62 relevant switches), written with
  arrays and a typed dict so that one configuration costs microseconds.

Both are pure functions of their arguments.  ``cache=True`` stores the machine code next to
this file when the directory is writable; otherwise numba compiles in memory.
"""

from __future__ import annotations

import heapq

import numba as nb
import numpy as np
from numba import types

KEY_TYPE = types.UniTuple(types.int64, 3)
P_TOL = 1e-12  # two probabilities of success closer than this are a tie (planning.safe)
# g[12], the search mode: 0 objective A without bounds (maps with one-way traps), 1 objective A
# with the trap-free bounds, 2 the safe objective (planning.safe: the same bounds, admissible on
# every map, and only the actions with the highest P(success)).
MODE_A = 0
MODE_TRAP_FREE = 1
MODE_SAFE = 2
# (lower bound or value, exact?, P(success), action): action >= 0 explores that key,
# COMMIT walks to the goal, STOP is a bad terminal.
VALUE_TYPE = types.Tuple((types.float64, types.boolean, types.float64, types.int64))
COMMIT = -1
STOP = -2
STOPPED = 2  # stats[2] after a cooperative cancel (1: the budget ran out)
REL_TOL = 1e-12
INF = np.inf

_jit = nb.njit(cache=True, nogil=True)


@_jit
def map_dijkstra(ptr, to, w, src, dist, pred, blocked):
    """Dijkstra over a CSR graph (``ptr``, ``to``, ``w``) from ``src`` into ``dist``/``pred``.

    Vertices with ``blocked[v]`` (other than ``src``) are reached but never passed through.
    """
    dist[:] = INF
    pred[:] = -1
    dist[src] = 0.0
    heap = [(0.0, src)]
    while len(heap) > 0:
        d, v = heapq.heappop(heap)
        if d > dist[v]:
            continue
        if blocked[v] and v != src:
            continue
        for e in range(ptr[v], ptr[v + 1]):
            x = to[e]
            nd = d + w[e]
            if nd < dist[x]:
                dist[x] = nd
                pred[x] = v
                heapq.heappush(heap, (nd, x))


@_jit
def nearest(dist, done, n):
    """The dense Dijkstra step every key-graph search here shares: the unsettled vertex nearest
    the source (the first of equals), or -1 when every vertex left is unreachable."""
    u = -1
    du = INF
    for j in range(n):
        if not done[j] and dist[j] < du:
            du = dist[j]
            u = j
    return u


@_jit
def key_dist(src, usable, C, ap, aj, aw, asw, dist, done, target, inc, known):
    """Dense Dijkstra on the key graph: direct certain segments ``C`` plus the ``usable`` switches.

    Stops early once ``target`` (>= 0) is settled; ``dist`` holds the distances.  With
    ``known >= 0``, paths do not pass through a key that has unknown incident switches (an
    agent passing it would observe them): those keys are reached but not left.
    """
    n = C.shape[0]
    for i in range(n):
        dist[i] = INF
        done[i] = False
    dist[src] = 0.0
    for _ in range(n):
        u = nearest(dist, done, n)
        du = INF if u < 0 else dist[u]
        if u < 0 or u == target:
            break
        done[u] = True
        if known >= 0 and u != src and (inc[u] & ~known) != 0:
            continue
        for e in range(ap[u], ap[u + 1]):  # certain segments first (switch -1), then switches
            s = asw[e]
            if s < 0 or (usable >> s) & 1:
                j = aj[e]
                nd = du + aw[e]
                if nd < dist[j]:
                    dist[j] = nd


@_jit
def key_reliability(src, usable, on, C, ap, aj, asw, lp, dist, done, goal):
    """Probability that the most reliable ``src``-``goal`` path is open (a lower bound on P(solvable))."""
    n = C.shape[0]
    for i in range(n):
        dist[i] = INF
        done[i] = False
    dist[src] = 0.0
    for _ in range(n):
        u = nearest(dist, done, n)
        du = INF if u < 0 else dist[u]
        if u < 0 or u == goal:
            break
        done[u] = True
        for e in range(ap[u], ap[u + 1]):
            s = asw[e]
            if s < 0:
                j = aj[e]
                if du < dist[j]:
                    dist[j] = du
            elif (usable >> s) & 1:
                j = aj[e]
                nd = du + (0.0 if (on >> s) & 1 else lp[s])
                if nd < dist[j]:
                    dist[j] = nd
    if dist[goal] == INF:
        return 0.0
    return np.exp(-dist[goal])


@_jit
def key_disjoint_reliability(src, usable, on, C, ap, aj, asw, lp, dist, done, goal):
    """A lower bound on P(solvable): ``1 - prod(1 - P(path i open))`` over switch-disjoint paths.

    Path 1 is the most reliable ``src``-``goal`` path (as :func:`key_reliability`); its unknown
    switches are then left out and the next most reliable path is found, until none is left.
    The paths share no unknown switch, so "path i is open" are independent events, and the
    goal is reachable if any of them is open.  (Known-open switches may be shared: they are
    open in every world.)  Every path found has an unknown switch when no known-open path
    exists (the only case the search asks), so at most one path per switch.
    """
    n = C.shape[0]
    via = np.empty(n, dtype=np.int64)
    hop = np.empty(n, dtype=np.int64)  # the switch of the last hop into a key, -1: a certain segment
    closed = 1.0
    while True:
        for i in range(n):
            dist[i] = INF
            done[i] = False
            via[i] = -1
            hop[i] = -1
        dist[src] = 0.0
        for _ in range(n):
            u = nearest(dist, done, n)
            du = INF if u < 0 else dist[u]
            if u < 0 or u == goal:
                break
            done[u] = True
            for e in range(ap[u], ap[u + 1]):
                s = asw[e]
                if s < 0:
                    j = aj[e]
                    if du < dist[j]:
                        dist[j] = du
                        via[j] = u
                        hop[j] = -1
                elif (usable >> s) & 1:
                    j = aj[e]
                    nd = du + (0.0 if (on >> s) & 1 else lp[s])
                    if nd < dist[j]:
                        dist[j] = nd
                        via[j] = u
                        hop[j] = s
        if dist[goal] == INF:
            break
        closed *= 1.0 - np.exp(-dist[goal])
        v = goal
        cut = 0
        while v != src:
            s = hop[v]
            if s >= 0 and not (on >> s) & 1:
                cut |= 1 << s
            v = via[v]
        if closed == 0.0 or cut == 0:
            break
        usable &= ~cut
    return 1.0 - closed


@_jit
def heuristic(pos, known, on, g, memo):
    """Memo entry of a configuration, or a terminal value, or an admissible lower bound."""
    key = (pos, known, on)
    if key in memo:
        return memo[key]
    C, ap, aj, aw, asw, _p, lp, inc, goal, all_mask, dist, done, mode = g[:13]
    possible = g[18]
    opt_usable = on | (all_mask & ~known & possible)
    key_dist(pos, opt_usable, C, ap, aj, aw, asw, dist, done, goal, inc, -1)
    d_opt = dist[goal]
    # Terminals are recomputed, never memoised: they were two thirds of the memo (8.7 M of
    # 12.9 M entries on test07_11) and cost two early-stopping Dijkstras on the key graph.
    if d_opt == INF:
        return (0.0, True, 0.0, STOP)
    key_dist(pos, on, C, ap, aj, aw, asw, dist, done, goal, inc, -1)
    d_pess = dist[goal]
    if d_pess <= d_opt * (1.0 + REL_TOL):
        return (d_pess, True, 1.0, COMMIT)
    unknown = all_mask & ~known & possible
    if mode != MODE_SAFE and unknown != 0 and (unknown & (unknown - 1)) == 0:
        return last_switch(pos, known, on, unknown, g)
    if mode == MODE_A:
        r = (0.0, False, 0.0, 0)  # an agent may strand itself behind a one-way connection for free
    elif d_pess < INF:
        r = (d_opt, False, 0.0, 0)
    elif mode == MODE_TRAP_FREE:  # solvable worlds cost at least d_opt, the others d_first
        p_solvable = key_disjoint_reliability(pos, opt_usable, on, C, ap, aj, asw, lp, dist, done, goal)
        d_first = key_frontier(pos, known, on, C, ap, aj, aw, asw, dist, done, inc)
        r = (d_first + p_solvable * (d_opt - d_first), False, 0.0, 0)
    else:
        r = (
            d_opt * key_reliability(pos, opt_usable, on, C, ap, aj, asw, lp, dist, done, goal),
            False,
            0.0,
            0,
        )
    return r  # bounds are cheap to recompute; storing them for every child would cost memory


@_jit
def key_frontier(src, known, on, C, ap, aj, aw, asw, dist, done, inc):
    """The distance from ``src`` to the nearest key with unknown incident switches, through
    certain segments and known-open switches, not passing such a key: what the first move of
    any explore action costs at least (0 if no such key is reachable, which the search never
    asks: a non-terminal configuration without a pessimistic path always has one)."""
    n = C.shape[0]
    for i in range(n):
        dist[i] = INF
        done[i] = False
    dist[src] = 0.0
    for _ in range(n):
        u = nearest(dist, done, n)
        if u < 0:
            break
        du = dist[u]
        if (inc[u] & ~known) != 0:  # (``src`` itself, in a configuration not yet observed: 0)
            return du
        done[u] = True
        for e in range(ap[u], ap[u + 1]):
            s = asw[e]
            if s < 0 or (on >> s) & 1:
                j = aj[e]
                nd = du + aw[e]
                if nd < dist[j]:
                    dist[j] = nd
    return 0.0


@_jit
def _closed_form(pos, known, on, g):
    """Whether :func:`heuristic` answers ``(pos, known, on)`` by :func:`last_switch` (one
    unknown switch, not a terminal)."""
    C, ap, aj, aw, asw, _p, _lp, inc, goal, all_mask, dist, done, mode = g[:13]
    unknown = all_mask & ~known & g[18]
    if mode == MODE_SAFE or unknown == 0 or (unknown & (unknown - 1)) != 0:
        return False
    key_dist(pos, on | unknown, C, ap, aj, aw, asw, dist, done, goal, inc, -1)
    d_opt = dist[goal]
    if d_opt == INF:
        return False
    key_dist(pos, on, C, ap, aj, aw, asw, dist, done, goal, inc, -1)
    return not dist[goal] <= d_opt * (1.0 + REL_TOL)


@_jit
def last_switch(pos, known, on, s_bit, g):
    """The exact entry of a non-terminal configuration with one unknown switch ``s_bit``: its
    only actions are *commit* (the known-open path through no key observing it, if finite)
    and exploring a key that observes the switch, whose two outcomes are both terminals
    (nothing is left unknown).  The value and the decision are :func:`solve`'s (commit
    unless an explore action is better by more than ``REL_TOL`` relative; among explore
    actions the first in map order of the best), found without expanding: these
    configurations were 40 % of the expansions on test00_9.
    """
    C, ap, aj, aw, asw, p, _lp, inc, goal = g[:9]
    dist, done = g[10], g[11]
    n = C.shape[0]
    s = 0
    while not (s_bit >> s) & 1:
        s += 1
    q_open = p[s]
    q_closed = 1.0 - q_open
    to_u = np.empty(n)
    key_dist(pos, on, C, ap, aj, aw, asw, to_u, done, -1, inc, known)
    # commit walks the known-open path through no other key observing the switch, as solve's
    # commit does (the unrestricted distance may pass one, where the agent would stop to observe)
    dg = to_u[goal]
    if dg < INF:
        best, best_ps, best_act = dg, 1.0, COMMIT
    else:
        best, best_ps, best_act = INF, 0.0, STOP
    for u in range(n):
        du = to_u[u]
        if du == INF or (inc[u] & s_bit) == 0:
            continue
        total = 0.0
        ps = 0.0
        if q_closed > 0.0:
            key_dist(u, on, C, ap, aj, aw, asw, dist, done, goal, inc, -1)
            v = dist[goal]
            if v < INF:
                total += q_closed * v
                ps += q_closed
        if q_open > 0.0:
            key_dist(u, on | s_bit, C, ap, aj, aw, asw, dist, done, goal, inc, -1)
            v = dist[goal]
            if v < INF:
                total += q_open * v
                ps += q_open
        val = du + total
        if best == INF or val < best - REL_TOL * max(1.0, abs(best)):
            best, best_ps, best_act = val, ps, u
    return (best, True, best_ps, best_act)


@_jit
def _outcomes(unk, known, on, p, bits):
    """Every status combination of the switches in ``unk`` with probability > 0."""
    m = 0
    for s in range(64):
        if (unk >> s) & 1:
            bits[m] = s
            m += 1
    total = 1 << m
    qs = np.empty(total)
    kn = np.empty(total, dtype=np.int64)
    ons = np.empty(total, dtype=np.int64)
    c = 0
    for sub in range(total):
        q = 1.0
        add = 0
        for b in range(m):
            s = bits[b]
            if (sub >> b) & 1:
                q *= p[s]
                add |= 1 << s
            else:
                q *= 1.0 - p[s]
        if q > 0.0:
            qs[c] = q
            kn[c] = known | unk
            ons[c] = on | add
            c += 1
    return qs[:c], kn[:c], ons[:c]


@_jit
def p_upper(pos, known, on, g):
    """An upper bound on ``P*``: let ``Z`` be the keys reachable from ``pos`` through certain
    segments and known-open switches; if the goal is not in ``Z``, every way to it leaves ``Z``
    through an unknown switch usable from ``Z``, so ``P* <= 1 - prod(1 - p)`` over those."""
    C, ap, aj, _aw, asw, p = g[:6]
    goal = g[8]
    n = C.shape[0]
    seen = np.zeros(n, dtype=np.bool_)
    stack = np.empty(n, dtype=np.int64)
    seen[pos] = True
    stack[0] = pos
    top = 1
    boundary = 0
    while top > 0:
        top -= 1
        u = stack[top]
        if u == goal:
            return 1.0
        for e in range(ap[u], ap[u + 1]):
            s = asw[e]
            if s < 0 or (on >> s) & 1:
                j = aj[e]
                if not seen[j]:
                    seen[j] = True
                    stack[top] = j
                    top += 1
            elif not (known >> s) & 1:
                boundary |= 1 << s
    closed = 1.0
    for s in range(64):
        if (boundary >> s) & 1:
            closed *= 1.0 - p[s]
    return 1.0 - closed


@_jit
def _q_upper(u, known, on, g, bits):
    """An upper bound on the P(success) of exploring key ``u`` (:func:`p_upper` of each outcome)."""
    qs, kn, ons = _outcomes(g[7][u] & ~known, known, on, g[5], bits)
    total = 0.0
    for i in range(qs.size):
        total += qs[i] * p_upper(u, kn[i], ons[i], g)
    return total


@_jit
def p_star(pos, known, on, g, pmemo, stats):
    """The highest P(success) of any policy from a controlled configuration (planning.safe,
    step 1), skipping every action whose upper bound (:func:`_q_upper`) cannot beat the best so
    far.  Counts expansions in ``stats`` like :func:`solve`; on a budget stop it sets
    ``stats[2]`` and returns 0 (the caller unwinds).

    The Python solver (:meth:`planning.safe.SafeSolver.p_solve`) also passes thresholds down (a
    full branch and bound).  Compiled, that needs two mutually recursive functions (or one with
    two recursive roles), and numba's on-disk cache then crashes the next process that loads
    it (segmentation fault, seen with numba 0.6x here): so the compiled step 1 is this simpler
    search, with the same values."""
    key = (pos, known, on)
    if key in pmemo:
        return pmemo[key]
    C, ap, aj, aw, asw, p, _lp, inc, goal, all_mask, _, _, _mode = g[:13]
    possible = g[18]
    n = C.shape[0]
    dist = np.empty(n)
    done = np.empty(n, dtype=np.bool_)
    key_dist(pos, on | (all_mask & ~known & possible), C, ap, aj, aw, asw, dist, done, goal, inc, -1)
    if dist[goal] == INF:
        pmemo[key] = 0.0
        return 0.0
    key_dist(pos, on, C, ap, aj, aw, asw, dist, done, goal, inc, -1)
    if dist[goal] < INF:  # a known-open path: walking it arrives whatever is observed on the way
        pmemo[key] = 1.0
        return 1.0
    key_dist(pos, on, C, ap, aj, aw, asw, dist, done, -1, inc, known)
    if stats[2]:
        return 0.0
    if stats[1] >= 0 and stats[0] >= stats[1]:
        stats[2] = 1
        return 0.0
    if g[19][0] != 0:  # a cooperative cancel (planning.base.CancelFlag)
        stats[2] = STOPPED
        return 0.0
    stats[0] += 1
    bits = np.empty(64, dtype=np.int64)
    best = 0.0
    for u in range(n):
        unk = inc[u] & ~known
        if dist[u] == INF or unk == 0:
            continue
        if _q_upper(u, known, on, g, bits) <= best + P_TOL:
            continue  # cannot do better than the best action so far
        qs, kn, ons = _outcomes(unk, known, on, p, bits)
        pu = 0.0
        for i in range(qs.size):
            pu += qs[i] * p_star(u, kn[i], ons[i], g, pmemo, stats)
            if stats[2]:
                return 0.0
        if pu > best:
            best = pu
        if best >= 1.0 - P_TOL:
            break
    if stats[2]:  # stopped inside: ``best`` is not this configuration's value
        return 0.0
    pmemo[key] = best
    return best


@_jit
def _q_p(u, known, on, g, pmemo, stats, bits):
    """P(success) of exploring key ``u`` and continuing with the highest P(success)."""
    p = g[5]
    inc = g[7]
    qs, kn, ons = _outcomes(inc[u] & ~known, known, on, p, bits)
    total = 0.0
    for i in range(qs.size):
        total += qs[i] * p_star(u, kn[i], ons[i], g, pmemo, stats)
    return total


@_jit
def solve(pos, known, on, bound, g, memo, stats, hint, pmemo):
    """Bounded search: the exact value of ``(pos, known, on)`` if it is below ``bound``.

    Returns a memo entry; when not exact, its first field is a lower bound >= ``bound``.
    ``hint`` >= 0 is the caller's lower bound for a configuration known not to be terminal
    (it saves recomputing it).  ``stats[0]`` counts expansions; when it reaches ``stats[1]``
    (if >= 0) the search sets ``stats[2] = 1`` and unwinds; when the cancel flag ``g[19][0]``
    is set (polled at every expansion) it sets ``stats[2] = STOPPED`` and unwinds.  Nothing
    computed after either is memoised.
    """
    key = (pos, known, on)
    if key in memo:
        e = memo[key]
    elif hint >= 0.0:
        e = (hint, False, 0.0, 0)
    else:
        e = heuristic(pos, known, on, g, memo)
        if e[1] and _closed_form(pos, known, on, g):
            # asked for itself (a child's closed form is used inside its parent's expansion):
            # one expansion, memoised, as the Python twin counts it
            if stats[2]:
                return e
            if stats[1] >= 0 and stats[0] >= stats[1]:
                stats[2] = 1
                return e
            if g[19][0] != 0:
                stats[2] = STOPPED
                return e
            stats[0] += 1
            memo[key] = e
            return e
    if e[1] or e[0] >= bound:
        return e
    if stats[2]:
        return e
    if stats[1] >= 0 and stats[0] >= stats[1]:
        stats[2] = 1
        return e
    if g[19][0] != 0:  # a cooperative cancel (planning.base.CancelFlag)
        stats[2] = STOPPED
        return e
    stats[0] += 1
    C, ap, aj, aw, asw, p, _lp, inc, goal, all_mask, _, _, mode = g[:13]
    CT, rap, raj, raw, rasw, possible = g[13:19]
    p_best = 0.0
    if mode == MODE_SAFE:
        p_best = p_star(pos, known, on, g, pmemo, stats)
        if stats[2]:
            return e
    n = C.shape[0]
    dist = np.empty(n)
    done = np.empty(n, dtype=np.bool_)
    key_dist(pos, on, C, ap, aj, aw, asw, dist, done, -1, inc, known)
    bits = np.empty(64, dtype=np.int64)
    dg = dist[goal]
    if dg < INF:
        best, best_ps, best_act = dg, 1.0, COMMIT
    else:
        best, best_ps, best_act = INF, 0.0, STOP
    # A cheap bound for every candidate first: with a pessimistic path (and no traps) every
    # child is solvable and at least as far from the goal as now in the optimistic graph.
    to_goal = np.zeros(n)
    if mode != MODE_A and dg < INF:
        opt = on | (all_mask & ~known & possible)
        key_dist(goal, opt, CT, rap, raj, raw, rasw, to_goal, done, -1, inc, -1)
    # Candidates and all their children, in flat arrays: candidate c owns [start[c], start[c+1]).
    cand_u = np.empty(n, dtype=np.int64)
    cand_lb = np.empty(n)
    refined = np.zeros(n, dtype=np.bool_)
    finished = np.zeros(n, dtype=np.bool_)
    start = np.zeros(n + 1, dtype=np.int64)
    fill_end = np.zeros(n, dtype=np.int64)
    nc = 0
    for u in range(n):
        unk = inc[u] & ~known
        if dist[u] < INF and unk != 0:
            if mode == MODE_SAFE:  # only the actions with the highest P(success) compete
                if _q_upper(u, known, on, g, bits) < p_best - P_TOL:
                    continue
                if _q_p(u, known, on, g, pmemo, stats, bits) < p_best - P_TOL:
                    if stats[2]:
                        return e
                    continue
                if stats[2]:
                    return e
            cand_u[nc] = u
            cand_lb[nc] = dist[u] + to_goal[u]
            start[nc + 1] = start[nc] + (1 << _popcount(unk))
            nc += 1
    size = start[nc]
    cq = np.empty(size)
    ck = np.empty(size, dtype=np.int64)
    co = np.empty(size, dtype=np.int64)
    clb = np.empty(size)
    cps = np.empty(size)  # a child's P(success) if it is a terminal (its bound is its value), else -1
    pending = INF
    while True:
        ci = -1
        for c in range(nc):  # the smallest bound first; ties: map order
            if not finished[c] and (ci < 0 or cand_lb[c] < cand_lb[ci]):
                ci = c
        if ci < 0:
            break
        u = cand_u[ci]
        du = dist[u]
        limit = min(best, bound)
        if cand_lb[ci] >= limit:
            pending = min(pending, cand_lb[ci])
            break
        lo = start[ci]
        if not refined[ci]:  # replace the cheap bound by the children's bounds
            qs, kn, ons = _outcomes(inc[u] & ~known, known, on, p, bits)
            lbsum = 0.0
            for i in range(qs.size):
                h = heuristic(u, kn[i], ons[i], g, memo)
                lb = h[0]
                cq[lo + i] = qs[i]
                ck[lo + i] = kn[i]
                co[lo + i] = ons[i]
                clb[lo + i] = lb
                cps[lo + i] = h[2] if h[1] else -1.0
                lbsum += qs[i] * lb
            fill_end[ci] = lo + qs.size
            cand_lb[ci] = max(cand_lb[ci], du + lbsum)
            refined[ci] = True
            continue
        finished[ci] = True
        hi = fill_end[ci]
        total = 0.0
        for i in range(lo, hi):
            total += cq[i] * clb[i]
        corder = np.argsort(-cq[lo:hi], kind="mergesort")
        ok = True
        ps = 0.0
        for oj in range(hi - lo):
            i = lo + corder[oj]
            rest = total - cq[i] * clb[i]
            if cps[i] >= 0.0:  # exact already (a terminal): what solve would return at once
                total = rest + cq[i] * clb[i]  # (the same float operations as below)
                ps += cq[i] * cps[i]
                continue
            r = solve(u, ck[i], co[i], (limit - du - rest) / cq[i], g, memo, stats, clb[i], pmemo)
            if stats[2]:
                return r
            total = rest + cq[i] * r[0]
            clb[i] = r[0]
            if not r[1]:
                ok = False
                break
            ps += cq[i] * r[2]
        val = du + total
        if ok and val < limit:
            if best == INF or val < best - REL_TOL * max(1.0, abs(best)):
                best, best_ps, best_act = val, ps, u
        else:
            pending = min(pending, val)
    if best < bound:
        r = (best, True, best_ps, best_act)
    else:  # not below the bound: record the best lower bound proven
        r = (max(min(best, pending), e[0]), False, 0.0, 0)
    if stats[2]:  # stopped inside: nothing here is proven
        return e
    memo[key] = r
    return r


@_jit
def _popcount(x):
    c = 0
    while x:
        x &= x - 1
        c += 1
    return c
