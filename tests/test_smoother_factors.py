"""nav_tune.smoother.factors: Jacobians against central finite differences on the manifold,
error values against hand-computed cases, GTSAM's lever-arm factors, robust kernels."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np
import numpy.typing as npt
import pytest
from gtsam.symbol_shorthand import B, L, O, T, V, W, X

from nav_tune.replay.config import FilterConfig
from nav_tune.smoother import factors, graph

F64 = npt.NDArray[np.float64]
UNIT1: Any = gtsam.noiseModel.Unit.Create(1)
UNIT3: Any = gtsam.noiseModel.Unit.Create(3)
STEP = 1e-6
SEEDS = range(25)


# --- helpers -----------------------------------------------------------------------------------


def _rot(rng: np.random.Generator, max_angle: float = 3.1) -> Any:
    """A random rotation, angles up to max_angle rad (large rotations included)."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return gtsam.Rot3.Expmap(axis * rng.uniform(0.0, max_angle))


def _pose(rng: np.random.Generator) -> Any:
    return gtsam.Pose3(_rot(rng), rng.uniform(-500.0, 500.0, 3))


def _bias(rng: np.random.Generator) -> Any:
    return gtsam.imuBias.ConstantBias(rng.normal(0.0, 0.3, 3), rng.normal(0.0, 0.2, 3))


def _analytic(factor: Any, values: Any) -> list[F64]:
    """The factor's Jacobian blocks, key by key, through GTSAM's linearize (unit noise: A = H)."""
    a, _ = factor.linearize(values).jacobian()
    keys = factor.keys()
    dims = [values.zeroVectors().at(k).shape[0] for k in keys]
    cols = np.cumsum([0, *dims])
    return [a[:, cols[i] : cols[i + 1]] for i in range(len(dims))]


def _numerical(
    factor: Any, values: Any, fn: Callable[[Any], F64] | None = None, angle: bool = False
) -> list[F64]:
    """Central differences of fn(values) (default the unwhitened error), each tangent coordinate
    of each key perturbed ±STEP through values.retract."""
    fn = fn or (lambda v: np.asarray(factor.unwhitenedError(v), dtype=np.float64))
    blocks = []
    keys = factor.keys()
    for key in keys:
        dim = values.zeroVectors().at(key).shape[0]
        cols = []
        for j in range(dim):
            d = np.zeros(dim)
            d[j] = STEP
            plus, minus = gtsam.VectorValues(), gtsam.VectorValues()
            plus.insert(key, d)
            minus.insert(key, -d)
            diff = fn(values.retract(plus)) - fn(values.retract(minus))
            if angle:
                diff = np.array([factors.wrap_angle(x) for x in diff])
            cols.append(diff / (2.0 * STEP))
        blocks.append(np.stack(cols, axis=1))
    return blocks


def _assert_jacobians(factor: Any, values: Any) -> None:
    for key, got, want in zip(
        factor.keys(), _analytic(factor, values), _numerical(factor, values), strict=True
    ):
        np.testing.assert_allclose(
            got, want, rtol=1e-5, atol=1e-5 * (1.0 + np.abs(want).max()), err_msg=str(key)
        )


def _values(items: dict[int, Any]) -> Any:
    v = gtsam.Values()
    for k, x in items.items():
        v.insert(k, x)
    return v


def _yaw(rot: F64) -> float:
    return math.atan2(rot[1, 0], rot[0, 0])


# --- GPS position ------------------------------------------------------------------------------


def test_gps_factor_arm_zero_error_for_known_lever_arm() -> None:
    pose = gtsam.Pose3(gtsam.Rot3.Ypr(math.radians(90.0), 0.1, -0.2), np.array([1.0, 2.0, -3.0]))
    arm = np.array([0.5, -0.3, -0.2])
    z = pose.translation() + pose.rotation().matrix() @ arm
    plain = factors.gps_position_factor(X(0), z, UNIT3, arm)
    calib = factors.gps_position_factor(X(0), z, UNIT3, np.zeros(3), arm_key=L(0))
    assert isinstance(plain, gtsam.GPSFactorArm)
    assert isinstance(calib, gtsam.GPSFactorArmCalib)
    values = _values({X(0): pose, L(0): arm})
    np.testing.assert_allclose(factors.residuals(plain, values), 0.0, atol=1e-12)
    np.testing.assert_allclose(factors.residuals(calib, values), 0.0, atol=1e-12)
    # z − h: a measurement 1 m further north gives +1 m north.
    north = factors.gps_position_factor(X(0), z + np.array([1.0, 0.0, 0.0]), UNIT3, arm)
    np.testing.assert_allclose(factors.residuals(north, values), [1.0, 0.0, 0.0], atol=1e-12)
    # The level-yaw-90° lever arm by hand: body x (0.5) points east, body y (−0.3) south.
    level = _values({X(0): gtsam.Pose3(gtsam.Rot3.Yaw(math.pi / 2), np.zeros(3))})
    res = factors.residuals(factors.gps_position_factor(X(0), np.zeros(3), UNIT3, arm), level)
    np.testing.assert_allclose(res, [-0.3, -0.5, 0.2], atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_gps_factor_arm_jacobians(seed: int) -> None:
    """GTSAM's own factors under the same finite-difference check: the conventions agree."""
    rng = np.random.default_rng(seed)
    arm = rng.uniform(-5.0, 5.0, 3)
    values = _values({X(0): _pose(rng), L(0): arm})
    z = rng.uniform(-500.0, 500.0, 3)
    _assert_jacobians(factors.gps_position_factor(X(0), z, UNIT3, arm), values)
    _assert_jacobians(factors.gps_position_factor(X(0), z, UNIT3, arm, arm_key=L(0)), values)


def test_gps_position_offset_value() -> None:
    pose = gtsam.Pose3(gtsam.Rot3.Yaw(math.pi / 2), np.array([10.0, 20.0, -5.0]))
    arm = np.array([1.0, 0.0, 0.0])
    values = _values({X(0): pose, V(0): np.array([10.0, 0.0, -2.0]), O(0): 0.1})
    f = factors.gps_position_factor(X(0), np.zeros(3), UNIT3, arm, vel_key=V(0), offset_key=O(0))
    # h = t + R r − v δ = (10, 20, −5) + (0, 1, 0) − (1, 0, −0.2)
    np.testing.assert_allclose(factors.residuals(f, values), [-9.0, -21.0, 4.8], atol=1e-12)
    values.insert(L(0), np.array([0.0, 2.0, 0.0]))  # body y → south
    g = factors.gps_position_factor(
        X(0), np.zeros(3), UNIT3, arm, arm_key=L(0), vel_key=V(0), offset_key=O(0)
    )
    np.testing.assert_allclose(factors.residuals(g, values), [-7.0, -20.0, 4.8], atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("calibrate_arm", [False, True])
def test_gps_position_offset_jacobians(seed: int, calibrate_arm: bool) -> None:
    rng = np.random.default_rng(seed)
    arm = rng.uniform(-5.0, 5.0, 3)
    values = _values(
        {
            X(0): _pose(rng),
            V(0): rng.uniform(-30.0, 30.0, 3),
            O(0): rng.uniform(-0.3, 0.3),
            L(0): rng.uniform(-5.0, 5.0, 3),
        }
    )
    f = factors.gps_position_factor(
        X(0),
        rng.uniform(-500.0, 500.0, 3),
        UNIT3,
        arm,
        arm_key=L(0) if calibrate_arm else None,
        vel_key=V(0),
        offset_key=O(0),
    )
    assert len(f.keys()) == (4 if calibrate_arm else 3)
    _assert_jacobians(f, values)


@pytest.mark.parametrize("with_arm", [False, True], ids=["fixed arm", "arm variable"])
def test_position_offset_factor_jacobians_match_finite_differences(with_arm: bool) -> None:
    """The GPS position factor with a time offset that moves the antenna back along its
    whole velocity, lever-arm rotation included (gps_position_offset_factor): analytic
    Jacobians against central differences through the manifold, large rotations and arms."""
    rng = np.random.default_rng(7)
    for _ in range(10):
        rot = gtsam.Rot3.Expmap(rng.normal(0.0, 1.5, 3))
        values = _values({
            X(0): gtsam.Pose3(rot, rng.normal(0.0, 20.0, 3)),
            V(0): rng.normal(0.0, 5.0, 3),
            O(0): float(rng.normal(0.0, 0.05)),
        })  # fmt: skip
        if with_arm:
            values.insert(L(0), rng.normal(0.0, 1.0, 3))
        factor = factors.gps_position_offset_factor(
            X(0), V(0), O(0), z_ned=rng.normal(0.0, 20.0, 3),
            body_rate_radps=rng.normal(0.0, 2.0, 3), lever_arm_m=rng.normal(0.0, 1.5, 3),
            noise=UNIT3, arm_key=L(0) if with_arm else None,
        )  # fmt: skip
        assert len(factor.keys()) == (4 if with_arm else 3)
        for key, got, want in zip(
            factor.keys(), _analytic(factor, values), _numerical(factor, values), strict=True
        ):
            np.testing.assert_allclose(got, want, atol=1e-6, err_msg=str(key))


def test_gps_position_argument_errors() -> None:
    with pytest.raises(ValueError, match="vel_key"):
        factors.gps_position_factor(X(0), np.zeros(3), UNIT3, np.zeros(3), offset_key=O(0))
    with pytest.raises(ValueError, match="vel_key"):
        factors.gps_position_factor(X(0), np.zeros(3), UNIT3, np.zeros(3), vel_key=V(0))
    with pytest.raises(ValueError, match="z_ned"):
        factors.gps_position_factor(X(0), np.array([1.0, math.nan, 0.0]), UNIT3, np.zeros(3))


# --- GPS velocity ------------------------------------------------------------------------------


def _velocity_values(rng: np.random.Generator) -> Any:
    return _values(
        {
            V(0): rng.uniform(-30.0, 30.0, 3),
            V(1): rng.uniform(-30.0, 30.0, 3),
            X(1): _pose(rng),
            B(1): _bias(rng),
            L(0): rng.uniform(-5.0, 5.0, 3),
            W(0): rng.uniform(-0.3, 0.3),
        }
    )


def test_gps_velocity_lever_arm_term_for_known_yaw_rate() -> None:
    """A level vehicle turning at 0.5 rad/s with the antenna 1 m ahead: the antenna moves
    0.5 m/s to the body's right, which is east at heading 0 and south at heading 90°."""
    gyro, arm = np.array([0.0, 0.0, 0.5]), np.array([1.0, 0.0, 0.0])
    zero_bias = gtsam.imuBias.ConstantBias()
    for yaw, expected in ((0.0, [2.0, 0.5, 0.0]), (math.pi / 2, [-0.5, 2.0, 0.0])):
        pose = gtsam.Pose3(gtsam.Rot3.Yaw(yaw), np.zeros(3))
        values = _values({V(1): np.array([2.0, 0.0, 0.0]), X(1): pose, B(1): zero_bias})
        cg = np.array([2.0, 0.0, 0.0]) if yaw == 0.0 else np.array([0.0, 2.0, 0.0])
        values.update(V(1), cg)
        f = factors.gps_velocity_factor(
            V(1), V(1), X(1), B(1), 1.0, np.zeros(3), gyro, gtsam.Rot3(), arm, UNIT3
        )
        np.testing.assert_allclose(-factors.residuals(f, values), expected, atol=1e-12)
    # A gyro bias of 0.1 rad/s about z leaves 0.4 rad/s: 0.4 m/s.
    values = _values(
        {
            V(1): np.zeros(3),
            X(1): gtsam.Pose3(),
            B(1): gtsam.imuBias.ConstantBias(np.zeros(3), np.array([0.0, 0.0, 0.1])),
        }
    )
    f = factors.gps_velocity_factor(
        V(1), V(1), X(1), B(1), 1.0, np.zeros(3), gyro, gtsam.Rot3(), arm, UNIT3
    )
    np.testing.assert_allclose(-factors.residuals(f, values), [0.0, 0.4, 0.0], atol=1e-12)


def test_gps_velocity_interpolation_rotation_and_offset() -> None:
    values = _values(
        {
            V(0): np.array([1.0, 0.0, 0.0]),
            V(1): np.array([3.0, 4.0, 0.0]),
            X(1): gtsam.Pose3(),
            B(1): gtsam.imuBias.ConstantBias(),
            W(0): 0.2,
        }
    )
    no_arm = np.zeros(3)
    f = factors.gps_velocity_factor(
        V(0), V(1), X(1), B(1), 0.25, np.zeros(3), np.zeros(3), gtsam.Rot3(), no_arm, UNIT3
    )
    np.testing.assert_allclose(-factors.residuals(f, values), [1.5, 1.0, 0.0], atol=1e-12)
    # v(t − δ) ≈ v(t) − a δ, a = (0, 0, −5): 1 m/s more downward.
    g = factors.gps_velocity_factor(
        V(0), V(1), X(1), B(1), 0.25, np.zeros(3), np.zeros(3), gtsam.Rot3(), no_arm, UNIT3,
        offset_key=W(0), accel_ned=np.array([0.0, 0.0, -5.0]),
    )  # fmt: skip
    np.testing.assert_allclose(-factors.residuals(g, values), [1.5, 1.0, 1.0], atol=1e-12)
    # R(t) = R_b ΔR: with R_b = I and ΔR = yaw 90°, a rate about z with the antenna ahead
    # moves it along −x (body y at t is −x at b).
    h = factors.gps_velocity_factor(
        V(0), V(1), X(1), B(1), 0.0, np.zeros(3), np.array([0.0, 0.0, 1.0]),
        gtsam.Rot3.Yaw(math.pi / 2), np.array([1.0, 0.0, 0.0]), UNIT3,
    )  # fmt: skip
    np.testing.assert_allclose(-factors.residuals(h, values), [0.0, 0.0, 0.0], atol=1e-12)
    h_res = -factors.residuals(h, values) - values.atVector(V(0))
    np.testing.assert_allclose(h_res, [-1.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize(
    ("one_velocity", "calibrate_arm", "offset"),
    [(False, False, False), (False, True, False), (False, False, True), (False, True, True),
     (True, False, False), (True, True, True)],
)  # fmt: skip
def test_gps_velocity_jacobians(
    seed: int, one_velocity: bool, calibrate_arm: bool, offset: bool
) -> None:
    rng = np.random.default_rng(seed)
    values = _velocity_values(rng)
    f = factors.gps_velocity_factor(
        V(1) if one_velocity else V(0),
        V(1),
        X(1),
        B(1),
        float(rng.uniform(0.0, 1.0)),
        rng.uniform(-30.0, 30.0, 3),
        rng.normal(0.0, 2.0, 3),
        _rot(rng),
        rng.uniform(-5.0, 5.0, 3),
        UNIT3,
        arm_key=L(0) if calibrate_arm else None,
        offset_key=W(0) if offset else None,
        accel_ned=rng.normal(0.0, 5.0, 3) if offset else None,
    )
    assert len(f.keys()) == 4 - one_velocity + calibrate_arm + offset
    _assert_jacobians(f, values)


def test_gps_velocity_argument_errors() -> None:
    args = (np.zeros(3), np.zeros(3), gtsam.Rot3(), np.zeros(3), UNIT3)
    with pytest.raises(ValueError, match="alpha"):
        factors.gps_velocity_factor(V(0), V(1), X(1), B(1), 1.5, *args)
    with pytest.raises(ValueError, match="accel_ned"):
        factors.gps_velocity_factor(V(0), V(1), X(1), B(1), 0.5, *args, offset_key=W(0))


# --- heading -----------------------------------------------------------------------------------


def _field_ned(declination: float, dip: float) -> F64:
    return np.array(
        [
            math.cos(dip) * math.cos(declination),
            math.cos(dip) * math.sin(declination),
            math.sin(dip),
        ]
    )


def test_heading_zero_error_at_true_attitude() -> None:
    """A level vehicle heading 30° measuring the field that attitude implies: error 0; the
    pose 0.1 rad further clockwise: error +0.1, residual (ψ_mag − ψ) −0.1."""
    decl = math.radians(12.0)
    m_ned = 50e-6 * _field_ned(decl, math.radians(60.0))
    rot = gtsam.Rot3.Yaw(math.radians(30.0))
    field = rot.matrix().T @ m_ned
    f = factors.heading_factor(X(0), field, gtsam.Rot3(), decl, UNIT1)
    values = _values({X(0): gtsam.Pose3(rot, np.zeros(3))})
    np.testing.assert_allclose(factors.residuals(f, values), [0.0], atol=1e-12)
    values.update(X(0), gtsam.Pose3(gtsam.Rot3.Yaw(math.radians(30.0) + 0.1), np.zeros(3)))
    np.testing.assert_allclose(factors.residuals(f, values), [-0.1], atol=1e-12)
    # Tilted, with ΔR: the field measured at t with R(t) = R_k ΔR.
    r_k = gtsam.Rot3.Ypr(2.5, 0.4, -0.6)
    d_rot = gtsam.Rot3.Ypr(0.05, -0.02, 0.03)
    field_t = (r_k.matrix() @ d_rot.matrix()).T @ m_ned
    g = factors.heading_factor(X(0), field_t, d_rot, decl, UNIT1)
    values.update(X(0), gtsam.Pose3(r_k, np.ones(3)))
    np.testing.assert_allclose(factors.residuals(g, values), [0.0], atol=1e-12)


def test_heading_wraps() -> None:
    """Headings either side of ±180° are 0.02 rad apart, not 2π − 0.02."""
    decl = 0.0
    field = gtsam.Rot3.Yaw(math.pi - 0.01).matrix().T @ _field_ned(decl, 1.0)
    f = factors.heading_factor(X(0), field, gtsam.Rot3(), decl, UNIT1)
    values = _values({X(0): gtsam.Pose3(gtsam.Rot3.Yaw(-math.pi + 0.01), np.zeros(3))})
    np.testing.assert_allclose(factors.residuals(f, values), [-0.02], atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_heading_jacobian_is_the_yaw_derivative(seed: int) -> None:
    rng = np.random.default_rng(seed)
    d_rot = _rot(rng, 0.3)
    field = rng.normal(size=3)
    f = factors.heading_factor(X(0), field, d_rot, rng.uniform(-0.3, 0.3), UNIT1)
    r_k = _rot(rng)
    while abs(r_k.matrix() @ d_rot.matrix())[2, 0] > 0.95:  # keep away from pitch ±90°
        r_k = _rot(rng)
    values = _values({X(0): gtsam.Pose3(r_k, rng.uniform(-100.0, 100.0, 3))})
    (got,) = _analytic(f, values)
    dr = d_rot.matrix()

    def yaw_of_r_m(v: Any) -> F64:
        return np.array([_yaw(v.atPose3(X(0)).rotation().matrix() @ dr)])

    (want,) = _numerical(f, values, yaw_of_r_m, angle=True)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # A rotation ε about the NED down axis (left perturbation Rᵀ e_z ε in body axes) changes the
    # error by exactly ε, and J gives 1 along it.
    e0 = factors.residuals(f, values)[0]
    turned = _values({X(0): gtsam.Pose3(gtsam.Rot3.Yaw(0.2) * r_k, np.zeros(3))})
    assert factors.wrap_angle(e0 - factors.residuals(f, turned)[0]) == pytest.approx(0.2, abs=1e-9)
    assert float(got[0, :3] @ r_k.matrix()[2]) == pytest.approx(1.0, abs=1e-9)
    # Roll and pitch (Euler) changes of R_m carry no heading information: J · δ = 0.
    y, p, r = (r_k * d_rot).ypr()
    for dp, dr_ in ((1e-6, 0.0), (0.0, 1e-6)):
        moved = gtsam.Rot3.Ypr(y, p + dp, r + dr_) * d_rot.inverse()
        delta = gtsam.Rot3.Logmap(r_k.between(moved))
        assert abs(float(got[0, :3] @ delta)) < 1e-12


def test_heading_full_derivative_when_level_and_field_horizontal() -> None:
    """Level, with a horizontal field, tilting does not move the field's azimuth: the
    yaw-only Jacobian is then the error's own derivative."""
    rot = gtsam.Rot3.Yaw(0.7)
    field = rot.matrix().T @ _field_ned(0.1, 0.0)
    f = factors.heading_factor(X(0), field, gtsam.Rot3(), 0.1, UNIT1)
    values = _values({X(0): gtsam.Pose3(rot, np.array([1.0, 2.0, 3.0]))})
    (got,) = _analytic(f, values)
    (want,) = _numerical(f, values, angle=True)
    np.testing.assert_allclose(got, want, atol=1e-8)
    np.testing.assert_allclose(got, [[0.0, 0.0, 1.0, 0.0, 0.0, 0.0]], atol=1e-12)


def test_heading_gimbal_lock_gives_zero_gradient() -> None:
    f = factors.heading_factor(X(0), np.array([1.0, 0.0, 0.0]), gtsam.Rot3(), 0.0, UNIT1)
    values = _values({X(0): gtsam.Pose3(gtsam.Rot3.Pitch(math.pi / 2), np.zeros(3))})
    (got,) = _analytic(f, values)
    np.testing.assert_array_equal(got, np.zeros((1, 6)))
    with pytest.raises(ValueError, match="zero"):
        factors.heading_factor(X(0), np.zeros(3), gtsam.Rot3(), 0.0, UNIT1)


# --- range and terrain -------------------------------------------------------------------------


def test_range_terrain_offset_gives_one_metre_residual() -> None:
    """10 m above the origin, level, no mount offset: predicted 10 m. Terrain really 1 m up
    reads 9 m: with the terrain variable at 0 the residual is −1 m, at 1 m it is 0."""
    values = _values(
        {X(0): gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, -10.0])), V(0): np.zeros(3), T(0): 0.0}
    )
    f = factors.range_factor(X(0), V(0), T(0), 9.0, 0.0, np.zeros(3), UNIT1)
    np.testing.assert_allclose(factors.residuals(f, values), [-1.0], atol=1e-12)
    values.update(T(0), 1.0)
    np.testing.assert_allclose(factors.residuals(f, values), [0.0], atol=1e-12)


def test_range_mount_and_velocity() -> None:
    """Pitched nose up 30°, sensor 0.5 m ahead and 0.2 m below the CG, descending 2 m/s, read
    0.05 s after the keyframe: the mount is 0.5 sin 30° higher and 0.2 cos 30° lower."""
    pitch = math.radians(30.0)
    pose = gtsam.Pose3(gtsam.Rot3.Pitch(pitch), np.array([0.0, 0.0, -10.0]))
    values = _values({X(0): pose, V(0): np.array([3.0, 0.0, 2.0]), T(0): 0.5})
    f = factors.range_factor(X(0), V(0), T(0), 0.0, 0.05, np.array([0.5, 0.0, 0.2]), UNIT1)
    mount_down = -0.5 * math.sin(pitch) + 0.2 * math.cos(pitch)
    expected = -(-10.0 + 2.0 * 0.05 + mount_down) - 0.5
    np.testing.assert_allclose(-factors.residuals(f, values), [expected], atol=1e-12)


@pytest.mark.parametrize("seed", SEEDS)
def test_range_jacobians(seed: int) -> None:
    rng = np.random.default_rng(seed)
    values = _values(
        {X(0): _pose(rng), V(0): rng.uniform(-30.0, 30.0, 3), T(0): rng.uniform(-50.0, 50.0)}
    )
    f = factors.range_factor(
        X(0), V(0), T(0), rng.uniform(0.2, 100.0), rng.uniform(-0.1, 0.1),
        rng.uniform(-5.0, 5.0, 3), UNIT1,
    )  # fmt: skip
    _assert_jacobians(f, values)


def test_terrain_walk() -> None:
    f = factors.random_walk_factor(T(0), T(1), 0.5)
    values = _values({T(0): 1.0, T(1): 1.75})
    np.testing.assert_allclose(factors.residuals(f, values), [-0.75], atol=1e-12)
    assert f.error(values) == pytest.approx(0.5 * (0.75 / 0.5) ** 2)
    _assert_jacobians(factors.random_walk_factor(T(0), T(1), 1.0), values)
    with pytest.raises(ValueError, match="sigma_m"):
        factors.random_walk_factor(T(0), T(1), 0.0)


# --- robust kernels ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kernel", "threshold", "weight"),
    [
        ("none", 1.345, 1.0),
        ("huber", 1.345, 1.345 / 10.0),
        ("cauchy", 2.3849, 1.0 / (1.0 + (10.0 / 2.3849) ** 2)),
    ],
)
def test_robust_kernel_weight_of_a_10_sigma_residual(
    kernel: str, threshold: float, weight: float
) -> None:
    sigma = 0.3
    base = gtsam.noiseModel.Isotropic.Sigma(1, sigma)
    noise = factors.robust(base, kernel, threshold)
    assert (noise is base) == (kernel == "none")
    values = _values({T(0): 0.0, T(1): 10.0 * sigma})
    plain = gtsam.BetweenFactorDouble(T(0), T(1), 0.0, base)
    robust = gtsam.BetweenFactorDouble(T(0), T(1), 0.0, noise)
    a_plain, b_plain = plain.linearize(values).jacobian()
    a_robust, b_robust = robust.linearize(values).jacobian()
    # IRLS: the robust model scales the whitened system by √w.
    np.testing.assert_allclose(a_robust, math.sqrt(weight) * a_plain, rtol=1e-9)
    np.testing.assert_allclose(b_robust, math.sqrt(weight) * b_plain, rtol=1e-9)
    # The residual itself is unweighted.
    np.testing.assert_allclose(factors.residuals(robust, values), [-3.0], atol=1e-12)


def test_robust_block_weight_on_gps() -> None:
    """A 3-row factor is reweighted by the norm of its whitened residual."""
    noise = factors.robust(gtsam.noiseModel.Isotropic.Sigma(3, 2.0), "huber", 1.345)
    f = factors.gps_position_factor(X(0), np.array([12.0, 16.0, 0.0]), noise, np.zeros(3))
    values = _values({X(0): gtsam.Pose3()})
    a, _ = f.linearize(values).jacobian()
    # whitened norm |(6, 8, 0)| = 10: weight 0.1345 on all three rows.
    np.testing.assert_allclose(a[:, 3:], math.sqrt(0.1345) * 0.5 * np.eye(3), rtol=1e-9)


def test_robust_argument_errors() -> None:
    base = gtsam.noiseModel.Isotropic.Sigma(1, 1.0)
    with pytest.raises(ValueError, match="kernel"):
        factors.robust(base, "tukey", 4.685)
    with pytest.raises(ValueError, match="threshold"):
        factors.robust(base, "huber", 0.0)
    assert factors.robust(base, "none", math.inf) is base


def test_residuals_rejects_a_factor_without_error() -> None:
    with pytest.raises(TypeError):
        factors.residuals(object(), gtsam.Values())


# --- IMU lever-arm calibration ----------------------------------------------------------------


def _imu_params() -> Any:
    p = gtsam.PreintegrationCombinedParams.MakeSharedD(9.81)
    p.setAccelerometerCovariance(np.eye(3) * 0.01)
    p.setGyroscopeCovariance(np.eye(3) * 1e-4)
    p.setIntegrationCovariance(np.eye(3) * 1e-8)
    p.setBiasAccCovariance(np.eye(3) * 1e-4)
    p.setBiasOmegaCovariance(np.eye(3) * 1e-6)
    return p


def _pim(accel: F64, gyro: F64, dt: float) -> Any:
    pim = gtsam.PreintegratedCombinedMeasurements(_imu_params(), gtsam.imuBias.ConstantBias())
    for a, g in zip(accel, gyro, strict=True):
        pim.integrateMeasurement(a, g, dt)
    return pim


def test_imu_lever_arm_sensitivity_matches_gtsam_preintegration() -> None:
    """Moving the IMU lever arm by δr (with_cg_force at r₀ + δr instead of r₀) moves GTSAM's
    preintegrated Δp, Δv of every keyframe interval (imu_factors) by exactly D δr, D the
    package's graph.imu_lever_arm_sensitivity: per-point gyro bias in M, the keyframe's
    bias guess in the rotation, the rotation reset at every keyframe, uneven sample steps."""
    rng = np.random.default_rng(7)
    n = 61
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.015, n - 1))])
    points = np.array([0, 17, 40, n - 1])
    kf = t[points]
    accel = rng.normal(size=(n, 3)) + np.array([0.0, 0.0, -9.81])
    gyro = rng.normal(size=(n, 3)) * 0.8
    timeline = graph.Timeline(
        t_s=t, accel=accel, gyro=gyro, is_imu=np.ones(n, dtype=bool), keyframe_point=points,
        segment=np.clip(np.searchsorted(kf, t, side="right") - 1, 0, len(kf) - 2),
        accel_cg=accel.copy(),
    )  # fmt: skip
    gyro_bias = rng.normal(0.0, 0.05, (n, 3))  # the EKF's, per point
    bias = np.concatenate(
        [rng.normal(0.0, 0.2, (len(kf), 3)), rng.normal(0.0, 0.1, (len(kf), 3))], axis=1
    )
    r0 = rng.normal(size=3) * 0.2
    dr = np.array([2e-4, -1e-4, 3e-4])
    config = FilterConfig()

    def preintegrated(r: F64) -> list[Any]:
        tl = graph.with_cg_force(timeline, gyro_bias, r)
        return [f.preintegratedMeasurements() for f in graph.imu_factors(tl, config, kf, bias)]

    base, moved = preintegrated(r0), preintegrated(r0 + dr)
    d_p, d_v = graph.imu_lever_arm_sensitivity(timeline, kf, bias, gyro_bias)
    assert d_p.shape == d_v.shape == (len(kf) - 1, 3, 3)
    for k in range(len(kf) - 1):
        np.testing.assert_allclose(
            moved[k].deltaPij() - base[k].deltaPij(), d_p[k] @ dr, rtol=1e-4, atol=1e-12
        )
        np.testing.assert_allclose(
            moved[k].deltaVij() - base[k].deltaVij(), d_v[k] @ dr, rtol=1e-4, atol=1e-12
        )


@pytest.mark.parametrize("seed", range(5))
def test_imu_lever_arm_factor_value_and_jacobians(seed: int) -> None:
    """At r = r₀ the factor is the IMU factor (whitened); its lever-arm terms' Jacobians
    (the difference to the plain factor) agree with central finite differences."""
    rng = np.random.default_rng(seed)
    n, dt = 20, 0.01
    accel = rng.normal(size=(n, 3)) + np.array([0.0, 0.0, -9.81])
    gyro = rng.normal(size=(n, 3)) * 0.5
    imu = gtsam.CombinedImuFactor(X(0), V(0), X(1), V(1), B(0), B(1), _pim(accel, gyro, dt))
    d_p, d_v = rng.normal(size=(3, 3)) * 0.01, rng.normal(size=(3, 3)) * 0.1
    r0 = rng.normal(size=3) * 0.2
    arm = gtsam.symbol("I", 0)
    wrapped = factors.imu_lever_arm_factor(imu, arm, d_p, d_v, r0)
    values = _values({
        X(0): _pose(rng), V(0): rng.normal(size=3), X(1): _pose(rng), V(1): rng.normal(size=3),
        B(0): _bias(rng), B(1): _bias(rng), arm: r0,
    })  # fmt: skip
    np.testing.assert_allclose(
        wrapped.unwhitenedError(values), imu.whitenedError(values), rtol=1e-12, atol=1e-12
    )
    values.update(arm, r0 + rng.normal(size=3) * 0.05)

    def extra(v: Any) -> F64:
        return np.asarray(wrapped.unwhitenedError(v) - imu.whitenedError(v), dtype=np.float64)

    got = _analytic(wrapped, values)
    plain = [*_analytic(imu, values), np.zeros((15, 3))]
    want = _numerical(wrapped, values, fn=extra)
    for key, g, p, w in zip(wrapped.keys(), got, plain, want, strict=True):
        # The random states are far from what the IMU measured: the whitened errors are
        # O(10⁵), and differencing two of them (wrapped − plain) at a 1e-6 step leaves
        # ~1e-5 of rounding in these O(0.1) derivatives, hence the tolerance.
        np.testing.assert_allclose(g - p, w, rtol=2e-3, atol=1e-4 * (1.0 + np.abs(w).max()),
                                   err_msg=str(key))  # fmt: skip


def test_the_cg_force_is_finite_where_imu_stamps_repeat() -> None:
    """A recorder stamps the frames of one read alike; the Euler term ω̇ × r must still be
    the derivative of the rate (here ω = (0, 0, 2t), so ω̇ = (0, 0, 2) rad/s²), not a
    division by the zero step, at the shared stamps as elsewhere."""
    t = np.repeat(np.arange(20) * 0.01, [1, 2] * 10)
    n = len(t)
    gyro = np.column_stack([np.zeros(n), np.zeros(n), 2.0 * t])
    timeline = graph.Timeline(
        t,
        np.zeros((n, 3)),
        gyro,
        np.ones(n, dtype=bool),
        np.array([0, n - 1]),
        np.zeros(n, dtype=np.int64),
    )
    r = np.array([0.1, 0.0, 0.0])
    cg = graph.with_cg_force(timeline, np.zeros(3), r).accel_cg
    w = gyro[:, 2]
    expected = np.column_stack([w**2 * 0.1, -2.0 * 0.1 * np.ones(n), np.zeros(n)])
    np.testing.assert_allclose(cg, expected, atol=1e-12)
