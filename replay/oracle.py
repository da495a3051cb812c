"""The oracle: a straightforward numpy implementation of the replay EKF, the independent check.

Called the oracle (not "the reference": that is the smoother's trajectory, the reference
tuning measures the filter against) because it is what the C++ is tested against: ``nav-tune
replay --engine oracle`` runs it, and tests/test_replay.py requires the C++ to match it.
This module re-implements, in plain Python + numpy, the 17-state EKF of the thesis' §3.2
(cpp/include/nav_tune/ekf/) and the replay driver semantics of the C++ batch driver, so
the two can be run on the same :class:`~nav_tune.estimation.ReplayInputs` and compared
element by element (they agree to rounding). It is written from the equations, not
transliterated from the C++: dense 17×17 matrices, Φ = I + A dt + ½(A dt)² as a matrix
product (position rows from the velocity rows, as the mean step), P ← J P Jᵀ with the dense 17×17 renormalisation Jacobian, ``np.linalg`` solves, and
quaternion helpers built from the Hamilton product.

Conventions (DESIGN.md): time in float64 seconds from ``ReplayInputs.t0_ns``; position and
velocity NED about the log origin, m and m/s; attitude a Hamilton quaternion, scalar first,
body FRD → NED; accelerometers measure specific force (level at rest: (0, 0, −g)), m/s²;
rates rad/s; terrain height h_t UP positive, m (so a range sensor reads
−(x_D + (T r)_D) − h_t); the magnetometer field in sensor axes, any unit (only its
direction is used). State order: :data:`~nav_tune.estimation.STATE_NAMES`.

Filter, as the C++ (file comment of filter.hpp for the reasons):

* state propagation at every IMU sample: constant acceleration over the step for position
  and velocity, exact attitude integration q ⊗ exp(ω̄ dt) for a rate constant over the step,
  ω̇̄ by differencing successive gyro samples (0 after a gap longer than max_imu_dt_s);
* covariance propagation once covariance_interval_s has accumulated:
  P ← Φ P Φᵀ + Q dt with A evaluated at the propagated state, Φ = I + A dt + ½(A dt)²
  but for the position rows, Φ_p = e_p + (dt/2)(e_v + Φ_v) (the derivative of the mean
  step p⁺ = p + (dt/2)(v + v⁺));
* after every covariance propagation and every update: q ← q/|q| and P ← J P Jᵀ;
* the filter starts on an IMU sample and takes that sample's rate as its first rate (the
  first history entry's, and the first ω̇ differences against it);
* an update forms its innovation against the state at (arrival − latency), read from a
  512-entry history corrected lazily (entry = x_pushed + (C_now − C_push), C the running
  sum of applied corrections), and corrects the current state with the current P;
  P ← P − K(HP) − (HP)ᵀKᵀ + K S Kᵀ (the Joseph form for any gain), symmetrised; a
  non-finite or not positive definite S is degenerate (nothing applied);
* the magnetometer update is heading only: the quaternion rows of K are projected on the
  rotation about Down.

A :class:`LinearisationObserver` (``oracle_replay(..., observer=…)``) is told of every
linear map applied to P — Φ and Q of each covariance propagation, H, K, R and S of each
accepted update, the renormalisation Jacobians — which the autocovariance least squares
(:mod:`nav_tune.tuning.acls`) needs and the C++ filter does not keep.

The configuration is read by attribute with the field names of config.hpp
(``cfg.gps.antenna_position_m``, ``cfg.process.accel_var_m2ps3``, …): any object tree with
those names works (:data:`FilterConfigLike`).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING, Final, Protocol, TypeAlias

import numpy as np
import numpy.typing as npt

from nav_tune.aiding import AID_SOURCES, AidSource, aid_source
from nav_tune.atmosphere import isa_height_m
from nav_tune.estimation import (
    F64,
    FUSION_ORDERS,
    NUM_STATES,
    InitialState,
    InnovationColumns,
    RangeColumns,
    ReplayInputs,
    ReplayResult,
    ScalarColumns,
    Vector3Columns,
)

if TYPE_CHECKING:
    from nav_tune import _native
    from nav_tune.replay.config import BaroConfig, FilterConfig, RangeConfig

HISTORY_CAPACITY = 512  # entries, one per IMU sample (the driver's Filter<512>)
PROGRESS_EVERY = 1000  # IMU samples between progress callbacks

# Slices of the state vector (thesis eq. 1).
POS = slice(0, 3)
VEL = slice(3, 6)
QUAT = slice(6, 10)
ACC_BIAS = slice(10, 13)
GYRO_BIAS = slice(13, 16)
TERRAIN = 16


class UpdateStatus(IntEnum):
    """Why an update was or was not applied (innovation.hpp UpdateStatus)."""

    ACCEPTED = 0
    REJECTED_GATE = 1
    OUT_OF_RANGE = 2
    NO_HISTORY = 3
    NOT_INITIALISED = 4
    DEGENERATE = 5
    DISABLED = 6
    STARTED_OFFSET = 7
    REJECTED_VERTICAL = 8
    REJECTED_HORIZONTAL = 9
    RESET = 10


class PropagateStatus(IntEnum):
    """Result of one IMU propagation (filter.hpp PropagateStatus)."""

    OK = 0
    NOT_INITIALISED = 1
    TIME_NOT_INCREASING = 2
    GAP = 3


# --------------------------------------------------------------------------- configuration


# What the oracle reads its configuration from: the replay's dataclasses or the binding's
# structs, which have config.hpp's field names (tests/test_config_schema.py holds the two
# equal); any object tree with those names works (the tests hand in SimpleNamespace trees).
FilterConfigLike: TypeAlias = "FilterConfig | _native.EkfConfig"
RangeConfigLike: TypeAlias = "RangeConfig | _native.EkfRangeConfig"
BaroConfigLike: TypeAlias = "BaroConfig | _native.EkfBaroConfig"


def _vec(v: npt.ArrayLike) -> F64:
    """A configured 3-vector (tuple, list or array) as a fresh float64 array."""
    return np.array(v, dtype=np.float64).reshape(3)


@dataclass(frozen=True)
class RangeParams:
    """A range sensor's configuration, converted once (numpy vectors, plain floats)."""

    enabled: bool
    position_m: F64
    latency_s: float
    min_range_m: float
    max_range_m: float
    sigma0_m: float
    sigma_fraction: float
    mount_jacobian: bool
    gate_chi2: float

    @classmethod
    def of(cls, c: RangeConfigLike) -> RangeParams:
        return cls(
            bool(c.enabled),
            _vec(c.position_m),
            float(c.latency_s),
            float(c.min_range_m),
            float(c.max_range_m),
            float(c.sigma0_m),
            float(c.sigma_fraction),
            bool(c.mount_jacobian),
            float(c.gate_chi2),
        )


@dataclass(frozen=True)
class Params:
    """The configuration as the filter reads it: converted once, so the loop does no parsing.

    Names are the configuration's keys (:mod:`nav_tune.replay.config`, units in them),
    prefixed with their section where two sections share a key (``mag_latency_s``).

    ``q_diag`` is the diagonal of the continuous Q of eq. 6 without the terrain row
    (which depends on the speed); ``init_sigma`` the 17 initial 1σ of a static alignment.
    """

    gravity_mps2: float
    imu_position_m: F64
    covariance_interval_s: float
    max_imu_dt_s: float
    imu_samples_instantaneous: bool
    rate_window_s: float
    q_diag: F64
    terrain_var_m2ps: float
    terrain_var_per_speed2_s: float
    gps_enabled: bool
    antenna_position_m: F64
    position_latency_s: float
    velocity_latency_s: float
    position_var_m2: F64
    velocity_var_m2ps2: F64
    use_receiver_sigma: bool
    receiver_sigma_scale: float
    lever_arm_jacobian: bool
    lever_arm_gyro_var_rad2ps: float
    horizontal_position_gate_chi2: float
    vertical_position_gate_chi2: float
    partial_position_fusion: bool
    velocity_gate_chi2: float
    reset_timeout_s: float
    mag_enabled: bool
    declination_rad: float
    mag_rotation: F64
    mag_latency_s: float
    heading_var_rad2: float
    min_horizontal_fraction: float
    mag_gate_chi2: float
    mag_heading_only: bool
    sonar: RangeParams
    radar: RangeParams
    baro: BaroConfigLike  # plain floats and flags already: read as given
    init_sigma: F64

    @classmethod
    def of(cls, cfg: FilterConfigLike) -> Params:
        p, g, m, i = cfg.process, cfg.gps, cfg.mag, cfg.init
        q_diag = np.zeros(NUM_STATES)
        q_diag[VEL] = _vec(p.accel_var_m2ps3)
        q_diag[QUAT] = float(p.quat_var_ps)
        q_diag[ACC_BIAS] = float(p.accel_bias_var_m2ps5)
        q_diag[GYRO_BIAS] = float(p.gyro_bias_var_rad2ps3)
        init_sigma = np.array(
            [float(i.position_sigma_m)] * 3
            + [float(i.velocity_sigma_mps)] * 3
            + [float(i.quat_sigma)] * 4
            + [float(i.accel_bias_sigma_mps2)] * 3
            + [float(i.gyro_bias_sigma_radps)] * 3
            + [float(i.terrain_sigma_m)]
        )
        return cls(
            gravity_mps2=float(cfg.gravity_mps2),
            imu_position_m=_vec(cfg.imu_position_m),
            covariance_interval_s=float(cfg.covariance_interval_s),
            max_imu_dt_s=float(cfg.max_imu_dt_s),
            imu_samples_instantaneous=bool(cfg.imu_samples_instantaneous),
            rate_window_s=float(cfg.rate_window_s),
            q_diag=q_diag,
            terrain_var_m2ps=float(p.terrain_var_m2ps),
            terrain_var_per_speed2_s=float(p.terrain_var_per_speed2_s),
            gps_enabled=bool(g.enabled),
            antenna_position_m=_vec(g.antenna_position_m),
            position_latency_s=float(g.position_latency_s),
            velocity_latency_s=float(g.velocity_latency_s),
            position_var_m2=_vec(g.position_var_m2),
            velocity_var_m2ps2=_vec(g.velocity_var_m2ps2),
            use_receiver_sigma=bool(g.use_receiver_sigma),
            receiver_sigma_scale=float(g.receiver_sigma_scale),
            lever_arm_jacobian=bool(g.lever_arm_jacobian),
            lever_arm_gyro_var_rad2ps=float(g.lever_arm_gyro_var_rad2ps),
            horizontal_position_gate_chi2=float(g.horizontal_position_gate_chi2),
            vertical_position_gate_chi2=float(g.vertical_position_gate_chi2),
            partial_position_fusion=bool(g.partial_position_fusion),
            velocity_gate_chi2=float(g.velocity_gate_chi2),
            reset_timeout_s=float(g.reset_timeout_s),
            mag_enabled=bool(m.enabled),
            declination_rad=float(m.declination_rad),
            mag_rotation=np.array(m.rotation, dtype=np.float64).reshape(3, 3),
            mag_latency_s=float(m.latency_s),
            heading_var_rad2=float(m.heading_var_rad2),
            min_horizontal_fraction=float(m.min_horizontal_fraction),
            mag_gate_chi2=float(m.gate_chi2),
            mag_heading_only=bool(m.heading_only),
            sonar=RangeParams.of(cfg.sonar),
            radar=RangeParams.of(cfg.radar),
            baro=cfg.baro,
            init_sigma=init_sigma,
        )


# ------------------------------------------------------------------------ quaternion helpers


def quat_multiply(a: F64, b: F64) -> F64:
    """Hamilton product a ⊗ b = (a₀b₀ − a·b, a₀b + b₀a + a × b), scalar first."""
    a0, a1, a2, a3 = a.tolist()
    b0, b1, b2, b3 = b.tolist()
    return np.array(
        [
            a0 * b0 - (a1 * b1 + a2 * b2 + a3 * b3),
            a0 * b1 + b0 * a1 + (a2 * b3 - a3 * b2),
            a0 * b2 + b0 * a2 + (a3 * b1 - a1 * b3),
            a0 * b3 + b0 * a3 + (a1 * b2 - a2 * b1),
        ]
    )


def quat_conjugate(q: F64) -> F64:
    """q* = (q₀, −q₁, −q₂, −q₃)."""
    return np.array([q[0], -q[1], -q[2], -q[3]])


def quat_left_matrix(q: F64) -> F64:
    """L(q), 4×4, with q ⊗ p = L(q) p."""
    q0, q1, q2, q3 = q.tolist()
    return np.array([[q0, -q1, -q2, -q3], [q1, q0, -q3, q2], [q2, q3, q0, -q1], [q3, -q2, q1, q0]])


def quat_right_matrix(p: F64) -> F64:
    """R(p), 4×4, with q ⊗ p = R(p) q."""
    p0, p1, p2, p3 = p.tolist()
    return np.array([[p0, -p1, -p2, -p3], [p1, p0, p3, -p2], [p2, -p3, p0, p1], [p3, p2, -p1, p0]])


_CONJ = np.diag([1.0, -1.0, -1.0, -1.0])  # ∂q*/∂q
_EYE4 = np.eye(4)
_EYE17 = np.eye(NUM_STATES)


def rotation_matrix(q: F64) -> F64:
    """T(q), 3×3, body → NED: T v = vec(q ⊗ (0, v) ⊗ q*).

    Homogeneous: for a non-unit q it is |q|² times a rotation (as the C++'s quadratic form).
    """
    m = quat_left_matrix(q) @ quat_right_matrix(quat_conjugate(q))
    return np.ascontiguousarray(m[1:, 1:])


def rotate_jacobian(q: F64, v: F64) -> F64:
    """∂(T(q) v)/∂q, 3×4: the product rule on vec(q ⊗ p ⊗ q*) with p = (0, v)."""
    p = np.array([0.0, v[0], v[1], v[2]])
    d = (
        quat_right_matrix(quat_multiply(p, quat_conjugate(q)))
        + quat_left_matrix(quat_multiply(q, p)) @ _CONJ
    )
    return np.ascontiguousarray(d[1:, :])


def omega_matrix(w: F64) -> F64:
    """Ω(ω) of eq. 3, 4×4: Ω(ω) q = q ⊗ (0, ω)."""
    return quat_right_matrix(np.array([0.0, w[0], w[1], w[2]]))


def xi_matrix(q: F64) -> F64:
    """Ξ(q), 4×3: Ξ(q) ω = q ⊗ (0, ω)."""
    return np.ascontiguousarray(quat_left_matrix(q)[:, 1:])


def quat_from_rotation_vector(theta: F64) -> F64:
    """exp(θ): the unit quaternion of a rotation by |θ| rad about θ."""
    angle = math.sqrt(float(theta @ theta))
    if angle < 1e-8:
        # Second-order series: exact to double precision here, and no 0/0.
        return np.array([1.0 - 0.125 * angle * angle, *(0.5 * theta).tolist()])
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), *(s * theta).tolist()])


def quat_from_euler(roll: float, pitch: float, yaw: float) -> F64:
    """Z-Y-X Euler angles (rad) → q = q_z(yaw) ⊗ q_y(pitch) ⊗ q_x(roll)."""
    qz = quat_from_rotation_vector(np.array([0.0, 0.0, yaw]))
    qy = quat_from_rotation_vector(np.array([0.0, pitch, 0.0]))
    qx = quat_from_rotation_vector(np.array([roll, 0.0, 0.0]))
    return quat_multiply(quat_multiply(qz, qy), qx)


def quat_yaw(q: F64) -> float:
    """Heading ψ (rad, −π..π) of the Z-Y-X Euler angles: atan2(T₁₀, T₀₀); homogeneous in q."""
    t = rotation_matrix(q)
    return math.atan2(t[1, 0], t[0, 0])


def quat_yaw_jacobian(q: F64) -> F64:
    """∂ψ/∂q, 1×4: ψ = atan2(T₁₀, T₀₀), T e_x = T₍:,0₎ differentiated by rotate_jacobian."""
    t = rotation_matrix(q)
    d = rotate_jacobian(q, np.array([1.0, 0.0, 0.0]))
    n, c = float(t[1, 0]), float(t[0, 0])
    return np.asarray((c * d[1] - n * d[0]) / (n * n + c * c)).reshape(1, 4)


def wrap_pi(a: float) -> float:
    """Wrap an angle to (−π, π] (fmod, as the C++)."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def skew(v: F64) -> F64:
    """[v]×, 3×3: [v]× u = v × u."""
    x, y, z = v.tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def cross(a: F64, b: F64) -> F64:
    """a × b (component formula: np.cross costs ~10 µs on 3-vectors)."""
    a1, a2, a3 = a.tolist()
    b1, b2, b3 = b.tolist()
    return np.array([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1])


def attitude_error_jacobian(q: F64) -> F64:
    """G, 3×4: δθ = G δq = 2 vec(δq ⊗ q̂*) (small rotation in NED of a quaternion error)."""
    return 2.0 * quat_right_matrix(quat_conjugate(q))[1:, :]


# ------------------------------------------------------------------------------ models


def cg_specific_force(x: F64, accel: F64, gyro: F64, omega_dot: F64, r_imu: F64) -> F64:
    """ā − ω̇̄ × r_IMU − ω̄ × (ω̄ × r_IMU), body FRD, m/s² (eq. 3's bracket)."""
    a = accel - x[ACC_BIAS]
    w = gyro - x[GYRO_BIAS]
    return a - cross(omega_dot, r_imu) - cross(w, cross(w, r_imu))


def process_function(
    x: F64, accel: F64, gyro: F64, omega_dot: F64, r_imu: F64, *, gravity: float
) -> F64:
    """Ẋ = F(X, a, ω) of eq. 3 with the ½ of q̇ = ½ q ⊗ (0, ω̄)."""
    f = np.zeros(NUM_STATES)
    q = x[QUAT]
    f[POS] = x[VEL]
    f[VEL] = rotation_matrix(q) @ cg_specific_force(x, accel, gyro, omega_dot, r_imu)
    f[5] += gravity
    f[QUAT] = 0.5 * omega_matrix(gyro - x[GYRO_BIAS]) @ q
    return f


def process_jacobian(x: F64, accel: F64, gyro: F64, omega_dot: F64, r_imu: F64) -> F64:
    """A = ∂F/∂X (eq. 5), 17×17, ω̇̄ an input.

    With c(ω) = ω × (ω × r): dc = −[ω × r]× dω − [ω]× [r]× dω, and ∂ω̄/∂b_ω = −I.
    """
    a = np.zeros((NUM_STATES, NUM_STATES))
    q = x[QUAT]
    t = rotation_matrix(q)
    w = gyro - x[GYRO_BIAS]
    a[POS, VEL] = np.eye(3)
    a[VEL, QUAT] = rotate_jacobian(q, cg_specific_force(x, accel, gyro, omega_dot, r_imu))
    a[VEL, ACC_BIAS] = -t
    dc_dw = -skew(skew(w) @ r_imu) - skew(w) @ skew(r_imu)
    a[VEL, GYRO_BIAS] = t @ dc_dw
    a[QUAT, QUAT] = 0.5 * omega_matrix(w)
    a[QUAT, GYRO_BIAS] = -0.5 * xi_matrix(q)
    return a


def predict_gps_position(x: F64, r_gps: F64, full: bool) -> tuple[F64, F64]:
    """(h, H) of the antenna position: h = x + T r_GPS (eq. 11); H = [I 0] (eq. 13) or exact."""
    q = x[QUAT]
    h = x[POS] + rotation_matrix(q) @ r_gps
    hm = np.zeros((3, NUM_STATES))
    hm[:, POS] = np.eye(3)
    if full:
        hm[:, QUAT] = rotate_jacobian(q, r_gps)
    return h, hm


def lever_rate_r(x: F64, r_gps: F64, gyro_var: float) -> F64:
    """The lever-arm term's noise in the antenna velocity (NED, m²/s²):
    σ²_ω T (|r|² I − r rᵀ) Tᵀ, σ²_ω = ``gyro_var`` the rate's variance per axis."""
    if not gyro_var > 0.0:
        return np.zeros((3, 3))
    r_ned = rotation_matrix(x[QUAT]) @ r_gps
    return gyro_var * (float(r_gps @ r_gps) * np.eye(3) - np.outer(r_ned, r_ned))


def predict_gps_velocity(x: F64, gyro: F64, r_gps: F64, full: bool) -> tuple[F64, F64]:
    """(h, H) of the antenna velocity: h = v + T (ω̄ × r_GPS) (eq. 12); H = eq. 14 or exact."""
    q = x[QUAT]
    t = rotation_matrix(q)
    w = gyro - x[GYRO_BIAS]
    lever = skew(w) @ r_gps
    h = x[VEL] + t @ lever
    hm = np.zeros((3, NUM_STATES))
    hm[:, VEL] = np.eye(3)
    if full:
        hm[:, QUAT] = rotate_jacobian(q, lever)
        hm[:, GYRO_BIAS] = t @ skew(r_gps)  # ω̄ × r = −[r]× ω̄, ∂ω̄/∂b_ω = −I
    return h, hm


def predict_heading(x: F64) -> tuple[F64, F64]:
    """(h, H) of the heading (§3.2.2, eq. 17): h = ψ(q)."""
    hm = np.zeros((1, NUM_STATES))
    hm[:, QUAT] = quat_yaw_jacobian(x[QUAT])
    return np.array([quat_yaw(x[QUAT])]), hm


def predict_range(x: F64, r_mount: F64, full: bool) -> tuple[F64, F64]:
    """(h, H) of a range altimeter: h = −(x_D + (T r)_D) − h_t (eq. 19–20, h_t up)."""
    q = x[QUAT]
    h = -(x[2] + (rotation_matrix(q) @ r_mount)[2]) - x[TERRAIN]
    hm = np.zeros((1, NUM_STATES))
    hm[0, 2] = -1.0
    hm[0, TERRAIN] = -1.0
    if full:
        hm[0, QUAT] = -rotate_jacobian(q, r_mount)[2]
    return np.array([h]), hm


def predict_baro(x: F64) -> tuple[F64, F64]:
    """(h, H) of the barometer without its offset: h = −x_D, the CG height."""
    hm = np.zeros((1, NUM_STATES))
    hm[0, 2] = -1.0
    return np.array([-x[2]]), hm


@dataclass
class BaroOffset:
    """The barometer's offset b = pressure height − height above the origin, m, and its
    variance, m² (aid/baro.hpp: a one-state filter beside the 17)."""

    started: bool = False
    offset_m: float = 0.0
    offset_var: float = 0.0
    t: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """As ``ReplayResult.source_states["baro"]`` holds it."""
        return {
            "started": float(self.started),
            "offset_m": self.offset_m,
            "offset_var_m2": self.offset_var,
        }


def normalization_jacobian(q: F64) -> F64:
    """J = blockdiag(I₆, (I − q̂q̂ᵀ)/|q|, I₇): the derivative of q ↦ q/|q| in the full state."""
    n = math.sqrt(float(q @ q))
    u = q / n
    j = _EYE17.copy()
    j[QUAT, QUAT] = (_EYE4 - np.outer(u, u)) / n
    return j


def normalize_attitude(x: F64, p: F64) -> tuple[F64, F64]:
    """q ← q/|q| and P ← J P Jᵀ (:func:`normalization_jacobian`), then symmetrised."""
    q = x[QUAT]
    n = math.sqrt(float(q @ q))
    j = normalization_jacobian(q)
    p = j @ p @ j.T
    x = x.copy()
    x[QUAT] = q / n
    return x, 0.5 * (p + p.T)


def spd_inverse(s: F64) -> F64 | None:
    """S⁻¹ of a symmetric positive definite S; None when S is not positive definite
    (Cholesky fails) or not finite (NaN from a diverged P or the yaw Jacobian at pitch
    ±90°: LAPACK's Cholesky does not fail on NaN, it returns NaN)."""
    if not np.all(np.isfinite(s)):
        return None
    if s.shape == (1, 1):
        v = float(s[0, 0])
        return np.array([[1.0 / v]]) if v > 0.0 and math.isfinite(v) else None
    try:
        np.linalg.cholesky(s)
    except np.linalg.LinAlgError:
        return None
    return np.asarray(np.linalg.inv(s))


# ------------------------------------------------------------------------ static alignment


@dataclass
class StaticAlignment:
    """Running sums of a static period (§3.2.4): IMU, magnetometer (sensor axes),
    GPS antenna position (NED, m) and sonar range (m)."""

    accel_sum: F64 = field(default_factory=lambda: np.zeros(3))
    accel_sq_sum: F64 = field(default_factory=lambda: np.zeros(3))  # per axis
    gyro_sum: F64 = field(default_factory=lambda: np.zeros(3))
    mag_sum: F64 = field(default_factory=lambda: np.zeros(3))
    gps_sum: F64 = field(default_factory=lambda: np.zeros(3))
    range_sum: float = 0.0
    imu_count: int = 0
    mag_count: int = 0
    gps_count: int = 0
    range_count: int = 0

    def add_imu(self, accel: F64, gyro: F64) -> None:
        self.accel_sum = self.accel_sum + accel
        self.accel_sq_sum = self.accel_sq_sum + accel * accel
        self.gyro_sum = self.gyro_sum + gyro
        self.imu_count += 1

    def add_mag(self, field_sensor: F64) -> None:
        self.mag_sum = self.mag_sum + field_sensor
        self.mag_count += 1

    def add_gps_position(self, antenna_ned: F64) -> None:
        self.gps_sum = self.gps_sum + antenna_ned
        self.gps_count += 1

    def add_sonar(self, range_m: float) -> None:
        self.range_sum += range_m
        self.range_count += 1

    def ready(self) -> bool:
        """Alignment needs at least one IMU, one magnetometer and one GPS sample."""
        return self.imu_count >= 1 and self.mag_count >= 1 and self.gps_count >= 1


def levelled_attitude(f: F64, m_body: F64, declination_rad: float) -> F64:
    """Attitude from a static period (§3.2.4): roll and pitch from the mean specific force
    ``f`` (body FRD; at rest f = Tᵀ (0, 0, −g)), heading from the mean field ``m_body``
    levelled with them, plus the declination (rad, east positive)."""
    roll = math.atan2(-f[1], -f[2])
    pitch = math.atan2(f[0], math.sqrt(f[1] * f[1] + f[2] * f[2]))
    m_level = rotation_matrix(quat_from_euler(roll, pitch, 0.0)) @ m_body
    yaw = wrap_pi(math.atan2(-m_level[1], m_level[0]) + declination_rad)
    return quat_from_euler(roll, pitch, yaw)


def levelling_jacobian(f: F64, m_body: F64, declination_rad: float, q: F64) -> F64:
    """∂q/∂f of :func:`levelled_attitude` (4×3) by central differences, each perturbed
    quaternion on ``q``'s side of the double cover (filter.hpp's levelling_jacobian())."""
    h = 1e-6 * float(np.linalg.norm(f))
    j = np.zeros((4, 3))
    for k in range(3):
        fp, fm = f.copy(), f.copy()
        fp[k] += h
        fm[k] -= h
        qp = levelled_attitude(fp, m_body, declination_rad)
        qm = levelled_attitude(fm, m_body, declination_rad)
        qp = -qp if qp @ q < 0.0 else qp
        qm = -qm if qm @ q < 0.0 else qm
        j[:, k] = (qp - qm) / (2.0 * h)
    return j


def align_static(s: StaticAlignment, prm: Params) -> tuple[F64, F64] | None:
    """Initial (x, P) from a static period (§3.2.4), None without enough samples.

    The attitude from :func:`levelled_attitude`; velocity and accelerometer bias 0; gyro
    bias the mean rate; position the mean antenna position less the lever arm; terrain =
    CG height less the mount-corrected mean sonar range (at the sonar mount without sonar
    samples). P is the levelling's: roll and pitch are wrong by the accelerometer bias over
    g, the bias the state starts at 0 for, so P_qq = J (Σ_b + Σ_n) Jᵀ + σ²_ψ u uᵀ,
    P_qb = −J Σ_b, P_bb = Σ_b, Σ_n the mean specific force's own noise (filter.hpp's
    align_static() says why).
    """
    if not s.ready():
        return None
    f = s.accel_sum / s.imu_count
    m_body = prm.mag_rotation @ (s.mag_sum / s.mag_count)
    q = levelled_attitude(f, m_body, prm.declination_rad)
    t = rotation_matrix(q)
    x = np.zeros(NUM_STATES)
    x[POS] = s.gps_sum / s.gps_count - t @ prm.antenna_position_m
    x[QUAT] = q
    x[GYRO_BIAS] = s.gyro_sum / s.imu_count
    range_m = s.range_sum / s.range_count if s.range_count > 0 else 0.0
    x[TERRAIN] = -(x[2] + (t @ prm.sonar.position_m)[2]) - range_m
    sigma = prm.init_sigma.copy()
    sigma[QUAT] = 0.0
    p = np.diag(sigma * sigma)
    j = levelling_jacobian(f, m_body, prm.declination_rad, q)
    var_b = float(prm.init_sigma[ACC_BIAS][0]) ** 2
    u = 0.5 * quat_multiply(np.array([0.0, 0.0, 0.0, 1.0]), q)
    var_psi = 4.0 * float(prm.init_sigma[QUAT][0]) ** 2
    n = s.imu_count
    scatter = np.maximum(s.accel_sq_sum / n - f * f, 0.0)
    sigma_f = var_b * np.eye(3) + np.diag(scatter) / n
    p[QUAT, QUAT] = j @ sigma_f @ j.T + var_psi * np.outer(u, u)
    p[QUAT, ACC_BIAS] = -var_b * j
    p[ACC_BIAS, QUAT] = -var_b * j.T
    return normalize_attitude(x, p)


# ------------------------------------------------------------------------------ history


class History:
    """The last ``capacity`` propagated states, corrected lazily.

    Each entry keeps (t, x as pushed, raw gyro, C at push); the corrected entry is
    x + (C_now − C_push), C the running sum of the corrections applied so far.
    """

    def __init__(self, capacity: int = HISTORY_CAPACITY) -> None:
        self.capacity = capacity
        self._t: list[float] = []
        self._x: list[F64] = []
        self._gyro: list[F64] = []
        self._c: list[F64] = []

    def clear(self) -> None:
        self._t.clear()
        self._x.clear()
        self._gyro.clear()
        self._c.clear()

    def __len__(self) -> int:
        return len(self._t)

    def push(self, t: float, x: F64, gyro: F64, c: F64) -> None:
        """Append a state (times non-decreasing); the oldest entry goes when full."""
        if len(self._t) == self.capacity:
            del self._t[0], self._x[0], self._gyro[0], self._c[0]
        self._t.append(t)
        self._x.append(x.copy())
        self._gyro.append(gyro.copy())
        self._c.append(c.copy())

    def _corrected(self, i: int, c_now: F64) -> F64:
        return np.asarray(self._x[i] + (c_now - self._c[i]))

    def newest_time(self) -> float:
        """The time of the newest entry, s (the history is not empty)."""
        return self._t[-1]

    def lookup(self, t: float, c_now: F64) -> tuple[F64, F64] | None:
        """(x, gyro) at time t with unit quaternion; None if empty or t is older than it.

        Linear interpolation of the two bracketing corrected entries; the newest entry
        for a t at or after it.
        """
        n = len(self._t)
        if n == 0 or t < self._t[0]:
            return None
        if t >= self._t[-1]:
            x, gyro = self._corrected(n - 1, c_now), self._gyro[-1]
        else:
            # First entry with time > t (clamped: a NaN t interpolates to NaN, as the C++).
            hi = min(max(bisect.bisect_right(self._t, t), 1), n - 1)
            lo = hi - 1
            span = self._t[hi] - self._t[lo]
            f = (t - self._t[lo]) / span if span > 0.0 else 0.0
            a, b = self._corrected(lo, c_now), self._corrected(hi, c_now)
            x = a + f * (b - a)
            gyro = self._gyro[lo] + f * (self._gyro[hi] - self._gyro[lo])
        q = x[QUAT]
        x[QUAT] = q / math.sqrt(float(q @ q))
        return x, np.asarray(gyro)

    def mean_gyro(self, t0: float, t1: float, fallback: F64) -> F64:
        """The mean raw gyro over [t0, t1] ∩ the history, the samples joined linearly
        (trapezoids of the polyline, clipped to the interval); ``fallback`` when that is
        empty."""
        n = len(self._t)
        if n < 2:
            return fallback
        t0, t1 = max(t0, self._t[0]), min(t1, self._t[-1])
        if not t1 > t0:
            return fallback
        total = np.zeros(3)
        for i in range(n - 1, 0, -1):
            ta, tb = self._t[i - 1], self._t[i]
            if tb <= t0:
                break
            s0, s1, span = max(ta, t0), min(tb, t1), tb - ta
            if s1 <= s0 or not span > 0.0:
                continue
            ga, gb = self._gyro[i - 1], self._gyro[i]
            g0 = ga + ((s0 - ta) / span) * (gb - ga)
            g1 = ga + ((s1 - ta) / span) * (gb - ga)
            total += (0.5 * (s1 - s0)) * (g0 + g1)
        return np.asarray(total / (t1 - t0))


# ------------------------------------------------------------------------------ filter


@dataclass
class UpdateRecord:
    """One update, as innovation.hpp's InnovationRecord (zeros where nothing was formed)."""

    time: float
    valid_time: float
    dim: int
    status: UpdateStatus = UpdateStatus.NOT_INITIALISED
    innovation: F64 = field(init=False)  # dim
    s: F64 = field(init=False)  # dim × dim
    r: F64 = field(init=False)  # dim × dim
    nis: float = 0.0
    gate_ratio: float = 0.0
    # Which gate groups passed (one, or horizontal and vertical); empty: none was formed.
    passed: tuple[bool, ...] = ()
    dx: F64 = field(init=False)  # the state correction the fusion applied (zero: none)

    def __post_init__(self) -> None:
        self.dx = np.zeros(NUM_STATES)
        self.innovation = np.zeros(self.dim)
        self.s = np.zeros((self.dim, self.dim))
        self.r = np.zeros((self.dim, self.dim))


@dataclass(frozen=True)
class AppliedUpdate:
    """An accepted update as the filter applied it: aid source ``sensor`` at filter time
    ``t`` (s), innovation ``y``, its ``h``, the gain ``k`` applied (the heading update's
    projected), ``r``, ``s`` = H P Hᵀ + R and the renormalisation Jacobian ``norm`` after
    it: P ← J [(I−KH) P (I−KH)ᵀ + K R Kᵀ] Jᵀ."""

    sensor: str
    t: float
    y: F64
    h: F64
    k: F64
    r: F64
    s: F64
    norm: F64


class LinearisationObserver(Protocol):
    """Told every linear map the filter applies to its covariance, in order — what the
    autocovariance least squares (:mod:`nav_tune.tuning.acls`) needs to say how the
    filter's *actual* errors evolve under noise other than the configured. All matrices
    are the filter's own (17 states, :data:`~nav_tune.estimation.STATE_NAMES`)."""

    def started(self, t: float, p: F64) -> None:
        """The filter initialised at time t (s) with covariance ``p`` (renormalised)."""

    def propagated(self, phi: F64, q_diag_dt: F64, norm: F64) -> None:
        """P ← J (Φ P Φᵀ + diag(q_diag_dt)) Jᵀ with J = ``norm``."""

    def updated(self, update: AppliedUpdate) -> None:
        """An accepted update (:class:`AppliedUpdate`)."""


class OracleFilter:
    """The 17-state EKF of §3.2 in numpy (same contract as filter.hpp's Filter<512>).

    ``observer`` (None: none) is told of every covariance map (:class:`LinearisationObserver`);
    ``sensor`` names the aid source of the update in progress (the driver sets it)."""

    def __init__(self, cfg: Params, history_capacity: int = HISTORY_CAPACITY) -> None:
        self.cfg = cfg
        self.observer: LinearisationObserver | None = None
        self.sensor = ""
        self.initialised = False
        self.time = 0.0
        self.x = np.zeros(NUM_STATES)
        self.p = np.zeros((NUM_STATES, NUM_STATES))
        self.correction_sum = np.zeros(NUM_STATES)
        self.history = History(history_capacity)
        self._have_gyro = False
        self._last_accel = np.zeros(3)
        self._last_gyro = np.zeros(3)
        self._cov_dt = 0.0
        self._imu_dt = 0.0  # the last IMU step without a gap, s (rate_span_s)
        self.baro_offset = BaroOffset()
        # Per GPS source and gate group, the arrival time of its last fusion or reset (s).
        self.last_fused: dict[str, list[float]] = {}

    # -- initialisation

    def initialise(
        self, t: float, x: F64, p: F64, accel: F64 | None = None, gyro: F64 | None = None
    ) -> None:
        """Start at time t from (x, P); the quaternion is renormalised, P projected.

        ``accel``, ``gyro``: the raw IMU sample (m/s², rad/s, body FRD) at t the filter
        starts on; its rate is the first history entry's, and the first propagation
        differences against it and takes the trapezoid mean with it. Without it the
        entry has rate 0 and the first step uses its own sample alone with ω̇ = 0.
        """
        if accel is None or gyro is None:
            accel = gyro = None
        self.x, self.p = normalize_attitude(np.array(x, dtype=np.float64), np.array(p))
        if self.observer is not None:
            self.observer.started(t, self.p)
        self.time = t
        self.initialised = True
        self._have_gyro = gyro is not None
        self._cov_dt = 0.0
        self._imu_dt = 0.0
        self._last_gyro = np.zeros(3) if gyro is None else np.array(gyro, dtype=np.float64)
        self._last_accel = np.zeros(3) if accel is None else np.array(accel, dtype=np.float64)
        self.correction_sum = np.zeros(NUM_STATES)
        self.baro_offset = BaroOffset()
        self.last_fused = {"gps_position": [t, t], "gps_velocity": [t, t]}
        self.history.clear()
        self.history.push(t, self.x, self._last_gyro, self.correction_sum)

    def initialise_static(
        self, t: float, s: StaticAlignment, accel: F64 | None = None, gyro: F64 | None = None
    ) -> bool:
        """Start from a static period (§3.2.4); False (nothing changed) if it lacks data.
        ``accel``, ``gyro`` as for :meth:`initialise`."""
        aligned = align_static(s, self.cfg)
        if aligned is None:
            return False
        self.initialise(t, *aligned, accel=accel, gyro=gyro)
        return True

    # -- propagation

    def propagate(self, t: float, accel: F64, gyro: F64) -> PropagateStatus:
        """Propagate to the IMU sample at t (specific force m/s², rate rad/s, body FRD)."""
        if not self.initialised:
            return PropagateStatus.NOT_INITIALISED
        dt = t - self.time
        if not dt > 0.0:
            if not self._have_gyro and dt == 0.0:
                # A sample exactly at the initialisation time: only remembered.
                self._last_accel = accel
                self._last_gyro = gyro
                self._have_gyro = True
            return PropagateStatus.TIME_NOT_INCREASING
        gap = dt > self.cfg.max_imu_dt_s
        omega_dot = np.zeros(3)
        step_accel, step_gyro = accel, gyro
        if self._have_gyro and not gap:
            omega_dot = (gyro - self._last_gyro) / dt
            if self.cfg.imu_samples_instantaneous:
                # Instantaneous samples at both ends of the step: integrate their mean.
                step_accel = 0.5 * (accel + self._last_accel)
                step_gyro = 0.5 * (gyro + self._last_gyro)
        self._propagate_state(step_accel, step_gyro, omega_dot, dt)
        if not gap:
            self._imu_dt = dt
        self.time = t
        self._last_accel = accel
        self._last_gyro = gyro
        self._have_gyro = True
        self._cov_dt += dt
        if self._cov_dt >= self.cfg.covariance_interval_s - 1e-9:
            self._propagate_covariance(step_accel, step_gyro, omega_dot, self._cov_dt)
            self._cov_dt = 0.0
        self.history.push(t, self.x, gyro, self.correction_sum)
        return PropagateStatus.GAP if gap else PropagateStatus.OK

    def _propagate_state(self, accel: F64, gyro: F64, omega_dot: F64, dt: float) -> None:
        x = self.x.copy()
        c = self.cfg
        f = cg_specific_force(x, accel, gyro, omega_dot, c.imu_position_m)
        theta = (gyro - x[GYRO_BIAS]) * dt
        # The step's mean attitude: R(q) (I + ½[θ]× + ⅙[θ]×²) f (filter.hpp says why).
        tf = cross(theta, f)
        acc = rotation_matrix(x[QUAT]) @ (f + 0.5 * tf + cross(theta, tf) / 6.0)
        acc[2] += c.gravity_mps2
        # Constant acceleration over the step: exact ½at² for a constant input.
        x[POS] = x[POS] + x[VEL] * dt + (0.5 * dt * dt) * acc
        x[VEL] = x[VEL] + acc * dt
        # Exact attitude integration for a rate constant over the step.
        q = quat_multiply(x[QUAT], quat_from_rotation_vector(theta))
        x[QUAT] = q / math.sqrt(float(q @ q))
        self.x = x

    def _propagate_covariance(self, accel: F64, gyro: F64, omega_dot: F64, dt: float) -> None:
        c = self.cfg
        ad = process_jacobian(self.x, accel, gyro, omega_dot, c.imu_position_m) * dt
        phi = _EYE17 + ad + 0.5 * (ad @ ad)
        # Position rows: the mean step p⁺ = p + (dt/2)(v + v⁺) differentiated with
        # ∂v⁺/∂X = Φ_v (the C++ forms them this way; third order away from the series).
        phi[POS] = _EYE17[POS] + (0.5 * dt) * (_EYE17[VEL] + phi[VEL])
        q_diag = c.q_diag.copy()
        speed2 = self.x[3] ** 2 + self.x[4] ** 2
        q_diag[TERRAIN] = c.terrain_var_m2ps + c.terrain_var_per_speed2_s * speed2
        p = phi @ self.p @ phi.T + np.diag(q_diag * dt)
        if self.observer is not None:
            self.observer.propagated(phi, q_diag * dt, normalization_jacobian(self.x[QUAT]))
        self.x, self.p = normalize_attitude(self.x, p)

    # -- updates

    def update_gps_position(self, t: float, pos_ned: F64, sigma: F64) -> UpdateRecord:
        """GPS antenna position (NED, m) arriving at t; sigma the receiver 1σ (NaN: none)."""
        c = self.cfg
        rec = UpdateRecord(t, t - c.position_latency_s, 3)
        past = self._ready(rec, c.gps_enabled)
        if past is None:
            return rec
        h, hm = predict_gps_position(past[0], c.antenna_position_m, c.lever_arm_jacobian)
        r = self._gps_r(c.position_var_m2, sigma)
        self._apply(
            rec,
            pos_ned - h,
            hm,
            r,
            c.horizontal_position_gate_chi2,
            heading_only=False,
            vertical_gate=c.vertical_position_gate_chi2,
            partial=c.partial_position_fusion,
        )
        self._reset_if_timed_out(rec, "gps_position", POS, r, vertical=True)
        return rec

    def update_gps_velocity(self, t: float, vel_ned: F64, sigma: F64) -> UpdateRecord:
        """GPS antenna velocity (NED, m/s) arriving at t; sigma as for position."""
        c = self.cfg
        rec = UpdateRecord(t, t - c.velocity_latency_s, 3)
        past = self._ready(rec, c.gps_enabled)
        if past is None:
            return rec
        h, hm = predict_gps_velocity(past[0], past[1], c.antenna_position_m, c.lever_arm_jacobian)
        r = self._gps_r(c.velocity_var_m2ps2, sigma)
        span = self.rate_span_s()
        if c.lever_arm_gyro_var_rad2ps > 0.0 and span > 0.0:
            var = c.lever_arm_gyro_var_rad2ps / span
            r = r + lever_rate_r(past[0], c.antenna_position_m, var)
        self._apply(rec, vel_ned - h, hm, r, c.velocity_gate_chi2, heading_only=False)
        self._reset_if_timed_out(rec, "gps_velocity", VEL, r, vertical=False)
        return rec

    def update_mag(self, t: float, field_sensor: F64) -> UpdateRecord:
        """Heading-only magnetometer update (§3.2.2) from the field in sensor axes."""
        c = self.cfg
        rec = UpdateRecord(t, t - c.mag_latency_s, 1)
        past = self._ready(rec, c.mag_enabled)
        if past is None:
            return rec
        # The field in NED with the attitude of the validity time: the dip drops out.
        q = past[0][QUAT]
        m_body = c.mag_rotation @ field_sensor
        m = rotation_matrix(q) @ m_body
        if not math.hypot(m[0], m[1]) > c.min_horizontal_fraction * math.sqrt(float(m @ m)):
            rec.status = UpdateStatus.DEGENERATE
            return rec
        h, _ = predict_heading(past[0])  # its H is ∂ψ/∂q; the innovation's is below
        psi_meas = h[0] + wrap_pi(c.declination_rad - math.atan2(m[1], m[0]))
        y = np.array([wrap_pi(psi_meas - h[0])])
        # H: the innovation's own dependence on the attitude, tilt included (aid/mag_heading.hpp).
        ne2 = m[0] ** 2 + m[1] ** 2
        hm = np.zeros((1, NUM_STATES))
        hm[0, QUAT] = np.array([-m[1] / ne2, m[0] / ne2, 0.0]) @ rotate_jacobian(q, m_body)
        self._apply(
            rec,
            y,
            hm,
            np.array([[c.heading_var_rad2]]),
            c.mag_gate_chi2,
            heading_only=c.mag_heading_only,
        )
        return rec

    def update_sonar(self, t: float, range_m: float, valid: bool) -> UpdateRecord:
        """Sonar range (m) arriving at t; valid: the sensor reported an echo."""
        return self._update_range(self.cfg.sonar, t, range_m, valid)

    def update_radar(self, t: float, range_m: float, valid: bool) -> UpdateRecord:
        """Radar altimeter range (m) arriving at t."""
        return self._update_range(self.cfg.radar, t, range_m, valid)

    def update_baro(self, t: float, pressure_pa: float) -> UpdateRecord:
        """Barometric height from the static pressure (Pa) arriving at t (aid/baro.hpp):
        the first measurement starts the offset, later ones are fused with it (and, with
        ``offset_state``, update it by the gain P_b / S of the same innovation)."""
        c = self.cfg.baro
        rec = UpdateRecord(t, t - c.latency_s, 1)
        past = self._ready(rec, c.enabled)
        if past is None:
            return rec
        height = isa_height_m(pressure_pa, c.qnh_pa)
        if not math.isfinite(height):
            rec.status = UpdateStatus.DEGENERATE
            return rec
        h, hm = predict_baro(past[0])
        # The time of the state the innovation is formed at (PastState::t): the validity
        # time, or the newest entry's when the validity time is at or after it.
        t_state = min(rec.valid_time, self.history.newest_time())
        b = self.baro_offset
        if not b.started:
            p_dd = float(self.p[2, 2])  # H P Hᵀ: the offset's uncertainty at its start
            self.baro_offset = BaroOffset(True, height - h[0], p_dd + c.height_var_m2, t_state)
            rec.status = UpdateStatus.STARTED_OFFSET
            return rec
        if c.offset_state and t_state > b.t:
            b.offset_var += c.offset_drift_var_m2ps * (t_state - b.t)
            b.t = t_state
        offset_var = b.offset_var if c.offset_state else 0.0
        y = np.array([height - (h[0] + b.offset_m)])
        r = np.array([[c.height_var_m2 + offset_var]])
        self._apply(rec, y, hm, r, c.gate_chi2, heading_only=False)
        if c.offset_state and rec.status == UpdateStatus.ACCEPTED:
            gain = b.offset_var / float(rec.s[0, 0])
            b.offset_m += gain * float(y[0])
            b.offset_var -= gain * b.offset_var
        return rec

    def lookup(self, t: float) -> tuple[F64, F64] | None:
        """(x, raw gyro) at time t from the lazily corrected history (None: too old); the
        gyro the mean over ``rate_window_s`` centred on t when that is > 0."""
        past = self.history.lookup(t, self.correction_sum)
        h = 0.5 * self.cfg.rate_window_s
        if past is None or h <= 0.0:
            return past
        return past[0], self.history.mean_gyro(t - h, t + h, past[1])

    def _update_range(self, c: RangeParams, t: float, range_m: float, valid: bool) -> UpdateRecord:
        rec = UpdateRecord(t, t - c.latency_s, 1)
        past = self._ready(rec, c.enabled)
        if past is None:
            return rec
        if not valid or not (c.min_range_m <= range_m <= c.max_range_m):
            rec.status = UpdateStatus.OUT_OF_RANGE
            return rec
        h, hm = predict_range(past[0], c.position_m, c.mount_jacobian)
        sigma = c.sigma0_m + c.sigma_fraction * range_m  # eq. 21, R = f(h)
        y = np.array([range_m - h[0]])
        self._apply(rec, y, hm, np.array([[sigma * sigma]]), c.gate_chi2, heading_only=False)
        return rec

    def _ready(self, rec: UpdateRecord, enabled: bool) -> tuple[F64, F64] | None:
        if not self.initialised:
            rec.status = UpdateStatus.NOT_INITIALISED
            return None
        if not enabled:
            rec.status = UpdateStatus.DISABLED
            return None
        past = self.lookup(rec.valid_time)
        if past is None:
            rec.status = UpdateStatus.NO_HISTORY
        return past

    def rate_span_s(self) -> float:
        """The span (s) a past state's body rate is a mean over: the rate window or one IMU
        step (filter.hpp's ready())."""
        return max(self.cfg.rate_window_s, self._imu_dt)

    def _gps_r(self, configured: F64, sigma: F64) -> F64:
        var = configured.copy()
        if self.cfg.use_receiver_sigma:
            s = sigma * self.cfg.receiver_sigma_scale
            use = np.isfinite(s) & (s > 0.0)
            var[use] = s[use] ** 2
        return np.diag(var)

    def _apply(
        self,
        rec: UpdateRecord,
        y: F64,
        hm: F64,
        r: F64,
        gate: float,
        *,
        heading_only: bool,
        vertical_gate: float | None = None,
        partial: bool = True,
    ) -> None:
        """Gate on NIS, then K = P Hᵀ S⁻¹ (eq. 7), X ← X + K y (eq. 9), P Joseph-equivalent.

        With ``vertical_gate`` (a 3-D NED vector) the horizontal rows (``gate``) and the
        vertical row are gated apart, each on its own block of S, and only the rows whose
        gate passes are fused (fusion.hpp; ``partial`` false: none, the whole fix rejected
        when either gate rejects it): the record keeps the whole innovation, its NIS,
        and the larger of the two gate ratios. ``rec.dx`` is the correction applied."""
        hp = hm @ self.p
        s = hp @ hm.T + r
        s = 0.5 * (s + s.T)  # exactly symmetric, as recorded (and as the C++)
        rec.innovation, rec.s, rec.r = y.copy(), s, r
        s_inv = spd_inverse(s)  # None also for a non-finite S
        if s_inv is None or not np.all(np.isfinite(y)):
            rec.nis = rec.gate_ratio = math.nan
            rec.status = UpdateStatus.DEGENERATE
            return
        rec.nis = float(y @ s_inv @ y)
        if vertical_gate is None:
            rec.gate_ratio = rec.nis / gate
            rec.passed = (rec.gate_ratio <= 1.0,)
        else:
            h_rows = slice(0, 2)
            ratio_h = float(y[h_rows] @ np.linalg.solve(s[h_rows, h_rows], y[h_rows])) / gate
            ratio_v = float(y[2] ** 2 / s[2, 2]) / vertical_gate
            rec.gate_ratio = max(ratio_h, ratio_v)
            rec.passed = (ratio_h <= 1.0, ratio_v <= 1.0)
        if not all(rec.passed) and not (partial and any(rec.passed)):
            rec.status = UpdateStatus.REJECTED_GATE
            rec.passed = tuple(False for _ in rec.passed)  # nothing fused: no clock restarts
            return
        if all(rec.passed):
            rec.dx = self._fuse(y, hm, r, hp=hp, s=s, s_inv=s_inv, heading_only=heading_only)
            rec.status = UpdateStatus.ACCEPTED
            return
        # The passing rows alone, kept in the full dimension (the observer's updates all
        # have the source's): the other rows of H and y zero and R's cross terms with them
        # dropped, so their gain columns are zero and the update is the reduced one.
        rejected = [2] if rec.passed[0] else [0, 1]
        hm_part, y_part, r_part = hm.copy(), y.copy(), r.copy()
        hm_part[rejected] = 0.0
        y_part[rejected] = 0.0
        for i in rejected:
            keep = r[i, i]
            r_part[i, :] = r_part[:, i] = 0.0
            r_part[i, i] = keep
        hp_part = hm_part @ self.p
        s_part = hp_part @ hm_part.T + r_part
        s_part = 0.5 * (s_part + s_part.T)
        s_part_inv = spd_inverse(s_part)
        assert s_part_inv is not None  # R's diagonal and a principal block of S: positive
        rec.dx = self._fuse(
            y_part, hm_part, r_part, hp=hp_part, s=s_part, s_inv=s_part_inv, heading_only=False
        )
        rec.status = (
            UpdateStatus.REJECTED_VERTICAL if rec.passed[0] else UpdateStatus.REJECTED_HORIZONTAL
        )

    def _fuse(
        self, y: F64, hm: F64, r: F64, *, hp: F64, s: F64, s_inv: F64, heading_only: bool
    ) -> F64:
        """Apply the update of innovation y (H, R, HP, S and S⁻¹ given); the correction."""
        k = (s_inv @ hp).T  # P Hᵀ S⁻¹, P and S symmetric
        if heading_only:
            # Rotations about Down: d/dδ [(cos δ/2, 0, 0, sin δ/2) ⊗ q] at δ = 0.
            v = 0.5 * quat_multiply(np.array([0.0, 0.0, 0.0, 1.0]), self.x[QUAT])
            k[QUAT] = (np.outer(v, v) / float(v @ v)) @ k[QUAT]
        dx = k @ y
        p = self.p - k @ hp - hp.T @ k.T + k @ s @ k.T
        if self.observer is not None:
            norm = normalization_jacobian((self.x + dx)[QUAT])
            self.observer.updated(AppliedUpdate(self.sensor, self.time, y, hm, k, r, s, norm))
        self.x, self.p = normalize_attitude(self.x + dx, 0.5 * (p + p.T))
        self.correction_sum = self.correction_sum + dx
        return dx

    def _reset_if_timed_out(
        self, rec: UpdateRecord, source: str, block: slice, r: F64, *, vertical: bool
    ) -> None:
        """The reset after persistent rejection (filter.hpp, reset_persistently_rejected()):
        a gate group that passed restarts its clock; one this record's gate rejected after
        more than ``reset_timeout_s`` without a fusion has its states (``block``: the
        position or the velocity, one per innovation row) moved so the prediction at the
        validity time is the measurement, their P rows and columns cleared and their
        variances set to R; status RESET."""
        timeout = self.cfg.reset_timeout_s
        if not timeout > 0.0 or not rec.passed:
            return  # never reset, or nothing was gated (not initialised, degenerate, …)
        last = self.last_fused[source]
        groups = ([0, 1], [2]) if vertical else ([0, 1, 2],)
        dx = np.zeros(NUM_STATES)
        reset = False
        for g, rows in enumerate(groups):
            if rec.passed[g]:
                last[g] = rec.time
                continue
            if not rec.time - last[g] > timeout:
                continue
            for i in rows:
                j = block.start + i
                dx[j] = rec.innovation[i] - rec.dx[j]
                self.p[j, :] = 0.0
                self.p[:, j] = 0.0
                self.p[j, j] = r[i, i]
            last[g] = rec.time
            reset = True
        if reset:
            self.x = self.x + dx
            self.correction_sum = self.correction_sum + dx
            rec.status = UpdateStatus.RESET


# ------------------------------------------------------------------------------ driver


@dataclass
class _Measurements:
    """Every measurement of the inputs, merged by time (ties: the aid-source table's order).

    ``sensor`` is the row index (= sensor id) of each, ``index`` its sample in that row's columns.
    """

    t: F64
    sensor: npt.NDArray[np.int64]
    index: npt.NDArray[np.int64]
    key: F64  # the merge key: t, or in validity order t − the row's latency

    @classmethod
    def merge(cls, inputs: ReplayInputs, shifts: Sequence[float]) -> _Measurements:
        """Merged by ``t − shifts[row]`` (zeros: arrival order; latencies: validity order)."""
        times = [np.asarray(inputs.aid(row.name).t_s, dtype=np.float64) for row in AID_SOURCES]
        t = np.concatenate(times)
        key = np.concatenate([ts - shift for ts, shift in zip(times, shifts, strict=True)])
        sensor = np.concatenate([np.full(len(ts), k, dtype=np.int64) for k, ts in enumerate(times)])
        index = np.concatenate([np.arange(len(ts), dtype=np.int64) for ts in times])
        order = np.lexsort((index, sensor, key))
        return cls(t[order], sensor[order], index[order], key[order])


class _Columns:
    """Preallocated innovation columns of one sensor, filled record by record."""

    def __init__(self, name: str, n: int) -> None:
        d = aid_source(name).dim
        self.name = name
        self.t = np.zeros(n)
        self.valid_t = np.zeros(n)
        self.status = np.zeros(n, dtype=np.uint8)
        self.nis = np.zeros(n)
        self.gate = np.zeros(n)
        self.innov = np.zeros((n, d))
        self.s = np.zeros((n, d, d))
        self.r = np.zeros((n, d, d))

    def put(self, i: int, rec: UpdateRecord) -> None:
        self.t[i], self.valid_t[i] = rec.time, rec.valid_time
        self.status[i] = rec.status
        self.nis[i], self.gate[i] = rec.nis, rec.gate_ratio
        self.innov[i], self.s[i], self.r[i] = rec.innovation, rec.s, rec.r

    def columns(self) -> InnovationColumns:
        return InnovationColumns(
            self.name, self.t, self.valid_t, self.status, self.nis, self.gate,
            self.innov, self.s, self.r,
        )  # fmt: skip


def _xyz(cols: tuple[F64, F64, F64]) -> F64:
    return np.column_stack([np.asarray(c, dtype=np.float64) for c in cols]).reshape(-1, 3)


class _Driver:
    """The replay event loop of the C++ batch driver (the event order at the top of
    cpp/include/nav_tune/ekf/replay.hpp), one instance per run."""

    def __init__(
        self, inputs: ReplayInputs, prm: Params, init: InitialState, shifts: Sequence[float]
    ) -> None:
        if init.mode not in ("static", "given"):
            raise ValueError(f"InitialState.mode must be 'static' or 'given', not {init.mode!r}")
        self.prm = prm
        self.init = init
        self.filter = OracleFilter(prm)
        self.align = StaticAlignment()
        self.meas = _Measurements.merge(inputs, shifts)
        self.cursor = 0
        # Per aid source, the samples as the updates take them: a 3-vector layout as n×3
        # value and receiver-σ arrays, a range layout as its RangeColumns.
        self.vec = {
            row.name: (_xyz(v.value), _xyz(v.sigma))
            for row in AID_SOURCES
            if isinstance(v := inputs.aid(row.name), Vector3Columns)
        }
        self.ranges = {
            row.name: r
            for row in AID_SOURCES
            if isinstance(r := inputs.aid(row.name), RangeColumns)
        }
        self.scalars = {
            row.name: v
            for row in AID_SOURCES
            if isinstance(v := inputs.aid(row.name), ScalarColumns)
        }
        self.out = {
            row.name: _Columns(row.name, len(inputs.aid(row.name).t_s)) for row in AID_SOURCES
        }
        self.t0 = math.inf
        n = len(inputs.imu.t_s)
        self.rows_t = np.zeros(n)
        self.rows_x = np.zeros((n, NUM_STATES))
        self.rows_p = np.zeros((n, NUM_STATES))
        self.rows_att = np.zeros((n, 3))
        self.n_rows = 0
        self.last_row_t = -math.inf
        self.imu_samples = 0
        self.init_t = math.nan

    def process_until(self, t_next: float) -> None:
        """Process every measurement whose merge key is < t_next (all that remain for
        t_next = +inf)."""
        m = self.meas
        last = t_next == math.inf
        while self.cursor < len(m.t) and (last or m.key[self.cursor] < t_next):
            k = self.cursor
            row = AID_SOURCES[int(m.sensor[k])]
            self._measure(row.name, int(m.index[k]), float(m.t[k]))
            self.cursor += 1

    def _measure(self, name: str, i: int, t: float) -> None:
        self.filter.sensor = name
        aligning = self.init.mode == "static" and not self.filter.initialised and t >= self.t0
        self.out[name].put(i, _UPDATES[name](self, i, t, aligning))

    def try_initialise(self, t: float, accel: F64, gyro: F64) -> bool:
        """Step 2a: accumulate / initialise; True when the filter started at this sample."""
        f = self.filter
        if self.init.mode == "static":
            self.align.add_imu(accel, gyro)
            if t - self.t0 >= self.init.static_duration_s and self.align.ready():
                f.initialise_static(t, self.align, accel, gyro)
        elif t >= self.init.t_s:
            x = np.asarray(self.init.x, dtype=np.float64).reshape(NUM_STATES)
            p = np.asarray(self.init.p, dtype=np.float64).reshape(NUM_STATES, NUM_STATES)
            f.initialise(t, x, p, accel, gyro)
        if f.initialised:
            self.init_t = t
            self.emit()
        return f.initialised

    def step(self, t: float, accel: F64, gyro: F64, interval: float) -> None:
        """Step 2b: propagate and maybe emit a row."""
        status = self.filter.propagate(t, accel, gyro)
        if status == PropagateStatus.TIME_NOT_INCREASING:
            return
        self.imu_samples += 1
        if self.n_rows == 0 or t - self.last_row_t >= interval - 1e-9:
            self.emit()

    def emit(self) -> None:
        """An estimate row: time, state, diag P and the attitude error variance (rad²)."""
        f, k = self.filter, self.n_rows
        g = attitude_error_jacobian(f.x[QUAT])
        self.rows_t[k] = f.time
        self.rows_x[k] = f.x
        self.rows_p[k] = np.diagonal(f.p)
        self.rows_att[k] = ((g @ f.p[QUAT, QUAT]) * g).sum(axis=1)  # diag(G P_qq Gᵀ)
        self.n_rows += 1
        self.last_row_t = f.time

    def result(self, t0_ns: int) -> ReplayResult:
        k = self.n_rows
        return ReplayResult(
            t0_ns=t0_ns,
            t_s=self.rows_t[:k].copy(),
            x=self.rows_x[:k].copy(),
            p_diag=self.rows_p[:k].copy(),
            att_var=self.rows_att[:k].copy(),
            innovations={name: cols.columns() for name, cols in self.out.items()},
            init_t_s=self.init_t,
            imu_samples=self.imu_samples,
            final_p=self.filter.p.copy(),
            source_states={"baro": self.filter.baro_offset.as_dict()},
        )


# --- one update per aid source: (driver, sample index, arrival time, aligning) → record.
# ``aligning``: the static alignment is accumulating, so the sources it uses feed it too.


def _update_gps_position(d: _Driver, i: int, t: float, aligning: bool) -> UpdateRecord:
    value, sigma = d.vec["gps_position"][0][i], d.vec["gps_position"][1][i]
    if aligning:
        d.align.add_gps_position(value)
    return d.filter.update_gps_position(t, value, sigma)


def _update_gps_velocity(d: _Driver, i: int, t: float, aligning: bool) -> UpdateRecord:
    del aligning  # the alignment does not use velocity (the vehicle is at rest)
    value, sigma = d.vec["gps_velocity"][0][i], d.vec["gps_velocity"][1][i]
    return d.filter.update_gps_velocity(t, value, sigma)


def _update_mag(d: _Driver, i: int, t: float, aligning: bool) -> UpdateRecord:
    value = d.vec["mag"][0][i]
    if aligning:
        d.align.add_mag(value)
    return d.filter.update_mag(t, value)


def _update_sonar(d: _Driver, i: int, t: float, aligning: bool) -> UpdateRecord:
    cols = d.ranges["sonar"]
    range_m, valid = float(cols.range_m[i]), bool(cols.valid[i])
    s = d.prm.sonar
    if aligning and valid and s.min_range_m <= range_m <= s.max_range_m:
        d.align.add_sonar(range_m)  # the terrain height of the alignment
    return d.filter.update_sonar(t, range_m, valid)


def _update_radar(d: _Driver, i: int, t: float, aligning: bool) -> UpdateRecord:
    del aligning  # the alignment takes its terrain height from the sonar
    cols = d.ranges["radar"]
    return d.filter.update_radar(t, float(cols.range_m[i]), bool(cols.valid[i]))


def _update_baro(d: _Driver, i: int, t: float, aligning: bool) -> UpdateRecord:
    del aligning  # the alignment does not use the barometer (its offset starts after)
    return d.filter.update_baro(t, float(d.scalars["baro"].value[i]))


_UPDATE_FUNCTIONS: dict[str, Callable[[_Driver, int, float, bool], UpdateRecord]] = {
    "gps_position": _update_gps_position,
    "gps_velocity": _update_gps_velocity,
    "mag": _update_mag,
    "sonar": _update_sonar,
    "radar": _update_radar,
    "baro": _update_baro,
}
# Looked up through the table: a row without its update fails here, at import.
_UPDATES: Final = {row.name: _UPDATE_FUNCTIONS[row.name] for row in AID_SOURCES}


def _row_latency(config: FilterConfigLike, row: AidSource) -> float:
    """The latency of aid source ``row`` in either kind of configuration (its latency key)."""
    section, key = row.latency_key.split(".")
    return float(getattr(getattr(config, section), key))


def oracle_replay(
    inputs: ReplayInputs,
    config: FilterConfigLike,
    init: InitialState,
    output_interval_s: float = 0.0,
    progress: Callable[[int], None] | None = None,
    *,
    fusion_order: str = "arrival",
    observer: LinearisationObserver | None = None,
) -> ReplayResult:
    """Replay ``inputs`` through the numpy EKF with the C++ batch driver's semantics.

    ``output_interval_s``: minimum spacing of estimate rows, s (0: one row per propagated
    IMU sample). ``progress(k)`` is told of every k IMU samples consumed (increments, as
    :func:`nav_tune.replay.driver.replay` and the CLI's progress bar): every
    :data:`PROGRESS_EVERY` samples, then the rest; the calls sum to the number of IMU
    samples. The inputs are not modified. ``fusion_order``: ``"arrival"`` or ``"validity"``
    (``[replay] fusion_order``: when each measurement is fused, replay.hpp). ``observer``
    is told of every covariance map of the run (:class:`LinearisationObserver`).
    """
    if fusion_order not in FUSION_ORDERS:
        raise ValueError(f"fusion_order must be one of {FUSION_ORDERS}, not {fusion_order!r}")
    validity = fusion_order == "validity"
    shifts = [_row_latency(config, row) if validity else 0.0 for row in AID_SOURCES]
    drv = _Driver(inputs, Params.of(config), init, shifts)
    drv.filter.observer = observer
    t_imu = np.asarray(inputs.imu.t_s, dtype=np.float64)
    accel, gyro = _xyz(inputs.imu.accel), _xyz(inputs.imu.gyro)
    n = len(t_imu)
    drv.t0 = float(t_imu[0]) if n else math.inf
    drv.process_until(drv.t0)  # before IMU 0: not initialised, not aligned
    t_list = t_imu.tolist()
    for i, t in enumerate(t_list):
        if not drv.filter.initialised:
            drv.try_initialise(t, accel[i], gyro[i])
        else:
            drv.step(t, accel[i], gyro[i], output_interval_s)
        if i + 1 >= n:
            drv.process_until(math.inf)
        else:
            drv.process_until(t if validity else t_list[i + 1])
        if progress is not None and (i + 1) % PROGRESS_EVERY == 0:
            progress(PROGRESS_EVERY)
    if progress is not None and n % PROGRESS_EVERY:
        progress(n % PROGRESS_EVERY)
    return drv.result(inputs.t0_ns)
