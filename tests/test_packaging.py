"""Packaging guardrails of DESIGN.md: the stage folders import only as nav_tune.<stage>."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import nav_tune

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
# The stage folders, as pyproject.toml maps them into the package (the one list of them).
STAGES = tuple(
    target.split("/", 1)[1]
    for target in tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"][
        "scikit-build"
    ]["wheel"]["packages"]
    if "/" in target
)


@pytest.mark.parametrize("stage", STAGES)
def test_bare_stage_import_is_refused(stage: str) -> None:
    run = subprocess.run(
        [sys.executable, "-c", f"import {stage}"],
        cwd=REPO,
        capture_output=True,
        text=True,
        check=False,
    )
    assert run.returncode != 0
    assert f"must be imported as 'nav_tune.{stage}'" in run.stderr


def test_headers_ship_with_the_package() -> None:
    assert (Path(nav_tune.get_include()) / "nav_tune" / "framing.hpp").is_file()


def _imported(path: Path) -> set[str]:
    """The nav_tune modules ``path`` imports (``from nav_tune.replay import driver`` counts as
    ``nav_tune.replay.driver``), anywhere in the file."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module is not None:
            out.update(f"{node.module}.{alias.name}" for alias in node.names)
    return {m for m in out if m.startswith("nav_tune.")}


def _stage_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in STAGES else None


def test_the_core_package_imports_no_stage() -> None:
    """DESIGN.md: a stage imports only from the stages above it, and the core package
    (``nav_tune/`` but the commands, which sit on top of every stage) is above them all:
    what several stages share — the types, the metrics, the estimate file — lives there."""
    for path in sorted((REPO / "nav_tune").glob("*.py")):
        assert [m for m in _imported(path) if _stage_of(m)] == [], path.name


def test_the_smoother_uses_only_the_replays_entry_points() -> None:
    """The smoother runs the EKF as its initial guess through the replay's public modules
    (the driver, the configuration of a log), never through the replay's internals."""
    public = ("nav_tune.replay.driver", "nav_tune.replay.run.resolve_for_log")
    configuration = "nav_tune.replay.config."  # the shared configuration, until it moves
    for path in sorted((REPO / "smoother").glob("*.py")):
        used = [m for m in _imported(path) if _stage_of(m) == "replay"]
        assert [m for m in used if m not in public and not m.startswith(configuration)] == []
