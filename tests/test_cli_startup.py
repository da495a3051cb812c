"""``nav-tune --help`` and ``--version`` import no heavy module (issue 12, part 4).

Each case runs in a fresh interpreter, which then lists the modules it has
loaded. The speed itself is shown by bench/bench_startup.py, not asserted here.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from nav_tune import cli

# Top-level packages that take from tens of milliseconds (numpy, rich) to seconds
# (scipy, gtsam) to import, and nav_tune's own modules that load them.
HEAVY = (
    "numpy", "scipy", "gtsam", "mcap", "mcap_ros2", "pymavlink", "pyulog", "pyubx2",
    "pynmeagps", "pyrtcm", "dpkt", "pymap3d", "pygeomag", "rich", "rerun", "pyarrow",
    "nav_tune._native", "nav_tune._native_x86_64_v3", "nav_tune.parsers", "nav_tune.replay",
    "nav_tune.smoother", "nav_tune.sim", "nav_tune.log", "nav_tune.estimation",
    "nav_tune.estimatefile", "nav_tune.metrics", "nav_tune.summary", "nav_tune.reports",
)  # fmt: skip

_CHILD = """
import contextlib, io, json, sys
from nav_tune.cli import main
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    try:
        main(sys.argv[1:])
    except SystemExit:
        pass
print(json.dumps(sorted(sys.modules)))
"""


def _modules_after(*argv: str) -> list[str]:
    """The modules a fresh interpreter holds after ``main(argv)``."""
    run = subprocess.run(
        [sys.executable, "-c", _CHILD, *argv],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    modules: list[str] = json.loads(run.stdout)
    return modules


def _heavy(modules: list[str]) -> list[str]:
    return [m for m in modules if any(m == h or m.startswith(h + ".") for h in HEAVY)]


@pytest.mark.parametrize("argv", [["--help"], ["--version"], []], ids=["help", "version", "bare"])
def test_start_up_imports_no_heavy_module(argv: list[str]) -> None:
    modules = _modules_after(*argv)
    assert "nav_tune.cli" in modules  # the child did run the command line
    assert _heavy(modules) == []


def test_a_command_imports_only_its_own_module() -> None:
    """``nav-tune simulate --help`` loads the simulator, and no other command."""
    modules = _modules_after("simulate", "--help")
    assert "nav_tune.commands.simulate" in modules and "numpy" in modules
    others = [f"nav_tune.commands.{name}" for name in cli.COMMANDS if name != "simulate"]
    assert [m for m in others if m in modules] == []
    assert not any(m == "gtsam" or m.startswith("gtsam.") for m in modules)


def test_the_guard_sees_a_heavy_import() -> None:
    """The guard itself works: a run that loads the replay stage is caught."""
    assert "nav_tune.replay.run" in _heavy(_modules_after("replay", "--help"))
