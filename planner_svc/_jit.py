"""Where numba keeps the planner's compiled kernels, and compiling them once, ahead, and saying so.

numba's ``cache=True`` writes machine code next to the source (``planning/__pycache__``) unless
``NUMBA_CACHE_DIR`` names another place, and it reads that variable once, when numba is first
imported.  A cache inside ``site-packages`` outlives ``pip uninstall`` and then shadows an
editable install of the same package (issue 13), so :func:`configure` points numba at the
user's cache directory before anything imports numba.  It runs when ``planner_svc`` is
imported (the one door every command, test and library user passes), so the planning core
itself never reads the environment.

Where (first match wins):

1. ``NUMBA_CACHE_DIR``, if the caller set it: respected as it is;
2. ``$PLANNER_SVC_CACHE_DIR/numba``;
3. the platform's user cache directory + ``planner-svc/numba``: ``$XDG_CACHE_HOME`` or
   ``~/.cache`` on Linux, ``~/Library/Caches`` on macOS, ``%LOCALAPPDATA%`` on Windows;
4. if that cannot be written (a read-only home, ``nobody`` in a container):
   ``<tempdir>/planner-svc-<uid>/numba``, never the package folder.

:func:`ensure_compiled` is for the commands that plan: if this install's kernels were never
compiled into that cache it says so on stderr ("compiling the planner's kernels, once: about
N s"), compiles them on small bundled maps, and leaves a stamp; planning time measured after it
never includes compilation.  ``planner-svc warmup`` calls it ahead (the Dockerfile does, at
build time).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, MutableMapping
from pathlib import Path
from typing import IO

from planner_svc import __version__

CACHE_ENV = "PLANNER_SVC_CACHE_DIR"
"""Overrides the user cache directory (numba's cache is its ``numba`` subfolder)."""

GROUPS: dict[str, tuple[str, tuple[str, ...]]] = {
    # group: (kernel source, planner specs that exercise every kernel of it on the examples)
    "exact": ("planning/kernels.py", ("exact",)),
    "sampling": (
        "planning/kernels_rollout.py",
        ("optimistic", "hop:samples=4", "oro:samples=4", "ucto:rollouts=20"),
    ),
}
"""Kernels compile per group: a first ``plan`` with the exact planner compiles only its own."""

COMPILE_SECONDS_GUESS = {"exact": 20.0, "sampling": 40.0}
"""What a first compile takes on a slow shared machine, when none was timed here before."""

_PLANNER_GROUPS = {"exact": ("exact",), "auto": ("exact", "sampling")}


def groups_for(planner_spec: str) -> tuple[str, ...]:
    """The kernel groups a planner spec uses (``exact``; the sampling planners; ``auto`` both)."""
    name = planner_spec.partition(":")[0].strip()
    return _PLANNER_GROUPS.get(name, ("sampling",))


def user_cache_dir(environ: MutableMapping[str, str], platform: str = sys.platform) -> Path:
    """planner-svc's cache directory for this user (not created here)."""
    override = environ.get(CACHE_ENV)
    if override:
        return Path(override)
    home = Path(environ.get("HOME") or environ.get("USERPROFILE") or Path.home())
    if platform == "win32":
        base = Path(environ.get("LOCALAPPDATA") or home / "AppData" / "Local")
    elif platform == "darwin":
        base = home / "Library" / "Caches"
    else:
        xdg = environ.get("XDG_CACHE_HOME", "")
        base = Path(xdg) if os.path.isabs(xdg) else home / ".cache"  # the XDG spec: relative is ignored
    return base / "planner-svc"


def _writable(path: Path) -> bool:
    probe = path / f".probe-{os.getpid()}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        os.close(os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
        os.unlink(probe)
    except OSError:
        return False
    return True


def _fallback_dir() -> Path:
    import tempfile  # (not at import: --help and --version stay light)

    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"planner-svc-{uid}" / "numba"


def configure(environ: MutableMapping[str, str] | None = None) -> Path:
    """Point numba's cache at the user cache directory (see the module docstring); returns it.

    Sets ``NUMBA_CACHE_DIR`` in ``environ`` (default ``os.environ``, so that child processes
    agree) unless it is already set; if numba was imported before planner-svc, its config is
    updated too (it read the variable at import)."""
    env = os.environ if environ is None else environ
    given = env.get("NUMBA_CACHE_DIR")
    if given:
        return Path(given)
    path = user_cache_dir(env) / "numba"
    if not _writable(path):
        path = _fallback_dir()
        path.mkdir(parents=True, exist_ok=True)
    env["NUMBA_CACHE_DIR"] = str(path)
    numba = sys.modules.get("numba")
    if numba is not None and environ is None:  # numba was first: it has read the variable already
        numba.config.CACHE_DIR = str(path)
    return path


def _package_dir() -> Path:
    return Path(__file__).resolve().parent


def kernels_key(group: str) -> str:
    """Changes whenever compiled code could: planner-svc, Python, numba, the kernels' sources and
    their folder (numba keys its cache by the source's path: another install compiles again)."""
    import hashlib
    from importlib.metadata import PackageNotFoundError, version

    try:
        numba_version = version("numba")
    except PackageNotFoundError:  # pragma: no cover - numba is a dependency
        numba_version = "?"
    h = hashlib.sha256(f"{__version__} {sys.version} {numba_version} {_package_dir()}".encode())
    h.update(group.encode())
    h.update((_package_dir() / GROUPS[group][0]).read_bytes())
    return h.hexdigest()[:16]


def _jit_disabled(environ: MutableMapping[str, str]) -> bool:
    return environ.get("NUMBA_DISABLE_JIT") == "1" or environ.get("PLANNER_SVC_NO_JIT") == "1"


def _stamp(cache: Path, group: str) -> Path:
    return cache / f"planner-svc-kernels-{group}-{kernels_key(group)}.json"


def _previous_seconds(cache: Path, group: str) -> float | None:
    import json

    best: tuple[float, float] | None = None
    for p in cache.glob(f"planner-svc-kernels-{group}-*.json"):
        try:
            sec = float(json.loads(p.read_text())["seconds"])
            mtime = p.stat().st_mtime
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if sec >= 1.0 and (best is None or mtime > best[0]):  # a compile, not a load
            best = (mtime, sec)
    return None if best is None else best[1]


def is_compiled(group: str, environ: MutableMapping[str, str] | None = None) -> bool:
    """Whether this install's kernels of ``group`` are in the cache already (or the JIT is off)."""
    env = os.environ if environ is None else environ
    return _jit_disabled(env) or _stamp(configure(env), group).is_file()


def compile_kernels(group: str, examples: tuple[str, ...] = ("figure2", "office")) -> None:
    """Compile (or load) every kernel of ``group``, by planning on the bundled examples."""
    _plan_examples(GROUPS[group][1], examples)
    _map_dijkstra()


def _map_dijkstra() -> None:
    """Call the compiled map-wide Dijkstra once, with the argument types the key graph passes:
    the examples are small enough to run it in Python (``keygraph.PY_DIJKSTRA_MAX_WORK``), and
    a large map's first plan must not compile it inside its planning time."""
    import numpy as np

    from planner_svc.planning.kernels import map_dijkstra

    map_dijkstra(
        np.array([0, 1, 1], dtype=np.int64),
        np.array([1], dtype=np.int64),
        np.array([1.0], dtype=np.float64),
        0,
        np.empty(2),
        np.empty(2, dtype=np.int64),
        np.zeros(2, dtype=np.bool_),
    )


def _plan_examples(specs: tuple[str, ...], examples: tuple[str, ...]) -> None:
    from planner_svc.model.mapfile import load_map
    from planner_svc.planning.base import Task
    from planner_svc.planning.registry import planner_from_spec

    folder = _package_dir() / "examples"
    for name, start, goal in (("figure2", "A", "B"), ("office", "lobby", "lab")):
        if name not in examples:
            continue
        graph = load_map(folder / f"{name}.json")
        task = Task.by_ids(graph, start, goal)
        for spec in specs:
            planner_from_spec(spec, seed=0).plan(task, None)


def prime(groups: tuple[str, ...], planner: str | None = None) -> None:
    """Load the kernels into this process (from the cache), and build what numba compiles in
    every process whatever its cache holds (``numba.typed.Dict``'s constructor, used by the exact
    search): a plan on Figure 2 with ``planner`` (its name, without options), else with each of
    the groups' planners.  Done before a planning clock starts, so that it times planning alone."""
    if planner is not None:
        name = planner.partition(":")[0].strip()
        name = "exact" if name == "auto" else name
        small = [s for _, specs in GROUPS.values() for s in specs if s.partition(":")[0] == name]
        _plan_examples((small[0] if small else name,), ("figure2",))
        _map_dijkstra()
        return
    for g in groups:
        compile_kernels(g, examples=("figure2",))


def ensure_compiled(
    groups: tuple[str, ...] = tuple(GROUPS),
    stream: IO[str] | None = None,
    *,
    planner: str | None = None,
    force: bool = False,
    clock: Callable[[], float] = time.perf_counter,
    environ: MutableMapping[str, str] | None = None,
) -> float | None:
    """Compile the kernels of ``groups`` into the cache if this install never did; returns the
    seconds it took, or None when there was nothing to do (compiled already, or the JIT is off).

    Says so on ``stream`` (default stderr) before and after.  ``force`` compiles (or loads)
    every group regardless, silently if it is cached already.  Either way the per-process part
    (:func:`prime`, for ``planner`` if given) is done on return, so that a clock started
    afterwards times planning alone."""
    env = os.environ if environ is None else environ
    if _jit_disabled(env):
        return None
    cache = configure(env)
    todo = [g for g in groups if force or not _stamp(cache, g).is_file()]
    if not todo:
        prime(groups, planner)
        return None
    out = sys.stderr if stream is None else stream
    cold = [g for g in todo if not _stamp(cache, g).is_file()]
    if cold:
        guess = sum(_previous_seconds(cache, g) or COMPILE_SECONDS_GUESS[g] for g in cold)
        print(
            f"compiling the planner's kernels, once: about {guess:.0f} s (cached in {cache})",
            file=out,
            flush=True,
        )
    total = 0.0
    for g in todo:
        t0 = clock()
        compile_kernels(g)
        seconds = clock() - t0
        total += seconds
        if g not in cold:
            continue  # forced, and cached already: that was a load, not a compile to remember
        import json

        try:
            _stamp(cache, g).write_text(
                json.dumps({"seconds": round(seconds, 3), "version": __version__}) + "\n"
            )
        except OSError as exc:
            print(f"warning: cannot write {_stamp(cache, g)}: {exc}", file=out, flush=True)
    if cold:
        print(f"kernels ready in {total:.1f} s", file=out, flush=True)
    prime(groups, planner)
    return total
