"""The best IMU stream: the replay takes the highest-rate usable IMU stream of the log,
says which and why in its summary, lets ``[replay] imu_stream`` override the choice, and
says which log setting would fix an IMU too slow for a faithful replay."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.cli import main
from nav_tune.log import Log, Origin, Stream
from nav_tune.logfile import save_log
from nav_tune.parsers.ingest import ingest
from nav_tune.replay.config import config_to_toml
from nav_tune.replay.driver import choose_imu_stream
from nav_tune.replay.run import resolve_for_log, run_replay
from nav_tune.tuning.run import for_other_log

from .conftest import shared_data

G = 9.80665


def _imu(name: str, rate_hz: float, *, gyro_nan: bool = False) -> Stream:
    """20 s of a level IMU at rest at ``rate_hz``; ``gyro_nan``: no gyro (as a batch of
    accelerometer samples only)."""
    t = np.round(np.arange(int(20 * rate_hz)) / rate_hz * 1e9).astype(np.int64) + 10**9
    n = len(t)
    cols: dict[str, Any] = {"t_ns": t}
    for a in "xyz":
        cols[f"accel_{a}_mps2"] = np.full(n, -G if a == "z" else 0.0)
        cols[f"gyro_{a}_radps"] = np.full(n, np.nan if gyro_nan else 0.0)
    return Stream(name, cols, {"source": f"{name} source"})


def _log(*streams: Stream, autopilot: str | None = None) -> Log:
    log = Log(origin=Origin(47.0, 8.0, 500.0))
    if autopilot is not None:
        log.vehicle = {"autopilot": {"type": autopilot}}
    for s in streams:
        log.add(s)
    return log


def test_the_highest_rate_stream_is_replayed_and_the_summary_says_why() -> None:
    outcome = run_replay(_log(_imu("imu", 25.0), _imu("imu.1", 200.0)))
    s = outcome.summary
    imu = s["imu_stream"]
    assert imu["name"] == "imu.1" and imu["source"] == "log"
    assert imu["rate_hz"] == pytest.approx(200.0, rel=1e-6)
    assert imu["why"] == (
        "the highest-rate continuous IMU stream (200.0 Hz; the others: imu 25.0 Hz (imu source))"
    )
    assert len(outcome.inputs.imu.t_s) == 4000  # 20 s at 200 Hz, not 500 at 25 Hz


def test_a_stream_without_gyro_is_not_usable_however_fast() -> None:
    choice = choose_imu_stream(_log(_imu("imu", 25.0), _imu("imu.1", 400.0, gyro_nan=True)))
    assert choice is not None and choice.stream == "imu"
    assert choice.candidates["imu.1"] == "0 usable samples"


def test_of_equally_fast_streams_the_first_is_replayed() -> None:
    choice = choose_imu_stream(_log(_imu("imu", 200.0), _imu("imu.1", 201.0)))
    assert choice is not None and choice.stream == "imu"  # 0.5 % faster: timing, not a better IMU


def _override(tmp_path: Path, stream: str) -> Path:
    config = tmp_path / "imu.toml"
    config.write_text(f'[replay]\nimu_stream = "{stream}"\n', encoding="utf-8")
    return config


def test_the_configuration_overrides_the_choice_and_is_told_what_it_costs(
    tmp_path: Path,
) -> None:
    log = _log(_imu("imu", 25.0), _imu("imu.1", 200.0))
    s = run_replay(log, _override(tmp_path, "imu")).summary
    assert s["imu_stream"]["name"] == "imu" and s["imu_stream"]["source"] == "file"
    assert s["imu_stream"]["why"] == (
        "named by [replay] imu_stream (the highest-rate continuous one: imu.1, 200.0 Hz)"
    )
    s = run_replay(log, _override(tmp_path, "imu.1")).summary
    assert s["imu_stream"]["why"] == "named by [replay] imu_stream"


def test_replay_smooth_and_tune_resolve_the_same_choice() -> None:
    """The smoother and the tuner resolve their configuration through resolve_for_log."""
    resolved = resolve_for_log(_log(_imu("imu", 25.0), _imu("imu.1", 200.0)), None)
    assert resolved.config.replay.imu_stream == "imu.1"
    assert resolved.sources["replay.imu_stream"] == "log"
    assert 'imu_stream = "imu.1"  # source: log' in config_to_toml(resolved)


def test_a_validation_log_replays_its_own_best_imu_unless_the_file_names_one(
    tmp_path: Path,
) -> None:
    tuned_on = _log(_imu("imu", 25.0), _imu("imu.1", 200.0))
    other = _log(_imu("imu", 100.0))  # has no imu.1
    resolved = resolve_for_log(tuned_on, None)
    assert for_other_log(resolved.config, resolved, other).replay.imu_stream == "imu"
    named = resolve_for_log(tuned_on, _override(tmp_path, "imu.1"))
    assert for_other_log(named.config, named, other).replay.imu_stream == "imu.1"


def _said(log: Log, path: Path, capsys: pytest.CaptureFixture[str]) -> list[str]:
    """The ``IMU stream`` lines ``nav-tune replay`` prints for ``log`` (saved at ``path``)."""
    save_log(log, path)
    assert main(["replay", str(path)]) == 0
    return [line for line in capsys.readouterr().out.splitlines() if line.startswith("IMU")]


def test_the_console_says_which_imu_stream_when_there_was_a_choice(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    two = _log(_imu("imu", 25.0), _imu("imu.1", 200.0))
    assert _said(two, tmp_path / "two.mcap", capsys) == [
        "IMU stream imu.1 at 200.0 Hz: the highest-rate continuous IMU stream (200.0 Hz; "
        "the others: imu 25.0 Hz (imu source))"
    ]
    assert _said(_log(_imu("imu", 200.0)), tmp_path / "one.mcap", capsys) == []


@pytest.mark.parametrize(
    ("autopilot", "setting"),
    [("ArduPilot", "LOG_BITMASK bit 19 (IMU_RAW)"), ("PX4", "SDLOG_PROFILE bit 1")],
)
def test_a_slow_autopilot_imu_names_the_log_setting_that_fixes_it(
    autopilot: str, setting: str
) -> None:
    warnings = run_replay(_log(_imu("imu", 25.0), autopilot=autopilot)).summary["warnings"]
    fix = [w for w in warnings if "faithful replay" in w]
    assert len(fix) == 1
    assert fix[0].startswith(
        "the log's IMU runs at 25.0 Hz, below the 100 Hz a faithful replay of the onboard "
        f"filter needs: log it at full rate next time ({autopilot}: {setting}"
    )
    if autopilot == "ArduPilot":  # the raw samples nav_tune reads, and the loop-rate IMU
        assert (
            "ACC/GYR messages, which nav_tune reads: the setting that gives a full-rate " in fix[0]
        )
        assert "LOG_BITMASK bit 18 (IMU_FAST) logs IMU at the main loop rate" in fix[0]


def test_a_fast_imu_or_a_simulated_log_gets_no_log_advice() -> None:
    for log in (_log(_imu("imu", 200.0), autopilot="PX4"), _log(_imu("imu", 25.0))):
        warnings = run_replay(log).summary["warnings"]
        assert not any("faithful replay" in w for w in warnings)


def test_copter43_replays_its_25_hz_imu_and_says_why_not_the_batches() -> None:
    """Its batches (INS_LOG_BAT_OPT 2) are accelerometer and gyro in turn: no continuous
    stretch, so the 25 Hz IMU, and the warning says no batch setting would help."""
    log = ingest([shared_data("ardupilot-copter43", "2023-07-06_10-12-18.bin")])
    s = run_replay(log).summary
    imu = s["imu_stream"]
    assert imu["name"] == "imu" and imu["rate_hz"] == pytest.approx(25.0, abs=0.1)
    assert imu["streams"]["imu.3"] == (
        "155,904 samples in batches at 1975.03 Hz (ISBH/ISBD): bursts, not a continuous "
        "series (153 batches of 0.518 s; one sensor's batches 0.7625 s apart; no stretch "
        "with accelerometer and gyro both continuous)"
    )
    assert "imu.3 155,904 samples" in imu["why"] and "imu.4" not in imu["streams"]
    fix = [w for w in s["warnings"] if "faithful replay" in w]
    assert len(fix) == 1 and "IMU_FAST" in fix[0]
    assert "no INS_LOG_BAT_MASK/INS_LOG_BAT_OPT setting gives a continuous series" in fix[0]
