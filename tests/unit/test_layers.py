"""The layers, written down once and checked: every import of every module, including imports
inside functions, runs down the layer order, never up, and never round in a cycle.

::

    errors                          leaf: the error hierarchy and the code registry
    model                           the U-graph, map files and importers, knowledge
    planning                        one module per planner, the registry, bounds
    messages                        the msgspec wire types (a leaf above the map schema)
    fleet                           the pure engine: events in, decisions out
    adapters                        bus, record, trial, viz, security, evaluate, schemaform,
                                    schemagen, client, progress, outputs, _jit
    cli                             the command line: planner_svc/cli/ (every planner-svc
                                    command and the one run() wrapper), replay/ (the
                                    planner-replay tool), and planner_svc/__main__

A module may import its own layer or any layer below; a module of the core (``model``,
``planning``, ``fleet``, and the leaves) imports no threads, clock, environment, command line,
plotting or transport.  Among the adapters every package may import another as long as no
cycle forms.  Within a package, modules import each other without a cycle too.  An import hidden
inside a function to dodge a cycle is a cycle here, as it is at run time.

Only the command-line layer parses command lines: :mod:`argparse` is imported by
``planner_svc/cli/`` and by ``replay/cli.py`` alone.  The replay tool keeps its parser in its own
package (built on ``planner_svc.cli.common``'s parser and ``run`` wrapper) because
``planner_replay`` imports ``planner_svc`` and never the reverse: moving its parser into
``planner_svc/cli/`` would turn that arrow round.

The expected order comes from this docstring's table, not from the code under test; the test
reads the source with :mod:`ast`, so nothing is imported to check it.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("planner_svc", "replay")

LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "names"),
    ("model",),
    ("planning",),
    ("messages",),
    ("fleet",),
    (
        "bus",
        "record",
        "client",
        "trial",
        "viz",
        "evaluate",
        "schemaform",
        "schemagen",
        "_jit",
        "progress",
        "security",
        "outputs",
    ),
    ("cli", "replay", "__main__"),
)
"""Lowest first.  A unit is a sub-package or module of ``planner_svc`` (or ``replay``)."""

CORE = ("errors", "model", "planning", "messages", "fleet")

FORBIDDEN_IN_CORE = (
    "threading",
    "_thread",
    "concurrent",
    "multiprocessing",
    "asyncio",
    "time",
    "argparse",
    "matplotlib",
    "zenoh",
    "mcap",
    "socket",
    "subprocess",
    "signal",
    "logging",
)
"""Top-level modules the core never imports (the clock is ``time``; ``datetime`` is allowed
only for parsing dates in map files, never ``now``: see :func:`test_core_reads_no_clock_or_environment`)."""


@dataclass(frozen=True, slots=True)
class Import:
    module: str  # the importing module, dotted
    target: str  # the imported module, dotted (a name imported from a package counts as its module)
    line: int


def _modules() -> dict[str, tuple[Path, str]]:
    """Dotted module name -> (file, the package that relative imports start from)."""
    out: dict[str, tuple[Path, str]] = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
                base = ".".join(parts)
            else:
                base = ".".join(parts[:-1])
            out[".".join(parts)] = (path, base)
    return out


MODULES = _modules()


def _imports(name: str) -> Iterator[Import]:
    path, base = MODULES[name]
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    for node in ast.walk(tree):  # every import, at module level or inside a function
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield Import(name, alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = base.split(".")
                parts = parts[: len(parts) - node.level + 1]
                target = ".".join([*parts, node.module] if node.module else parts)
            else:
                target = node.module or ""
            yield Import(name, target, node.lineno)
            for alias in node.names:  # ``from planner_svc import messages`` imports a module
                if f"{target}.{alias.name}" in MODULES:
                    yield Import(name, f"{target}.{alias.name}", node.lineno)


IMPORTS = [imp for name in MODULES for imp in _imports(name)]
INTERNAL = [imp for imp in IMPORTS if imp.target.split(".")[0] in PACKAGES and imp.target in MODULES]


def unit(module: str) -> str | None:
    """The layer unit of a module (``planner_svc.fleet.engine`` -> ``fleet``); None for the
    package root ``planner_svc`` (its ``__init__`` holds only the version)."""
    parts = module.split(".")
    if parts[0] == "replay":
        return "replay"
    return parts[1] if len(parts) > 1 else None


RANK = {u: i for i, layer in enumerate(LAYERS) for u in layer}


def test_every_unit_has_a_layer() -> None:
    units = {unit(m) for m in MODULES} - {None}
    assert sorted(u for u in units if u not in RANK) == [], "add the new package to LAYERS"


def test_the_package_root_is_a_leaf() -> None:
    """The root imports only ``_jit`` (``from planner_svc import _jit``), which points numba's
    cache out of the package before any module imports numba: the one process-wide setting,
    read from the environment at import, for every command, test and library user."""
    root = [
        i
        for i in INTERNAL
        if i.module == "planner_svc" and i.target not in ("planner_svc", "planner_svc._jit")
    ]
    assert root == []


def test_no_upward_import() -> None:
    bad = []
    for imp in INTERNAL:
        src, dst = unit(imp.module), unit(imp.target)
        if src is None or dst is None:
            continue
        if RANK[dst] > RANK[src]:
            bad.append(f"{imp.module}:{imp.line} imports {imp.target} ({src} < {dst})")
    assert bad == []


def _cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one node (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(out)


def test_cycles_are_found() -> None:
    """The cycle finder itself, on graphs whose cycles are known."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"d"}, "d": {"c"}}) == [["a", "b"], ["c", "d"]]


def _parent(module: str) -> str:
    return module.rsplit(".", 1)[0]


def test_no_cycle_between_modules() -> None:
    """No module imports one that (through any chain) imports it back.  A package's
    ``__init__`` importing its own modules is not a cycle of theirs: Python runs the
    ``__init__`` first, so only a module importing its package's ``__init__`` back counts."""
    edges: dict[str, set[str]] = {}
    for imp in INTERNAL:
        if imp.target != imp.module and not imp.module.startswith(imp.target + "."):
            edges.setdefault(imp.module, set()).add(imp.target)
    assert _cycles(edges) == []


def test_no_cycle_between_units() -> None:
    edges: dict[str, set[str]] = {}
    for imp in INTERNAL:
        src, dst = unit(imp.module), unit(imp.target)
        if src is not None and dst is not None and src != dst:
            edges.setdefault(src, set()).add(dst)
    assert _cycles(edges) == []


@pytest.mark.parametrize("name", sorted(m for m in MODULES if unit(m) in CORE))
def test_the_core_imports_no_io(name: str) -> None:
    bad = [
        f"{imp.module}:{imp.line} imports {imp.target}"
        for imp in _imports(name)
        if imp.target.split(".")[0] in FORBIDDEN_IN_CORE
    ]
    assert bad == []


_CLOCK_OR_ENV = {
    "os": ("environ", "environb", "getenv", "putenv"),
    "datetime": ("now", "utcnow", "today"),
    "date": ("today",),
}


def test_core_reads_no_clock_or_environment() -> None:
    """No ``os.environ`` / ``os.getenv`` and no ``datetime.now()`` / ``date.today()`` in the
    core (``time`` is not imported at all, :data:`FORBIDDEN_IN_CORE`)."""
    bad = []
    for name in sorted(m for m in MODULES if unit(m) in CORE):
        path, _ = MODULES[name]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(node, ast.Attribute):
                continue
            base = node.value
            owner = (
                base.id
                if isinstance(base, ast.Name)
                else base.attr
                if isinstance(base, ast.Attribute)
                else ""
            )
            if node.attr in _CLOCK_OR_ENV.get(owner, ()):
                bad.append(f"{name}:{node.lineno} {owner}.{node.attr}")
    assert bad == []


def test_the_checker_sees_imports_inside_functions() -> None:
    """The walk finds a function-level import (the kind that hid the old cycles)."""
    src = "def f():\n    from planner_svc.bus import keys\n"
    found = [n for n in ast.walk(ast.parse(src)) if isinstance(n, ast.ImportFrom)]
    assert [n.module for n in found] == ["planner_svc.bus"]
    assert len(INTERNAL) > 100  # the tree's imports were read at all
    env = ast.parse("import os\nx = os.environ.get('A')\n")
    hits = [n.attr for n in ast.walk(env) if isinstance(n, ast.Attribute) and n.attr in _CLOCK_OR_ENV["os"]]
    assert hits == ["environ"]


ARGPARSE_ALLOWED = ("replay.cli",)
"""Modules outside the ``cli`` unit that may import :mod:`argparse` (see the module docstring)."""


def test_only_the_cli_layer_parses_command_lines() -> None:
    bad = [
        f"{imp.module}:{imp.line} imports argparse"
        for imp in IMPORTS
        if imp.target.split(".")[0] == "argparse"
        and unit(imp.module) != "cli"
        and imp.module not in ARGPARSE_ALLOWED
    ]
    assert bad == []
    users = {imp.module for imp in IMPORTS if imp.target == "argparse"}
    assert "planner_svc.cli.common" in users and "replay.cli" in users  # the check sees them at all
