"""What an install ships: every package, the licence, typed markers, entry points, examples.

The expected values come from the source tree (folders with ``__init__.py``), not from the
configuration under test."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
import tomllib
from pathlib import Path

import planner_replay

import planner_svc

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_every_package_folder_is_in_the_wheel() -> None:
    found = {
        ".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "planner_svc").rglob("__init__.py")
    } | {"planner_replay"}
    listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
    assert listed == found
    assert PYPROJECT["tool"]["setuptools"]["package-dir"] == {"planner_replay": "replay"}


def test_replay_installs_as_planner_replay_from_its_folder() -> None:
    assert Path(planner_replay.__file__).resolve().parent == ROOT / "replay"
    assert (ROOT / "replay" / "py.typed").is_file() and (ROOT / "planner_svc" / "py.typed").is_file()
    scripts = PYPROJECT["project"]["scripts"]
    assert scripts == {"planner-svc": "planner_svc.cli:main", "planner-replay": "planner_replay.cli:main"}


def test_licence_file_and_metadata_agree() -> None:
    text = (ROOT / "LICENSE").read_text()
    assert "Apache License" in text and "Version 2.0, January 2004" in text
    assert PYPROJECT["project"]["license"] == "Apache-2.0"
    assert PYPROJECT["project"]["license-files"] == ["LICENSE"]
    meta = importlib.metadata.metadata("planner-svc")
    assert meta["License-Expression"] == "Apache-2.0"
    assert any(
        c.startswith("Programming Language :: Python :: 3.11") for c in meta.get_all("Classifier") or []
    )


def test_bundled_examples_are_package_data() -> None:
    examples = ROOT / "planner_svc" / "examples"
    patterns = PYPROJECT["tool"]["setuptools"]["package-data"]["planner_svc"]
    for f in examples.iterdir():
        assert any(f.match(p.split("/")[-1]) for p in patterns if p.startswith("examples/")), f
    assert (examples / "README.md").read_text().count(".graph") >= 5  # each CTP file has its source


def test_python_m_entry_points() -> None:
    for mod, name in (("planner_svc", "planner-svc"), ("planner_replay", "planner-replay")):
        r = subprocess.run(
            [sys.executable, "-m", mod, "--version"], capture_output=True, text=True, check=False
        )
        assert r.returncode == 0 and name in r.stdout and planner_svc.__version__ in r.stdout, r


def test_help_and_version_import_nothing_heavy() -> None:
    code = (
        "import sys; from planner_svc import cli\n"
        "try:\n    cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = sorted(m for m in ('numba', 'numpy', 'networkx', 'zenoh', 'mcap', 'msgspec', 'yaml')"
        " if m in sys.modules)\n"
        "print('HEAVY', heavy)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "HEAVY []" in r.stdout, r.stdout
