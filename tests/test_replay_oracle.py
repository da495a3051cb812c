"""Tests of the numpy oracle EKF replay (nav_tune.replay.oracle), no C++ needed.

Quaternion helpers against scipy's Rotation; every Jacobian against central finite
differences of the function beside it; a noise-free synthetic flight (constant-rate turn,
constant vertical acceleration, lever arms and latencies) that the estimate must follow;
static alignment; gating and the status of every kind of unusable measurement; the lazily
corrected history; bit-identical reruns.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nav_tune.estimation import (
    F64,
    NUM_STATES,
    ImuColumns,
    InitialState,
    RangeColumns,
    ReplayInputs,
    ReplayResult,
    Vector3Columns,
)
from nav_tune.replay import oracle
from nav_tune.replay.config import FilterConfig

G = 9.80665
DEG = math.pi / 180.0


def default_config() -> Any:
    """The config.hpp defaults as a SimpleNamespace tree (stand-in for replay/config.py)."""

    def rng(min_m: float, max_m: float, sigma0: float) -> SimpleNamespace:
        return SimpleNamespace(
            enabled=True,
            position_m=(0.0, 0.0, 0.0),
            latency_s=0.0,
            min_range_m=min_m,
            max_range_m=max_m,
            sigma0_m=sigma0,
            sigma_fraction=0.01,
            mount_jacobian=False,
            gate_chi2=9.0,
        )

    return SimpleNamespace(
        gravity_mps2=G,
        imu_position_m=(0.0, 0.0, 0.0),
        covariance_interval_s=0.05,
        max_imu_dt_s=0.1,
        imu_samples_instantaneous=True,
        rate_window_s=0.05,
        process=SimpleNamespace(
            accel_var_m2ps3=(0.01, 0.01, 0.01),
            quat_var_ps=1e-4,
            accel_bias_var_m2ps5=1e-4,
            gyro_bias_var_rad2ps3=1e-6,
            terrain_var_m2ps=1e-4,
            terrain_var_per_speed2_s=1e-3,
        ),
        gps=SimpleNamespace(
            enabled=True,
            antenna_position_m=(0.0, 0.0, 0.0),
            position_latency_s=0.0,
            velocity_latency_s=0.0,
            position_var_m2=(0.0025, 0.0025, 0.0049),
            velocity_var_m2ps2=(0.0025, 0.0025, 0.0049),
            use_receiver_sigma=False,
            receiver_sigma_scale=1.0,
            lever_arm_jacobian=False,
            lever_arm_gyro_var_rad2ps=0.0,
            horizontal_position_gate_chi2=11.829,
            vertical_position_gate_chi2=9.0,
            partial_position_fusion=True,
            velocity_gate_chi2=14.156,
            reset_timeout_s=7.0,
        ),
        mag=SimpleNamespace(
            enabled=True,
            declination_rad=0.0,
            rotation=np.eye(3),
            latency_s=0.0,
            heading_var_rad2=3.0461741978670859934e-4,  # config.hpp's 1 deg², to the bit
            min_horizontal_fraction=0.05,
            gate_chi2=9.0,
            heading_only=True,
        ),
        sonar=rng(0.2, 10.0, 0.05),
        radar=rng(0.5, 100.0, 0.2),
        baro=SimpleNamespace(
            enabled=True,
            latency_s=0.0,
            height_var_m2=4.0,
            offset_state=False,
            offset_drift_var_m2ps=0.01,
            qnh_pa=101325.0,
            gate_chi2=9.0,
        ),
        init=SimpleNamespace(
            position_sigma_m=1.0,
            velocity_sigma_mps=0.1,
            quat_sigma=0.02,
            accel_bias_sigma_mps2=0.1,
            gyro_bias_sigma_radps=0.002,
            terrain_sigma_m=1.0,
        ),
    )


def scalar_first(r: Rotation) -> F64:
    x, y, z, w = r.as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def random_state(rng: np.random.Generator, unit: bool = True) -> F64:
    x = rng.normal(size=NUM_STATES)
    x[oracle.ACC_BIAS] *= 0.1
    x[oracle.GYRO_BIAS] *= 0.01
    if unit:
        x[oracle.QUAT] /= np.linalg.norm(x[oracle.QUAT])
    return x


def cols3(a: F64) -> tuple[F64, F64, F64]:
    """An (n, 3) array as the three columns the replay types hold."""
    return (a[:, 0].copy(), a[:, 1].copy(), a[:, 2].copy())


def central_difference(fun: Callable[[F64], Any], x: F64, eps: float = 1e-6) -> F64:
    cols = []
    for k in range(len(x)):
        d = np.zeros_like(x)
        d[k] = eps
        cols.append((np.atleast_1d(fun(x + d)) - np.atleast_1d(fun(x - d))) / (2 * eps))
    return np.column_stack(cols)


# ------------------------------------------------------------------ quaternion helpers


def test_quaternion_helpers_match_scipy() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        ra, rb = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        qa, qb = scalar_first(ra), scalar_first(rb)
        np.testing.assert_allclose(oracle.rotation_matrix(qa), ra.as_matrix(), atol=1e-14)
        prod = oracle.quat_multiply(qa, qb)
        np.testing.assert_allclose(prod * np.sign(prod[0]), scalar_first(ra * rb), atol=1e-14)
        np.testing.assert_allclose(oracle.quat_left_matrix(qa) @ qb, prod, atol=1e-15)
        np.testing.assert_allclose(oracle.quat_right_matrix(qb) @ qa, prod, atol=1e-15)
        theta = rng.normal(size=3)
        np.testing.assert_allclose(
            oracle.quat_from_rotation_vector(theta)
            * np.sign(math.cos(0.5 * np.linalg.norm(theta))),
            scalar_first(Rotation.from_rotvec(theta)),
            atol=1e-14,
        )
        roll, pitch, yaw = rng.uniform(-3, 3), rng.uniform(-1.5, 1.5), rng.uniform(-3, 3)
        q = oracle.quat_from_euler(roll, pitch, yaw)
        re = Rotation.from_euler("ZYX", [yaw, pitch, roll])
        np.testing.assert_allclose(q * np.sign(q[0]), scalar_first(re), atol=1e-14)
        assert oracle.quat_yaw(q) == pytest.approx(re.as_euler("ZYX")[0], abs=1e-12)
        assert oracle.quat_yaw(3.0 * q) == pytest.approx(yaw, abs=1e-12)  # homogeneous
        # Ω(ω) q = q ⊗ (0, ω) and Ξ(q) ω = the same.
        w = rng.normal(size=3)
        qw = oracle.quat_multiply(qa, np.array([0.0, *w]))
        np.testing.assert_allclose(oracle.omega_matrix(w) @ qa, qw, atol=1e-15)
        np.testing.assert_allclose(oracle.xi_matrix(qa) @ w, qw, atol=1e-15)
        # δθ = G δq: a small NED rotation exp(δθ) ⊗ q has δq ≈ ½ (0, δθ) ⊗ q.
        dtheta = 1e-7 * rng.normal(size=3)
        dq = oracle.quat_multiply(oracle.quat_from_rotation_vector(dtheta), qa) - qa
        np.testing.assert_allclose(oracle.attitude_error_jacobian(qa) @ dq, dtheta, atol=1e-13)
    tiny = np.array([1e-10, -2e-10, 3e-10])
    np.testing.assert_allclose(
        oracle.quat_from_rotation_vector(tiny), scalar_first(Rotation.from_rotvec(tiny)), atol=1e-18
    )


def test_wrap_pi() -> None:
    for a, want in [(0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi)]:
        assert oracle.wrap_pi(a) == pytest.approx(want, abs=1e-12)
    for a in np.linspace(-20, 20, 101):
        w = oracle.wrap_pi(float(a))
        assert -math.pi < w <= math.pi
        assert math.cos(w) == pytest.approx(math.cos(a), abs=1e-12)


# ------------------------------------------------------------------ Jacobians


def test_rotation_jacobians_against_finite_differences() -> None:
    rng = np.random.default_rng(2)
    for _ in range(10):
        q, v = rng.normal(size=4), rng.normal(size=3)  # non-unit on purpose: homogeneous forms
        fd = central_difference(partial(rotate, v=v), q)
        np.testing.assert_allclose(oracle.rotate_jacobian(q, v), fd, atol=1e-8)
        fd = central_difference(oracle.quat_yaw, q)
        np.testing.assert_allclose(oracle.quat_yaw_jacobian(q), fd, atol=1e-7)


def rotate(q: F64, v: F64) -> F64:
    return oracle.rotation_matrix(q) @ v


def test_process_jacobian_against_finite_differences() -> None:
    rng = np.random.default_rng(3)
    r_imu = np.array([0.3, -0.2, 0.15])
    for unit in (True, False):
        x = random_state(rng, unit)
        accel, gyro, wdot = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
        f = partial(
            oracle.process_function, accel=accel, gyro=gyro, omega_dot=wdot, r_imu=r_imu, gravity=G
        )
        fd = central_difference(f, x)
        np.testing.assert_allclose(
            oracle.process_jacobian(x, accel, gyro, wdot, r_imu), fd, atol=1e-7
        )


def measurement_models(gyro: F64, r: F64) -> dict[str, Callable[[F64, bool], tuple[F64, F64]]]:
    """Every measurement model as (x, full) -> (h, H)."""
    return {
        "gps_position": lambda xx, full: oracle.predict_gps_position(xx, r, full),
        "gps_velocity": lambda xx, full: oracle.predict_gps_velocity(xx, gyro, r, full),
        "heading": lambda xx, full: oracle.predict_heading(xx),
        "range": lambda xx, full: oracle.predict_range(xx, r, full),
    }


def prediction(model: Callable[[F64, bool], tuple[F64, F64]], x: F64) -> F64:
    return model(x, True)[0]


def test_measurement_jacobians_against_finite_differences() -> None:
    rng = np.random.default_rng(4)
    r = np.array([0.5, -0.3, -0.4])
    for unit in (True, False):
        x = random_state(rng, unit)
        for name, model in measurement_models(rng.normal(size=3), r).items():
            fd = central_difference(partial(prediction, model), x)
            np.testing.assert_allclose(model(x, True)[1], fd, atol=1e-7, err_msg=name)
            # The thesis' partial C (eq. 13, 14, 20): the same Jacobian without the
            # columns the lever-arm / mount correction would add.
            part = model(x, False)[1]
            kept = part != 0.0
            np.testing.assert_allclose(part[kept], fd[kept], atol=1e-7, err_msg=name)
    h, hm = oracle.predict_range(np.zeros(NUM_STATES) + np.eye(NUM_STATES)[6], r, False)
    assert h[0] == pytest.approx(-r[2]) and set(np.flatnonzero(hm[0])) == {2, 16}


def test_normalize_attitude_projects_out_the_radial_direction() -> None:
    rng = np.random.default_rng(5)
    x = random_state(rng, unit=False)
    a = rng.normal(size=(NUM_STATES, NUM_STATES))
    xn, pn = oracle.normalize_attitude(x, a @ a.T)
    assert np.linalg.norm(xn[oracle.QUAT]) == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(pn[oracle.QUAT, oracle.QUAT] @ xn[oracle.QUAT], 0.0, atol=1e-12)
    np.testing.assert_array_equal(pn, pn.T)


# ------------------------------------------------------------------ synthetic flights


MAG_NED = np.array([2.0e-5, 3.0e-6, 4.5e-5])  # T, with its own declination
TERRAIN_UP = 1.0


class Turn:
    """Truth of a constant-rate turn: a horizontal circle at constant speed, yaw rate Ω about
    NED Down, constant tilt and vertical acceleration; body rate and body specific force at the
    CG are then constant, so the IMU and every sensor follow in closed form."""

    def __init__(self, omega: float = 0.2, speed: float = 4.0, a_down: float = -0.002) -> None:
        self.omega, self.radius, self.a_down = omega, speed / omega, a_down
        self.q_c = Rotation.from_euler("ZYX", [0.3, 2 * DEG, -3 * DEG])
        self.w_body = self.q_c.inv().apply([0.0, 0.0, omega])

    def rotation(self, t: F64) -> Rotation:
        return Rotation.from_rotvec(np.outer(t, [0.0, 0.0, self.omega])) * self.q_c

    def position(self, t: F64) -> F64:
        th = self.omega * t
        down = -6.0 + 0.5 * self.a_down * t * t
        return np.column_stack([self.radius * np.sin(th), -self.radius * np.cos(th), down])

    def velocity(self, t: F64) -> F64:
        th, v = self.omega * t, self.radius * self.omega
        return np.column_stack([v * np.cos(th), v * np.sin(th), self.a_down * t])

    def acceleration(self, t: F64) -> F64:
        th, a = self.omega * t, self.radius * self.omega**2
        return np.column_stack([-a * np.sin(th), a * np.cos(th), np.full_like(t, self.a_down)])

    def state(self, t: float) -> F64:
        tt = np.array([t])
        x = np.zeros(NUM_STATES)
        x[oracle.POS], x[oracle.VEL] = self.position(tt)[0], self.velocity(tt)[0]
        x[oracle.QUAT] = scalar_first(self.rotation(tt)[0])
        x[oracle.TERRAIN] = TERRAIN_UP
        return x


def arrivals(rate_hz: float, duration: float, latency: float) -> tuple[F64, F64]:
    """(validity times, arrival times) of a sensor sampled at rate_hz."""
    valid = np.arange(1, int(duration * rate_hz) + 1) / rate_hz
    return valid, valid + latency


def turn_inputs(cfg: Any, duration: float = 60.0) -> tuple[Turn, ReplayInputs]:
    """Exact IMU/GPS/mag/sonar of the turn for the lever arms and latencies of cfg."""
    tr = Turn()
    t = np.arange(int(duration * 100) + 1, dtype=np.float64) * 0.01
    rot = tr.rotation(t)
    w = np.tile(tr.w_body, (len(t), 1))
    r_imu = np.asarray(cfg.imu_position_m)
    f_cg = rot.inv().apply(tr.acceleration(t) - [0.0, 0.0, G])
    f_imu = f_cg + np.cross(w, np.cross(w, r_imu))
    imu = ImuColumns(t, cols3(f_imu), cols3(w))
    r_gps = np.asarray(cfg.gps.antenna_position_m)
    vp, ap = arrivals(5.0, duration, cfg.gps.position_latency_s)
    pos = tr.position(vp) + tr.rotation(vp).apply(r_gps)
    vv, av = arrivals(5.0, duration, cfg.gps.velocity_latency_s)
    vel = tr.velocity(vv) + tr.rotation(vv).apply(np.cross(tr.w_body, r_gps))
    vm, am = arrivals(20.0, duration, cfg.mag.latency_s)
    mag = tr.rotation(vm).inv().apply(MAG_NED)
    vs, as_ = arrivals(10.0, duration, cfg.sonar.latency_s)
    mount_d = tr.rotation(vs).apply(np.asarray(cfg.sonar.position_m))[:, 2]
    rng_m = -(tr.position(vs)[:, 2] + mount_d) - TERRAIN_UP
    nan3 = cols3(np.full((len(ap), 3), np.nan))
    inputs = ReplayInputs(
        t0_ns=1_000_000_000,
        imu=imu,
        gps_position=Vector3Columns(ap, cols3(pos), nan3),
        gps_velocity=Vector3Columns(av, cols3(vel), nan3),
        mag=Vector3Columns(am, cols3(mag), cols3(np.full((len(am), 3), np.nan))),
        sonar=RangeColumns(as_, rng_m, np.ones(len(as_), dtype=bool)),
    )
    return tr, inputs


def turn_config() -> Any:
    cfg = default_config()
    cfg.imu_position_m = (0.1, -0.05, 0.08)
    cfg.gps.antenna_position_m = (0.5, 0.2, -0.3)
    cfg.gps.position_latency_s = 0.05
    cfg.gps.velocity_latency_s = 0.03
    cfg.sonar.position_m = (0.0, 0.1, 0.2)
    cfg.sonar.latency_s = 0.02
    cfg.mag.declination_rad = math.atan2(MAG_NED[1], MAG_NED[0])
    return cfg


def given_init(tr: Turn) -> InitialState:
    sig = np.array([0.01] * 6 + [1e-3] * 4 + [1e-3] * 3 + [1e-4] * 3 + [0.01])
    return InitialState(mode="given", t_s=0.0, x=tr.state(0.0), p=np.diag(sig**2))


@pytest.fixture(scope="module")
def turn_run() -> tuple[Turn, ReplayInputs, ReplayResult]:
    cfg = turn_config()
    tr, inputs = turn_inputs(cfg)
    return tr, inputs, oracle.oracle_replay(inputs, cfg, given_init(tr))


def test_noise_free_turn_follows_the_truth(
    turn_run: tuple[Turn, ReplayInputs, ReplayResult],
) -> None:
    tr, inputs, res = turn_run
    assert res.init_t_s == 0.0
    assert res.imu_samples == len(inputs.imu.t_s) - 1
    np.testing.assert_array_equal(res.t_s, inputs.imu.t_s)
    pos_err = np.linalg.norm(res.x[:, oracle.POS] - tr.position(res.t_s), axis=1)
    assert pos_err.max() < 0.01
    vel_err = np.linalg.norm(res.x[:, oracle.VEL] - tr.velocity(res.t_s), axis=1)
    assert vel_err.max() < 0.01
    att_err = (tr.rotation(res.t_s).inv() * Rotation.from_quat(res.x[:, [7, 8, 9, 6]])).magnitude()
    assert att_err.max() < 0.2 * DEG
    assert abs(res.x[-1, oracle.TERRAIN] - TERRAIN_UP) < 0.02
    np.testing.assert_allclose(np.linalg.norm(res.x[:, oracle.QUAT], axis=1), 1.0, atol=1e-14)
    np.testing.assert_array_equal(res.final_p, res.final_p.T)
    assert np.linalg.eigvalsh(res.final_p).min() > -1e-15
    assert (res.p_diag > 0).all() and (res.att_var > 0).all()
    for name in ("gps_position", "gps_velocity", "mag", "sonar"):
        rec = res.innovations[name]
        assert len(rec) == len(getattr(inputs, name).t_s)
        assert (rec.status == 0).all(), name
        assert np.abs(rec.innovation).max() < 0.02, name
    assert len(res.innovations["radar"]) == 0


def test_covariance_stays_symmetric_psd_along_the_run() -> None:
    cfg = turn_config()
    tr, inputs = turn_inputs(cfg, duration=3.0)
    f = oracle.OracleFilter(oracle.Params.of(cfg))
    init = given_init(tr)
    f.initialise(0.0, init.x, init.p)
    accel = np.column_stack(inputs.imu.accel)
    gyro = np.column_stack(inputs.imu.gyro)
    pos = np.column_stack(inputs.gps_position.value)
    for i, t in enumerate(inputs.imu.t_s[1:], start=1):
        f.propagate(float(t), accel[i], gyro[i])
        if i % 20 == 0:
            f.update_gps_position(float(t), pos[i // 20 - 1], np.full(3, np.nan))
        np.testing.assert_array_equal(f.p, f.p.T)
        assert np.linalg.eigvalsh(f.p).min() > -1e-15
        if i % 5 == 0:  # right after a covariance propagation (20 Hz): no radial part
            np.testing.assert_allclose(
                f.p[oracle.QUAT, oracle.QUAT] @ f.x[oracle.QUAT], 0.0, atol=1e-15
            )


def test_reruns_are_bit_identical(turn_run: tuple[Turn, ReplayInputs, ReplayResult]) -> None:
    _, inputs, first = turn_run
    again = oracle.oracle_replay(inputs, turn_config(), given_init(Turn()))
    for name in ("t_s", "x", "p_diag", "att_var", "final_p"):
        assert getattr(first, name).tobytes() == getattr(again, name).tobytes(), name
    for sensor, rec in first.innovations.items():
        other = again.innovations[sensor]
        for col in ("t_s", "valid_t_s", "status", "nis", "gate_ratio", "innovation", "s", "r"):
            assert getattr(rec, col).tobytes() == getattr(other, col).tobytes(), (sensor, col)


def test_output_interval_and_progress() -> None:
    cfg = turn_config()
    tr, inputs = turn_inputs(cfg, duration=12.0)
    seen: list[int] = []
    res = oracle.oracle_replay(inputs, cfg, given_init(tr), 0.1, progress=seen.append)
    assert seen == [1000, len(inputs.imu.t_s) - 1000]  # increments, as driver.replay
    np.testing.assert_allclose(np.diff(res.t_s), 0.1, atol=1e-9)
    assert res.imu_samples == len(inputs.imu.t_s) - 1


def test_lever_arm_jacobians_follow_the_truth() -> None:
    cfg = turn_config()
    cfg.gps.lever_arm_jacobian = True
    cfg.sonar.mount_jacobian = True
    tr, inputs = turn_inputs(cfg, duration=20.0)
    res = oracle.oracle_replay(inputs, cfg, given_init(tr))
    assert np.linalg.norm(res.x[:, oracle.POS] - tr.position(res.t_s), axis=1).max() < 0.01


# ------------------------------------------------------------------ static alignment


def static_inputs(cfg: Any, truth: F64, duration: float = 8.0) -> ReplayInputs:
    """A vehicle at rest with attitude/position/gyro bias of `truth`; exact sensors."""
    q = truth[oracle.QUAT]
    rot = Rotation.from_quat([q[1], q[2], q[3], q[0]])
    t = np.arange(int(duration * 100) + 1, dtype=np.float64) * 0.01 + 0.5
    n = len(t)
    f = np.tile(rot.inv().apply([0.0, 0.0, -G]), (n, 1))
    w = np.tile(truth[oracle.GYRO_BIAS], (n, 1))
    tg = np.arange(0.45, duration + 0.5, 0.2)
    antenna = truth[oracle.POS] + rot.apply(np.asarray(cfg.gps.antenna_position_m))
    tm = np.arange(0.42, duration + 0.5, 0.05)
    mag = rot.inv().apply(MAG_NED)
    ts = np.arange(0.41, duration + 0.5, 0.1)
    mount_d = rot.apply(np.asarray(cfg.sonar.position_m))[2]
    range_m = -(truth[2] + mount_d) - truth[oracle.TERRAIN]

    def const(v: F64, n: int) -> Any:
        return tuple(np.full(n, c) for c in v)

    return ReplayInputs(
        t0_ns=0,
        imu=ImuColumns(t, cols3(f), cols3(w)),
        gps_position=Vector3Columns(
            tg, const(antenna, len(tg)), const(np.full(3, np.nan), len(tg))
        ),
        gps_velocity=Vector3Columns(
            tg, const(np.zeros(3), len(tg)), const(np.full(3, np.nan), len(tg))
        ),
        mag=Vector3Columns(tm, const(mag, len(tm)), const(np.full(3, np.nan), len(tm))),
        sonar=RangeColumns(ts, np.full(len(ts), range_m), np.ones(len(ts), dtype=bool)),
    )


def test_static_alignment_recovers_attitude_and_gyro_bias() -> None:
    cfg = default_config()
    cfg.gps.antenna_position_m = (0.4, -0.1, -0.5)
    cfg.sonar.position_m = (0.2, 0.0, 0.3)
    decl = math.atan2(MAG_NED[1], MAG_NED[0])
    cfg.mag.declination_rad = decl
    roll, pitch, yaw = 3.0 * DEG, -2.0 * DEG, 120.0 * DEG
    truth = np.zeros(NUM_STATES)
    truth[oracle.POS] = (12.0, -7.0, -1.5)
    truth[oracle.QUAT] = scalar_first(Rotation.from_euler("ZYX", [yaw, pitch, roll]))
    truth[oracle.GYRO_BIAS] = (0.001, -0.002, 0.0005)
    truth[oracle.TERRAIN] = 0.3
    inputs = static_inputs(cfg, truth)
    res = oracle.oracle_replay(inputs, cfg, InitialState(mode="static", static_duration_s=5.0))
    assert res.init_t_s == pytest.approx(5.5)
    x0 = res.x[0]
    euler = Rotation.from_quat(x0[[7, 8, 9, 6]]).as_euler("ZYX")
    np.testing.assert_allclose(euler, [yaw, pitch, roll], atol=1e-12)
    np.testing.assert_allclose(x0[oracle.GYRO_BIAS], truth[oracle.GYRO_BIAS], atol=1e-15)
    np.testing.assert_allclose(x0[oracle.POS], truth[oracle.POS], atol=1e-12)
    assert x0[oracle.TERRAIN] == pytest.approx(truth[oracle.TERRAIN], abs=1e-12)
    np.testing.assert_array_equal(x0[oracle.VEL], 0.0)
    np.testing.assert_array_equal(x0[oracle.ACC_BIAS], 0.0)
    # Measurements before the first IMU sample: not initialised, and not aligned.
    mag = res.innovations["mag"]
    assert (mag.status[mag.t_s < 0.5] == oracle.UpdateStatus.NOT_INITIALISED).all()
    assert (mag.status[mag.t_s < 5.5] == oracle.UpdateStatus.NOT_INITIALISED).all()
    assert (mag.status[mag.t_s >= 5.5] == oracle.UpdateStatus.ACCEPTED).all()
    # At rest the estimate stays put.
    assert np.abs(res.x[:, oracle.POS] - truth[oracle.POS]).max() < 1e-6


@pytest.mark.parametrize("yaw_deg", [120.0, 180.0, -60.0])
def test_static_alignment_covariance_is_the_levellings(yaw_deg: float) -> None:
    """At rest the mean specific force carries the accelerometer bias, so the levelled roll
    and pitch are wrong by b/g: the initial P must say so. Its regression of the attitude on
    the bias state, P_qb P_bb⁻¹ δb with δb = −b (the state starts at 0), predicts the
    attitude error a known bias makes, to first order in b/g (what is left is second order:
    a quarter of the bias leaves a quarter of the relative miss); the tilt 1σ is the bias prior's over g, the heading's 2 ·
    init.quat_sigma."""
    cfg = default_config()
    prm = replace(oracle.Params.of(cfg), declination_rad=math.atan2(MAG_NED[1], MAG_NED[0]))
    truth_r = Rotation.from_euler("ZYX", [yaw_deg * DEG, -2.0 * DEG, 3.0 * DEG])
    q_true = scalar_first(truth_r)

    def aligned_with(bias: F64) -> tuple[F64, F64, float]:
        s = oracle.StaticAlignment()
        for sign in (-1.0, 1.0):  # a scatter of ±0.1 m/s² about the mean on every axis
            s.add_imu(truth_r.inv().apply([0.0, 0.0, -G]) + bias + sign * 0.1, np.zeros(3))
        s.add_mag(truth_r.inv().apply(MAG_NED))
        s.add_gps_position(np.zeros(3))
        aligned = oracle.align_static(s, prm)
        assert aligned is not None
        x, p = aligned
        side = 1.0 if x[oracle.QUAT] @ q_true > 0 else -1.0  # q and −q: one attitude
        q = side * x[oracle.QUAT]
        p_qb = side * p[oracle.QUAT, oracle.ACC_BIAS]
        predicted = p_qb @ np.linalg.solve(p[oracle.ACC_BIAS, oracle.ACC_BIAS], -bias)
        return x, p, float(np.linalg.norm(predicted - (q - q_true)) / np.linalg.norm(q - q_true))

    bias = np.array([0.04, -0.07, 0.02])  # m/s², body
    x, p, miss = aligned_with(bias)
    _, _, miss_quarter = aligned_with(bias / 4.0)
    assert miss < 0.03  # of the attitude error the bias made (~9e-3 in q)
    assert miss_quarter < miss / 3.0  # second order in the bias
    g = oracle.attitude_error_jacobian(x[oracle.QUAT])
    att = g @ p[oracle.QUAT, oracle.QUAT] @ g.T  # NED rotation-vector covariance, rad²
    sigma_b = float(cfg.init.accel_bias_sigma_mps2)
    heading_sigma = 2.0 * float(cfg.init.quat_sigma)
    # Tilt: the bias over g and the mean's noise (0.1²/2 per axis), rotated by the (small)
    # roll and pitch of this attitude.
    tilt_sigma = math.sqrt(sigma_b**2 + 0.1**2 / 2.0) / G
    np.testing.assert_allclose(np.sqrt(np.diag(att)[:2]), tilt_sigma, rtol=0.01)
    # Heading: its own 1σ, plus what the tilt error does to the levelled field (up to
    # tan(dip) per radian of tilt, on both tilt axes).
    tan_dip = MAG_NED[2] / math.hypot(MAG_NED[0], MAG_NED[1])
    coupled = math.hypot(heading_sigma, tan_dip * math.sqrt(2.0) * tilt_sigma)
    assert heading_sigma < math.sqrt(att[2, 2]) <= coupled
    # PSD; singular only along q itself (the unit norm), not along tilt − J b.
    eig = np.linalg.eigvalsh(p)
    assert eig[0] > -1e-18 and eig[1] > 1e-8


def test_static_alignment_waits_for_every_sensor() -> None:
    cfg = default_config()
    truth = np.zeros(NUM_STATES)
    truth[oracle.QUAT] = (1.0, 0.0, 0.0, 0.0)
    inputs = static_inputs(cfg, truth)
    inputs.mag = Vector3Columns(
        inputs.mag.t_s + 6.0, inputs.mag.value, inputs.mag.sigma
    )  # first field at 6.42 s
    res = oracle.oracle_replay(inputs, cfg, InitialState(mode="static", static_duration_s=1.0))
    assert res.init_t_s == pytest.approx(6.43)
    s = oracle.StaticAlignment()
    assert oracle.align_static(s, oracle.Params.of(cfg)) is None


# ------------------------------------------------------------------ gating and statuses


def with_extra(cols: Vector3Columns, t: float, value: F64) -> Vector3Columns:
    k = int(np.searchsorted(cols.t_s, t))
    return Vector3Columns(
        np.insert(cols.t_s, k, t),
        tuple(np.insert(c, k, v) for c, v in zip(cols.value, value, strict=True)),  # type: ignore[arg-type]
        tuple(np.insert(c, k, np.nan) for c in cols.sigma),  # type: ignore[arg-type]
    )


def test_gps_outlier_is_rejected_and_changes_nothing() -> None:
    cfg = turn_config()
    tr, inputs = turn_inputs(cfg, duration=10.0)
    clean = oracle.oracle_replay(inputs, cfg, given_init(tr))
    t_bad = 5.0 + 0.05 + 0.1  # arrival; validity 5.1 s, between two regular fixes
    truth = tr.position(np.array([5.1]))[0] + tr.rotation(np.array([5.1]))[0].apply(
        np.asarray(cfg.gps.antenna_position_m)
    )
    bad = truth + np.array([0.0, 100.0 * 0.05, 100.0 * 0.07])  # 100σ east and down
    dirty_inputs = replace(inputs, gps_position=with_extra(inputs.gps_position, t_bad, bad))
    dirty = oracle.oracle_replay(dirty_inputs, cfg, given_init(tr))
    rec = dirty.innovations["gps_position"]
    k = int(np.flatnonzero(rec.t_s == t_bad)[0])
    assert rec.status[k] == oracle.UpdateStatus.REJECTED_GATE
    assert rec.innovation[k, 1] == pytest.approx(5.0, abs=0.01)
    assert rec.gate_ratio[k] > 100.0
    assert rec.nis[k] == pytest.approx(
        rec.innovation[k] @ np.linalg.solve(rec.s[k], rec.innovation[k])
    )
    np.testing.assert_array_equal(rec.r[k], np.diag(cfg.gps.position_var_m2))
    for name in ("t_s", "x", "p_diag", "att_var", "final_p"):
        np.testing.assert_array_equal(getattr(dirty, name), getattr(clean, name))
    np.testing.assert_array_equal(
        np.delete(rec.status, k), clean.innovations["gps_position"].status
    )


def test_statuses_of_unusable_measurements() -> None:
    cfg = turn_config()
    cfg.radar.latency_s = 6.0  # longer than the 5.12 s history
    tr, inputs = turn_inputs(cfg, duration=10.0)
    init = replace(given_init(tr), t_s=1.0, x=tr.state(1.0))
    ranges = inputs.sonar.range_m.copy()
    valid = inputs.sonar.valid.copy()
    ranges[50], ranges[51] = 50.0, 0.1  # beyond max, below min
    valid[52] = False
    t_radar = np.array([0.5, 1.5, 3.0, 7.5, 9.0])
    inputs = replace(
        inputs,
        sonar=RangeColumns(inputs.sonar.t_s, ranges, valid),
        radar=RangeColumns(t_radar, np.full(5, 5.0), np.ones(5, dtype=bool)),
    )
    inputs.gps_velocity = Vector3Columns(
        np.concatenate([[-0.5], inputs.gps_velocity.t_s]),
        tuple(np.concatenate([[0.0], c]) for c in inputs.gps_velocity.value),  # type: ignore[arg-type]
        tuple(np.concatenate([[np.nan], c]) for c in inputs.gps_velocity.sigma),  # type: ignore[arg-type]
    )
    res = oracle.oracle_replay(inputs, cfg, init)
    assert res.init_t_s == pytest.approx(1.0)
    s = res.innovations["sonar"]
    np.testing.assert_array_equal(s.status[50:53], [oracle.UpdateStatus.OUT_OF_RANGE] * 3)
    np.testing.assert_array_equal(s.nis[50:53], 0.0)
    assert (s.status[s.t_s < 1.0] == oracle.UpdateStatus.NOT_INITIALISED).all()
    v = res.innovations["gps_velocity"]
    assert v.status[0] == oracle.UpdateStatus.NOT_INITIALISED  # before the first IMU sample
    # Radar: before init; then, its 6 s latency being longer than the 5.12 s history (512
    # samples at 100 Hz), every validity time is older than the oldest entry.
    np.testing.assert_array_equal(res.innovations["radar"].status, [4, 3, 3, 3, 3])
    np.testing.assert_allclose(res.innovations["radar"].valid_t_s, t_radar - 6.0)
    # Sonar right after initialisation: validity 1.01 − 0.02 s is before the first entry.
    first = int(np.flatnonzero(s.t_s > 1.0)[0])
    assert s.status[first] in (oracle.UpdateStatus.NO_HISTORY, oracle.UpdateStatus.ACCEPTED)
    assert s.status[first] == (
        oracle.UpdateStatus.NO_HISTORY if s.valid_t_s[first] < 1.0 else oracle.UpdateStatus.ACCEPTED
    )


def test_disabled_and_degenerate() -> None:
    cfg = turn_config()
    cfg.gps.enabled = False
    tr, inputs = turn_inputs(cfg, duration=2.0)
    mag = np.column_stack(inputs.mag.value)
    rot = tr.rotation(inputs.mag.t_s)
    mag[5] = rot[5].inv().apply([0.0, 0.0, 4.5e-5])  # vertical field: no heading
    inputs.mag = Vector3Columns(inputs.mag.t_s, cols3(mag), inputs.mag.sigma)
    res = oracle.oracle_replay(inputs, cfg, given_init(tr))
    assert (res.innovations["gps_position"].status == oracle.UpdateStatus.DISABLED).all()
    assert (res.innovations["gps_velocity"].status == oracle.UpdateStatus.DISABLED).all()
    assert res.innovations["mag"].status[5] == oracle.UpdateStatus.DEGENERATE
    assert (np.delete(res.innovations["mag"].status, 5) == 0).all()


def test_receiver_sigma_sets_r() -> None:
    cfg = turn_config()
    cfg.gps.use_receiver_sigma = True
    cfg.gps.receiver_sigma_scale = 2.0
    tr, inputs = turn_inputs(cfg, duration=2.0)
    n = len(inputs.gps_position.t_s)
    sig = (np.full(n, 0.02), np.full(n, np.nan), np.full(n, -1.0))
    inputs.gps_position = Vector3Columns(inputs.gps_position.t_s, inputs.gps_position.value, sig)
    res = oracle.oracle_replay(inputs, cfg, given_init(tr))
    np.testing.assert_allclose(
        res.innovations["gps_position"].r[0], np.diag([0.0016, 0.0025, 0.0049])
    )


def test_lever_arm_rate_noise_is_the_sampled_covariance() -> None:
    # The GPS velocity's lever-arm term T (ω̄ × r) with ω̄ noisy: its covariance, drawn,
    # is what lever_rate_r adds to R (a sign or transpose slip would show here).
    rng = np.random.default_rng(11)
    x = random_state(rng, True)
    r = np.array([-1.2, 0.3, -0.6])
    var = 2.5e-3
    w = rng.normal(scale=math.sqrt(var), size=(400_000, 3))
    t = oracle.rotation_matrix(x[oracle.QUAT])
    drawn = np.cov((np.cross(w, r) @ t.T).T)
    np.testing.assert_allclose(oracle.lever_rate_r(x, r, var), drawn, atol=0.01 * var * (r @ r))
    assert not oracle.lever_rate_r(x, r, 0.0).any()


def test_gps_velocity_r_holds_the_lever_arm_rate_noise() -> None:
    # R of each velocity update: the configured variances plus σ²_ω T(|r|²I − rrᵀ)Tᵀ with
    # σ²_ω = N² / rate_window_s (a 50 ms window over a 100 Hz IMU).
    cfg = turn_config()
    cfg.gps.antenna_position_m = (0.5, 0.2, -0.3)
    cfg.gps.lever_arm_gyro_var_rad2ps = 8.0e-5
    tr, inputs = turn_inputs(cfg, duration=2.0)
    res = oracle.oracle_replay(inputs, cfg, given_init(tr))
    rec = res.innovations["gps_velocity"]
    arm = np.asarray(cfg.gps.antenna_position_m)
    expected_var = 8.0e-5 / cfg.rate_window_s
    configured = np.diag(np.asarray(cfg.gps.velocity_var_m2ps2, dtype=np.float64))
    fused = np.flatnonzero(np.isfinite(rec.r[:, 0, 0]))
    assert len(fused) > 5
    for k in fused[1:]:
        extra = rec.r[k] - configured
        # |r|² I − (Tr)(Tr)ᵀ: its trace is 2|r|² and Tr its null vector, whatever T is.
        assert np.trace(extra) == pytest.approx(2.0 * expected_var * (arm @ arm), rel=1e-9)
        assert np.linalg.eigvalsh(extra)[0] == pytest.approx(0.0, abs=1e-15)


# ------------------------------------------------------------------ lazy history


def test_lazy_history_equals_pushed_state_plus_corrections() -> None:
    cfg = turn_config()
    tr, inputs = turn_inputs(cfg, duration=8.0)
    prm = oracle.Params.of(cfg)
    f = oracle.OracleFilter(prm)
    init = given_init(tr)
    x0 = init.x.copy()
    x0[oracle.POS] += (0.05, -0.03, 0.02)  # an error the updates will correct
    f.initialise(0.0, x0, init.p * 100)
    accel, gyro = np.column_stack(inputs.imu.accel), np.column_stack(inputs.imu.gyro)
    pushed = [(0.0, f.x.copy())]
    for i in range(1, 301):
        f.propagate(float(inputs.imu.t_s[i]), accel[i], gyro[i])
        pushed.append((f.time, f.x.copy()))
    before = f.correction_sum.copy()
    pos = np.column_stack(inputs.gps_position.value)
    applied = np.zeros(NUM_STATES)
    for k in range(3):
        x_before = f.x.copy()
        rec = f.update_gps_position(2.9 + 0.01 * k, pos[13], np.full(3, np.nan))
        assert rec.status == oracle.UpdateStatus.ACCEPTED
        assert np.abs(f.x - x_before).max() > 0
    applied = f.correction_sum - before
    assert np.abs(applied[oracle.POS]).max() > 1e-3
    for t, x in pushed[::37] + pushed[-1:]:
        want = x + applied
        want[oracle.QUAT] /= np.linalg.norm(want[oracle.QUAT])
        got = f.lookup(t)
        assert got is not None
        np.testing.assert_allclose(got[0], want, rtol=0, atol=1e-14)
    # Between two entries: the interpolation of the corrected entries.
    (ta, xa), (tb, xb) = pushed[100], pushed[101]
    got = f.lookup(0.25 * ta + 0.75 * tb)
    assert got is not None
    want = (xa + applied) + 0.75 * ((xb + applied) - (xa + applied))
    want[oracle.QUAT] /= np.linalg.norm(want[oracle.QUAT])
    np.testing.assert_allclose(got[0], want, atol=1e-14)
    np.testing.assert_allclose(got[1], gyro[100] + 0.75 * (gyro[101] - gyro[100]), atol=1e-15)
    # The newest entry agrees with the current state up to second order in the corrections:
    # the state renormalises q after each one, the lazy entry once after their sum.
    got = f.lookup(f.time + 1.0)
    assert got is not None
    np.testing.assert_allclose(got[0], f.x, atol=1e-8)
    # Capacity: 512 entries; older lookups fail.
    for i in range(301, 700):
        f.propagate(float(inputs.imu.t_s[i]), accel[i], gyro[i])
    assert len(f.history) == oracle.HISTORY_CAPACITY
    oldest = float(inputs.imu.t_s[699 - 511])
    assert f.lookup(oldest) is not None
    assert f.lookup(oldest - 1e-6) is None


def test_propagate_statuses() -> None:
    cfg = default_config()
    f = oracle.OracleFilter(oracle.Params.of(cfg))
    a, w = np.array([0.0, 0.0, -G]), np.array([0.0, 0.0, 0.1])
    assert f.propagate(1.0, a, w) == oracle.PropagateStatus.NOT_INITIALISED
    x = np.zeros(NUM_STATES)
    x[oracle.QUAT] = (2.0, 0.0, 0.0, 0.0)  # renormalised by initialise
    f.initialise(1.0, x, np.eye(NUM_STATES))
    assert f.x[6] == 1.0
    assert f.propagate(1.0, a, w) == oracle.PropagateStatus.TIME_NOT_INCREASING
    assert f.propagate(0.9, a, w) == oracle.PropagateStatus.TIME_NOT_INCREASING
    assert f.propagate(1.01, a, w) == oracle.PropagateStatus.OK
    assert f.propagate(1.5, a, w) == oracle.PropagateStatus.GAP
    np.testing.assert_allclose(f.x[oracle.VEL], 0.0, atol=1e-12)  # level, at rest
    assert oracle.quat_yaw(f.x[oracle.QUAT]) == pytest.approx(0.05, abs=1e-12)


def test_bad_initial_mode() -> None:
    cfg = default_config()
    _, inputs = turn_inputs(cfg, duration=1.0)
    with pytest.raises(ValueError, match="mode"):
        oracle.oracle_replay(inputs, cfg, InitialState(mode="magic"))


def test_accepts_the_replay_config_dataclasses() -> None:
    """The FilterConfig tree of replay/config.py duck-types as FilterConfigLike; its defaults
    are config.hpp's, so it replays exactly as the SimpleNamespace defaults here."""
    tr, inputs = turn_inputs(default_config(), duration=3.0)
    a = oracle.oracle_replay(inputs, FilterConfig(), given_init(tr))
    b = oracle.oracle_replay(inputs, default_config(), given_init(tr))
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.final_p, b.final_p)
