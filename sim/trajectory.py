"""Smooth 6-DOF helicopter trajectories with exact derivatives.

A trajectory is a list of :class:`Knot` states (time, NED position, velocity,
acceleration, yaw and yaw rate; jerk, snap and the higher yaw derivatives are
zero at every knot). Between two knots each of the four flat outputs — north,
east, down and yaw — is the degree-9 polynomial that matches position and its
first four derivatives at both ends (two-point Hermite interpolation), so the
curves are C⁴: position, velocity, acceleration, jerk and snap are continuous.

Attitude follows from the flat outputs the way a helicopter flies
(differential flatness, as in minimum-snap quadrotor planning): the rotor
thrust acts along body −z, so the body z axis points along
``-(a - g + k·v)`` — the specific force ``a - g`` (gravity ``g = (0, 0, g₀)``
NED) less a linear fuselage drag ``-k·v`` that the thrust must also balance,
which gives the nose-down pitch of forward flight. Yaw is the commanded
heading: the body x axis lies in the vertical plane of azimuth ψ (so ψ is
exactly the ZYX Euler yaw). Body rates need the derivatives of that direction,
i.e. jerk and snap; they are computed exactly by propagating truncated Taylor
series ("jets": value, first and second derivative) through the normalisations
and cross products, then

* ``[ω]× = Rᵀ Ṙ``  →  ω = (z·ẏ, x·ż, y·ẋ) for R = [x y z] (body axes in NED);
* ``[ω̇]× = skew(Rᵀ R̈)``  (since ``Rᵀ R̈ = [ω]×² + [ω̇]×`` and ``[ω]×²`` is symmetric).

No finite differences or numerical integration are involved, so the sampled
state is self-consistent to floating-point precision. The quaternion is built
from ZYX Euler angles of R with the unwrapped commanded yaw, so it is a
continuous function of time (no sign flips) whatever times are sampled.

Outside the knot span the vehicle is at rest (the first and last knots must
be rest states), so sensors delayed by a latency may sample slightly before
0 or after the end. All quantities SI; frames NED (flat earth about the
simulation origin) and body FRD; quaternions Hamilton, scalar first,
body → NED.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from nav_tune.sim.truth import GRAVITY_MPS2, FloatArray, TruthSamples

Vec3 = tuple[float, float, float]

FT_M: Final = 0.3048  # international foot, exactly
DEFAULT_DRAG_PER_S: Final = 0.08  # linear drag / mass, 1/s: ≈ 4.7° nose-down at 10 m/s
N_DERIV: Final = 4  # derivatives matched at knots (C⁴ curves)
_DEGREE: Final = 2 * N_DERIV + 1
_ZERO3: Final[Vec3] = (0.0, 0.0, 0.0)
_REST_TOL: Final = 1e-12


@dataclass(frozen=True)
class Knot:
    """A state the trajectory passes through at ``t_s`` (seconds from the start).

    Position (m), velocity (m/s) and acceleration (m/s², kinematic) in NED;
    yaw (rad, ZYX Euler heading of the nose, unwrapped: 4π after two
    pirouettes) and yaw rate (rad/s). Jerk, snap, and the yaw's second to
    fourth derivatives are zero at a knot.
    """

    t_s: float
    position_ned_m: Vec3
    velocity_ned_mps: Vec3 = _ZERO3
    accel_ned_mps2: Vec3 = _ZERO3
    yaw_rad: float = 0.0
    yaw_rate_radps: float = 0.0

    @property
    def at_rest(self) -> bool:
        """True when velocity, acceleration and yaw rate are zero."""
        moving = (*self.velocity_ned_mps, *self.accel_ned_mps2, self.yaw_rate_radps)
        return all(abs(x) <= _REST_TOL for x in moving)


def _hermite_matrix() -> FloatArray:
    """A with A·c = (P⁽ᵐ⁾(0), P⁽ᵐ⁾(1)) for P(τ) = Σ cᵢ τⁱ, m = 0…N_DERIV."""
    n = _DEGREE + 1
    mat = np.zeros((n, n))
    for m in range(N_DERIV + 1):
        mat[m, m] = math.factorial(m)
        for i in range(m, n):
            mat[N_DERIV + 1 + m, i] = math.factorial(i) / math.factorial(i - m)
    return mat


# The inverse is a matrix of integers / 4! (exactly); rounding it removes the
# inversion's roundoff, which short segments would amplify into jumps of snap.
_HERMITE_INV_X24: Final = np.round(np.linalg.inv(_hermite_matrix()) * 24.0)


class PiecewiseHermite:
    """C⁴ piecewise degree-9 polynomials through knot values and derivatives.

    ``values`` has shape (K, C, N_DERIV + 1): for each of K knots (times
    ``t_s``, strictly increasing) and C channels, the value and its first four
    time derivatives. Outside [t₀, t_K] each channel holds its boundary value
    with zero derivatives (callers make the boundary knots rest states).
    """

    def __init__(self, t_s: FloatArray, values: FloatArray) -> None:
        if t_s.ndim != 1 or len(t_s) < 2 or not np.all(np.diff(t_s) > 0):
            raise ValueError("knot times must be at least two, strictly increasing")
        if values.shape[0] != len(t_s) or values.shape[2] != N_DERIV + 1:
            raise ValueError(f"values must be (K, C, {N_DERIV + 1}), got {values.shape}")
        self._t = t_s.astype(np.float64)
        self._dt = np.diff(self._t)
        scale = self._dt[:, None, None] ** np.arange(N_DERIV + 1)  # d/dτ = T d/dt
        rhs = np.concatenate([values[:-1] * scale, values[1:] * scale], axis=2)
        # Solve for the curve relative to its start value (smaller numbers, less roundoff).
        start = values[:-1, :, 0].copy()
        rhs[:, :, 0] = 0.0
        rhs[:, :, N_DERIV + 1] -= start
        coef = rhs @ _HERMITE_INV_X24.T / 24.0  # (K-1, C, 10), power basis in τ ∈ [0, 1]
        coef[:, :, 0] = start
        # basis[k] maps the powers (τ⁰ … τ⁹) to every derivative of every channel of
        # segment k: d^m/dt^m P = T^-m Σ_{j} (j+m)!/j! · c_{j+m} τ^j.
        n_pow, n_ch = _DEGREE + 1, values.shape[1]
        basis = np.zeros((len(self._dt), n_pow, N_DERIV + 1, n_ch))
        j = np.arange(n_pow)
        for m in range(N_DERIV + 1):
            jm = j[: n_pow - m]
            fall = np.array([math.factorial(i + m) / math.factorial(i) for i in jm])
            scaled = coef[:, :, jm + m] * fall / (self._dt**m)[:, None, None]  # (K-1, C, n)
            basis[:, : n_pow - m, m, :] = scaled.transpose(0, 2, 1)
        self._basis = basis.reshape(len(self._dt), n_pow, (N_DERIV + 1) * n_ch)
        self._n_ch = n_ch

    def evaluate(self, t_s: FloatArray) -> FloatArray:
        """Derivatives 0…N_DERIV at ``t_s`` (N,): array (N_DERIV + 1, N, C), SI per second^m."""
        t = np.asarray(t_s, dtype=np.float64)
        seg = np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._dt) - 1)
        tau = np.clip((t - self._t[seg]) / self._dt[seg], 0.0, 1.0)
        powers = np.cumprod(np.broadcast_to(tau[:, None], (len(t), _DEGREE)), axis=1)
        powers = np.concatenate([np.ones((len(t), 1)), powers], axis=1)
        out = np.empty((len(t), self._basis.shape[2]))
        # Per segment touched (samples grouped by segment), Σᵢ τⁱ·basisᵢ as explicit
        # multiply-adds rather than a BLAS product, so that each sample's value does
        # not depend on how many others share its segment (bit-reproducible).
        order = np.argsort(seg, kind="stable")
        seg_sorted = seg[order]
        starts = np.flatnonzero(np.r_[True, seg_sorted[1:] != seg_sorted[:-1]])
        for lo, hi in zip(starts, [*starts[1:], len(t)], strict=True):
            idx = order[lo:hi]
            basis, pw = self._basis[seg_sorted[lo]], powers[idx]
            acc = pw[:, :1] * basis[0]
            for i in range(1, basis.shape[0]):
                acc += pw[:, i : i + 1] * basis[i]
            out[idx] = acc
        result = out.reshape(len(t), N_DERIV + 1, self._n_ch).transpose(1, 0, 2)
        outside = (t < self._t[0]) | (t > self._t[-1])
        result[1:, outside] = 0.0  # at rest beyond the boundary knots
        return result


# --- jets: truncated Taylor series (value, d/dt, d²/dt²) of vectors stored (3, N) -----
# Component-first storage keeps every arithmetic operation on contiguous rows.

Jet = tuple[FloatArray, FloatArray, FloatArray]


def _dot(a: FloatArray, b: FloatArray) -> FloatArray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]  # type: ignore[no-any-return]


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    return np.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _jdot(a: Jet, b: Jet) -> Jet:
    d = _dot
    return (
        d(a[0], b[0]),
        d(a[1], b[0]) + d(a[0], b[1]),
        d(a[2], b[0]) + 2 * d(a[1], b[1]) + d(a[0], b[2]),
    )


def _jcross(a: Jet, b: Jet) -> Jet:
    c = _cross
    return (
        c(a[0], b[0]),
        c(a[1], b[0]) + c(a[0], b[1]),
        c(a[2], b[0]) + 2 * c(a[1], b[1]) + c(a[0], b[2]),
    )


def _jnormalize(a: Jet) -> Jet:
    """a / |a| with its first two derivatives."""
    s0, s1, s2 = _jdot(a, a)
    n0 = np.sqrt(s0)
    n1 = s1 / (2 * n0)  # s = n² → s' = 2 n n', s'' = 2 n'² + 2 n n''
    n2 = (s2 - 2 * n1**2) / (2 * n0)
    r0 = 1 / n0  # r = 1/n → r n = 1 differentiated twice
    r1 = -n1 * r0**2
    r2 = -(2 * r1 * n1 + r0 * n2) * r0
    return (a[0] * r0, a[1] * r0 + a[0] * r1, a[2] * r0 + 2 * a[1] * r1 + a[0] * r2)


def attitude_from_flat_outputs(
    velocity: FloatArray,
    accel: FloatArray,
    jerk: FloatArray,
    snap: FloatArray,
    *,
    yaw: FloatArray,
    yaw_rate: FloatArray,
    yaw_accel: FloatArray,
    drag_per_s: float = DEFAULT_DRAG_PER_S,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Attitude, body rate and its derivative of a helicopter following the flat outputs.

    Vectors (N, 3) in NED, SI; yaw terms (N,). Returns the body→NED quaternion
    (N, 4, scalar first), ω (N, 3) rad/s and ω̇ (N, 3) rad/s², body FRD.
    The thrust specific force ``a - g + k·v`` must not vanish (no free fall).
    """
    k = drag_per_s
    v, a, j, s = (
        np.ascontiguousarray(np.asarray(x, dtype=np.float64).T)
        for x in (velocity, accel, jerk, snap)
    )
    thrust: Jet = (a - np.array([[0.0], [0.0], [GRAVITY_MPS2]]) + k * v, j + k * a, s + k * j)
    z = _jnormalize(thrust)
    z = (-z[0], -z[1], -z[2])  # thrust is along body −z
    cy, sy = np.cos(yaw), np.sin(yaw)
    zero = np.zeros_like(yaw)
    r2 = yaw_rate**2
    y_c: Jet = (  # horizontal unit vector across the heading: (−sin ψ, cos ψ, 0)
        np.stack([-sy, cy, zero]),
        np.stack([-cy * yaw_rate, -sy * yaw_rate, zero]),
        np.stack([sy * r2 - cy * yaw_accel, -cy * r2 - sy * yaw_accel, zero]),
    )
    x = _jnormalize(_jcross(y_c, z))
    y = _jcross(z, x)
    # [ω]× = RᵀṘ and [ω̇]× = skew(RᵀR̈) for R = [x y z]: entries are dot products of axes.
    omega = np.stack([_dot(z[0], y[1]), _dot(x[0], z[1]), _dot(y[0], x[1])], axis=1)
    omega_dot = 0.5 * np.stack(
        [
            _dot(z[0], y[2]) - _dot(y[0], z[2]),
            _dot(x[0], z[2]) - _dot(z[0], x[2]),
            _dot(y[0], x[2]) - _dot(x[0], y[2]),
        ],
        axis=1,
    )
    # ZYX Euler angles of R: R[2,0] = −sin θ, R[2,1] = cos θ sin φ, R[2,2] = cos θ cos φ.
    pitch = np.arctan2(-x[0][2], np.hypot(y[0][2], z[0][2]))
    roll = np.arctan2(y[0][2], z[0][2])
    return quat_from_euler_zyx(roll, pitch, yaw), omega, omega_dot


def quat_from_euler_zyx(roll: FloatArray, pitch: FloatArray, yaw: FloatArray) -> FloatArray:
    """Body→NED quaternion (N, 4, scalar first) of ZYX Euler angles (rad)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack(
        [
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ],
        axis=1,
    )


class KnotTrajectory:
    """A :class:`~nav_tune.sim.truth.Trajectory` through :class:`Knot` states.

    ``duration_s`` defaults to the last knot's time; a shorter duration
    truncates the flight (the curve beyond it is still defined, so latency-
    delayed samples past the end stay smooth), a longer one holds the final
    rest state. The first and last knots must be rest states, the first at
    t = 0. ``drag_per_s`` is the linear drag / mass (1/s) the thrust balances.
    """

    def __init__(
        self,
        knots: Sequence[Knot],
        duration_s: float | None = None,
        drag_per_s: float = DEFAULT_DRAG_PER_S,
    ) -> None:
        if len(knots) < 2:
            raise ValueError("a trajectory needs at least two knots")
        if knots[0].t_s != 0.0 or not knots[0].at_rest or not knots[-1].at_rest:
            raise ValueError("the first knot must be at t = 0 and the first and last at rest")
        values = np.zeros((len(knots), 4, N_DERIV + 1))
        for i, kn in enumerate(knots):
            values[i, :3, 0] = kn.position_ned_m
            values[i, :3, 1] = kn.velocity_ned_mps
            values[i, :3, 2] = kn.accel_ned_mps2
            values[i, 3, 0] = kn.yaw_rad
            values[i, 3, 1] = kn.yaw_rate_radps
        self._poly = PiecewiseHermite(np.array([kn.t_s for kn in knots]), values)
        duration = knots[-1].t_s if duration_s is None else float(duration_s)
        if not (math.isfinite(duration) and duration > 0):
            raise ValueError(f"duration must be positive and finite, got {duration}")
        self._knots = tuple(knots)
        self._duration_s = duration
        self._drag = float(drag_per_s)

    @property
    def duration_s(self) -> float:
        """Length of the trajectory, s."""
        return self._duration_s

    @property
    def knots(self) -> tuple[Knot, ...]:
        """The knots the trajectory passes through (some may lie past ``duration_s``)."""
        return self._knots

    @property
    def drag_per_s(self) -> float:
        """Linear drag / mass, 1/s, used for the attitude."""
        return self._drag

    def flat_outputs(self, t_s: FloatArray) -> FloatArray:
        """(5, N, 4): derivatives 0…4 of (north, east, down, yaw) at ``t_s`` (SI units)."""
        return self._poly.evaluate(np.asarray(t_s, dtype=np.float64).ravel())

    def sample(self, t_s: FloatArray) -> TruthSamples:
        """The true state at each time of ``t_s`` (s, any order, vectorised)."""
        t = np.asarray(t_s, dtype=np.float64).ravel()
        if not np.all(np.isfinite(t)):
            raise ValueError("sample times must be finite")
        d = self.flat_outputs(t)
        quat, omega, omega_dot = attitude_from_flat_outputs(
            d[1, :, :3],
            d[2, :, :3],
            d[3, :, :3],
            d[4, :, :3],
            yaw=d[0, :, 3],
            yaw_rate=d[1, :, 3],
            yaw_accel=d[2, :, 3],
            drag_per_s=self._drag,
        )
        return TruthSamples(
            t_s=t,
            position_ned_m=d[0, :, :3],
            velocity_ned_mps=d[1, :, :3],
            accel_ned_mps2=d[2, :, :3],
            quat_body_to_ned=quat,
            omega_body_radps=omega,
            omega_dot_body_radps2=omega_dot,
        )


class FlightPlan:
    """Builds a knot list step by step from a rest state on the ground.

    Heights are above the flat terrain at 0 (``pd = -height``). Each method
    appends knots ``dt_s`` seconds after the last one and returns ``self``.
    """

    def __init__(self, position_ned_m: Vec3, yaw_rad: float = 0.0) -> None:
        self._knots = [Knot(0.0, _vec(position_ned_m), yaw_rad=float(yaw_rad))]

    @property
    def last(self) -> Knot:
        """The latest knot."""
        return self._knots[-1]

    @property
    def t_s(self) -> float:
        """Time of the latest knot, s."""
        return self.last.t_s

    @property
    def knots(self) -> tuple[Knot, ...]:
        """All knots so far."""
        return tuple(self._knots)

    def through(
        self,
        dt_s: float,
        position_ned_m: Vec3,
        velocity_ned_mps: Vec3 = _ZERO3,
        *,
        yaw_rad: float | None = None,
        yaw_rate_radps: float = 0.0,
        accel_ned_mps2: Vec3 = _ZERO3,
    ) -> FlightPlan:
        """Pass through a general state ``dt_s`` after the last knot (yaw: keep if None)."""
        if not dt_s > 0:
            raise ValueError(f"knot spacing must be positive, got {dt_s}")
        yaw = self.last.yaw_rad if yaw_rad is None else yaw_rad
        self._knots.append(
            Knot(
                self.t_s + dt_s,
                _vec(position_ned_m),
                _vec(velocity_ned_mps),
                _vec(accel_ned_mps2),
                float(yaw),
                float(yaw_rate_radps),
            )
        )
        return self

    def hold(self, dt_s: float) -> FlightPlan:
        """Stay at rest where the last knot is (it must be a rest state); dt_s ≤ 0: nothing."""
        if dt_s <= 0:
            return self
        if not self.last.at_rest:
            raise ValueError("hold() needs the last knot at rest")
        return self.through(dt_s, self.last.position_ned_m)

    def move_by(
        self,
        dt_s: float,
        north_m: float = 0.0,
        east_m: float = 0.0,
        up_m: float = 0.0,
        yaw_by_rad: float = 0.0,
    ) -> FlightPlan:
        """Rest-to-rest move by the given offsets (up = −down) and yaw change."""
        n, e, d = self.last.position_ned_m
        return self.through(
            dt_s, (n + north_m, e + east_m, d - up_m), yaw_rad=self.last.yaw_rad + yaw_by_rad
        )

    def move_to_height(self, dt_s: float, height_m: float) -> FlightPlan:
        """Rest-to-rest vertical move to ``height_m`` above the terrain."""
        n, e, _ = self.last.position_ned_m
        return self.through(dt_s, (n, e, -height_m))

    def pirouette(self, spin_s: float, rate_radps: float, ramp_s: float = 1.5) -> FlightPlan:
        """Spin up to a constant yaw rate over ``ramp_s``, hold it ``spin_s``, spin down.

        The vehicle must be hovering (at rest); the yaw turns by
        ``rate·(spin_s + ramp_s)`` in total.
        """
        if not self.last.at_rest:
            raise ValueError("pirouette() needs the last knot at rest")
        pos, yaw0 = self.last.position_ned_m, self.last.yaw_rad
        half = rate_radps * ramp_s / 2  # yaw swept by a symmetric spin-up
        self.through(ramp_s, pos, yaw_rad=yaw0 + half, yaw_rate_radps=rate_radps)
        self.through(
            spin_s, pos, yaw_rad=yaw0 + half + rate_radps * spin_s, yaw_rate_radps=rate_radps
        )
        return self.through(ramp_s, pos, yaw_rad=yaw0 + 2 * half + rate_radps * spin_s)

    def build(
        self, duration_s: float | None = None, drag_per_s: float = DEFAULT_DRAG_PER_S
    ) -> KnotTrajectory:
        """The trajectory (``duration_s``: see :class:`KnotTrajectory`)."""
        return KnotTrajectory(self._knots, duration_s, drag_per_s)


def _vec(v: Sequence[float]) -> Vec3:
    if len(v) != 3:
        raise ValueError(f"expected a 3-vector, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))
