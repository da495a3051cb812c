"""The smoother's solution in the EKF replay's shape: a ReplayResult at IMU rate.

States at keyframes come from the solved values; between keyframes the trajectory is filled in
at every IMU sample from the IMU itself, with the smoothed bias: the attitude integrated from
keyframe a with the bias-corrected gyro, the CG acceleration R(f − b_a − ω̇ × r − ω × (ω × r))
+ g integrated to velocity and position (trapezoidal, the IMU lever arm r as the EKF's eq. 3),
and the small mismatch each integration has at keyframe b spread linearly over the interval
(rotation: a fraction of the closing rotation vector, body axes). The result passes through
every keyframe exactly. (A cubic Hermite of the keyframe positions and a slerp of their
attitudes miss the rotation and acceleration changes inside an interval, about 1° in the
aggressive scenario's pirouettes; the IMU has them.) Biases and terrain: linear.

Covariances (``p_diag``, ``att_var``) are the marginals at the keyframes (biases and
terrain at every fifth), interpolated linearly: the pose marginal is in the body-frame tangent [δθ, δt] and is rotated to NED for the
position and attitude σ; velocity, bias and terrain marginals are in their own axes. The
quaternion columns carry the attitude marginal mapped through ∂q/∂δθ (δq = ½ q ⊗ (0, δθ)).

Residuals: one :class:`~nav_tune.estimation.InnovationColumns` per sensor with factors, the
unwhitened z − h(x̂) of each factor at the solution; status 0 (used), ``nis`` = rᵀR⁻¹r with R
the measurement covariance (before the robust kernel), ``s`` = ``r`` = R (the covariance of
the smoothed residual itself, R − HΣHᵀ, is not formed), ``gate_ratio`` = nis / the filter's
gate for that sensor.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Final

import numpy as np
from gtsam.symbol_shorthand import B, T, V, X
from scipy.spatial.transform import Rotation

from nav_tune.aiding import AID_SOURCES, aid_source
from nav_tune.estimation import F64, NUM_STATES, InnovationColumns, ReplayResult, gate_ratios
from nav_tune.replay.config import FilterConfig
from nav_tune.smoother import factors
from nav_tune.smoother.graph import SmootherGraph, Timeline, cumulative_trapezoid, with_cg_force
from nav_tune.smoother.solve import Solution

SMALL_ANGLE: Final = 1e-12


# --- states at keyframes --------------------------------------------------------------------


class KeyframeStates:
    """The solved states at the keyframes as arrays (K rows)."""

    def __init__(self, sg: SmootherGraph, values: Any) -> None:
        n = len(sg.keyframe_t_s)
        self.t_s = sg.keyframe_t_s
        self.rot = np.empty((n, 3, 3))
        self.p = np.empty((n, 3))
        self.v = np.empty((n, 3))
        self.bias = np.empty((n, 6))
        self.terrain = np.empty(n)
        guess_terrain = float(sg.initial_guess.x[0, 16])
        for k in range(n):
            m = values.atPose3(X(k)).matrix()
            self.rot[k], self.p[k] = m[:3, :3], m[:3, 3]
            self.v[k] = values.atVector(V(k))
            self.bias[k] = values.atConstantBias(B(k)).vector()
            self.terrain[k] = values.atDouble(T(k)) if sg.has_terrain else guess_terrain


def _rotvec_exp_quat(theta: F64) -> F64:
    """Quaternions (w, x, y, z) of rotation vectors theta (n×3)."""
    angle = np.linalg.norm(theta, axis=1)
    half = 0.5 * angle
    # sin(|θ|/2)/|θ| → 1/2 for small angles.
    scale = np.where(angle > SMALL_ANGLE, np.sin(half) / np.maximum(angle, SMALL_ANGLE), 0.5)
    return np.concatenate([np.cos(half)[:, None], theta * scale[:, None]], axis=1)


def _quat_mul(a: F64, b: F64) -> F64:
    """Hamilton products a ⊗ b of quaternion arrays (w, x, y, z)."""
    aw, ax, ay, az = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bw, bx, by, bz = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def _prefix_product(q: F64) -> F64:
    """Q_j = q_0 ⊗ … ⊗ q_j by a parallel prefix scan (log₂ n vectorised steps, not a
    Python loop over the samples); renormalised."""
    out = q.copy()
    step = 1
    while step < len(out):
        out[step:] = _quat_mul(out[:-step], out[step:])
        out /= np.linalg.norm(out, axis=1, keepdims=True)
        step *= 2
    return out


def _lerp(kf_t: F64, values: F64, t: F64) -> F64:
    return np.stack([np.interp(t, kf_t, values[:, j]) for j in range(values.shape[1])], axis=1)


def _attitude(tl: Timeline, ks: KeyframeStates) -> tuple[Any, F64]:
    """(rotations at the points, bias per point)."""
    bias = _lerp(ks.t_s, ks.bias, tl.t_s)
    omega = tl.gyro - bias[:, 3:]
    dt = np.diff(tl.t_s)
    increments = _rotvec_exp_quat(0.5 * (omega[:-1] + omega[1:]) * dt[:, None])
    cumulative = _prefix_product(np.concatenate([[[1.0, 0.0, 0.0, 0.0]], increments]))
    q_cum = Rotation.from_quat(cumulative[:, [1, 2, 3, 0]])
    seg, kp = tl.segment, tl.keyframe_point
    r_a = Rotation.from_matrix(ks.rot)
    forward = r_a[seg] * q_cum[kp[seg]].inv() * q_cum  # R_a · ΔR(a → t)
    # Closing rotation at b (body axes), spread over the interval by time fraction.
    n_seg = len(ks.t_s) - 1
    end = r_a[np.arange(n_seg)] * q_cum[kp[:-1]].inv() * q_cum[kp[1:]]
    closing = (end.inv() * r_a[np.arange(1, n_seg + 1)]).as_rotvec()
    frac = _fraction(tl, ks)
    rot = forward * Rotation.from_rotvec(closing[seg] * frac[:, None])
    return rot, bias


def _fraction(tl: Timeline, ks: KeyframeStates) -> F64:
    t_a = ks.t_s[tl.segment]
    t_b = ks.t_s[tl.segment + 1]
    return np.asarray(np.clip((tl.t_s - t_a) / (t_b - t_a), 0.0, 1.0), dtype=np.float64)


def _close(tl: Timeline, integral: F64, at_kf: F64, frac: F64) -> F64:
    """Integration from each keyframe, corrected linearly to meet the next keyframe."""
    seg, kp = tl.segment, tl.keyframe_point
    forward = at_kf[seg] + integral - integral[kp[seg]]
    end = at_kf[:-1] + integral[kp[1:]] - integral[kp[:-1]]
    closing = at_kf[1:] - end
    return np.asarray(forward + closing[seg] * frac[:, None], dtype=np.float64)


def interpolate(
    tl: Timeline, ks: KeyframeStates, config: FilterConfig
) -> tuple[F64, F64, Any, F64]:
    """(position, velocity, rotations, biases) at every timeline point (module doc)."""
    rot, bias = _attitude(tl, ks)
    dt = np.diff(tl.t_s)
    r_imu = np.asarray(config.imu_position_m, dtype=np.float64)
    # f − b_a − ω̇ × r − ω × (ω × r), ω = gyro − b_g: the graph's CG force of the
    # bias-corrected accelerometer.
    corrected = dataclasses.replace(tl, accel=tl.accel - bias[:, :3])
    f_cg = with_cg_force(corrected, bias[:, 3:], r_imu).accel_cg
    accel = rot.apply(f_cg)
    accel[:, 2] += config.gravity_mps2
    frac = _fraction(tl, ks)
    vel = _close(tl, cumulative_trapezoid(accel, dt), ks.v, frac)
    pos = _close(tl, cumulative_trapezoid(vel, dt), ks.p, frac)
    return pos, vel, rot, bias


# --- covariances ----------------------------------------------------------------------------


def _quat_jacobian(q: F64) -> F64:
    """∂q/∂δθ (4×3) for q ⊗ (1, δθ/2), q = (w, x, y, z)."""
    w, x, y, z = q
    return np.array([[-x, -y, -z], [w, -z, y], [z, w, -x], [-y, x, w]], dtype=np.float64) * 0.5


SLOW_MARGINAL_STRIDE: Final = 5


def keyframe_variances(sg: SmootherGraph, sol: Solution, ks: KeyframeStates) -> tuple[F64, F64]:
    """(p_diag K×17, att_var K×3) from the marginals at the keyframes (NaN without them).

    Pose and velocity marginals at every keyframe; the bias and terrain marginals, which
    change over tens of seconds, at every :data:`SLOW_MARGINAL_STRIDE`-th keyframe and the
    last, linearly in between (a marginal costs ~70 µs: 2.8 s for the four of every keyframe
    of a 30-minute flight)."""
    n = len(ks.t_s)
    p_diag = np.full((n, NUM_STATES), np.nan)
    att_var = np.full((n, 3), np.nan)
    if sol.marginals is None:
        return p_diag, att_var
    quat = Rotation.from_matrix(ks.rot).as_quat()[:, [3, 0, 1, 2]]
    for k in range(n):
        pose = np.asarray(sol.covariance(X(k)))
        r = ks.rot[k]
        att_var[k] = np.diag(r @ pose[:3, :3] @ r.T)
        p_diag[k, 0:3] = np.diag(r @ pose[3:, 3:] @ r.T)
        p_diag[k, 3:6] = np.diag(np.asarray(sol.covariance(V(k))))
        jq = _quat_jacobian(quat[k])
        p_diag[k, 6:10] = np.diag(jq @ pose[:3, :3] @ jq.T)
    slow = np.unique(np.append(np.arange(0, n, SLOW_MARGINAL_STRIDE), n - 1))
    slow_var = np.zeros((len(slow), 7))
    for j, k in enumerate(slow.tolist()):
        slow_var[j, :6] = np.diag(np.asarray(sol.covariance(B(k))))
        slow_var[j, 6] = float(np.asarray(sol.covariance(T(k)))[0, 0]) if sg.has_terrain else 0.0
    p_diag[:, 10:17] = _lerp(ks.t_s[slow], slow_var, ks.t_s)
    return p_diag, att_var


# --- residuals ------------------------------------------------------------------------------


def _gates(config: FilterConfig) -> dict[str, tuple[float, ...]]:
    """The EKF's NIS gates of every aid source, by name, in its row's ``gates`` order: the
    residuals' gate ratios use them."""
    return {row.name: tuple(float(config.get(g.key)) for g in row.gates) for row in AID_SOURCES}


def residual_columns(
    sg: SmootherGraph, values: Any, config: FilterConfig
) -> dict[str, InnovationColumns]:
    """The residuals z − h(x̂) of every measurement factor, by sensor (module doc)."""
    out: dict[str, InnovationColumns] = {}
    gates = _gates(config)
    for sensor, m in sg.measurements.items():
        n = len(m)
        row = aid_source(sensor)
        # No measurement: the sensor's own shape (its gates index its rows).
        r = np.asarray(m.r, dtype=np.float64) if n else np.zeros((0, row.dim, row.dim))
        dim = r.shape[1]
        y = np.zeros((n, dim))
        for j, i in enumerate(m.factor_index):
            y[j] = factors.residuals(sg.factors[i], values)
        nis = np.einsum("ni,nij,nj->n", y, np.linalg.inv(r), y) if n else np.zeros(0)
        out[sensor] = InnovationColumns(
            sensor=sensor,
            t_s=np.asarray(m.t_s, dtype=np.float64),
            valid_t_s=np.asarray(m.valid_t_s, dtype=np.float64),
            status=np.zeros(n, dtype=np.uint8),
            nis=nis,
            gate_ratio=gate_ratios(row, y, r, gates[sensor]),
            innovation=y,
            s=r.copy(),
            r=r,
        )
    return out


# --- the result -----------------------------------------------------------------------------


def smoothed_result(
    sg: SmootherGraph, sol: Solution, config: FilterConfig, t0_ns: int
) -> ReplayResult:
    """The smoothed trajectory at IMU rate with its σ and residuals (module doc)."""
    ks = KeyframeStates(sg, sol.values)
    tl = sg.timeline
    pos, vel, rot, bias = interpolate(tl, ks, config)
    rows = np.flatnonzero(tl.is_imu)
    t = tl.t_s[rows]
    x = np.empty((len(rows), NUM_STATES))
    x[:, 0:3] = pos[rows]
    x[:, 3:6] = vel[rows]
    quat = rot[rows].as_quat()[:, [3, 0, 1, 2]]
    quat *= np.where(quat[:, :1] < 0, -1.0, 1.0)  # scalar part ≥ 0, as the EKF's
    x[:, 6:10] = quat
    x[:, 10:16] = bias[rows]
    x[:, 16] = np.interp(t, ks.t_s, ks.terrain)
    p_kf, att_kf = keyframe_variances(sg, sol, ks)
    final_p = np.zeros((NUM_STATES, NUM_STATES))
    final_p[np.diag_indices(NUM_STATES)] = np.nan_to_num(p_kf[-1])
    return ReplayResult(
        t0_ns=t0_ns,
        t_s=t,
        x=x,
        p_diag=_lerp(ks.t_s, p_kf, t),
        att_var=_lerp(ks.t_s, att_kf, t),
        innovations=residual_columns(sg, sol.values, config),
        init_t_s=float(ks.t_s[0]),
        imu_samples=max(len(rows) - 1, 0),  # steps between rows, as the EKF's propagation count
        final_p=final_p,
    )


def calibration_summary(sg: SmootherGraph, sol: Solution, config: FilterConfig) -> dict[str, Any]:
    """The calibration variables' values and marginal 1σ (empty without calibration).

    ``gps_lever_arm_m`` (body FRD, m); ``gps_position_time_offset_s`` and
    ``gps_velocity_time_offset_s`` (the measurement was valid this much before its configured
    validity time) with the latencies they imply, ``gps_position_latency_s`` and
    ``gps_velocity_latency_s`` (configured + offset).
    """
    out: dict[str, Any] = {}
    keys = sg.calibration_keys

    def sigma(key: int) -> Any:
        if sol.marginals is None:
            return None
        return np.sqrt(np.diag(np.asarray(sol.covariance(key)))).tolist()

    for name in ("gps_lever_arm", "imu_lever_arm"):
        if name in keys:
            key = keys[name]
            out[f"{name}_m"] = np.asarray(sol.values.atVector(key)).tolist()
            out[f"{name}_sigma_m"] = sigma(key)
    for row in AID_SOURCES:  # the sources whose time offset the graph calibrates
        name, full = row.name, f"{row.name}_time_offset"
        if full in keys:
            configured = float(config.get(row.latency_key))
            delta = float(sol.values.atDouble(keys[full]))
            s = sigma(keys[full])
            out[f"{full}_s"] = delta
            out[f"{full}_sigma_s"] = s[0] if s is not None else None
            out[f"{name}_latency_s"] = configured + delta
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()
    }
