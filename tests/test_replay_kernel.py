"""The two builds of the C++ EKF (baseline and x86-64-v3) and how the replay picks one."""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from nav_tune import _native
from nav_tune.cli import main
from nav_tune.errors import NavTuneError
from nav_tune.estimation import ReplayResult
from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.replay import driver, kernel
from nav_tune.replay.config import FilterConfig, resolve_config

SimLog = Callable[..., Log]


def _v3_module() -> ModuleType:
    if not _native.cpu_has_x86_64_v3():
        pytest.skip("this CPU has no x86-64-v3 instructions: only the baseline build runs")
    try:
        return importlib.import_module("nav_tune._native_x86_64_v3")
    except ImportError as exc:
        pytest.skip(f"the x86-64-v3 build is not installed ({exc})")


@pytest.fixture
def fresh_choice(monkeypatch: pytest.MonkeyPatch) -> Iterator[pytest.MonkeyPatch]:
    """The kernel choice re-read from the environment (and forgotten again after)."""
    kernel._selected.cache_clear()
    yield monkeypatch
    monkeypatch.undo()
    kernel._selected.cache_clear()


def _replay_on(choice: str, log: Log) -> ReplayResult:
    cfg = resolve_config(None, log.vehicle, origin=log.origin).config
    inputs = driver.replay_inputs(log, cfg)
    with kernel.forced(choice):
        assert kernel.name() == choice
        return driver.replay(inputs, cfg, driver.initial_state(log, inputs, cfg))


def test_auto_picks_the_x86_64_v3_build_where_it_runs(fresh_choice: pytest.MonkeyPatch) -> None:
    v3 = _v3_module()
    fresh_choice.delenv(kernel.ENV_VAR, raising=False)
    assert kernel.name() == kernel.X86_64_V3
    assert kernel.native() is v3


def test_baseline_forced_by_the_environment(fresh_choice: pytest.MonkeyPatch) -> None:
    fresh_choice.setenv(kernel.ENV_VAR, "baseline")
    assert kernel.name() == kernel.BASELINE
    assert kernel.native() is _native


def test_auto_falls_back_to_baseline_and_a_forced_v3_says_why(
    fresh_choice: pytest.MonkeyPatch,
) -> None:
    reason = "this CPU lacks the x86-64-v3 instructions (AVX2, FMA, BMI2)"
    fresh_choice.setattr(kernel, "_load_v3", lambda: reason)
    fresh_choice.setenv(kernel.ENV_VAR, "auto")
    assert kernel.name() == kernel.BASELINE
    kernel._selected.cache_clear()
    fresh_choice.setenv(kernel.ENV_VAR, "x86-64-v3")
    with pytest.raises(NavTuneError, match="lacks the x86-64-v3"):
        kernel.native()


def test_an_unknown_kernel_name_is_a_user_error(fresh_choice: pytest.MonkeyPatch) -> None:
    fresh_choice.setenv(kernel.ENV_VAR, "avx9000")
    with pytest.raises(NavTuneError, match="NAV_TUNE_KERNEL='avx9000': expected one of"):
        kernel.native()


def test_the_builds_agree_to_rounding_and_each_is_deterministic(simulated_log: SimLog) -> None:
    """Same equations, same order: fused multiply-adds move only the last bits."""
    _v3_module()
    assert kernel.available() == (kernel.BASELINE, kernel.X86_64_V3)
    log = simulated_log("fig17", 40.0)
    base = _replay_on("baseline", log)
    v3 = _replay_on("x86-64-v3", log)
    again = _replay_on("x86-64-v3", log)
    assert np.array_equal(v3.x, again.x) and np.array_equal(v3.p_diag, again.p_diag)
    assert np.array_equal(base.t_s, v3.t_s)
    np.testing.assert_allclose(v3.x, base.x, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(v3.p_diag, base.p_diag, rtol=1e-7, atol=1e-15)
    for name, inn in base.innovations.items():
        assert np.array_equal(inn.status, v3.innovations[name].status), name
    assert not np.array_equal(v3.x, base.x), "the x86-64-v3 build ran the baseline code"


def test_forced_restores_the_choice(fresh_choice: pytest.MonkeyPatch) -> None:
    fresh_choice.setenv(kernel.ENV_VAR, "baseline")
    with kernel.forced("auto"):
        assert kernel.name() in kernel.available()
    assert kernel.name() == kernel.BASELINE


def test_replay_summary_names_the_kernel(
    simulated_log: SimLog, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    fresh_choice: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    fresh_choice.setenv(kernel.ENV_VAR, "baseline")
    path = tmp_path / "log.mcap"
    save_log(simulated_log("fig16", 10.0), path)
    assert main(["replay", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["kernel"] == "baseline"


def test_to_native_builds_the_config_of_the_module_asked_for() -> None:
    """The builds' classes are distinct types: a config goes to the module it was made for."""
    cfg = FilterConfig()
    baseline = cfg.to_native(_native)
    assert type(baseline) is _native.EkfConfig
    _native.Ekf(baseline)  # accepted by the baseline build's filter
    assert type(cfg.to_native()) is kernel.native().EkfConfig
    assert FilterConfig.from_native(baseline) == FilterConfig.from_native(cfg.to_native())
