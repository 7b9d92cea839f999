"""Plans as bytes: pickling a planning outcome whose policy holds compiled memos (issue 15).

A plan of the exact planner keeps its compiled search (:class:`~.exact.JitSolver`): numba typed
dicts of every configuration it proved (``memo``, ``pmemo``), which later decisions read and
extend.  numba's typed dicts cannot be pickled, so a plan computed in another process (the
service's planning processes, :mod:`planner_svc.bus.procpool`) could not come back.  Here:

- :func:`pickler` / :func:`unpickler`: a pickler whose dispatch table (its own, not the global
  one) reduces a :class:`~.exact.JitSolver` to plain arrays, two compiled loops that copy a
  typed dict to arrays (:func:`dump_memo`) and back (:func:`fill_memo`), both without the GIL;
  and ``graphs``: maps (:class:`~planner_svc.model.ugraph.UGraph`) travel as their digest and
  are resolved on the other side to the graph it already holds, so a plan that comes back
  refers to the engine's own map object, never to a copy.
- the dict is refilled in its iteration order (numba's typed dict keeps insertion order), so
  the rebuilt solver holds the same entries in the same order and answers every later
  decision exactly as the original would: the same bytes on the wire, the same recording.

Pure (no threads, no I/O): unit-tested in ``tests/unit/planning/test_shipping.py``.
"""

from __future__ import annotations

import copyreg
import io
import pickle
from collections.abc import Callable, Mapping
from typing import Any

import numba as nb
import numpy as np

from planner_svc.errors import InternalError
from planner_svc.model.ugraph import UGraph

_jit = nb.njit(cache=True, nogil=True)


@_jit
def dump_memo(memo, keys, lo, exact, p, act):  # type: ignore[no-untyped-def]
    """Copy the exact search's memo (key -> (value, exact?, P(success), action)) into arrays
    of ``len(memo)`` rows, in the dict's order."""
    for i, (k, v) in enumerate(memo.items()):
        keys[i, 0] = k[0]
        keys[i, 1] = k[1]
        keys[i, 2] = k[2]
        lo[i] = v[0]
        exact[i] = v[1]
        p[i] = v[2]
        act[i] = v[3]


@_jit
def fill_memo(memo, keys, lo, exact, p, act):  # type: ignore[no-untyped-def]
    """Insert the rows of :func:`dump_memo`'s arrays into ``memo``, in order."""
    for i in range(keys.shape[0]):
        memo[(keys[i, 0], keys[i, 1], keys[i, 2])] = (lo[i], exact[i], p[i], act[i])


@_jit
def dump_pmemo(memo, keys, vals):  # type: ignore[no-untyped-def]
    for i, (k, v) in enumerate(memo.items()):
        keys[i, 0] = k[0]
        keys[i, 1] = k[1]
        keys[i, 2] = k[2]
        vals[i] = v


@_jit
def fill_pmemo(memo, keys, vals):  # type: ignore[no-untyped-def]
    for i in range(keys.shape[0]):
        memo[(keys[i, 0], keys[i, 1], keys[i, 2])] = vals[i]


def _memo_arrays(memo: Any) -> tuple[np.ndarray, ...]:
    n = len(memo)
    arrays = (
        np.empty((n, 3), dtype=np.int64),
        np.empty(n, dtype=np.float64),
        np.empty(n, dtype=np.bool_),
        np.empty(n, dtype=np.float64),
        np.empty(n, dtype=np.int64),
    )
    if n:
        dump_memo(memo, *arrays)
    return arrays


def _pmemo_arrays(pmemo: Any) -> tuple[np.ndarray, np.ndarray]:
    n = len(pmemo)
    arrays = (np.empty((n, 3), dtype=np.int64), np.empty(n, dtype=np.float64))
    if n:
        dump_pmemo(pmemo, *arrays)
    return arrays


def _rebuild_jit_solver(
    cls: Any, state: dict[str, Any], memo: tuple[np.ndarray, ...], pmemo: tuple[np.ndarray, ...]
) -> Any:
    from numba import types
    from numba.typed import Dict

    from planner_svc.planning import kernels

    solver = cls.__new__(cls)
    solver.__dict__.update(state)
    solver.memo = Dict.empty(kernels.KEY_TYPE, kernels.VALUE_TYPE)
    if len(memo[0]):
        fill_memo(solver.memo, *memo)
    solver.pmemo = Dict.empty(kernels.KEY_TYPE, types.float64)
    if len(pmemo[0]):
        fill_pmemo(solver.pmemo, *pmemo)
    return solver


def _reduce_jit_solver(solver: Any) -> tuple[Callable[..., Any], tuple[Any, ...]]:
    state = {k: v for k, v in solver.__dict__.items() if k not in ("memo", "pmemo")}
    if "g" in state:  # g[19] is the cancel flag the kernel polls: the other side's own "never"
        from planner_svc.planning.base import no_stop

        state["g"] = (*state["g"][:19], no_stop())
    return _rebuild_jit_solver, (
        type(solver),
        state,
        _memo_arrays(solver.memo),
        _pmemo_arrays(solver.pmemo),
    )


def _dispatch() -> dict[type, Callable[[Any], Any]]:
    from planner_svc.planning.exact import JitSolver

    table = dict(copyreg.dispatch_table)
    table[JitSolver] = _reduce_jit_solver
    return table


class _Pickler(pickle.Pickler):
    def __init__(self, f: io.BytesIO, graphs: Mapping[str, UGraph] | None) -> None:
        super().__init__(f, protocol=pickle.HIGHEST_PROTOCOL)
        self.dispatch_table = _dispatch()
        self._graphs = graphs

    def persistent_id(self, obj: Any) -> str | None:
        if self._graphs is not None and type(obj) is UGraph and obj.digest in self._graphs:
            return obj.digest
        return None


class _Unpickler(pickle.Unpickler):
    def __init__(self, f: io.BytesIO, graphs: Mapping[str, UGraph]) -> None:
        super().__init__(f)
        self._graphs = graphs

    def persistent_load(self, pid: Any) -> UGraph:
        g = self._graphs.get(pid)
        if g is None:
            raise InternalError(f"a shipped object names map {str(pid)[:16]} that this side does not hold")
        return g


def dumps(obj: Any, graphs: Mapping[str, UGraph] | None = None) -> bytes:
    """``obj`` as bytes; every map whose digest is in ``graphs`` travels as its digest."""
    f = io.BytesIO()
    _Pickler(f, graphs).dump(obj)
    return f.getvalue()


def loads(data: bytes, graphs: Mapping[str, UGraph] | None = None) -> Any:
    """The object of :func:`dumps`, maps named by digest taken from ``graphs``."""
    return _Unpickler(io.BytesIO(data), graphs or {}).load()
