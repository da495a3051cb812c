"""The smoother's measurement factors: GPS position and velocity with lever arm, magnetometer
heading, range altimeter with terrain, the terrain random walk; robust noise; residuals.

Frames and variables as the rest of nav_tune (:mod:`nav_tune.log`, the EKF's
``cpp/include/nav_tune/ekf/models.hpp``): navigation frame local NED, body FRD. A keyframe's
``Pose3`` is body→NED with its translation the centre of gravity (CG) in NED, m; velocity a
``Vector3``, the CG's in NED, m/s; ``imuBias.ConstantBias(accel, gyro)`` in body axes (m/s²,
rad/s); terrain height a ``double`` above the NED origin, m, UP positive; the GPS lever arm a
``Point3`` in body FRD from the CG to the antenna, m; GPS time offsets ``double``, s.

Every factor follows GTSAM's sign, error ``h(x) − z``; :func:`residuals` returns the unwhitened
``z − h(x)`` of any of them (the sign of the EKF's innovations).

The custom factors are :class:`gtsam.CustomFactor` with analytic Jacobians in GTSAM's right
perturbations: ``Pose3`` retract ``(R·Exp(δθ), t + R·δt)``, tangent ``[δθ, δt]`` (rotation
first, translation increment in BODY axes); ``ConstantBias`` tangent ``[δb_a, δb_g]``;
``Vector3``, ``Point3`` and ``double`` additive. ``[a]×`` is the skew matrix (``[a]× b = a × b``);
to first order ``R·Exp(δθ)·c = R c − R[c]× δθ``.

The callbacks are the smoother's hot path (every factor, every LM iteration): whatever does not
depend on the variables (rotations from the gyro, lever-arm products) is computed once when the
factor is built, the keys are captured then too (do not ``rekey`` these factors: the callback
would still read the old keys), and a callback does only small NumPy products or plain floats.
A callback must fill every Jacobian with exactly its shape: GTSAM's binding crashes the process
(no exception) on a missing or misshaped one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Final

import gtsam
import numpy as np
import numpy.typing as npt

from nav_tune.smoother.config import KERNELS

F64 = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]
# gtsam is untyped: values, factors, noise models and the Jacobian list are Any to mypy.
ErrorFunction = Callable[[Any, Any, Any], F64]

# Below this cos²(pitch) the yaw of a rotation is undefined (gimbal lock): no heading gradient.
MIN_COS2_PITCH: Final = 1e-9
_TWO_PI: Final = 2.0 * math.pi
_EYE3: Final = np.eye(3)
_ZERO3X3: Final = np.zeros((3, 3))


def _vec3(x: F64 | Sequence[float], name: str) -> Vec3:
    # Plain-float checks: numpy's isfinite/all on a 3-vector cost ~0.6 s over the
    # factors of a 30-minute flight.
    try:
        v0, v1, v2 = (float(c) for c in np.asarray(x, dtype=np.float64).reshape(-1))
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 finite numbers, got {x!r}") from None
    if not (math.isfinite(v0) and math.isfinite(v1) and math.isfinite(v2)):
        raise ValueError(f"{name} must be 3 finite numbers, got {x!r}")
    return v0, v1, v2


def _skew(a: Sequence[float] | F64) -> F64:
    """``[a]×``, so that ``_skew(a) @ b == a × b``."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def wrap_angle(angle: float) -> float:
    """The angle in [−π, π], rad."""
    return math.remainder(angle, _TWO_PI)


def _rotation_matrix(rot: Any) -> F64:
    m: F64 = np.array(rot.matrix(), dtype=np.float64)
    if m.shape != (3, 3):
        raise ValueError("delta_rotation must be a gtsam.Rot3")
    return m


# --- GPS position ------------------------------------------------------------------------------


def gps_position_factor(
    pose_key: int,
    z_ned: F64,
    noise: Any,
    lever_arm_m: F64,
    *,
    arm_key: int | None = None,
    vel_key: int | None = None,
    offset_key: int | None = None,
) -> Any:
    """GPS antenna position (EKF eq. 11, 13) on the keyframe at the measurement's validity time.

    ``z_ned``: the antenna position in NED, m; ``lever_arm_m``: CG→antenna in body FRD, m.

    - no calibration: ``gtsam.GPSFactorArm``, error ``t + R r − z``;
    - ``arm_key``: ``gtsam.GPSFactorArmCalib``, the lever arm the ``Point3`` variable ``arm_key``
      (``lever_arm_m`` is then unused: give the variable its initial value and prior);
    - ``offset_key`` (needs ``vel_key``, the keyframe's velocity): a custom factor on
      ``(pose, vel, offset[, arm])`` for a position really valid δ s before the keyframe, δ the
      ``double`` variable ``offset_key``: the antenna at ``t − δ`` is ``t + R r − v δ`` to first
      order, the antenna velocity ``v + R(ω × r)`` taken as the CG's ``v`` (the lever-arm rate
      term times δ is a product of two small terms). Lever arm ``lever_arm_m`` or the variable.
    """
    z = np.array(_vec3(z_ned, "z_ned"))
    if offset_key is None:
        if vel_key is not None:
            raise ValueError("vel_key is only used with offset_key")
        if arm_key is None:
            arm = np.array(_vec3(lever_arm_m, "lever_arm_m"))
            return gtsam.GPSFactorArm(pose_key, z, arm, noise)
        return gtsam.GPSFactorArmCalib(pose_key, arm_key, z, noise)
    if vel_key is None:
        raise ValueError("offset_key needs vel_key (the keyframe velocity)")
    # gps_position_offset_factor with a zero body rate: e = t + R r − v δ − z, the same
    # Jacobians (∂e/∂δθ = −R[r]×, ∂e/∂r = R).
    return gps_position_offset_factor(
        pose_key,
        vel_key,
        offset_key,
        z_ned=z,
        body_rate_radps=np.zeros(3),
        lever_arm_m=np.array(_vec3(lever_arm_m, "lever_arm_m")),
        noise=noise,
        arm_key=arm_key,
    )


# --- GPS velocity ------------------------------------------------------------------------------


def gps_velocity_factor(  # noqa: PLR0917 (the graph builder's fixed signature)
    vel_a: int,
    vel_b: int,
    pose_b: int,
    bias_b: int,
    alpha: float,
    z_ned: F64,
    gyro_radps: F64,
    delta_rotation: Any,
    lever_arm_m: F64,
    noise: Any,
    *,
    arm_key: int | None = None,
    offset_key: int | None = None,
    accel_ned: F64 | None = None,
) -> Any:
    """GPS antenna velocity (EKF eq. 12, 14) at a validity time t between keyframes a and b.

    ``v(t) = (1 − α) v_a + α v_b`` with ``alpha`` = (t − t_a)/(t_b − t_a) in [0, 1], plus the
    lever-arm term ``R(t)((ω − b_g) × r)``: ``R(t) = R_b · delta_rotation`` (the caller's
    ``Exp(−ω (t_b − t))`` from the gyro, a known rotation), ``gyro_radps`` the gyro sample nearest
    t (body, rad/s), ``b_g`` the gyro bias at b. ``z_ned``: the antenna velocity, NED m/s;
    ``lever_arm_m``: CG→antenna in body FRD, m, or with ``arm_key`` the ``Point3`` variable.
    ``offset_key``: the velocity really valid δ s earlier, ``v(t − δ) ≈ v(t) − a δ``, with
    ``accel_ned`` (required then) the CG acceleration at t in NED, m/s², a known vector.

    Keys ``(vel_a, vel_b, pose_b, bias_b[, arm][, offset])``; ``vel_a == vel_b`` (a velocity
    exactly at keyframe b, or before the first keyframe) gives one velocity key,
    ``(vel_b, pose_b, bias_b[, arm][, offset])``, with weight 1.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    if (offset_key is None) != (accel_ned is None):
        raise ValueError("offset_key and accel_ned go together")
    accel = None if accel_ned is None else np.array(_vec3(accel_ned, "accel_ned"))
    vel_keys = [vel_b] if vel_a == vel_b else [vel_a, vel_b]
    weights = [1.0] if vel_a == vel_b else [1.0 - alpha, alpha]
    keys = [*vel_keys, pose_b, bias_b]
    keys += [] if arm_key is None else [arm_key]
    keys += [] if offset_key is None else [offset_key]
    fn = _gps_velocity(
        _VelocityKeys(vel_keys, pose_b, bias_b, arm_key, offset_key),
        weights,
        z=np.array(_vec3(z_ned, "z_ned")),
        gyro=_vec3(gyro_radps, "gyro_radps"),
        d_rot=_rotation_matrix(delta_rotation),
        fixed_arm=_vec3(lever_arm_m, "lever_arm_m"),
        accel=accel,
    )
    return gtsam.CustomFactor(noise, keys, fn)


class _VelocityKeys:
    """The variables of one GPS velocity factor (one or two velocities)."""

    __slots__ = ("arm", "bias", "offset", "pose", "vel")

    def __init__(
        self, vel: list[int], pose: int, bias: int, arm: int | None, offset: int | None
    ) -> None:
        self.vel, self.pose, self.bias, self.arm, self.offset = vel, pose, bias, arm, offset


def _gps_velocity(
    keys: _VelocityKeys,
    weights: list[float],
    *,
    z: F64,
    gyro: Vec3,
    d_rot: F64,
    fixed_arm: Vec3,
    accel: F64 | None,
) -> ErrorFunction:
    # GPS velocity (3 rows), M = R_b ΔR, w = ω − b_g, u = w × r, s = ΔR u:
    #   e = (1 − α) v_a + α v_b + R_b s − a δ − z
    #   ∂e/∂v_a = (1 − α) I   ∂e/∂v_b = α I   (one velocity key: ∂e/∂v = I)
    #   ∂e/∂δθ_b = −R_b[s]× (row i: s × R_i)   ∂e/∂δt_b = 0
    #   ∂e/∂δb_a = 0   ∂e/∂δb_g = M[r]×  (u = −[r]× w and ∂w/∂b_g = −I)
    #   ∂e/∂r = M[w]×   ∂e/∂δ = −a
    vel_keys, pose_key, bias_key = keys.vel, keys.pose, keys.bias
    arm_key, offset_key = keys.arm, keys.offset
    two = len(vel_keys) == 2
    va, vb = vel_keys[0], vel_keys[-1]
    wa, wb = weights[0], weights[-1]
    jac_vel = [_EYE3 * w for w in weights]
    n = len(vel_keys)
    gx, gy, gz = gyro
    (d00, d01, d02), (d10, d11, d12), (d20, d21, d22) = d_rot.tolist()
    d_rot_skew_fixed = d_rot @ _skew(fixed_arm)  # ΔR[r]×, constant for a fixed arm
    neg_accel = np.zeros((3, 1)) if accel is None else -accel.reshape(3, 1)
    (ax,), (ay,), (az,) = neg_accel.tolist()
    zx, zy, zz = z.tolist()

    def error(_: Any, values: Any, jac: Any) -> F64:
        m = values.atPose3(pose_key).matrix()
        (r00, r01, r02, _tx), (r10, r11, r12, _ty), (r20, r21, r22, _tz), _ = m.tolist()
        bx, by, bz = values.atConstantBias(bias_key).gyroscope().tolist()
        wx, wy, wz = gx - bx, gy - by, gz - bz
        rx, ry, rz = fixed_arm if arm_key is None else values.atPoint3(arm_key).tolist()
        ux, uy, uz = wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx
        sx = d00 * ux + d01 * uy + d02 * uz
        sy = d10 * ux + d11 * uy + d12 * uz
        sz = d20 * ux + d21 * uy + d22 * uz
        px, py, pz = values.atVector(vb).tolist()
        ex = r00 * sx + r01 * sy + r02 * sz + wb * px - zx
        ey = r10 * sx + r11 * sy + r12 * sz + wb * py - zy
        ez = r20 * sx + r21 * sy + r22 * sz + wb * pz - zz
        if two:
            px, py, pz = values.atVector(va).tolist()
            ex, ey, ez = ex + wa * px, ey + wa * py, ez + wa * pz
        if offset_key is not None:
            d = values.atDouble(offset_key)
            ex, ey, ez = ex + ax * d, ey + ay * d, ez + az * d
        if jac is not None:
            for k in range(n):
                jac[k] = jac_vel[k]
            jac[n] = np.array(
                (
                    (sy * r02 - sz * r01, sz * r00 - sx * r02, sx * r01 - sy * r00, 0.0, 0.0, 0.0),
                    (sy * r12 - sz * r11, sz * r10 - sx * r12, sx * r11 - sy * r10, 0.0, 0.0, 0.0),
                    (sy * r22 - sz * r21, sz * r20 - sx * r22, sx * r21 - sy * r20, 0.0, 0.0, 0.0),
                )
            )
            rot = m[:3, :3]
            d_rot_skew_r = d_rot_skew_fixed if arm_key is None else d_rot @ _skew((rx, ry, rz))
            jac[n + 1] = np.concatenate((_ZERO3X3, rot @ d_rot_skew_r), axis=1)
            k = n + 2
            if arm_key is not None:
                jac[k] = rot @ d_rot @ _skew((wx, wy, wz))
                k += 1
            if offset_key is not None:
                jac[k] = neg_accel
        return np.array((ex, ey, ez))

    return error


# --- Magnetometer heading ----------------------------------------------------------------------


def heading_factor(
    pose_key: int, field_body: F64, delta_rotation: Any, declination_rad: float, noise: Any
) -> Any:
    """Magnetometer heading (EKF §3.2.2), one row, on a keyframe pose.

    ``field_body``: the calibrated magnetic field in body FRD (any unit: only its direction is
    used) measured Δt from the keyframe; ``delta_rotation``: ΔR = R_kᵀ R(t), the rotation over
    Δt from the gyro, so ``R_m = R_k ΔR``; ``declination_rad``: east positive.

    Error ``e = wrap(atan2(m_e, m_n) − declination)`` with ``m = R_m · field_body``: the field's
    azimuth in NED predicted from the pose minus the declination, which is the heading of R_m
    minus the tilt-compensated magnetic heading, so :func:`residuals` gives the EKF's heading
    innovation ψ_mag − ψ. Heading only, as the filter: the Jacobian is that of the Z-Y-X yaw ψ of
    R_m alone, ``∂ψ/∂δθ = [0, R_m21, R_m22] / (1 − R_m20²)`` in R_m's axes, as if the
    tilt-compensated heading were a given measurement. It is deliberately not the derivative of
    the error itself (which also depends on roll and pitch through the tilt compensation): roll
    and pitch (Euler angles) get no information from the magnetometer, however the field dips.
    Near pitch ±90° (cos² pitch < :data:`MIN_COS2_PITCH`) the Jacobian is zero.
    """
    d_rot = _rotation_matrix(delta_rotation)
    f = np.array(_vec3(field_body, "field_body"))
    g = d_rot @ f  # m = R_k (ΔR f)
    if not np.any(f):
        raise ValueError("field_body is zero")
    fn = _heading(pose_key, g, d_rot[:, 0].copy(), float(declination_rad))
    return gtsam.CustomFactor(noise, [pose_key], fn)


def _heading(pose_key: int, g: F64, c0: F64, decl: float) -> ErrorFunction:
    # Heading (1 row), m = R_k g with g = ΔR f, c0 = ΔR[:, 0], R_m20 = R_k[2,:]·c0:
    #   e = wrap(atan2(m_e, m_n) − decl)
    #   ∂e/∂δθ := ∂ψ(R_m)/∂δθ_k (yaw only, see heading_factor)   ∂e/∂δt = 0
    # With ψ = atan2(R_m10, R_m00): ∂ψ/∂δθ_m = [0, R_m21, R_m22] / (1 − R_m20²), and a
    # perturbation of R_k is ΔRᵀ δθ in R_m's axes, so ∂ψ/∂δθ_k = ∂ψ/∂δθ_m ΔRᵀ
    # = (R_k[2,:] − R_m20 c0ᵀ) / (1 − R_m20²)   (R_m[2,:] ΔRᵀ = R_k[2,:]).
    gx, gy, gz = g.tolist()
    cx, cy, cz = c0.tolist()

    def error(_: Any, values: Any, jac: Any) -> F64:
        (r00, r01, r02, _tx), (r10, r11, r12, _ty), (r20, r21, r22, _tz), _ = (
            values.atPose3(pose_key).matrix().tolist()
        )
        m_n = r00 * gx + r01 * gy + r02 * gz
        m_e = r10 * gx + r11 * gy + r12 * gz
        e = math.remainder(math.atan2(m_e, m_n) - decl, _TWO_PI)
        if jac is not None:
            s = r20 * cx + r21 * cy + r22 * cz
            cos2 = 1.0 - s * s
            if cos2 > MIN_COS2_PITCH:
                jac[0] = np.array(
                    (
                        (
                            (r20 - s * cx) / cos2,
                            (r21 - s * cy) / cos2,
                            (r22 - s * cz) / cos2,
                            0.0,
                            0.0,
                            0.0,
                        ),
                    )
                )
            else:
                jac[0] = np.zeros((1, 6))
        return np.array((e,))

    return error


# --- Range altimeter and terrain ---------------------------------------------------------------


def range_factor(  # noqa: PLR0917 (the graph builder's fixed signature)
    pose_key: int,
    vel_key: int,
    terrain_key: int,
    range_m: float,
    dt_s: float,
    mount_m: F64,
    noise: Any,
) -> Any:
    """Sonar or radar range (EKF eq. 19–21), one row, on a keyframe's pose, velocity, terrain.

    ``range_m``: the reading, m, valid ``dt_s`` after the keyframe (negative: before);
    ``mount_m``: CG→sensor in body FRD, m. Prediction: the vertical distance from the mount down
    to the terrain, ``h = −(p_d + v_d Δt + (R r)_d) − h_t`` (h_t up positive), the attitude held
    over Δt (Δt ≤ half a keyframe interval).
    """
    r = _vec3(mount_m, "mount_m")
    keys = [pose_key, vel_key, terrain_key]
    fn = _range(keys, z=float(range_m), dt=float(dt_s), r=r)
    return gtsam.CustomFactor(noise, keys, fn)


def _range(keys: list[int], *, z: float, dt: float, r: Vec3) -> ErrorFunction:
    # Range (1 row), c = R[2,:] (the NED down row of R):
    #   e = −(p_d + v_d Δt + c·r) − h_t − z
    #   ∂e/∂δθ = c[r]× = (c × r)ᵀ   ∂e/∂δt = −c   ∂e/∂v = [0, 0, −Δt]   ∂e/∂h_t = −1
    pose_key, vel_key, terrain_key = keys
    rx, ry, rz = r
    jac_vel = np.array([[0.0, 0.0, -dt]])
    jac_terrain = np.array([[-1.0]])

    def error(_: Any, values: Any, jac: Any) -> F64:
        cx, cy, cz, pd = values.atPose3(pose_key).matrix()[2].tolist()
        vd = values.atVector(vel_key).item(2)
        e = -(pd + vd * dt + cx * rx + cy * ry + cz * rz) - values.atDouble(terrain_key) - z
        if jac is not None:
            jac[0] = np.array(
                ((cy * rz - cz * ry, cz * rx - cx * rz, cx * ry - cy * rx, -cx, -cy, -cz),)
            )
            jac[1] = jac_vel
            jac[2] = jac_terrain
        return np.array((e,))

    return error


def baro_factor(  # noqa: PLR0917 (the graph builder's fixed signature)
    pose_key: int, vel_key: int, offset_key: int, height_m: float, dt_s: float, noise: Any
) -> Any:
    """Barometric height (aid/baro.hpp), one row, on a keyframe's pose, velocity and baro
    offset: ``height_m`` the ISA pressure height, m, valid ``dt_s`` after the keyframe;
    prediction ``h = −(p_d + v_d Δt) + b`` (the CG height above the origin plus the offset).
    """
    keys = [pose_key, vel_key, offset_key]
    fn = _baro(keys, z=float(height_m), dt=float(dt_s))
    return gtsam.CustomFactor(noise, keys, fn)


def _baro(keys: list[int], *, z: float, dt: float) -> ErrorFunction:
    # e = −(p_d + v_d Δt) + b − z; p_d = t_d is the pose's translation (NED), which GTSAM
    # perturbs in the body frame: ∂t/∂δt = R, so ∂e/∂δt = −R[2,:], ∂e/∂δθ = 0.
    pose_key, vel_key, offset_key = keys
    jac_vel = np.array([[0.0, 0.0, -dt]])
    jac_offset = np.array([[1.0]])

    def error(_: Any, values: Any, jac: Any) -> F64:
        cx, cy, cz, pd = values.atPose3(pose_key).matrix()[2].tolist()
        vd = values.atVector(vel_key).item(2)
        e = -(pd + vd * dt) + values.atDouble(offset_key) - z
        if jac is not None:
            jac[0] = np.array(((0.0, 0.0, 0.0, -cx, -cy, -cz),))
            jac[1] = jac_vel
            jac[2] = jac_offset
        return np.array((e,))

    return error


def random_walk_factor(terrain_a: int, terrain_b: int, sigma_m: float) -> Any:
    """A scalar random walk between consecutive keyframes (the terrain height, the baro
    offset): ``h_b − h_a ~ N(0, σ²)``, m.

    σ² = q Δt is the caller's (the terrain: q from ``process.terrain_var_m2ps`` and
    ``terrain_var_per_speed2_s``; the baro offset: ``baro.offset_drift_var_m2ps``). A ``gtsam.BetweenFactorDouble``, error ``(h_b − h_a) − 0``.
    """
    if not (sigma_m > 0.0 and math.isfinite(sigma_m)):
        raise ValueError(f"sigma_m must be positive, got {sigma_m}")
    noise = gtsam.noiseModel.Isotropic.Sigma(1, float(sigma_m))
    return gtsam.BetweenFactorDouble(terrain_a, terrain_b, 0.0, noise)


# --- Robust noise and residuals ----------------------------------------------------------------


def robust(noise: Any, kernel: str, threshold: float) -> Any:
    """``noise`` wrapped in a robust M-estimator, or ``noise`` itself for kernel ``"none"``.

    ``kernel``: ``"none"``, ``"huber"`` or ``"cauchy"``; ``threshold``: the kernel's constant k
    in σ units (GTSAM applies it to the whitened residual; the defaults
    :data:`~nav_tune.smoother.config.DEFAULT_THRESHOLDS`). The
    weight of a whitened residual of norm x: Huber ``min(1, k/x)``, Cauchy ``1/(1 + (x/k)²)``;
    a multi-row factor (GPS) is reweighted as a block, by the norm of its whitened residual.
    """
    if kernel not in KERNELS:
        raise ValueError(f"robust kernel must be one of {', '.join(KERNELS)}, got {kernel!r}")
    if kernel == "none":
        return noise
    if not (threshold > 0.0 and math.isfinite(threshold)):
        raise ValueError(f"robust threshold must be positive, got {threshold}")
    estimator = gtsam.noiseModel.mEstimator
    m = (estimator.Huber if kernel == "huber" else estimator.Cauchy).Create(float(threshold))
    return gtsam.noiseModel.Robust.Create(m, noise)


def residuals(factor: Any, values: Any) -> F64:
    """The unwhitened residual ``z − h(x)`` of a factor at ``values`` (before any robust weight).

    Every factor of this module (and GTSAM's GPSFactorArm, GPSFactorArmCalib, BetweenFactor,
    the IMU factors) has the error ``h(x) − z`` (the heading's already wrapped), so this is the
    negated ``unwhitenedError``; the rows are the factor's (GPS: N, E, D; heading: rad; range,
    terrain: m).
    """
    unwhitened = getattr(factor, "unwhitenedError", None)
    if unwhitened is None:
        raise TypeError(f"{type(factor).__name__} has no unwhitened error")
    out: F64 = -np.asarray(unwhitened(values), dtype=np.float64).reshape(-1)
    return out


def gps_position_offset_factor(
    pose_key: int,
    vel_key: int,
    offset_key: int,
    *,
    z_ned: F64,
    body_rate_radps: F64,
    lever_arm_m: F64,
    noise: Any,
    arm_key: int | None = None,
) -> Any:
    """GPS position valid δ before its keyframe, the antenna moved back along its whole velocity.

    :func:`gps_position_factor`'s offset form moves the antenna by the CG velocity only (e = t + R r − v δ −
    z), which in the aggressive scenario's pirouettes (antenna 1.2 m from the CG at 90°/s:
    1.9 m/s about it) biases δ towards zero — half the injected 30 ms came back. Here the
    antenna velocity is v + R(ω × r) with ω the known body rate at the keyframe (gyro − the
    EKF's bias); r is ``lever_arm_m`` or the ``Point3`` variable ``arm_key``. Keys (pose, vel,
    offset[, arm]); GTSAM's sign, error h − z:

        e = t + R r − δ (v + R(ω × r)) − z
        ∂e/∂δθ = −R[r]× + δ R[ω × r]×   ∂e/∂δt = R   ∂e/∂v = −δ I   ∂e/∂δ = −(v + R(ω × r))
        ∂e/∂r = R (I − δ [ω]×)
    """
    z = np.asarray(z_ned, dtype=np.float64).reshape(3).copy()
    w = np.asarray(body_rate_radps, dtype=np.float64).reshape(3).copy()
    fixed = np.asarray(lever_arm_m, dtype=np.float64).reshape(3).copy()
    skew_w = _skew(w)
    keys = [pose_key, vel_key, offset_key] + ([] if arm_key is None else [arm_key])

    def error(_: Any, values: Any, jac: Any) -> F64:
        m = values.atPose3(pose_key).matrix()
        rot = m[:3, :3]
        v = values.atVector(vel_key)
        d = values.atDouble(offset_key)
        r = fixed if arm_key is None else values.atPoint3(arm_key)
        wr = skew_w @ r
        antenna_v = v + rot @ wr
        if jac is not None:
            jac[0] = np.hstack((rot @ (d * _skew(wr) - _skew(r)), rot))
            jac[1] = _EYE3 * -d
            jac[2] = -antenna_v.reshape(3, 1)
            if arm_key is not None:
                jac[3] = rot @ (_EYE3 - d * skew_w)
        out: F64 = m[:3, 3] + rot @ r - d * antenna_v - z
        return out

    return gtsam.CustomFactor(noise, keys, error)


def imu_lever_arm_factor(
    imu: gtsam.CombinedImuFactor, arm_key: int, d_p: F64, d_v: F64, arm0_m: F64
) -> gtsam.NonlinearFactor:
    """A CombinedImuFactor whose IMU lever arm r_IMU is the Point3 variable ``arm_key``.

    The factor was preintegrated with the specific force moved to the CG for the lever arm
    ``arm0_m``: f_cg = f − M r, M = [ω̇]× + [ω]×², so its preintegrated Δp, Δv are linear in
    r: Δ(r) = Δ(r₀) + D (r − r₀) with the sensitivities ``d_p``, ``d_v`` (3×3, body frame of
    keyframe i; :func:`nav_tune.smoother.graph.imu_lever_arm_sensitivity`). The IMU error
    e = state_j.localCoordinates(predict(state_i)) then changes, to first order, by
    u = R_jᵀR_i D δr in its position and velocity rows (checked against GTSAM in the tests).
    This factor is that: whitened error W e₀(x) + W u(x, δr) (noise Unit), keys
    (x_i, v_i, x_j, v_j, b_i, b_j, r). Jacobians: GTSAM's own (whitened) for e₀ plus
        ∂u/∂θ_i = −R_jᵀR_i [D δr]×,  ∂u/∂θ_j = [R_jᵀR_i D δr]×,  ∂u/∂r = R_jᵀR_i D,
    each multiplied by the position / velocity columns of W.
    """
    keys = list(imu.keys())
    xi, xj = keys[0], keys[2]
    model: Any = imu.noiseModel()  # a Gaussian (the stubs type it as the base class)
    w = np.asarray(model.R(), dtype=np.float64)  # 15×15 square-root information
    w_p, w_v = w[:, 3:6], w[:, 6:9]
    dp = np.asarray(d_p, dtype=np.float64).reshape(3, 3).copy()
    dv = np.asarray(d_v, dtype=np.float64).reshape(3, 3).copy()
    r0 = np.asarray(arm0_m, dtype=np.float64).reshape(3).copy()
    widths = (6, 3, 6, 3, 6, 6)
    starts = np.cumsum((0, *widths))

    def error(_: Any, values: Any, jac: Any) -> F64:
        ri = values.atPose3(xi).rotation().matrix()
        rj = values.atPose3(xj).rotation().matrix()
        rr = rj.T @ ri
        dr = np.asarray(values.atPoint3(arm_key), dtype=np.float64) - r0
        up, uv = rr @ (dp @ dr), rr @ (dv @ dr)
        out: F64 = np.asarray(imu.whitenedError(values), dtype=np.float64) + w_p @ up + w_v @ uv
        if jac is not None:
            a, _b = imu.linearize(values).jacobian()
            for n in range(6):
                jac[n] = a[:, starts[n] : starts[n + 1]].copy()
            ap, av = dp @ dr, dv @ dr
            jac[0][:, :3] += w_p @ (-rr @ _skew(ap)) + w_v @ (-rr @ _skew(av))
            jac[2][:, :3] += w_p @ _skew(up) + w_v @ _skew(uv)
            jac[6] = w_p @ rr @ dp + w_v @ rr @ dv
        return out

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(15), [*keys, arm_key], error)
