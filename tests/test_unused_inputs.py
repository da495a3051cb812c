"""Nothing dropped silently: a measurement stream the replay cannot use gets a warning
with its count and the reason, and a start the onboard estimate cannot give falls back
(static alignment, or the GPS velocity's heading) and says so. Hand-built logs: each
stream written column by column with known values."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.log import FIX_2D, FIX_3D, Log, Origin, Stream
from nav_tune.parsers import ardupilot, ulog
from nav_tune.replay.run import run_replay

from .test_ardupilot import DataFlashWriter
from .test_ulog import ULogWriter

G = 9.80665
DURATION_S = 20.0
ORIGIN = Origin(47.0, 8.0, 500.0)


def _t(rate_hz: float, offset_s: float = 0.0) -> np.ndarray:
    n = int(DURATION_S * rate_hz)
    return np.round((np.arange(n) / rate_hz + offset_s) * 1e9).astype(np.int64) + 10**9


def _imu(vibration_mps2: float = 0.0) -> Stream:
    """100 Hz IMU, level, no rotation; ``vibration_mps2`` (1σ) makes it look in motion."""
    t = _t(100.0)
    rng = np.random.default_rng(7)
    shake = (
        rng.normal(0.0, vibration_mps2, (3, len(t))) if vibration_mps2 else np.zeros((3, len(t)))
    )
    cols: dict[str, Any] = {"t_ns": t}
    for i, a in enumerate("xyz"):
        cols[f"accel_{a}_mps2"] = (-G if a == "z" else 0.0) + shake[i]
        cols[f"gyro_{a}_radps"] = np.zeros(len(t))
    return Stream("imu", cols)


def _gps(
    *, fix: int = FIX_3D, vd: float = 0.0, vel: tuple[float, float] = (0.0, 0.0)
) -> tuple[Stream, Stream]:
    """5 Hz GPS at the origin moving at ``vel`` (N, E m/s), σ 0.5 m and 0.1 m/s."""
    t = _t(5.0, 0.003)
    n = len(t)
    t_s = (t - t[0]) * 1e-9
    pos: dict[str, Any] = {"t_ns": t, "lat_deg": np.full(n, ORIGIN.lat_deg),
                           "lon_deg": np.full(n, ORIGIN.lon_deg),
                           "height_m": np.full(n, ORIGIN.height_m),
                           "pn_m": vel[0] * t_s, "pe_m": vel[1] * t_s, "pd_m": np.zeros(n),
                           "fix_type": np.full(n, fix), "satellites": np.full(n, 12)}  # fmt: skip
    for a in "ned":
        pos[f"sigma_{a}_m"] = np.full(n, 0.5)
    v: dict[str, Any] = {"t_ns": t, "vn_mps": np.full(n, vel[0]), "ve_mps": np.full(n, vel[1]),
                         "vd_mps": np.full(n, vd), "latency_s": np.full(n, np.nan)}  # fmt: skip
    for a in "ned":
        v[f"sigma_v{a}_mps"] = np.full(n, 0.1)
    return Stream("gps_position", pos), Stream("gps_velocity", v)


def _log(*streams: Stream) -> Log:
    log = Log(origin=ORIGIN)
    for s in streams:
        log.add(s)
    return log


def _warnings(log: Log, config: Path | None = None) -> list[str]:
    warnings: list[str] = run_replay(log, config).summary["warnings"]
    return warnings


def test_gps_velocity_without_vertical_velocity_is_reported() -> None:
    """ArduPilot's GPA VV = 0 (no vertical velocity from the receiver) makes every vd NaN:
    the replay cannot form its 3-D update and says so, with the count."""
    pos, vel = _gps(vd=math.nan)
    s = run_replay(_log(_imu(), pos, vel)).summary
    assert "gps_velocity" not in s["sensors"]
    assert (
        "gps_velocity (100 samples) not used: no sample is usable (100 without a finite vd_mps)"
        in s["warnings"]
    )
    assert "gps_position" in s["sensors"]
    assert not any(w.startswith("gps_position") for w in s["warnings"])


def test_gps_with_2d_fixes_only_is_reported() -> None:
    pos, vel = _gps(fix=FIX_2D)
    warnings = _warnings(_log(_imu(), pos, vel))
    assert (
        "gps_position (100 samples) not used: no sample is usable "
        "(100 below the fix type 3 that [gps] min_fix_type asks for)"
    ) in warnings


def test_rangefinder_without_a_valid_echo_is_reported() -> None:
    t = _t(10.0)
    sonar = Stream(
        "sonar", {"t_ns": t, "range_m": np.full(len(t), 0.3), "valid": np.zeros(len(t), bool)}
    )
    warnings = _warnings(_log(_imu(), *_gps(), sonar))
    assert (
        "sonar (200 samples) not used: no sample is usable (200 flagged invalid by the sensor)"
        in warnings
    )


def test_disabled_sensor_is_reported(tmp_path: Path) -> None:
    t = _t(10.0)
    baro = Stream(
        "baro", {"t_ns": t, "pressure_pa": np.full(len(t), 95_000.0),
                 "temperature_c": np.full(len(t), 20.0)},
    )  # fmt: skip
    config = tmp_path / "nobaro.toml"
    config.write_text("[baro]\nenabled = false\n", encoding="utf-8")
    warnings = _warnings(_log(_imu(), *_gps(), baro), config)
    assert (
        "baro (200 samples) not used: [baro] enabled = false (set by the configuration file)"
        in warnings
    )


def _onboard_without_attitude() -> Stream:
    """An onboard estimate whose filter never aligned: positions, NaN attitude."""
    t = _t(10.0)
    n = len(t)
    cols: dict[str, Any] = {"t_ns": t}
    for c in ("pn_m", "pe_m", "pd_m", "vn_mps", "ve_mps", "vd_mps"):
        cols[c] = np.zeros(n)
    for c in ("qw", "qx", "qy", "qz"):
        cols[c] = np.full(n, np.nan)
    return Stream("onboard_estimate", cols)


def test_incomplete_onboard_estimate_falls_back_to_the_gps_heading() -> None:
    """In motion (a vibrating IMU) at 10 m/s on a course of 53.13° (6 m/s N, 8 m/s E):
    the onboard estimate has no attitude, so the start is the GPS velocity's."""
    log = _log(_imu(vibration_mps2=1.0), *_gps(vel=(6.0, 8.0)), _onboard_without_attitude())
    outcome = run_replay(log)
    s = outcome.summary
    assert s["init"]["source"] == "gps_velocity"
    assert s["init"]["mode"] == "given"
    fallback = s["init"]["fallback"]
    assert fallback.startswith(
        "the 'onboard_estimate' stream has no complete position and attitude inside the IMU "
        "data: initialised by the GPS velocity at"
    )
    assert fallback in s["warnings"]
    # the first GPS velocity at validity time (arrival 3 ms after the IMU's start); the
    # filter starts at the IMU sample that follows
    assert outcome.init.t_s == pytest.approx(0.003, abs=1e-6)
    assert s["init"]["t_s"] == pytest.approx(0.01, abs=1e-6)
    x0 = outcome.init.x
    yaw = math.degrees(math.atan2(2 * (x0[6] * x0[9] + x0[7] * x0[8]),
                                  1 - 2 * (x0[8] ** 2 + x0[9] ** 2)))  # fmt: skip
    assert yaw == pytest.approx(math.degrees(math.atan2(8.0, 6.0)), abs=1e-9)
    assert list(x0[3:6]) == [6.0, 8.0, 0.0]
    # level to the IMU's mean specific force over ±0.25 s (σ 1 m/s² / √50 ≈ 0.14 m/s²)
    roll = math.degrees(math.atan2(2 * (x0[6] * x0[7] + x0[8] * x0[9]),
                                   1 - 2 * (x0[7] ** 2 + x0[8] ** 2)))  # fmt: skip
    assert abs(roll) < 2.5


def test_explicit_onboard_start_that_cannot_be_had_falls_back(tmp_path: Path) -> None:
    config = tmp_path / "onboard.toml"
    config.write_text('[init]\nmode = "onboard"\n', encoding="utf-8")
    log = _log(_imu(), *_gps(), _onboard_without_attitude())
    s = run_replay(log, config).summary
    assert s["init"]["source"] == "static"
    assert s["init"]["fallback"].endswith(
        "initialised by static alignment (the data start at rest) instead"
    )
    assert s["init"]["fallback"] in s["warnings"]


def test_no_onboard_estimate_and_not_at_rest_falls_back() -> None:
    """Today's error ("does not start at rest and has no onboard estimate") is a start."""
    log = _log(_imu(vibration_mps2=1.0), *_gps(vel=(0.0, 10.0)))
    s = run_replay(log).summary
    assert s["init"]["source"] == "gps_velocity"
    assert s["init"]["fallback"].startswith(
        "the log does not start at rest and has no onboard estimate to start from"
    )


# ------------------------------------------------------------------ rangefinder orientation


def _rfnd_log(path: Path, *, orient: int | None, param: float | None) -> Path:
    """A DataFlash log of one rangefinder, 10 RFND samples of 1.5 m: with the Orient field
    (``orient``) or in the 3.4 layout without one; ``param``: RNGFND1_ORIENT."""
    w = DataFlashWriter()
    w.fmt("PARM", "QNf", "TimeUS,Name,Value")
    if orient is None:
        w.fmt("RFND", "QCC", "TimeUS,Dist1,Dist2")
    else:
        w.fmt("RFND", "QBCBB", "TimeUS,Instance,Dist,Stat,Orient")
    if param is not None:
        w.msg("PARM", TimeUS=1000, Name="RNGFND1_ORIENT", Value=param)
    for k in range(10):
        t = 1_000_000 + 100_000 * k
        if orient is None:
            w.msg("RFND", TimeUS=t, Dist1=1.5, Dist2=0)
        else:
            w.msg("RFND", TimeUS=t, Instance=0, Dist=1.5, Stat=4, Orient=orient)
    return w.save(path)


@pytest.mark.parametrize(
    ("orient", "param", "said_by"),
    [(0, 25.0, "RFND Orient"), (None, 0.0, "RNGFND1_ORIENT")],
)
def test_ardupilot_rangefinder_not_facing_down_is_not_a_height(
    tmp_path: Path,
    caplog: pytest.LogCaptureFixture,
    orient: int | None,
    param: float | None,
    said_by: str,
) -> None:
    """The logged Orient wins over the parameter; without it, RNGFNDn_ORIENT says."""
    with caplog.at_level(logging.WARNING):
        log = ardupilot.read_dataflash(
            _rfnd_log(tmp_path / "r.bin", orient=orient, param=param), lambda n: None
        )
    assert "sonar" not in log and "radar" not in log
    assert (
        f"rangefinder 1 (10 RFND samples) faces orientation 0 ({said_by}), not down (25): not used"
    ) in caplog.text


@pytest.mark.parametrize(
    ("orient", "param", "said"),
    [
        (25, None, "25 (MAV_SENSOR_ORIENTATION, RFND Orient; 25 = down)"),
        (None, 25.0, "25 (MAV_SENSOR_ORIENTATION, RNGFND1_ORIENT; 25 = down)"),
        (None, None, "25 (MAV_SENSOR_ORIENTATION, not logged: ArduPilot's default; 25 = down)"),
    ],
)
def test_ardupilot_downward_rangefinder_says_what_says_so(
    tmp_path: Path, orient: int | None, param: float | None, said: str
) -> None:
    log = ardupilot.read_dataflash(
        _rfnd_log(tmp_path / "r.bin", orient=orient, param=param), lambda n: None
    )
    assert log["sonar"].meta["orientation"] == said
    assert log["sonar"]["range_m"].tolist() == pytest.approx([1.5] * 10)


def test_px4_distance_sensor_not_facing_down_is_reported(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    w = ULogWriter()
    w.format(
        "distance_sensor",
        "uint64_t timestamp;uint32_t device_id;float min_distance;float max_distance;"
        "float current_distance;int8_t signal_quality;uint8_t type;uint8_t orientation;",
    )
    for k in range(4):  # a forward-facing (0) laser and a downward (25) one
        for multi_id, orientation in ((0, 0), (1, 25)):
            w.write("distance_sensor", multi_id, timestamp=1_000_000 + 100_000 * k,
                    current_distance=3.0, min_distance=0.1, max_distance=20.0,
                    signal_quality=100, type=0, orientation=orientation)  # fmt: skip
    with caplog.at_level(logging.WARNING):
        log = ulog.read(w.save(tmp_path / "d.ulg"), lambda n: None)
    assert "distance_sensor[0]: 4 samples facing orientation 0, not down (25): not used" in (
        caplog.text
    )
    assert len(log["sonar"]) == 4 and "sonar.1" not in log
