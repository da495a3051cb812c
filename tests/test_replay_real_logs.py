"""Replays of the real autopilot logs in ../shared/data against their onboard filters.

The numbers are the agreement the README states; the bounds leave room for rounding,
not for a different result. Differences that remain are explained where they arise:
the ArduPilot copter43 log has its IMU logged at 25 Hz (the onboard EKF3 predicts with
400 Hz delta angles), and ArduPilot's height follows the barometer, ours the GPS.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.errors import NavTuneError
from nav_tune.parsers.ingest import ingest
from nav_tune.replay.run import run_replay
from nav_tune.smoother.run import run_smoother

from .conftest import shared_data

COPTER43 = ("ardupilot-copter43", "2023-07-06_10-12-18.bin")


def _summary(*parts: str, config: Path | None = None) -> dict[str, Any]:
    log = ingest([shared_data(*parts)])
    return run_replay(log, config).summary


def test_ardupilot_copter43_agrees_with_ekf3() -> None:
    s = _summary(*COPTER43)
    assert s["init"]["mode"] == "given"  # the log starts armed: from the onboard estimate
    assert 2400 < s["imu_samples"] < 2450
    for sensor in ("gps_position", "gps_velocity"):
        assert s["sensors"][sensor]["accepted"] == s["sensors"][sensor]["updates"] == 490
    onboard = s["vs_onboard"]
    assert onboard["horizontal_rms_m"] < 0.4
    assert onboard["vertical_rms_m"] < 0.2
    assert onboard["velocity_rms_mps"] < 0.4
    assert onboard["attitude_rms_deg"] < 3.0


@pytest.mark.parametrize(
    "name", ["sample_px4_events.ulg", "sample_logging_tagged_and_default_params.ulg"]
)
def test_px4_sitl_logs_agree_with_ekf2(name: str) -> None:
    s = _summary("px4-ulog", name)
    assert s["init"]["mode"] == "static"
    assert s["sensors"]["gps_position"]["rejected"] == 0
    onboard = s["vs_onboard"]
    assert onboard["position_rms_m"] < 0.05
    assert onboard["velocity_rms_mps"] < 0.05
    assert onboard["attitude_rms_deg"] < 0.3


def test_px4_log_without_gps_is_flagged_as_dead_reckoning() -> None:
    s = _summary("px4-ulog", "sample.ulg")
    assert any("dead reckoning" in w for w in s["warnings"])
    assert "gps_position" not in s["sensors"]


def test_a_log_with_a_2_hz_imu_is_flagged() -> None:
    s = _summary("ardupilot-forum", "sample.bin")
    assert any("too slow" in w for w in s["warnings"])


def test_an_imu_batch_stream_is_refused(tmp_path: Path) -> None:
    """ArduPilot's ISBH/ISBD batches are bursts, not a series the filter can integrate."""
    config = tmp_path / "batch.toml"
    config.write_text('[replay]\nimu_stream = "imu.3"\n', encoding="utf-8")
    log = ingest([shared_data(*COPTER43)])
    assert log["imu.3"].meta.get("segment") == "batch"
    with pytest.raises(NavTuneError, match="batch"):
        run_replay(log, config)


# Every autopilot log of ../shared/data but copter43, which test_smoother smooths (against
# EKF3) and the tests above replay: issue 16's "every log replays and smooths".
EVERY_LOG = [
    ("ardupilot-forum", "log_0036_mechanical_failure.bin"),
    ("ardupilot-forum", "sample.bin"),  # IMU logged at 2.6 Hz
    ("px4-ulog", "sample.ulg"),  # no GPS: dead reckoning
    ("px4-ulog", "sample_appended_multiple.ulg"),  # no GPS either
    ("px4-ulog", "sample_log_small.ulg"),  # 6 s; its first velocity and bias are indeterminate
    ("px4-ulog", "sample_logging_tagged_and_default_params.ulg"),
    ("px4-ulog", "sample_px4_events.ulg"),
    ("px4-ulog-fmuv5", "test.ulg"),
]
NO_GPS = {"sample.ulg", "sample_appended_multiple.ulg"}


@pytest.mark.parametrize("parts", EVERY_LOG, ids=lambda p: p[1])
def test_every_log_replays_and_smooths(parts: tuple[str, str]) -> None:
    """Guards a log that stops the replay or the smoother with an error: a log without GPS
    once had no keyframes to smooth on, an empty GPS a gate over rows it does not have, and
    a 6 s log a marginal GTSAM could not factorise. Each now gives an estimate whose
    position is finite wherever the filter ran, its weaknesses said in the warnings."""
    log = ingest([shared_data(*parts)], progress=False)
    replayed = run_replay(log)
    smoothed = run_smoother(log)
    for outcome in (replayed, smoothed):
        x = outcome.result.x[:, :3]
        assert len(x) > 0 and np.isfinite(x[-len(x) // 2 :]).all(), parts
    if parts[1] in NO_GPS:
        assert any("dead reckoning" in w for w in smoothed.summary["warnings"])
