"""``nav-tune tune`` on the real autopilot logs in ../shared/data (issue 14's last Tests bullet).

Each log is the one the replay tests use (tests/test_replay_real_logs.py), tuned once per
session from its default configuration (vehicle facts, then thesis Table 2). None of them
has a ground truth, so what is asserted is plausibility — the bounds a real vehicle's
values lie in — and consistency: the tuned replay's NIS is nearer its χ² expectation than
the default's. The whole file ran in 154 s on two shared cores (the two ArduPilot logs
are tuned twice: tuning/heading_floor.py refits θ).

What the tunings showed before the gate floor (tuning/floor.py): the GPS position σ came
out at millimetres (the white part of a GPS error that is mostly slow), and the tuned
replay, gated as the user's filter gates, rejected 10–54 % of the GPS positions and ended
farther from the onboard estimate than the default. Now each such source's noise is
floored until its gate keeps the measurements; asserted below, with the note each floored
key carries.

The two ArduPilot logs carry the onboard EKF3's attitude, and issue 15 asks that the
tuned replay agree with it better than the default does. It did not: the likelihood's
heading σ (3.4° on copter43; 0.16°, gate-floored to 0.65°, on log 0036) trusted a compass
whose error is mostly slow, and the replay was 2.27° → 2.56° and 1.51° → 12.3° RMS from
EKF3 (on log 0036 the fit had raised the accelerometer-bias walk 80× to absorb the tilt the
compass put in). Now the heading noise is floored for its slow error and θ refitted
(tuning/heading_floor.py): 2.27° → 2.08° and 1.51° → 1.38°, asserted below.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from nav_tune.parsers.ingest import ingest
from nav_tune.tuning.export.provenance import parse_source
from nav_tune.tuning.heading_floor import MIN_RHO
from nav_tune.tuning.run import (
    ONBOARD_WARN_MIN_DEG,
    ONBOARD_WARN_RATIO,
    TuneOutcome,
    run_tune,
    tune_summary,
)

from .conftest import shared_data

pytestmark = pytest.mark.shared_data

COPTER43 = ("ardupilot-copter43", "2023-07-06_10-12-18.bin")  # 98 s, 25 Hz IMU, 5 Hz GPS
FORUM_0036 = ("ardupilot-forum", "log_0036_mechanical_failure.bin")  # 150 s, 25 Hz IMU
PX4_EVENTS = ("px4-ulog", "sample_px4_events.ulg")  # 31 s SITL, 250 Hz IMU, 19 Hz GPS
PX4_TAGGED = ("px4-ulog", "sample_logging_tagged_and_default_params.ulg")  # short SITL
PX4_NO_GPS = ("px4-ulog", "sample.ulg")  # no GPS at all
FORUM_SLOW_IMU = ("ardupilot-forum", "sample.bin")  # IMU logged at 2.6 Hz

# The logs with the onboard EKF3's attitude (XKF1/XKQ, NKF1): issue 15's comparison.
ARDUPILOT = [COPTER43, FORUM_0036]
# The logs that tune to a configuration worth checking value by value.
TUNED = [COPTER43, FORUM_0036, PX4_EVENTS, PX4_TAGGED]
# The logs whose tuned replay rejects far more GPS positions than the default's (a defect).
OVER_TIGHT = [COPTER43, FORUM_0036, PX4_EVENTS]

# A sensor's NIS is judged where it has this many fused updates in both replays: fewer
# (the tagged log's 27 GPS fixes) and a mean NIS scatters by more than the test's margin.
MIN_FUSED = 50
# |mean NIS / dim − 1| within this is consistent enough, whether or not it improved.
NIS_MARGIN = 0.5

_cache: dict[tuple[str, str], tuple[TuneOutcome, dict[str, Any]]] = {}


def _tuned(parts: tuple[str, str]) -> tuple[TuneOutcome, dict[str, Any]]:
    """The log tuned from its default configuration, and its ``--json`` summary (cached:
    several tests read one tuning)."""
    if parts not in _cache:
        log = ingest([shared_data(*parts)], progress=False)
        outcome = run_tune(log)
        _cache[parts] = (outcome, tune_summary(outcome))
    return _cache[parts]


def _id(parts: tuple[str, str]) -> str:
    return parts[1]


@pytest.mark.parametrize("parts", TUNED, ids=_id)
def test_every_fitted_value_is_finite(parts: tuple[str, str]) -> None:
    """Guards a NaN or an infinity reaching the tuned TOML (a sensor whose innovations are
    all screened out, a singular information matrix, a log-variance run to its bound)."""
    outcome, summary = _tuned(parts)
    assert outcome.parameters
    for key, p in outcome.parameters.items():
        assert all(math.isfinite(v) for v in p.value), key
        for excited, (lo, hi) in zip(p.excited, p.ci95, strict=True):
            if excited:  # an axis θ does not hold has no interval (NaN by design)
                assert math.isfinite(lo) and math.isfinite(hi) and lo <= hi, key
    assert math.isfinite(summary["fit"]["neg_log_likelihood"])


@pytest.mark.parametrize("parts", TUNED, ids=_id)
def test_gps_values_are_plausible(parts: tuple[str, str]) -> None:
    """Guards values no receiver or airframe has: a latency outside what EKF2_GPS_DELAY
    allows (0–300 ms; the search range goes to 500 ms, so a knob running away is caught),
    a position σ below a millimetre (a σ collapsing to its log bound) or above 10 m, an
    antenna more than a metre from the IMU on a small multirotor."""
    _, summary = _tuned(parts)
    gps = summary["gps"]
    for name in ("position_latency_s", "velocity_latency_s"):
        assert 0.0 <= gps[name]["value"] <= 0.3, (name, gps[name]["value"])
    for sigma in gps["position_sigma_m"]["value"]:
        assert 1e-3 <= sigma <= 10.0, gps["position_sigma_m"]["value"]
    for axis in gps["lever_arm_m"]["value"]:
        assert abs(axis) <= 1.0, gps["lever_arm_m"]["value"]


@pytest.mark.parametrize("parts", TUNED, ids=_id)
def test_tuned_nis_is_nearer_its_expectation(parts: tuple[str, str]) -> None:
    """The issue's criterion, per sensor with ≥ MIN_FUSED fused updates in both replays:
    the tuned |mean NIS / dim − 1| is below the default's, or within NIS_MARGIN of 1.
    Guards a fit that makes the filter less consistent than it started (a noise driven
    the wrong way, a latency at the wrong end of its range)."""
    _, summary = _tuned(parts)
    v = summary["validation"]["log"]
    judged = 0
    for sensor, after in v["after"]["sensors"].items():
        before = v["before"]["sensors"].get(sensor, {})
        if min(after["fused"], before.get("fused", 0)) < MIN_FUSED:
            continue
        dim = after["nis_expected"]
        off_before = abs(before["mean_nis"] / dim - 1.0)
        off_after = abs(after["mean_nis"] / dim - 1.0)
        assert off_after < off_before or off_after <= NIS_MARGIN, (sensor, before, after)
        judged += 1
    if parts != PX4_TAGGED:  # the tagged log is too short for any sensor to be judged
        assert judged >= 3, v["after"]["sensors"]


@pytest.mark.parametrize("parts", OVER_TIGHT, ids=_id)
def test_an_over_tight_fit_is_floored_and_says_so(parts: tuple[str, str]) -> None:
    """At the likelihood's optimum the GPS position gate rejected 10–54 % of these logs'
    fixes; the floor raised the σ until it does not, and the key says by how much."""
    _, summary = _tuned(parts)
    floor = summary["noise_floors"]["gps_position"]
    assert floor["rejected"]["fitted"] > 0.05 and floor["variance_factor"] >= 2.0
    assert "floored" in summary["gps"]["position_sigma_m"]["note"]


@pytest.mark.parametrize("parts", OVER_TIGHT, ids=_id)
def test_the_tuned_replay_keeps_its_gps(parts: tuple[str, str]) -> None:
    """The tuned replay rejects at most 5 % of the GPS positions (the default rejects none)."""
    _, summary = _tuned(parts)
    after = summary["validation"]["log"]["after"]["sensors"]["gps_position"]
    assert after["rejected_fraction"] <= 0.05


def test_a_log_with_a_2_hz_imu_warns_that_its_tuning_is_weak() -> None:
    """Guards the replay's "too slow" warning reaching the tuning: a 2.6 Hz IMU fits
    intervals of a tenth of a millisecond that mean nothing."""
    _, summary = _tuned(FORUM_SLOW_IMU)
    assert any("too slow" in w for w in summary["warnings"]), summary["warnings"]


def test_a_log_without_gps_tunes_without_gps_parameters() -> None:
    """Guards a sensor with no data: no GPS knobs, the dead-reckoning warning, and the
    sensors it has (magnetometer, IMU) still tuned to finite values."""
    outcome, summary = _tuned(PX4_NO_GPS)
    assert "gps" not in summary
    assert any("dead reckoning" in w for w in summary["warnings"]), summary["warnings"]
    assert "mag.heading_var_rad2" in outcome.parameters
    assert all(math.isfinite(v) for p in outcome.parameters.values() for v in p.value)


@pytest.mark.parametrize("parts", ARDUPILOT, ids=_id)
def test_the_tuned_attitude_is_nearer_the_onboard_ekf(parts: tuple[str, str]) -> None:
    """Issue 15's real-log criterion: the tuned replay's attitude RMS against the log's
    onboard EKF (the estimate the vehicle flew on) is below the default configuration's.
    Guards a tuning that trusts a sensor more than its slow error allows (the compass
    here: 2.27° → 2.56° and 1.51° → 12.3° before its heading noise had a floor)."""
    _, summary = _tuned(parts)
    v = summary["validation"]["log"]
    before = v["before"]["vs_onboard"]["attitude_rms_deg"]
    after = v["after"]["vs_onboard"]["attitude_rms_deg"]
    assert after < before, (before, after)


@pytest.mark.parametrize("parts", TUNED, ids=_id)
def test_a_tuned_attitude_farther_from_the_onboard_estimate_is_said(parts: tuple[str, str]) -> None:
    """Guards a tuning that makes the attitude worse without a word: where the tuned replay's
    attitude is more than twice (and over a degree) farther from the onboard estimate than
    the input configuration's, a warning gives both figures; where it is not, none does.
    (On the PX4 SITL log sample_px4_events.ulg it was 0.21° → 3.0° from EKF2: the tuned
    heading σ of 1° tilted the flight filter through its heading update — issue note.)"""
    _, summary = _tuned(parts)
    v = summary["validation"]["log"]
    before = v["before"]["vs_onboard"]["attitude_rms_deg"]
    after = v["after"]["vs_onboard"]["attitude_rms_deg"]
    said = [w for w in summary["warnings"] if "the tuned replay's attitude is" in w]
    if after > ONBOARD_WARN_RATIO * before and after > ONBOARD_WARN_MIN_DEG:
        assert said == [
            f"this log: the tuned replay's attitude is {after:.3g}° RMS from the onboard "
            f"estimate, the input configuration's {before:.3g}°"
        ], summary["warnings"]
    else:
        assert not said, summary["warnings"]


@pytest.mark.parametrize("parts", TUNED, ids=_id)
def test_the_tuned_notes_say_what_each_element_is(parts: tuple[str, str]) -> None:
    """Guards the tuned TOML's ``source:`` notes, which the export reads back: a floored
    key's note had replaced the per-element one, so copter43's east GPS variance, kept at
    its prior, read back as fitted and went into EKF2_GPS_P_NOISE; and the receiver's σ
    scale, floored ×128 for the gates, kept the interval of its unfloored value (1.2
    against [0.07, 0.16]). Each fitted key's elements now read back with the fit's
    excitation, and the scale inside its interval."""
    outcome, _ = _tuned(parts)
    sources = outcome.tuned.sources
    checked = 0
    for key, p in outcome.parameters.items():
        read = parse_source(sources.get(key, ""), len(p.value))
        if not any(x.source == "tuned" for x in read):
            continue  # a key the table reports but the configuration does not hold
        assert [not x.unexcited for x in read] == list(p.excited), (key, sources[key])
        checked += 1
    assert checked >= 5
    if outcome.tuned.config.gps.use_receiver_sigma:
        (scale,) = parse_source(sources["gps.receiver_sigma_scale"], 1)
        assert scale.ci95 is not None
        lo, hi = scale.ci95
        assert lo <= outcome.tuned.config.gps.receiver_sigma_scale <= hi, sources


@pytest.mark.parametrize("parts", ARDUPILOT, ids=_id)
def test_a_compass_with_a_slow_error_has_its_heading_noise_floored(parts: tuple[str, str]) -> None:
    """The heading innovations of these compasses are correlated from one reading to the
    next (lag-1 ρ 0.65 and 0.48 with the optimal gain at the value the gates pass; 0.006 on
    a simulated flight with a white compass): the floor raised the heading
    variance by (1 + ρ)/(1 − ρ) and says so; the accelerometer-bias walk the first fit had
    raised 80× on log 0036 stays within a factor of 10 of its prior."""
    outcome, summary = _tuned(parts)
    floor = summary["heading_floor"]
    assert floor["lag1_autocorrelation"] >= MIN_RHO, floor
    factor = (1 + floor["lag1_autocorrelation"]) / (1 - floor["lag1_autocorrelation"])
    assert floor["variance_factor"] == pytest.approx(factor)
    p = outcome.parameters["mag.heading_var_rad2"]
    assert "slow" in p.note and p.value[0] >= factor * p.extra["likelihood_value"][0]
    bias = outcome.parameters["process.accel_bias_var_m2ps5"]
    assert bias.value[0] <= 10.0 * bias.prior[0], bias
