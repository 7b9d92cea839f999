"""The one registry of planners: the CLI, the service, benchmarks and tests all look here.

``PLANNERS`` maps a name to a factory taking ``seed`` and the planner's options as keywords::

    get_planner("exact")                                   # the safe objective's optimum
    get_planner("exact", objective="A")                    # Qi & Poole's objective A
    get_planner("exact", objective="worst")                # minimax cost (objectives.py)
    get_planner("ucto", seed=7, rollouts=5000, condition="solvable")
    planner_from_spec("ucto:rollouts=5000,condition=solvable", seed=7)

==========  ==========================================================  =========================
name        what                                                        options
==========  ==========================================================  =========================
exact       optimal policy (proven); other objectives on small maps     objective, limit
optimistic  free-space assumption, replans at every observation         samples, plan_samples,
                                                                        condition
hop         hindsight optimisation, one-step lookahead                  samples, condition,
                                                                        enumerate_up_to, announce
oro         optimistic rollout, one-step lookahead                      samples, condition,
                                                                        enumerate_up_to,
                                                                        rollout_bias, announce
ucto        UCT with optimistic rollouts (anytime)                      rollouts, c_explore,
                                                                        condition, backup, widen,
                                                                        rollout_bias, announce, guard
auto        exact within ``exact_budget`` states, else ``fallback``     exact_budget, fallback,
                                                                        rollouts, condition
==========  ==========================================================  =========================

``condition="solvable"`` makes a sampling planner plan for worlds in which the goal is reachable
(objective B/C, the CTP literature's scoring); the default plans for the safe objective (the
highest P(success), then the lowest expected cost; equal to objective A where no agent can
strand itself, see :mod:`.safe`).

``announce``: 0 (default) announces the planner's own search estimate; ``N`` > 0 makes ``N``
episodes of the policy itself estimate the plan's expected cost and P(success) (every world,
exactly, when there are at most ``N``); the plan's ``estimator`` and ``std_error`` say which.

Every planner is deterministic for a given seed and budget.  Unknown names and options raise
:class:`~planner_svc.errors.InvalidRequest` (``seed`` too: it is the task's, never an option).

Work: every planner's ``plan(task, budget, *, stop=None)`` counts ``budget`` in its own work
unit (exact planners: configurations expanded; sampling planners: sampled worlds simulated per
decision).  Options that multiply work (``samples``, ``plan_samples``, ``rollouts``,
``enumerate_up_to``, ``announce``, ``auto``'s ``rollouts``) are clamped by the budget, not
refused: a decision never simulates more than ``budget`` worlds and a sampling planner's plan
job at most :data:`~planner_svc.planning.rollout.PLAN_DECISIONS` times that.  ``stop``
(:class:`~planner_svc.planning.base.CancelFlag`) is polled in every long loop, compiled kernels
included; once set the call raises :class:`~planner_svc.errors.Cancelled`.

At the request boundary (the engine's assign, ``planner-svc plan``) such an option is *refused*,
not clamped, when it is worth more than the configured maximum work (``max_work``:
``EngineConfig.max_budget``, ``serve --max-budget``, ``plan --max-budget``): the error is
:class:`~planner_svc.errors.LimitExceeded` naming ``max_budget`` and both values
(:func:`check_work_options`, :data:`WORK_OPTIONS`).

Memory: a planner that builds a search tree per decision (``ucto``, ``auto``'s ``ucto``
fallback) gets the service's bound on its bytes (``max_search_bytes``:
``EngineConfig.max_search_bytes``, ``serve --max-search-bytes``, ``plan --max-search-bytes``)
from :func:`planner_from_spec`; a full tree goes on searching without storing new nodes
(:func:`planner_svc.planning.uct.uct_search`), so no budget is refused for its memory.  The
same bound applies, separately, to the worlds every sampling planner (``optimistic``, ``hop``,
``oro``, ``ucto``, ``auto``) samples or enumerates at once, one byte per switch each: over it
the decision is refused, ``limit_exceeded`` naming ``max_search_bytes``, before the array
exists (:meth:`planner_svc.planning.rollout.KeyArrays.check_worlds`).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from importlib import import_module
from typing import Any

from planner_svc.errors import InvalidRequest, LimitExceeded
from planner_svc.planning.base import Planner


class _Lazy:
    """A planner class imported on first use (its module imports numpy and numba, which a plan
    on the exact planner's Python search never needs); ``inspect.signature`` sees the class's."""

    def __init__(self, module: str, name: str) -> None:
        self.module = module
        self.name = name

    def target(self) -> Callable[..., Planner]:
        factory: Callable[..., Planner] = getattr(import_module(self.module), self.name)
        return factory

    @property
    def __signature__(self) -> inspect.Signature:
        return inspect.signature(self.target())

    def __call__(self, *args: Any, **kwargs: Any) -> Planner:
        return self.target()(*args, **kwargs)

    def __repr__(self) -> str:
        return f"{self.module}.{self.name}"


def _exact(seed: int = 0, objective: str = "safe", limit: float | None = None) -> Planner:
    """``objective``: ``safe`` (the default: the highest P(success), then the lowest expected
    cost), ``A`` (alias ``expected``: the paper's lowest expected cost until the goal is reached
    or proven unreachable; on maps with one-way traps it may strand the agent),
    ``worst`` / ``worst-solvable`` (minimax), ``within`` (``limit``)."""
    del seed  # the exact planners draw nothing
    if objective in ("safe", "A", "expected"):
        from planner_svc.planning.exact import ExactPlanner

        if limit is not None:
            raise InvalidRequest("limit applies only to objective 'within'")
        return ExactPlanner("A" if objective == "expected" else objective)
    from planner_svc.planning.objectives import objective_planner

    return objective_planner(objective, limit)


def _auto(
    seed: int = 0,
    exact_budget: int = 200_000,
    fallback: str = "ucto",
    rollouts: int = 1000,  # auto.FALLBACK_ROLLOUTS (measured; auto.py)
    condition: str = "none",
    objective: str = "safe",
    max_search_bytes: int = 0,
) -> Planner:
    from planner_svc.planning.auto import AutoPlanner

    return AutoPlanner(
        seed,
        exact_budget,
        fallback,
        rollouts,
        condition,
        objective,
        get_planner("exact", objective=objective),
        max_search_bytes,
    )


PLANNERS: dict[str, Callable[..., Planner]] = {
    "exact": _exact,
    "optimistic": _Lazy("planner_svc.planning.optimistic", "OptimisticPlanner"),
    "hop": _Lazy("planner_svc.planning.hindsight", "HindsightPlanner"),
    "oro": _Lazy("planner_svc.planning.hindsight", "RolloutPlanner"),
    "ucto": _Lazy("planner_svc.planning.uct", "UCTPlanner"),
    "auto": _auto,
}


SAMPLING = ("optimistic", "hop", "oro", "ucto")
"""The planners whose work unit is a sampled world per decision (the others expand
configurations): a budget means a different amount of work for them (module doc)."""


def counts_worlds(spec: str) -> bool:
    """Whether the planner of ``spec`` (``name`` or ``name:options``) counts its budget in
    sampled worlds per decision rather than configurations expanded."""
    return spec.partition(":")[0].strip() in SAMPLING


def _worlds(value: int | float) -> int | float:
    return value


def _enumerated(k: int | float) -> int | float:
    """``enumerate_up_to=k`` enumerates up to 2^k worlds per decision (a huge ``k`` is compared
    without building its power)."""
    if k >= 64:
        return float("inf")
    return 2 ** int(k) if k >= 0 else 0


WORK_OPTIONS: dict[str, Callable[[int | float], int | float]] = {
    "samples": _worlds,
    "plan_samples": _worlds,
    "rollouts": _worlds,
    "announce": _worlds,
    "exact_budget": _worlds,
    "enumerate_up_to": _enumerated,
}
"""Planner options that set an amount of work, and the work units a value is worth (sampled
worlds, episodes, configurations; ``enumerate_up_to=k``: 2^k worlds)."""


def check_work_options(name: str, options: dict[str, Any], max_work: int) -> None:
    """Raise :class:`LimitExceeded` (bound ``max_budget``, with both values) if an option of
    ``options`` (of planner ``name``) is worth more than ``max_work`` work units
    (:data:`WORK_OPTIONS`).  Values that are not numbers are left to the planner's own checks
    (``invalid_request``)."""
    for key, value in options.items():
        worth = WORK_OPTIONS.get(key)
        if worth is None or isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if value != value:  # NaN is no amount of work: the planner refuses it
            continue
        units = worth(value)
        if units > max_work:
            extra = f": 2^{value} worlds per decision" if key == "enumerate_up_to" else ""
            what = f"planner option {key}={value} of {name!r}{extra}"
            raise LimitExceeded("max_budget", units, max_work, what)


def get_planner(name: str, *, seed: int = 0, objective: str | None = None, **options: Any) -> Planner:
    """A fresh planner called ``name`` with ``options``; raises :class:`InvalidRequest` for an
    unknown name, an unknown option or a bad option value.

    ``objective`` (``safe`` or ``A``) is the task's objective: given to the planner unless its
    options name one themselves (``exact:objective=worst``).
    """
    try:
        factory = PLANNERS[name]
    except KeyError:
        raise InvalidRequest(f"unknown planner {name!r}; choose one of {sorted(PLANNERS)}") from None
    takes_objective = "objective" in inspect.signature(factory).parameters
    if objective is not None and "objective" not in options and takes_objective:
        options["objective"] = objective
    try:
        inspect.signature(factory).bind(seed=seed, **options)
    except TypeError as exc:
        raise InvalidRequest(f"bad options for planner {name!r}: {exc}") from None
    return factory(seed=seed, **options)


def parse_value(text: str) -> Any:
    """An option value from text: int, float, ``none``/``true``/``false``, else the string."""
    low = text.lower()
    if low == "none":
        return None
    if low in ("true", "false"):
        return low == "true"
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    return text


def parse_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"name:key=value,key=value"`` -> ``(name, options)`` (keys in the order written)."""
    name, _, rest = spec.partition(":")
    options: dict[str, Any] = {}
    if rest:
        for item in rest.split(","):
            key, eq, value = item.partition("=")
            if not eq or not key.strip():
                raise InvalidRequest(f"bad planner option {item!r} in {spec!r}; expected key=value")
            options[key.strip().replace("-", "_")] = parse_value(value.strip())
    return name.strip(), options


SEARCH_TREES = ("ucto", "auto", "optimistic", "hop", "oro")
"""The planners whose decisions hold memory that a request's options scale, bounded by
``max_search_bytes``: a search tree (``ucto``, ``auto``'s fallback), which stops growing at
the bound, and sampled or enumerated worlds (every planner here), refused over it."""

MAX_SEARCH_BYTES = 1024**3
"""The default bound on one decision's search tree (``EngineConfig.max_search_bytes``, ``serve
--max-search-bytes``, ``plan --max-search-bytes``): 1 GiB."""


def planner_from_spec(
    spec: str,
    *,
    seed: int = 0,
    objective: str | None = None,
    max_work: int | None = None,
    max_search_bytes: int = 0,
) -> Planner:
    """The planner of ``spec`` (:func:`parse_spec`); an ``objective`` written in the spec wins
    over the task's ``objective``.  ``max_work``: refuse an option worth more work units
    (:func:`check_work_options`; ``None``: no check, the job's budget still clamps).
    ``max_search_bytes``: the bound on one decision's search tree and, separately, on the
    worlds it samples or enumerates at once, for the planners that hold them
    (:data:`SEARCH_TREES`; 0: none): the service's bound, which a spec cannot name
    (``invalid_request``, as ``seed``)."""
    name, options = parse_spec(spec)
    if max_work is not None:
        check_work_options(name, options, max_work)
    for key, whose in (("seed", "the task's seed"), ("max_search_bytes", "the service's bound")):
        if key in options:  # given by whoever runs the job: not an option
            raise InvalidRequest(
                f"bad options for planner {name!r}: {key!r} is not a planner option ({whose} is used)"
            )
    if "objective" in options:  # the spec names its own: the task's does not apply
        objective = options.pop("objective")
    if name in SEARCH_TREES:
        options["max_search_bytes"] = max_search_bytes
    return get_planner(name, seed=seed, objective=objective, **options)
