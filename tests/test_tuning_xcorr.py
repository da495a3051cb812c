"""GPS latencies by cross-correlation with the IMU (nav_tune.tuning.xcorr) on simulated flights.

The truth a latency is checked against is the log's own: GPS arrival − validity on the
replay's clock, where the IMU samples sit at their arrival less ``filter.imu_latency_s``. The
simulator's recorder polls each port every 10 ms at a drawn phase, so that effective latency is
the injected one plus the GPS port's read delay minus the IMU port's (a few ms either way);
:func:`_effective_latencies` computes it from the capture's ``simulation`` record and truth.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from nav_tune.log import Log, Stream
from nav_tune.replay.config import FilterConfig
from nav_tune.replay.driver import initial_state, replay, replay_inputs
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning.xcorr import (
    EXCITE_NOTE,
    XcorrLatency,
    gps_latency_xcorr,
    gps_latency_xcorr_replayed,
)

SimLog = Callable[..., Log]
IMU_LATENCY_S = 0.008  # the simulator's default imu.latency_s
TOLERANCE_S = 0.010


def _config(log: Log, **values: Any) -> FilterConfig:
    """The log's vehicle facts (lever arms), the IMU on the validity footing, GPS latencies 0
    unless given: what a new user would configure."""
    base = {"filter.imu_latency_s": IMU_LATENCY_S}
    return resolve_for_log(log, None).config.with_values({**base, **values})


def _effective_latencies(log: Log, config: FilterConfig) -> tuple[float, float]:
    """(position, velocity) arrival − validity of the GPS on the replay clock, s."""
    sim = log.metadata["simulation"]
    clocks = sim["time"]
    imu, truth = log["imu"], log["truth"]
    n = min(len(imu), len(truth))
    imu_excess = float(np.median(imu.t_ns[:n] - truth.t_ns[:n])) * 1e-9 - config.imu_latency_s
    out = []
    for name, offset in (
        ("gps_position", 0.0),
        ("gps_velocity", sim["derived"]["gps.velocity_validity_offset_s"]),
    ):
        s = log[name]
        epoch_host = s["sensor_time_ns"] - clocks["gps_epoch_ns"] + clocks["host_epoch_ns"]
        out.append(float(np.median(s.t_ns - epoch_host)) * 1e-9 - offset - imu_excess)
    return out[0], out[1]


def _run(log: Log, **values: Any) -> tuple[XcorrLatency, tuple[float, float]]:
    config = _config(log, **values)
    inputs = replay_inputs(log, config)
    result = gps_latency_xcorr_replayed(inputs, config, initial_state(log, inputs, config))
    return result, _effective_latencies(log, config)


def _check(result: XcorrLatency, truth: tuple[float, float]) -> None:
    for p, t in zip((result.position, result.velocity), truth, strict=True):
        assert p.method == "xcorr" and p.unit == "s" and p.excited == (True,), p
        assert abs(p.value[0] - t) < TOLERANCE_S, (p.name, p.value, t)
        assert p.covers(t) == (True,), (p.name, p.ci95, t)
    assert result.position.key == "gps.position_latency_s"
    assert result.velocity.key == "gps.velocity_latency_s"


def test_default_latencies_found_from_a_configured_zero(simulated_log: SimLog) -> None:
    """The simulator's defaults (0.05 / 0.12 s) on the aggressive flight, the filter
    configured with 0: both within 10 ms, intervals holding the truth, curves for a plot."""
    log = simulated_log("aggressive", 120.0, seed=1)
    result, truth = _run(log)
    assert truth == pytest.approx((0.05, 0.12), abs=0.011)
    _check(result, truth)
    for curve in (result.position_curve, result.velocity_curve):
        assert curve.tau_s[0] < 0 and curve.tau_s[-1] > 0.3
        assert len(curve.rms) == len(curve.tau_s) and curve.samples > 300
        j = int(np.argmin(curve.rms))
        assert abs(curve.tau_s[j] - curve.tau_hat_s) <= curve.tau_s[1] - curve.tau_s[0]


def test_repeated_imu_stamps_and_an_imu_lever_arm_still_find_the_latencies(
    simulated_log: SimLog,
) -> None:
    """A recorder that stamps the frames of one read alike gives IMU samples equal stamps;
    with the IMU off the CG its Euler-force term ω̇ × r then once divided by a zero step and
    turned every integrated velocity after it to NaN. Every fourth IMU sample takes its
    predecessor's stamp here (the IMU lever arm is the simulator's, 5 and 10 cm)."""
    log = simulated_log("aggressive", 120.0, seed=1)
    imu = log["imu"]
    t = imu.t_ns.copy()
    t[4::4] = t[3::4][: len(t[4::4])]
    repeated = Log(
        {**log.streams, "imu": Stream("imu", {**imu.columns, "t_ns": t}, imu.meta)},
        log.origin, log.vehicle, log.ports, log.metadata,
    )  # fmt: skip
    config = _config(repeated)
    assert any(config.imu_position_m) and np.sum(np.diff(t) == 0) > 1000
    result, truth = _run(repeated)
    _check(result, truth)


def test_other_latencies_are_told_apart(simulated_log: SimLog) -> None:
    """Position 0.18 s, velocity 0.03 s (the other way round from the defaults): not
    hard-coded, and position and velocity separated."""
    log = simulated_log(
        "aggressive", 120.0, seed=2, gps__position_latency_s=0.18, gps__velocity_latency_s=0.03
    )
    result, truth = _run(log)
    assert truth == pytest.approx((0.18, 0.03), abs=0.011)
    _check(result, truth)


def test_hover_is_not_excited_and_keeps_the_prior(simulated_log: SimLog) -> None:
    """fig18 climbs and hovers straight up and down: no horizontal acceleration, so neither
    latency is claimed; the configured priors are kept and the note names the manoeuvre."""
    log = simulated_log("fig18", 45.0, seed=3)
    config = _config(log, **{"gps.position_latency_s": 0.07, "gps.velocity_latency_s": 0.09})
    inputs = replay_inputs(log, config)
    estimate = replay(inputs, config, initial_state(log, inputs, config))
    result = gps_latency_xcorr(inputs, estimate, config)
    for p, prior in ((result.position, 0.07), (result.velocity, 0.09)):
        assert p.excited == (False,) and p.value == (prior,) and p.prior == (prior,), p
        assert EXCITE_NOTE in p.note
        assert all(math.isnan(x) for x in p.ci95[0])
    assert result.position.extra["horizontal_accel_2mps2_s"] < 1.0
    # Without the acceleration gate the bootstrap's spread still refuses the claim.
    ungated = gps_latency_xcorr(inputs, estimate, config, min_accel_s=0.0)
    for p in (ungated.position, ungated.velocity):
        assert p.excited == (False,) and "wide" in p.note, p
        lo, hi = p.extra["ci95_bootstrap"]
        assert hi - lo > 0.1


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_interval_covers_the_truth_over_seeds(simulated_log: SimLog, seed: int) -> None:
    """Coverage: on every seed both intervals contain the effective truth (a 90 s flight:
    the aggressive manoeuvres without the return leg, so the intervals are wider)."""
    log = simulated_log("aggressive", 90.0, seed=seed)
    result, truth = _run(log)
    _check(result, truth)


def test_velocity_differences_form(simulated_log: SimLog) -> None:
    """The issue's literal form — consecutive velocity changes against the mean IMU
    acceleration — on an estimate replayed with the true latencies: within 10 ms and covered
    (it scatters more than the default levels form, so its interval is wider)."""
    log = simulated_log("aggressive", 120.0, seed=1)
    config = _config(log)
    truth = _effective_latencies(log, config)
    config = config.with_values(
        {"gps.position_latency_s": truth[0], "gps.velocity_latency_s": truth[1]}
    )
    inputs = replay_inputs(log, config)
    estimate = replay(inputs, config, initial_state(log, inputs, config))
    levels = gps_latency_xcorr(inputs, estimate, config)
    differences = gps_latency_xcorr(inputs, estimate, config, velocity_form="differences")
    _check(differences, truth)
    assert differences.position == levels.position
    width = [p.ci95[0][1] - p.ci95[0][0] for p in (levels.velocity, differences.velocity)]
    assert width[0] < width[1]
    with pytest.raises(ValueError, match="velocity_form"):
        gps_latency_xcorr(inputs, estimate, config, velocity_form="spline")
