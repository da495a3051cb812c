"""Packaging guardrails of DESIGN.md: the stage folders import only as nav_tune.<stage>."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

import nav_tune

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("stage", ["parsers", "sim", "replay", "smoother", "reports"])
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
