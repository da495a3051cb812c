"""The compass fit's response to its reference attitude's own error, and the intervals that
hold it (nav_tune.tuning.compass: attitude_sensitivity, _with_reference_attitude).

A synthetic flight whose readings are exact functions of a known attitude, iron and field
(plus white noise): turning the reference by a known error and fitting again moves the
unknowns by what the implicit-function sensitivity predicts, and the reference's variance
widens the declination's interval by what the correlation model gives.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from nav_tune.replay.config import FilterConfig
from nav_tune.tuning import compass
from nav_tune.tuning.compass import CompassFit, calibrate_compass

RATE_HZ = 20.0
DURATION_S = 120.0
HARD_IRON_UT = np.array([4.0, -3.0, 2.0])
SOFT = np.array([[1.03, 0.01, -0.005], [0.01, 0.98, 0.008], [-0.005, 0.008, 1.01]])
DECLINATION = math.radians(4.0)
INCLINATION = math.radians(60.0)
INTENSITY_T = 50e-6
NOISE_UT = 0.05


def _attitude(t: np.ndarray) -> Rotation:
    """Pirouettes (a turn every 20 s) with ±20° of roll and ±15° of pitch."""
    yaw = 2 * math.pi * t / 20.0
    roll = math.radians(20.0) * np.sin(0.3 * t)
    pitch = math.radians(15.0) * np.sin(0.23 * t + 1.0)
    return Rotation.from_euler("ZYX", np.stack([yaw, pitch, roll], axis=1))


def _q_wxyz(r: Rotation) -> np.ndarray:
    return r.as_quat()[:, [3, 0, 1, 2]]


def _flight() -> tuple[np.ndarray, np.ndarray, FilterConfig]:
    """Readings (T, n × 3) at ``t`` (s) and the configuration the fit starts from."""
    t = np.arange(0.0, DURATION_S, 1.0 / RATE_HZ)
    ci = math.cos(INCLINATION)
    b = (
        INTENSITY_T
        / 1e-6
        * np.array([ci * math.cos(DECLINATION), ci * math.sin(DECLINATION), math.sin(INCLINATION)])
    )
    body = _attitude(t).inv().apply(b)  # mount: identity
    noise = np.random.default_rng(5).normal(0.0, NOISE_UT, (len(t), 3))
    readings = (body @ SOFT.T + HARD_IRON_UT + noise) * 1e-6
    config = FilterConfig().with_values({"mag.declination_rad": DECLINATION + math.radians(2.0)})
    return t, readings, config


def _fit(reference: Rotation, var: np.ndarray | None = None) -> CompassFit:
    t, readings, config = _flight()
    ref_t = np.arange(-1.0, DURATION_S + 1.0, 0.01)
    return calibrate_compass(
        t, readings, ref_t, _q_wxyz(reference_at(reference, ref_t)), config,
        intensity_t=INTENSITY_T, inclination_rad=INCLINATION,
        ref_var_rad2=None if var is None else np.broadcast_to(var, (len(ref_t), 3)),
    )  # fmt: skip


def reference_at(error: Rotation, t: np.ndarray) -> Rotation:
    """The true attitude turned by ``error``, the turn about NED (left) as given."""
    return error * _attitude(t)


def _values(fit: CompassFit) -> np.ndarray:
    p = fit.parameters
    return np.array([*p["hard_iron_t"].value, *p["soft_iron"].value, *p["declination_rad"].value])


def test_a_constant_heading_error_moves_the_declination_by_as_much_and_nothing_else() -> None:
    exact = _fit(Rotation.identity())
    turned = _fit(Rotation.from_euler("z", math.radians(0.5)))
    shift = _values(turned) - _values(exact)
    assert abs(math.degrees(shift[9]) - 0.5) < 0.005, math.degrees(shift[9])
    assert np.all(np.abs(shift[:3]) < 0.005e-6), shift[:3]
    assert np.all(np.abs(shift[3:9]) < 1e-4), shift[3:9]


def _problem(t: np.ndarray, readings: np.ndarray, reference: Rotation) -> compass._Problem:
    """The fit's problem against ``reference`` (a function of time: the attitude turned)."""
    ref_t = np.arange(-1.0, DURATION_S + 1.0, 0.01)
    slerp, span = compass._reference(ref_t, _q_wxyz(_attitude(ref_t) * reference))
    return compass._Problem(
        t, readings / 1e-6, np.zeros(len(t)), slerp, span, np.eye(3), INTENSITY_T,
        compass.PRIOR_SD.copy(), np.zeros((len(t), 3)),
    )  # fmt: skip


def test_the_sensitivity_predicts_the_refit_under_a_body_pitch_error() -> None:
    """A constant pitch error of the reference (what an accelerometer bias gives: the
    reference R·Ry(δ)) moves the hard iron by Σ_i G_i δ, G the implicit-function
    sensitivity at the exact fit."""
    t, readings, config = _flight()
    delta = math.radians(0.3)
    free = np.arange(12)
    exact_problem = _problem(t, readings, Rotation.identity())
    x = compass._fit(exact_problem, compass._prior_vector(config, INCLINATION, None), free)
    predicted = compass.attitude_sensitivity(exact_problem, x, free)[:, 1, :].sum(axis=0) * delta
    pitched = compass._fit(_problem(t, readings, Rotation.from_euler("y", delta)), x, free)
    shift = (pitched - x)[:12]
    assert np.max(np.abs(shift[:3])) > 0.1  # µT: the pitch error matters to the hard iron
    np.testing.assert_allclose(shift[:3], predicted[:3], rtol=0.05, atol=0.005)
    np.testing.assert_allclose(shift[9], predicted[9], rtol=0.05, atol=1e-5)


def _heading_error(t: np.ndarray, sd: float, rng: np.random.Generator) -> np.ndarray:
    """One draw of the model's heading error (rad) at ``t``: a constant of variance w·σ²
    plus a Gauss–Markov process of variance (1 − w)·σ² and time constant τ."""
    w, tau = compass._REF_CONSTANT_SHARE[2], compass._REF_CORRELATION_S[2]
    phi = np.exp(-np.diff(t) / tau)
    walk = np.empty(len(t))
    walk[0] = rng.normal()
    for i, a in enumerate(phi):
        walk[i + 1] = a * walk[i] + math.sqrt(1.0 - a * a) * rng.normal()
    return sd * (math.sqrt(w) * rng.normal() + math.sqrt(1.0 - w) * walk)


def test_the_heading_widening_matches_refits_under_drawn_heading_errors() -> None:
    """The covariance the intervals add for the reference's heading error (σ constant over
    the flight) against the spread of the unknowns refitted under 40 drawn errors of the
    same model (a spread from 40 draws is good to ±11 %)."""
    t, readings, config = _flight()
    free = np.arange(12)
    sd = math.radians(0.5)  # the reference's marginal σ
    exact = _problem(t, readings, Rotation.identity())
    x = compass._fit(exact, compass._prior_vector(config, INCLINATION, None), free)
    marginal = np.zeros((len(t), 3))
    marginal[:, 2] = sd
    held = dataclasses.replace(exact, ref_sd=marginal)
    added = np.diag(compass._with_reference_attitude(held, x, free, np.zeros((12, 12))))
    rng = np.random.default_rng(11)
    ref_t = np.arange(-1.0, DURATION_S + 1.0, 0.05)
    shifts = []
    for _ in range(40):
        psi = _heading_error(ref_t, math.radians(0.5), rng)
        slerp, span = compass._reference(
            ref_t, _q_wxyz(Rotation.from_euler("z", psi[:, None]) * _attitude(ref_t))
        )
        turned = dataclasses.replace(exact, reference=slerp, span_s=span)
        shifts.append(compass._fit(turned, x, free) - x)
    spread = np.std(np.asarray(shifts), axis=0)
    for i in (0, 1, 9):  # hard iron x, y (µT) and the declination (rad)
        assert 0.7 < spread[i] / math.sqrt(added[i]) < 1.3, (i, spread[i], math.sqrt(added[i]))
    # The declination takes the bulk: the constant part whole, the slow part's mean.
    assert math.degrees(math.sqrt(added[9])) > 0.2


def test_the_compass_curves_keep_every_strided_reading_and_say_how_many_they_stand_for() -> None:
    """Guards the tune sidecar's size (eight numbers, ~180 B of JSON, per reading: 24 MB for
    a 30-minute 75 Hz log before the curves were decimated): at most ``points`` (+ the last)
    readings are kept, each exactly what the whole curve has at that reading, and
    ``readings``/``stride`` say what they were taken from."""
    fit = _fit(Rotation.identity())
    whole = compass.compass_curves(fit, points=None)
    some = compass.compass_curves(fit, points=500)
    n = fit.readings
    assert whole["readings"] == some["readings"] == n == len(whole["t_s"]) and n > 2000
    assert whole["stride"] == 1 and some["stride"] == math.ceil(n / 500)
    idx = np.arange(0, n, some["stride"])
    idx = idx if idx[-1] == n - 1 else np.append(idx, n - 1)
    assert len(some["t_s"]) == len(idx) <= 501
    np.testing.assert_array_equal(some["t_s"], np.asarray(whole["t_s"])[idx])
    for series in ("heading_error_deg", "field_residual_ut"):
        for which in ("before", "after"):
            np.testing.assert_array_equal(
                some[series][which], np.asarray(whole[series][which])[idx]
            )
    for which in ("raw", "calibrated"):
        np.testing.assert_array_equal(
            some["horizontal_ut"][which], np.asarray(whole["horizontal_ut"][which])[:, idx]
        )
    assert some["horizontal_radius_ut"] == whole["horizontal_radius_ut"]
    # The default keeps compass.CURVE_POINTS: a flight with more readings stays bounded.
    assert compass.compass_curves(fit)["stride"] == max(1, math.ceil(n / compass.CURVE_POINTS))
