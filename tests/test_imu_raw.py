"""ArduPilot's raw IMU samples (LOG_BITMASK bit 19, IMU_RAW: ``ACC``/``GYR``, or the older
``ACC1``/``GYR1``…) as a full-rate IMU stream (issue 16): hand-built logs with known
values and sample times decode to one stream per instance on the gyro's SampleUS times,
the accelerometer interpolated; a lost run of samples splits the stream and the gap is
reported, never replayed across; the choice prefers the raw stream to a 25 Hz IMU and
says what its samples are; a replay of a known yaw turn recovers the attitude."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings

from nav_tune.log import Log
from nav_tune.replay.driver import choose_imu_stream
from nav_tune.replay.run import run_replay

from .test_ardupilot import (
    DAMAGE_CUT,
    DAMAGE_EDITS,
    MODERN,
    OLD,
    T0_US,
    DataFlashWriter,
    _write_common,
    modern_writer,
    read,
    read_damaged,
)

# ArduPilot's layouts (AP_InertialSensor LogStructure): today's, with the instance field…
RAW_MODERN = {
    "ACC": ("QBQfff", "TimeUS,I,SampleUS,AccX,AccY,AccZ", ("s#sooo", "F-F000")),
    "GYR": ("QBQfff", "TimeUS,I,SampleUS,GyrX,GyrY,GyrZ", ("s#sEEE", "F-F000")),
}
# … and the older one message type per instance, without it.
RAW_OLD = {
    f"{kind}{n}": ("QQfff", f"TimeUS,SampleUS,{col}X,{col}Y,{col}Z")
    for kind, col in (("ACC", "Acc"), ("GYR", "Gyr"))
    for n in (1, 2)
}
GYRO_HZ, ACCEL_HZ = 1000.0, 500.0  # different rates, as a backend may sample them
GYRO_PERIOD_US, ACCEL_PERIOD_US = 1000, 2000
ACCEL_OFFSET_US = 300  # accel samples 300 µs after the gyro's: interpolation shows
LOG_DELAY_US = 150  # TimeUS − SampleUS: the sample is logged after it was taken
SPAN_US = 10_000_000  # the 10 s of _write_common


def _accel(t_s: np.ndarray, inst: int) -> np.ndarray:
    """Specific force written (m/s², n×3): a 0.5 Hz swing on x; y tells the instance."""
    n = len(t_s)
    return np.stack([0.5 * np.sin(math.pi * t_s), np.full(n, 0.2 + inst), np.full(n, -9.8)], 1)


def _gyro(t_s: np.ndarray, inst: int) -> np.ndarray:
    """Rate written (rad/s, n×3): a 0.5 Hz swing on z; x tells the instance."""
    n = len(t_s)
    return np.stack([np.full(n, 0.01 * (inst + 1)), np.zeros(n), 0.05 * np.cos(math.pi * t_s)], 1)


def _sample_us(period_us: int, offset_us: int = 0) -> np.ndarray:
    return T0_US + offset_us + np.arange(SPAN_US // period_us) * period_us


def _write_raw(
    w: DataFlashWriter, modern: bool, lost_gyro: slice = slice(0, 0), instances: int = 2
) -> None:
    """ACC and GYR of ``instances`` IMUs over the 10 s; ``lost_gyro``: gyro samples of
    instance 0 (by index) not written."""
    for inst in range(instances):
        for kind, period, offset, signal in (
            ("ACC", ACCEL_PERIOD_US, ACCEL_OFFSET_US, _accel),
            ("GYR", GYRO_PERIOD_US, 0, _gyro),
        ):
            t_us = _sample_us(period, offset)
            keep = np.ones(len(t_us), dtype=bool)
            if kind == "GYR" and inst == 0:
                keep[lost_gyro] = False
            values = signal((t_us - T0_US) * 1e-6, inst)
            col = kind[0] + kind[1:].lower()
            name = kind if modern else f"{kind}{inst + 1}"
            extra = {"I": inst} if modern else {}
            for t, v in zip(t_us[keep].tolist(), values[keep].tolist(), strict=True):
                w.msg(name, TimeUS=t + LOG_DELAY_US, SampleUS=t, **extra,
                      **{f"{col}{a}": x for a, x in zip("XYZ", v, strict=True)})  # fmt: skip


def _modern_raw_log(path: Path, lost_gyro: slice = slice(0, 0)) -> Path:
    w = modern_writer({**MODERN, **RAW_MODERN})
    _write_common(w, modern=True)
    _write_raw(w, modern=True, lost_gyro=lost_gyro)
    return w.save(path)


@pytest.fixture(scope="module")
def modern(tmp_path_factory: pytest.TempPathFactory) -> Log:
    return read(_modern_raw_log(tmp_path_factory.mktemp("raw") / "modern.bin"))


@pytest.fixture(scope="module")
def old(tmp_path_factory: pytest.TempPathFactory) -> Log:
    w = DataFlashWriter()
    for name, (fmt, cols) in {**OLD, **RAW_OLD}.items():
        w.fmt(name, fmt, cols)
    _write_common(w, modern=False)
    _write_raw(w, modern=False)
    return read(w.save(tmp_path_factory.mktemp("raw") / "old.bin"))


def _check_decoded(log: Log, name: str, inst: int, source: str) -> None:
    s = log[name]
    assert s.meta["segment"] == "raw samples" and s.meta["imu_instance"] == str(inst)
    assert s.meta["source"] == source and s.meta["continuous_stretches"] == "1"
    assert float(s.meta["sample_rate_hz"]) == pytest.approx(GYRO_HZ, rel=1e-9)
    assert float(s.meta["accel_rate_hz"]) == pytest.approx(ACCEL_HZ, rel=1e-9)
    assert float(s.meta["log_delay_s"]) == pytest.approx(LOG_DELAY_US * 1e-6, abs=1e-9)
    assert s.meta["samples"].startswith("raw sensor samples at 1000 Hz, before the INS")
    # Gyro samples inside the accelerometer's span: the first (T0) precedes the first
    # accelerometer sample (T0 + 300 µs), the last two follow the last (T0 + 9.9983 s).
    gyro_us = _sample_us(GYRO_PERIOD_US)[1:-1]
    np.testing.assert_array_equal(s.t_ns, gyro_us * 1000)  # SampleUS, not TimeUS
    t_s = (gyro_us - T0_US) * 1e-6
    # float32 storage; linear interpolation of a 0.5 Hz sine over 2 ms: < 3e-6 m/s²
    want_a, want_g = _accel(t_s, inst), _gyro(t_s, inst)
    for k, a in enumerate("xyz"):
        np.testing.assert_allclose(s[f"accel_{a}_mps2"], want_a[:, k], atol=5e-6)
        np.testing.assert_allclose(s[f"gyro_{a}_radps"], want_g[:, k], atol=1e-7)


def test_instanced_acc_gyr_decode_per_instance_on_the_gyro_sample_times(modern: Log) -> None:
    # imu, imu.1: the 50 Hz IMU of _write_common; no batches, so the raw streams follow.
    assert [s.name for s in modern.of_kind("imu")] == ["imu", "imu.1", "imu.2", "imu.3"]
    _check_decoded(modern, "imu.2", 0, "ACC/GYR")
    _check_decoded(modern, "imu.3", 1, "ACC/GYR")


def test_numbered_acc1_gyr1_of_older_firmware_decode_alike(old: Log) -> None:
    _check_decoded(old, "imu.2", 0, "ACC1/GYR1")
    _check_decoded(old, "imu.3", 1, "ACC2/GYR2")


def test_the_raw_stream_is_replayed_and_the_summary_says_what_it_is(modern: Log) -> None:
    choice = choose_imu_stream(modern)
    assert choice is not None and choice.stream == "imu.2"  # instance 0, the primary
    assert choice.rate_hz == pytest.approx(GYRO_HZ, rel=1e-9)
    assert choice.why.startswith(
        "the highest-rate continuous IMU stream (1000.0 Hz, raw sensor samples at 1000 Hz, "
        "before the INS low-pass and notch filters (LOG_BITMASK bit 19, IMU_RAW); raw "
        "samples carry the vibration the onboard filter's IMU did not"
    )
    assert "nav-tune tune" in choice.why and "imu 50.0 Hz (IMU)" in choice.why


def test_a_lost_run_of_gyro_samples_is_reported_and_not_replayed(tmp_path: Path) -> None:
    log = read(_modern_raw_log(tmp_path / "gap.bin", lost_gyro=slice(4000, 4020)))
    s = log["imu.2"]
    assert s.meta["continuous_stretches"] == "2"
    gap = (_sample_us(GYRO_PERIOD_US)[[3999, 4020]] * 1e-6).tolist()
    assert s.meta["gaps"] == f"{gap[0]:.3f}–{gap[1]:.3f} s"
    gyro_ns = _sample_us(GYRO_PERIOD_US) * 1000
    assert not np.isin(gyro_ns[4000:4020], s.t_ns).any()
    assert np.isin(gyro_ns[[3999, 4020]], s.t_ns).all()
    choice = choose_imu_stream(log)
    assert choice is not None and choice.stream == "imu.3"  # the other instance is whole
    assert choice.candidates["imu.2"].endswith(
        f"in 2 stretches with gaps between ({gap[0]:.3f}–{gap[1]:.3f} s)"
    )


def test_naming_the_raw_stream_keeps_the_vibration_note(modern: Log, tmp_path: Path) -> None:
    config = tmp_path / "named.toml"
    config.write_text('[replay]\nimu_stream = "imu.3"\n')
    why = run_replay(modern, config).summary["imu_stream"]["why"]
    assert why.startswith(
        "named by [replay] imu_stream (the highest-rate continuous one: imu.2, 1000.0 Hz); "
        "raw samples carry the vibration the onboard filter's IMU did not"
    )


# --------------------------------------------------------------- replay of a known motion

TURN_START_S, TURN_S, PEAK_RATE = 6.0, 3.0, 0.5  # rest 6 s (alignment), turn 3 s, rest 1 s
MOTION_S = 10.0


def _yaw_rate(t_s: np.ndarray) -> np.ndarray:
    """A smooth yaw turn (rad/s): PEAK_RATE · sin²(π (t − start)/TURN_S) while turning."""
    u = np.clip((t_s - TURN_START_S) / TURN_S, 0.0, 1.0)
    return PEAK_RATE * np.sin(math.pi * u) ** 2


def _yaw(t_s: np.ndarray) -> np.ndarray:
    """The yaw turned so far (rad): the integral of :func:`_yaw_rate`."""
    u = np.clip((t_s - TURN_START_S) / TURN_S, 0.0, 1.0)
    return PEAK_RATE * TURN_S * (u / 2 - np.sin(2 * math.pi * u) / (4 * math.pi))


def _motion_log(path: Path) -> Path:
    """A level vehicle turning about the vertical in place: ACC (specific force (0, 0, −g)
    throughout: no translation) at 1000 Hz, GYR at 1000 Hz, a 25 Hz IMU, and an onboard
    estimate (XKF1/XKQ at 10 Hz) holding the true attitude, to start the replay from."""
    w = modern_writer({name: MODERN[name] for name in ("MSG", "IMU", "XKF1", "XKQ")})
    for name, (fmt, cols, ids) in RAW_MODERN.items():
        w.fmt(name, fmt, cols)
        w.fmtu(name, *ids)
    w.msg("MSG", TimeUS=T0_US, Message="ArduCopter V4.3.6 (0c5e999c)")
    t_us = T0_US + np.arange(int(MOTION_S * 1000)) * 1000
    rate = _yaw_rate((t_us - T0_US) * 1e-6)
    for t, r in zip(t_us.tolist(), rate.tolist(), strict=True):
        w.msg("GYR", TimeUS=t + 100, I=0, SampleUS=t, GyrX=0.0, GyrY=0.0, GyrZ=r)
        w.msg("ACC", TimeUS=t + 400, I=0, SampleUS=t + 300, AccX=0.0, AccY=0.0, AccZ=-9.80665)
        if (t - T0_US) % 40_000 == 0:
            w.msg("IMU", TimeUS=t + 500, I=0, GyrZ=r, AccZ=-9.80665, GHz=1000, AHz=1000)
        if (t - T0_US) % 100_000 == 0:
            yaw = float(_yaw(np.array([(t - T0_US) * 1e-6]))[0])
            w.msg("XKF1", TimeUS=t + 600, C=0, Yaw=math.degrees(yaw))
            w.msg("XKQ", TimeUS=t + 600, C=0, Q1=math.cos(yaw / 2), Q4=math.sin(yaw / 2))
    return w.save(path)


def _euler(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (rad) of body→NED Hamilton quaternions (n×4, scalar first)."""
    w, x, y, z = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def test_a_replay_of_raw_samples_follows_a_known_yaw_turn(tmp_path: Path) -> None:
    log = read(_motion_log(tmp_path / "turn.bin"))
    config = tmp_path / "onboard.toml"
    config.write_text('[init]\nmode = "onboard"\n')  # no GPS or magnetometer to align with
    outcome = run_replay(log, config)
    assert outcome.init.source == "onboard"
    imu = outcome.summary["imu_stream"]
    assert imu["name"] == "imu.1" and imu["rate_hz"] == pytest.approx(1000.0, rel=1e-9)
    assert "imu 25.0 Hz (IMU)" in imu["why"] and "raw sensor samples" in imu["why"]
    assert not any("faithful replay" in w for w in outcome.summary["warnings"])
    result = outcome.result
    # Replay seconds → seconds since the first sample written (the raw stream's clock).
    t0_s = log["imu.1"].t_ns[0] * 1e-9 - outcome.inputs.imu.t_s[0] - T0_US * 1e-6
    t_s = result.t_s + t0_s
    roll, pitch, yaw = _euler(result.x[:, 6:10])
    assert float(_yaw(np.array([MOTION_S]))[0]) == pytest.approx(0.75)  # the turn, rad
    assert t_s[0] < TURN_START_S and t_s[-1] > TURN_START_S + TURN_S
    # 1000 Hz raw samples: 4e-8 rad in this run; the 25 Hz IMU replayed instead: 2.7e-4 rad
    np.testing.assert_allclose(np.unwrap(yaw), _yaw(t_s), atol=1e-5)
    assert float(np.max(np.abs(roll))) < 1e-3 and float(np.max(np.abs(pitch))) < 1e-3


# ------------------------------------------------------------------------------ property


@pytest.fixture(scope="module")
def turn_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return _motion_log(tmp_path_factory.mktemp("raw") / "turn.bin").read_bytes()[:200_000]


@settings(max_examples=30, deadline=None)
@given(edits=DAMAGE_EDITS, cut=DAMAGE_CUT)
def test_property_damaged_acc_gyr_give_only_gap_free_stretches(
    tmp_path_factory: pytest.TempPathFactory,
    turn_bytes: bytes,
    edits: list[tuple[int, str]],
    cut: float | None,
) -> None:
    """Damaged ACC/GYR messages: never an exception; a raw stream holds finite samples
    at strictly increasing times, broken only where it lists a gap."""
    log = read_damaged(tmp_path_factory, turn_bytes, edits, cut)
    for s in [] if log is None else log.of_kind("imu"):
        if s.meta.get("segment") != "raw samples":
            continue
        assert np.all(np.diff(s.t_ns) > 0)
        for c in s.columns:
            assert np.all(np.isfinite(s[c]))
        gaps = s.meta["gaps"].split("; ") if s.meta["gaps"] else []
        assert (
            int(s.meta["continuous_stretches"]) == len(gaps) + 1 or "gaps in all" in s.meta["gaps"]
        )
