"""What every planner takes and returns: tasks, decisions, plans and budget outcomes.

A planner turns a :class:`Task` into either a :class:`Plan` (a *policy*: an answer for every
configuration the agent can reach by following it) or a :class:`BudgetExceeded` outcome.  The
planning core is pure: no clock, no threads, no I/O; budgets are counted in work units
(configurations expanded), so the same call gives the same outcome on every machine.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol

from planner_svc.errors import Cancelled, InvalidRequest
from planner_svc.model.knowledge import Config, Knowledge
from planner_svc.model.ugraph import UGraph

if TYPE_CHECKING:
    import numpy as np

NO_KNOWLEDGE = Knowledge()

DecisionKind = Literal["explore", "goal", "arrived", "unreachable"]

LARGEST_SEARCH_BYTES = 2**63 - 1
"""The largest bound on one search's tree (``max_search_bytes``): the compiled search counts
bytes in a signed 64-bit integer."""


def check_search_bytes(value: object, name: str = "max_search_bytes") -> int:
    """``value`` if it is an integer from 0 (no bound) to :data:`LARGEST_SEARCH_BYTES` (a bound in
    bytes on one search's tree), else :class:`~planner_svc.errors.InvalidRequest` naming ``name``.

    The one check of the bound, for the planners, the engine's configuration and the CLI flags;
    it lives here, in a module that imports neither numba nor the registry."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= LARGEST_SEARCH_BYTES:
        raise InvalidRequest(
            f"{name} must be an integer from 0 (no bound) to 2**63-1 = {LARGEST_SEARCH_BYTES}, not {value!r}"
        )
    return value


@dataclass(frozen=True, slots=True)
class Task:
    """Go from ``start`` to ``goal`` (vertex indices) in ``graph``, knowing ``knowledge`` already."""

    graph: UGraph
    start: int
    goal: int
    knowledge: Knowledge = NO_KNOWLEDGE

    @classmethod
    def by_ids(cls, graph: UGraph, start: str, goal: str, knowledge: Knowledge = NO_KNOWLEDGE) -> Task:
        return cls(graph, graph.vertex(start, "start"), graph.vertex(goal, "goal"), knowledge)


@dataclass(frozen=True, slots=True)
class Decision:
    """The policy's answer in one configuration.

    - ``kind``: ``explore`` (walk ``path`` to a vertex whose switches are unknown and observe
      them there), ``goal`` (walk ``path`` to the goal: nothing left to learn can shorten it),
      ``arrived`` (already at the goal) or ``unreachable`` (stop: no path to the goal exists).
    - ``path``: vertex indices from the current vertex to the next decision point, inclusive.
    - ``cost``: the cost of ``path``.
    - ``expected_cost``: expected remaining cost from here under the policy (objective A: cost
      until the goal is reached or proven unreachable).
    - ``p_success``: probability, from here, that the goal is reached.
    """

    kind: DecisionKind
    path: tuple[int, ...]
    cost: float
    expected_cost: float
    p_success: float

    @property
    def target(self) -> int:
        return self.path[-1]


class Policy(Protocol):
    """A policy answers every configuration reachable by following it.

    Policies that search at every decision (the sampling planners') also take a keyword
    ``stop`` (:class:`CancelFlag`) and say so with a class attribute ``cancellable = True``
    (:func:`decide_with`); the others answer from a cache and need none."""

    def decide(self, config: Config) -> Decision:
        """The decision at ``config``; its position's incident switches must be known."""
        ...


@dataclass(frozen=True, slots=True)
class Plan:
    """A solved task: the policy, its value and provenance.

    ``expected_cost`` is the expected travel cost until the goal is reached or proven
    unreachable (objective A's measure), from the initial configuration, before the start's
    switches are observed; ``p_success`` the probability that the policy reaches the goal.
    ``objective`` names what the planner optimised: ``safe`` (the highest ``p_success``, then
    the lowest ``expected_cost``), ``A`` (the lowest ``expected_cost``), or another objective
    of :mod:`.objectives`; ``optimal`` says whether the plan is proven optimal for it over
    every policy of single-edge moves.  ``cost_if_success``: the expected cost in the worlds
    where the policy reaches the goal, where the planner computes it (``None`` otherwise).

    ``estimator`` names how ``expected_cost`` and ``p_success`` were obtained: ``exact`` (the
    exact planners: both are the policy's values), ``own-policy exact over N worlds`` (the
    policy itself simulated in every world, weighted), ``own-policy N episodes`` or ``optimistic
    rollouts N`` (Monte Carlo over sampled worlds of the policy itself); ``std_error`` and
    ``p_std_error`` are the standard errors of the two (0 where not sampled).  ``answered_by``:
    where a planner delegates (``auto``), the spec of the planner and per-decision work that
    answered (``exact:budget=200000``, ``ucto:rollouts=1000``); empty otherwise.
    """

    task: Task
    policy: Policy
    expected_cost: float
    p_success: float
    planner: str
    optimal: bool
    states_expanded: int
    objective: str = "A"
    cost_if_success: float | None = None
    estimator: str = "exact"
    std_error: float = 0.0
    p_std_error: float = 0.0
    answered_by: str = ""


@dataclass(frozen=True, slots=True)
class BudgetExceeded:
    """The planner stopped after ``states_expanded`` work units without a proven answer."""

    task: Task
    planner: str
    budget: int
    states_expanded: int
    lower_bound: float = 0.0
    notes: list[str] = field(default_factory=list)


PlanOutcome = Plan | BudgetExceeded


class CancelFlag:
    """A cooperative cancel for one planning call (issue 15).

    Whoever runs the call keeps the flag and may :meth:`set` it from any thread; the planner
    polls :meth:`is_set` in its loops (compiled kernels read ``array[0]``, so the flag works
    while they run without the GIL) and then raises :class:`~planner_svc.errors.Cancelled`.
    The core never sets it itself, so a plan's outcome still depends on its inputs alone: a
    cancelled call has no outcome, and whoever cancelled it records that it did.
    """

    __slots__ = ("array",)

    def __init__(self) -> None:
        import numpy as np  # (here, not at import: a plan on the Python search needs no numpy)

        self.array: np.ndarray = np.zeros(1, dtype=np.uint8)

    def set(self) -> None:
        self.array[0] = 1

    def is_set(self) -> bool:
        return bool(self.array[0])


_NO_STOP: list[np.ndarray] = []


def no_stop() -> np.ndarray:
    """The flag array compiled kernels poll when a call has no :class:`CancelFlag` (never set;
    made on first use: a plan on the Python search needs no numpy)."""
    if not _NO_STOP:
        import numpy as np

        _NO_STOP.append(np.zeros(1, dtype=np.uint8))
    return _NO_STOP[0]


def stop_array(stop: CancelFlag | None) -> np.ndarray:
    """What a compiled kernel polls: the flag's array, or :func:`no_stop`."""
    return no_stop() if stop is None else stop.array


def check_stop(stop: CancelFlag | None, where: str = "") -> None:
    """Raise :class:`~planner_svc.errors.Cancelled` if ``stop`` is set (Python loops call this)."""
    if stop is not None and stop.array[0]:
        raise Cancelled(f"planning stopped by a cancel{' (' + where + ')' if where else ''}")


def decide_with(policy: Policy, config: Config, stop: CancelFlag | None) -> Decision:
    """``policy.decide(config)``, passing ``stop`` to a policy that takes one (``cancellable``)."""
    if stop is not None and getattr(policy, "cancellable", False):
        return policy.decide(config, stop=stop)  # type: ignore[call-arg]
    return policy.decide(config)


class Planner(Protocol):
    """Every registered planner.

    ``budget`` counts work units (each planner's docstring names its unit: configurations
    expanded for the exact planners, sampled worlds simulated for the sampling planners); no
    option of a planner can make a call do more (see the README's "## Limits").  ``stop``: a
    cooperative cancel; once it is set the call raises :class:`~planner_svc.errors.Cancelled`
    soon (the planners poll it in every loop that can run long, compiled kernels included)."""

    name: str

    def plan(self, task: Task, budget: int | None = None, *, stop: CancelFlag | None = None) -> PlanOutcome:
        """Plan ``task`` within ``budget`` work units; raise ``Cancelled`` once ``stop`` is set."""
        ...


def require_observed(graph: UGraph, config: Config) -> None:
    """Raise :class:`InvalidRequest` unless every switch at ``config.pos`` is known."""
    missing = graph.incident[config.pos] & ~config.known
    if missing:
        names = [graph.switches[i].id for i in range(graph.n_switches) if missing >> i & 1]
        raise InvalidRequest(
            f"the status of switches {names} at {graph.vertex_ids[config.pos]!r} must be observed first"
        )


def start_outcomes(graph: UGraph, start: int, knowledge: Knowledge) -> list[tuple[float, Knowledge]]:
    """The possible knowledge after observing at ``start``, with probabilities (zero-probability
    outcomes omitted), in a fixed order: subsets of the newly observed switches by bit value."""
    return outcome_list(graph, graph.incident[start] & ~knowledge.known, knowledge)


def outcome_list(graph: UGraph, mask: int, knowledge: Knowledge) -> list[tuple[float, Knowledge]]:
    """Every status combination of the switches in ``mask`` with its probability (> 0)."""
    bits = [i for i in range(graph.n_switches) if mask >> i & 1]
    outcomes: list[tuple[float, Knowledge]] = [(1.0, knowledge)]
    for i in bits:
        p = graph.switches[i].p_open
        nxt: list[tuple[float, Knowledge]] = []
        for q, k in outcomes:
            if p < 1.0:
                nxt.append((q * (1.0 - p), Knowledge(k.known | 1 << i, k.on)))
            if p > 0.0:
                nxt.append((q * p, Knowledge(k.known | 1 << i, k.on | 1 << i)))
        outcomes = nxt
    return outcomes
