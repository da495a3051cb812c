"""The pinned tool chain (tools/lock.py, constraints.txt).

The refresh itself (a scratch environment at the newest allowed versions) needs the
package index and minutes; `.ci/run` exercises exactly that code path on every run
through `make test-latest`. Here: the file format, the diff, and that the lock is
complete and consistent with pyproject.toml and with the environment the tests run in.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest
from packaging.requirements import Requirement

REPO = Path(__file__).resolve().parent.parent


def _load_lock() -> ModuleType:
    spec = importlib.util.spec_from_file_location("nav_tune_lock", REPO / "tools" / "lock.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


lock = _load_lock()
PINS: dict[str, str] = lock.parse_constraints(lock.CONSTRAINTS.read_text())
IN_LATEST = os.environ.get(lock.LATEST_ENV) == "1"


def _declared_requirements() -> list[Requirement]:
    with (REPO / "pyproject.toml").open("rb") as f:
        project = lock.tomllib.load(f)
    names = list(project["build-system"]["requires"]) + list(project["project"]["dependencies"])
    for extra in lock.EXTRAS.split(","):
        names += project["project"]["optional-dependencies"][extra]
    return [Requirement(n) for n in names]


def test_render_then_parse_round_trips_with_canonical_names() -> None:
    pins = {"numpy": "2.4.6", "scikit-build-core": "1.2.1", "pygments": "2.21.0"}
    text = lock.render_constraints(pins, "2026-12-20", "Python 3.11.7, linux-x86_64")
    assert text.splitlines()[4:] == [
        "numpy==2.4.6",
        "pygments==2.21.0",
        "scikit-build-core==1.2.1",
    ]
    assert lock.parse_constraints(text) == pins
    assert lock.parse_constraints("Scikit_Build.Core==1.2.1  # why\n") == {
        "scikit-build-core": "1.2.1"
    }


@pytest.mark.parametrize("line", ["numpy>=1.24", "numpy", "-e .", "numpy==2.4.6; x", "numpy ==2"])
def test_a_lock_holds_exact_pins_only(line: str) -> None:
    with pytest.raises(ValueError, match="line 2 is not an exact pin"):
        lock.parse_constraints("# header\n" + line + "\n")


def test_moved_names_every_change() -> None:
    old = {"numpy": "2.4.6", "mypy": "2.5.0", "gone": "1.0"}
    new = {"numpy": "2.5.0", "mypy": "2.5.0", "added": "0.1"}
    assert lock.moved(old, new) == ["numpy 2.4.6 → 2.5.0", "+added 0.1", "-gone 1.0"]
    assert lock.moved(old, old) == []


def test_every_declared_dependency_is_pinned_inside_its_range() -> None:
    """A dependency added to pyproject.toml without `make lock` fails here."""
    for req in _declared_requirements():
        if req.marker is not None and not req.marker.evaluate():
            continue  # e.g. tomli, only below Python 3.11
        name = lock.canonical(req.name)
        assert name in PINS, f"{req} is not pinned in constraints.txt: run `make lock`"
        assert req.specifier.contains(PINS[name], prereleases=True), (req, PINS[name])


@pytest.mark.skipif(IN_LATEST, reason="test-latest runs on the newest versions, not the pins")
def test_the_test_environment_holds_exactly_the_pinned_versions() -> None:
    """What pytest runs in is what constraints.txt says (the `make` set-up checked it too)."""
    venv = Path(sys.prefix)
    differences = [
        line for line in lock.moved(PINS, lock.installed(venv)) if not line.startswith("-")
    ]
    assert differences == []
    assert lock.check(venv) == 0


def test_check_reports_an_unpinned_or_moved_package(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    constraints = tmp_path / "constraints.txt"
    constraints.write_text("numpy==1.0\n")
    monkeypatch.setattr(lock, "CONSTRAINTS", constraints)
    monkeypatch.setattr(lock, "installed", lambda venv: {"numpy": "2.4.6", "extra": "1"})
    assert lock.check(tmp_path) == 1
    constraints.write_text("numpy==2.4.6\nextra==1\nonly-on-py310==3\n")
    assert lock.check(tmp_path) == 0  # a pin for a package absent here is fine


def test_write_atomically_replaces_the_whole_file(tmp_path: Path) -> None:
    target = tmp_path / "constraints.txt"
    target.write_text("old\n")
    lock.write_atomically(target, "new\n")
    assert target.read_text() == "new\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["constraints.txt"]
