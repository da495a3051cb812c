"""``nav-tune tune`` and ``nav-tune latency`` on the command line: files, JSON keys, text."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

from nav_tune.commands import tune as tune_command
from nav_tune.log import Log
from nav_tune.logfile import save_log

from .test_tuning import CLEAN, KNOWS_NOTHING

SimLog = Callable[..., Log]


def _cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", *map(str, args)],
        capture_output=True, text=True, check=False, timeout=600,
    )  # fmt: skip


@pytest.fixture(scope="module")
def log_file(simulated_log: SimLog, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("tune_cli")
    path = folder / "aggressive.mcap"
    save_log(simulated_log("aggressive", 60.0, seed=5, **CLEAN), path)
    (folder / "start.toml").write_text(KNOWS_NOTHING, encoding="utf-8")
    return path


def test_tune_writes_a_configuration_replay_reads(log_file: Path) -> None:
    """`tune -o tuned.toml --json`: the JSON keys the issue names, and a TOML that `replay`
    takes as is — its errors against truth below the untuned start's."""
    tuned = log_file.parent / "tuned.toml"
    run = _cli(
        "tune", log_file, "--config", log_file.parent / "start.toml", "-o", tuned, "--json",
        "--compass", "none",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    out: dict[str, Any] = json.loads(run.stdout)
    for key in ("position_latency_s", "velocity_latency_s", "lever_arm_m",
                "position_sigma_m", "velocity_sigma_mps"):  # fmt: skip
        assert {"value", "ci95", "excited", "method"} <= set(out["gps"][key]), key
    for key in ("accel_sigma_mps2", "gyro_sigma_radps", "accel_bias_rw", "gyro_bias_rw"):
        assert key in out["imu"], key
    assert "heading_sigma_rad" in out["mag"] and "sigma_m" in out["sonar"]
    assert out["acls"]["gps.position_var_m2"]["method"] == "acls"
    assert len(out["acls"]["gps.position_var_m2"]["scale"]) == 3
    assert len(out["gps"]["lever_arm_m"]["value"]) == 3
    assert {"before", "after"} == set(out["validation"]["log"])
    assert isinstance(out["warnings"], list) and out["output"] == str(tuned)
    replay = _cli("replay", log_file, "--config", tuned, "--json")
    start = _cli("replay", log_file, "--config", log_file.parent / "start.toml", "--json")
    assert replay.returncode == 0 and start.returncode == 0, replay.stderr + start.stderr
    assert (
        json.loads(replay.stdout)["position_rms_m"]
        < 0.2 * json.loads(start.stdout)["position_rms_m"]
    )


def test_validate_replays_another_flight_with_both_configurations(
    log_file: Path, simulated_log: SimLog
) -> None:
    """`--validate OTHER`: the other flight of the vehicle replayed with the input and the
    tuned configuration, side by side; the tuned one is the better there too."""
    other = log_file.parent / "other.mcap"
    save_log(simulated_log("aggressive", 40.0, seed=6, **CLEAN), other)
    run = _cli(
        "tune", log_file, "--config", log_file.parent / "start.toml", "--validate", other,
        "--json", "--compass", "none",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    validation = json.loads(run.stdout)["validation"]
    assert set(validation) == {"log", str(other)}
    before, after = validation[str(other)]["before"], validation[str(other)]["after"]
    assert after["truth"]["position_rms_m"] < 0.2 * before["truth"]["position_rms_m"]


def test_tune_text_output_shows_the_tables(log_file: Path) -> None:
    run = _cli(
        "tune", log_file, "--config", log_file.parent / "start.toml", "--hold", "sonar.position_m",
        "--compass", "none",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    assert "tuned parameters" in run.stdout and "validation: log (input → tuned)" in run.stdout
    assert "gps.position_latency_s" in run.stdout and "sonar.position_m" not in run.stdout
    # The Allan and the autocovariance tables have rows (they once printed headers only).
    assert "allan.accel_noise_density" in run.stdout or "Allan deviation:" in run.stdout
    assert "acls.gps.position_var_m2" in run.stdout


def test_latency_json_has_the_three_methods(log_file: Path) -> None:
    """`latency --json`: {gps_position_latency_s, gps_velocity_latency_s: {value, ci95,
    excited}, methods: {likelihood, smoother, xcorr}, agree} — the issue's interface."""
    run = _cli("latency", log_file, "--config", log_file.parent / "start.toml", "--json")
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    for key in ("gps_position_latency_s", "gps_velocity_latency_s"):
        assert set(out[key]) == {"value", "ci95", "excited"}
        assert 0.0 <= out[key]["value"] <= 0.3
    assert set(out["methods"]) == {"likelihood", "smoother", "xcorr"}
    for method in out["methods"].values():
        assert set(method) == {"gps_position_latency_s", "gps_velocity_latency_s"}
    assert "profile" in out["methods"]["likelihood"]["gps_position_latency_s"]
    assert isinstance(out["agree"], bool)


def test_a_missing_log_is_one_clear_error(tmp_path: Path) -> None:
    run = _cli("tune", tmp_path / "nope.mcap")
    assert run.returncode == 2 and run.stderr.count("\n") == 1, run.stderr


def test_the_changed_keys_table_shows_a_matrix_by_rows() -> None:
    """A calibrated soft iron is a 3×3 key: the text table shows its rows (it once stopped
    `tune --compass` with an internal error after the fit, the TOML unwritten)."""
    soft = {"key": "mag.soft_iron", "unit": "", "before": ((1.0, 0.0, 0.0),) * 3,
            "after": [[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0]]}  # fmt: skip
    console = Console(width=200, record=True)
    console.print(tune_command._diff_table([soft]))
    assert "1.02, 0.01, 0; 0.01, 0.98, 0; 0, 0, 1" in console.export_text()
