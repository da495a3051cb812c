"""Continuous IMU series from ArduPilot's ISBH/ISBD batches (issue 16): the stretches
where accelerometer and gyro batches are both continuous, on the gyro's time base, are
recovered from hand-built logs with the values and times written; gaps split them and
are reported; the replay takes them only as one stretch covering the flight; ArduPilot's
own layout (one sensor at a time, as the real copter43 log shows) gives none."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_tune.errors import NavTuneError
from nav_tune.log import Log
from nav_tune.parsers.imu_batches import continuous_stretches
from nav_tune.replay.driver import choose_imu_stream
from nav_tune.replay.run import run_replay

from .test_ardupilot import (
    BATCH_MUL,
    MODERN,
    T0_US,
    _write_common,
    modern_writer,
    read,
)

RATE_HZ = 400.0
PERIOD_US = 2500  # 1 / RATE_HZ
COUNT = 64  # samples per batch (two ISBD chunks of 32)
BATCHES = 63  # per sensor: 63 × 64 samples at 400 Hz = 10.08 s, the 10 s of _write_common
ACCEL_OFFSET_US = 1250  # accel samples half a period after the gyro's: interpolation shows


def _accel(t_s: np.ndarray) -> np.ndarray:
    """The specific force written (m/s², n×3): a 0.5 Hz swing on x, constant y and z."""
    return np.stack(
        [0.5 * np.sin(math.pi * t_s), np.full(len(t_s), 0.2), np.full(len(t_s), -9.8)], axis=1
    )


def _gyro(t_s: np.ndarray) -> np.ndarray:
    """The rate written (rad/s, n×3): a 0.5 Hz swing on z."""
    zeros = np.zeros(len(t_s))
    return np.stack([zeros + 0.01, zeros, 0.05 * np.cos(math.pi * t_s)], axis=1)


def _sample_us(kind: int, m: np.ndarray) -> np.ndarray:
    """Boot time (µs) of sample m of a sensor's batches laid end to end."""
    return T0_US + m * PERIOD_US + (ACCEL_OFFSET_US if kind == 0 else 0)


def _batch_log(
    path: Path,
    lost: frozenset[tuple[int, int, int]] = frozenset(),
    batches: int = BATCHES,
    option: int = 2,
) -> Path:
    """The 10 s log of test_ardupilot plus ``batches`` accelerometer and gyro batches each
    that abut (batch n + 1 starts one period after batch n ends) and cover the same time.
    ``lost``: the (type, batch, chunk)s whose ISBD is not written (a gap of 32 samples);
    ``option``: INS_LOG_BAT_OPT."""
    w = modern_writer(MODERN)
    _write_common(w, modern=True)
    w.msg("PARM", TimeUS=T0_US, Name="INS_LOG_BAT_OPT", Value=float(option))
    n = 0
    for j in range(batches):
        for kind, signal in ((0, _accel), (1, _gyro)):
            m = j * COUNT + np.arange(COUNT)
            t_us = _sample_us(kind, m)
            raw = np.round(signal((t_us - T0_US) * 1e-6) * BATCH_MUL[kind]).astype(int)
            w.msg("ISBH", TimeUS=int(t_us[-1]) + 5000, N=n, type=kind, instance=0,
                  mul=BATCH_MUL[kind], smp_cnt=COUNT, SampleUS=int(t_us[0]),
                  smp_rate=RATE_HZ)  # fmt: skip
            for seq in range(2):
                if (kind, j, seq) in lost:
                    continue
                chunk = raw[seq * 32 : (seq + 1) * 32]
                w.msg("ISBD", TimeUS=int(t_us[-1]) + 6000 + seq, N=n, seqno=seq,
                      x=chunk[:, 0].tolist(), y=chunk[:, 1].tolist(),
                      z=chunk[:, 2].tolist())  # fmt: skip
            n += 1
    return w.save(path)


@pytest.fixture(scope="module")
def continuous(tmp_path_factory: pytest.TempPathFactory) -> Log:
    return read(_batch_log(tmp_path_factory.mktemp("isb") / "continuous.bin"))


@pytest.fixture(scope="module")
def gappy(tmp_path_factory: pytest.TempPathFactory) -> Log:
    return read(
        _batch_log(tmp_path_factory.mktemp("isb") / "gap.bin", lost=frozenset({(0, 30, 1)}))
    )


def _gyro_indices(first: int, last: int) -> np.ndarray:
    return np.arange(first, last + 1)


def test_continuous_batches_become_one_series_on_the_gyro_times(continuous: Log) -> None:
    batch, series = continuous["imu.2"], continuous["imu.3"]
    assert batch.meta["segment"] == "batch" and batch.meta["continuous_stretches"] == "1"
    assert batch.meta["batches"] == str(2 * BATCHES)
    assert float(batch.meta["batch_length_s"]) == pytest.approx((COUNT - 1) / RATE_HZ, abs=1e-3)
    assert float(batch.meta["batch_gap_s"]) == pytest.approx(1 / RATE_HZ, rel=1e-3)  # abut
    assert series.meta["segment"] == "continuous batches" and series.meta["gaps"] == ""
    assert series.meta["samples"].startswith("post-filter samples")
    # Gyro samples 1 … 4031: the first (0) comes before the first accelerometer sample.
    i = _gyro_indices(1, BATCHES * COUNT - 1)
    np.testing.assert_array_equal(series.t_ns, _sample_us(1, i) * 1000)
    t_s = (_sample_us(1, i) - T0_US) * 1e-6
    quantum = 0.5 / BATCH_MUL[0] + 1e-5  # int16 rounding of raw · mul, plus interpolation
    for k, a in enumerate("xyz"):
        np.testing.assert_allclose(series[f"accel_{a}_mps2"], _accel(t_s)[:, k], atol=quantum)
        np.testing.assert_allclose(
            series[f"gyro_{a}_radps"], _gyro(t_s)[:, k], atol=0.5 / BATCH_MUL[1] + 1e-12
        )


def test_continuous_batches_are_replayed_at_their_rate_and_the_summary_says_why(
    continuous: Log,
) -> None:
    outcome = run_replay(continuous)
    imu = outcome.summary["imu_stream"]
    assert imu["name"] == "imu.3" and imu["source"] == "log"
    assert imu["rate_hz"] == pytest.approx(RATE_HZ, rel=1e-9)
    assert imu["why"].startswith(
        "the highest-rate continuous IMU stream (400.0 Hz; the others: imu 50.0 Hz (IMU); "
    )
    assert "imu.3" not in imu["why"] and "post-filter samples" in imu["streams"]["imu.3"]
    assert len(outcome.inputs.imu.t_s) == BATCHES * COUNT - 1
    assert not any("faithful replay" in w for w in outcome.summary["warnings"])


def test_a_lost_chunk_splits_the_series_and_the_gap_is_reported(gappy: Log) -> None:
    series = gappy["imu.3"]
    assert series.meta["continuous_stretches"] == "2"
    # Accelerometer samples 1952 … 1983 are lost: gyro 1 … 1951 and 1985 … 4031 remain,
    # those inside the accelerometer's continuous runs (1250 µs after each gyro sample).
    i = np.concatenate([_gyro_indices(1, 1951), _gyro_indices(1985, BATCHES * COUNT - 1)])
    np.testing.assert_array_equal(series.t_ns, _sample_us(1, i) * 1000)
    gap_s = (_sample_us(1, np.array([1951, 1985])) * 1000 * 1e-9).tolist()  # as the meta
    assert series.meta["gaps"] == f"{gap_s[0]:.3f}–{gap_s[1]:.3f} s"
    assert np.all(np.isfinite(series["accel_x_mps2"]))  # never interpolated across the gap
    choice = choose_imu_stream(gappy)
    assert choice is not None and choice.stream == "imu"  # the 50 Hz IMU, not the pieces
    assert choice.candidates["imu.3"].endswith(
        f"in 2 stretches with gaps between ({gap_s[0]:.3f}–{gap_s[1]:.3f} s)"
    )


def test_many_gaps_are_counted_after_the_first_five(tmp_path: Path) -> None:
    lost = frozenset((1, j, 0) for j in range(2, 30, 4))  # 7 gyro chunks
    gaps = read(_batch_log(tmp_path / "gaps.bin", lost=lost))["imu.3"].meta["gaps"].split("; ")
    assert len(gaps) == 6 and gaps[-1] == "… 7 gaps in all"
    first = (_sample_us(1, np.array([2 * COUNT - 1, 2 * COUNT + 32])) * 1000 * 1e-9).tolist()
    assert gaps[0] == f"{first[0]:.3f}–{first[1]:.3f} s"


def test_naming_a_series_with_gaps_is_refused_with_the_gaps(gappy: Log, tmp_path: Path) -> None:
    config = tmp_path / "imu.toml"
    config.write_text('[replay]\nimu_stream = "imu.3"\n', encoding="utf-8")
    with pytest.raises(NavTuneError, match=r"continuous only in 2 stretches \(gaps: 104\.87"):
        run_replay(gappy, config)


def test_one_stretch_over_part_of_the_flight_is_not_spliced_in(tmp_path: Path) -> None:
    log = read(_batch_log(tmp_path / "part.bin", batches=30))  # 4.8 s of the 10 s
    choice = choose_imu_stream(log)
    assert choice is not None and choice.stream == "imu"
    assert choice.candidates["imu.3"] == (
        "400.0 Hz (ISBH/ISBD continuous stretches (imu.2); post-filter samples (INS_*_FILTER "
        "low-pass and notches applied) at the backend rate (INS_LOG_BAT_OPT 2)) over 4.8 s of "
        "the 10.0 s the IMU covers"
    )


def test_pre_and_post_filter_batches_are_not_merged(tmp_path: Path) -> None:
    """INS_LOG_BAT_OPT bit 2: two batches of one sensor per time, which ISBH does not tell
    apart, so no continuous series is made from them."""
    log = read(_batch_log(tmp_path / "prepost.bin", batches=4, option=4))
    assert "imu.3" not in log and log["imu.2"].meta["continuous_stretches"] == "0"
    assert (
        log["imu.2"].meta["samples"]
        == "pre- and post-filter batches of each sensor (INS_LOG_BAT_OPT 4)"
    )


def test_alternating_batches_as_ardupilot_writes_them_give_no_series(tmp_path: Path) -> None:
    """ArduPilot's batch sampler logs accel then gyro, one after the other: no time has both."""
    t_ns = np.arange(2 * COUNT, dtype=np.int64) * PERIOD_US * 1000
    is_gyro = np.arange(2 * COUNT) >= COUNT
    stretches = continuous_stretches(t_ns, is_gyro, np.ones((2 * COUNT, 3)), np.full(128, 400.0))
    assert len(stretches.t_ns) == 0 and stretches.spans_ns.shape == (0, 2)


@st.composite
def _layouts(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batches of either sensor at arbitrary starts (overlapping, abutting, apart), lengths
    and rates, in arbitrary order: sample times (ns), is_gyro, rates (Hz)."""
    t, gyro, rate = [], [], []
    for _ in range(draw(st.integers(1, 8))):
        r = draw(st.sampled_from([400.0, 1000.0, 1975.03]))
        start = draw(st.integers(0, 200_000_000))
        n = draw(st.integers(1, 80))
        t.append(start + np.round(np.arange(n) * 1e9 / r).astype(np.int64))
        gyro.append(np.full(n, draw(st.booleans())))
        rate.append(np.full(n, r))
    order = np.random.default_rng(draw(st.integers(0, 2**32 - 1))).permutation(
        sum(len(x) for x in t)
    )
    return np.concatenate(t)[order], np.concatenate(gyro)[order], np.concatenate(rate)[order]


@settings(max_examples=150, deadline=None)
@given(_layouts())
def test_stretches_are_ordered_unique_and_only_where_both_sensors_were_sampled(
    layout: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> None:
    t_ns, is_gyro, rate = layout
    xyz = np.stack([t_ns * 1e-9, -t_ns * 1e-9, np.where(is_gyro, 1.0, 2.0)], axis=1)
    s = continuous_stretches(t_ns, is_gyro, xyz, rate)
    assert np.all(np.diff(s.t_ns) > 0)  # never a duplicated or out-of-order sample
    assert set(s.t_ns.tolist()) <= set(t_ns[is_gyro].tolist())  # on the gyro's own times
    np.testing.assert_array_equal(s.gyro[:, 2], 1.0)  # gyro values, never accel ones
    np.testing.assert_array_equal(s.accel[:, 2], 2.0)
    np.testing.assert_allclose(s.accel[:, 0], s.t_ns * 1e-9, rtol=0, atol=1e-9)  # linear
    accel_t = np.sort(t_ns[~is_gyro])
    for first, last in s.spans_ns.tolist():  # each stretch: accel at most 1.5 periods apart
        inside = accel_t[(accel_t >= first) & (accel_t <= last)]
        assert len(inside) == 0 or np.all(np.diff(inside) <= 1.5e9 / rate.min())
    assert np.all(s.spans_ns[1:, 0] > s.spans_ns[:-1, 1])
