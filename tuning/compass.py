"""Compass calibration against a reference attitude: hard iron, soft iron, the declination
the flight code should use, and the field's inclination, each with a 95 % interval and an
excitation flag.

Model (sensor axes, T): a reading taken at validity time t is

    m(t) = S · Mᵀ · R(t)ᵀ · B(D, I) + h + k · p(t) + noise,

with R the reference attitude (body → NED) at t, M the configured mount (``mag.rotation``,
sensor → body), B = F·(cos I cos D, cos I sin D, sin I) the earth field in NED (F the
World Magnetic Model's intensity, held: only the product S·F is observable, and the
heading does not depend on the scale; :func:`_site_intensity` says what the field
magnitude implies of the site's F),
h the hard-iron offset and S the soft-iron
matrix, symmetric (its antisymmetric part is a rotation about an axis, which is a mount
or heading error, not iron), and k · p(t) the motors' field: p the battery current (A)
where the log's power stream has one, else the throttle (0…1), at the reading's arrival;
k per sensor axis (T/A: ``mag.motor_t_per_a``; T at full throttle:
``mag.motor_full_throttle_t``). D absorbs every constant heading error of the compass — a
wrong declination or a mount turned about its axis — so it is fitted against a reference
whose heading does not come from the compass (the GPS/IMU smoother run without the
magnetometer, or truth): its value is the ``mag.declination_rad`` that makes the compass
agree with that heading.

Why not MAVProxy's magfit, which users have: it fits offsets and scale against the WMM
field magnitude with the log's own attitude, so it cannot see a heading bias, and it
gives no interval. Here the fit is least squares on the vector residual (a robust first
pass drops readings beyond 5σ: motor spikes, a nearby car), and the intervals come from
the sandwich covariance of 5 s blocks of scores (never narrower than the Gauss–Newton,
white-noise, interval) plus what the reference's own attitude error moves the fit by.
Against the truth the fit is unbiased; against the smoother the whole of its error is the
reference's (the fit's linear response to the smoother's attitude error against the truth
reproduces the difference of the two fits to 2 %, on bench/bench_compass.py's seeds): its
heading error, correlated over the whole flight, goes into the declination and, where it
varies, the horizontal iron; its tilt error, in part constant in the body (an
accelerometer bias against the gravity it levels to), into the hard iron. So the
reference's marginal attitude σ is propagated through the fit's sensitivity to it, with a
correlation over time measured on simulated flights (:func:`_with_reference_attitude`).

Excitation: a parameter is excited when the flight's information shrinks its standard
error below a third of its prior's and, for the horizontal hard and soft iron, when the
heading covered at least :data:`MIN_YAW_COVERAGE_DEG` of the circle (a hard-iron offset
is the centre of the circle the field draws as the vehicle turns: an arc of it does not
place the centre). A level flight leaves the vertical terms unexcited (with no tilt the
vertical offset, the vertical scale and the inclination are one constant). The motor
coefficient needs the power to vary (a 5–95 % spread of at least
:data:`MIN_CURRENT_SPREAD_A` or :data:`MIN_THROTTLE_SPREAD`): on a steady hover k·p is one
more constant offset, the hard iron's, which then holds it (the offset as flown).
Unexcited parameters keep the configuration's value and the rest are fitted again with them held.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation, Slerp

from nav_tune.errors import NavTuneError
from nav_tune.estimation import F64
from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.config import EarthField, FilterConfig, ResolvedConfig, decimal_year, wmm_field
from nav_tune.replay.run import log_date
from nav_tune.series import strided_index
from nav_tune.smoother.config import ResolvedSmootherConfig, resolve_smoother_config
from nav_tune.smoother.run import run_smoother
from nav_tune.smoother.solve import Progress
from nav_tune.tuning.parameter import Parameter

MIN_YAW_COVERAGE_DEG: Final = 270.0
_YAW_BIN_DEG: Final = 10.0
_BLOCK_S: Final = 5.0  # the sandwich covariance's blocks of scores
_OUTLIER_SIGMAS: Final = 5.0
_MAD_TO_SIGMA: Final = 1.4826
MIN_READINGS: Final = 50
_EXCITED_SHRINK: Final = 1.0 / 3.0  # posterior sd below this fraction of the prior's
_Z95: Final = 1.959963984540054
_UT: Final = 1e-6  # the fit works in µT so that every unknown is of order 1
# The reference's own attitude error, which the intervals hold (_with_reference_attitude):
# per axis (roll, pitch about the body, heading about NED down) σ_k(t) = the reference's
# marginal σ_k(t), of correlation ρ_k(Δt) = w_k + (1 − w_k)·exp(−|Δt|/τ_k): a part constant
# over the flight (the declination takes a constant heading error whole; a constant tilt,
# an accelerometer bias against the gravity it levels to, shifts the hard iron) plus a
# slowly varying one. The correlation was measured on the smoother's error against the
# truth at the readings the fit kept, on ten simulated aggressive flights
# (bench/bench_compass.py's injection, seeds 300–309, apart from the 200–219 it validates
# on): its autocorrelation was over 0.6 of its lag-0 value at 2 s and ~0.5 from 5 to 60 s
# for the tilt, and 0.84, 0.66, 0.46, 0.35, 0.21 at 2, 5, 10, 20, 30 s for the heading
# (e^(−Δt/9 s) over a floor of 0.23). The σ is the marginal's as the smoother states it:
# at the tuned configuration (nav-tune demo, seed 1) the error over the marginal had an
# RMS of 0.60, 0.89 and 0.96 (roll, pitch, heading); at Table 2's GPS noise (5 cm against
# the simulated 1 cm) the tilt's was 0.2 — pessimistic, and so are the intervals then.
# At the tuned noise (bench_compass's reference since 12ee703; seeds 300–305) the RMS was
# 0.68, 0.65 and 1.22 and the correlation shorter (heading 0.77, 0.48, 0.18 at 2, 5, 10 s
# over a floor of ~0.1–0.2; tilt ~0.5 at 2–5 s, 0.34 at 20 s, 0.2 at 40 s): these
# constants over-count it, and the intervals came out wider than the errors (README).
_REF_CONSTANT_SHARE: Final = np.array([0.5, 0.5, 0.23])
_REF_CORRELATION_S: Final = np.array([1.0, 1.0, 9.0])
_REF_BIN_S: Final = 1.0

# The unknowns, in order: hard iron (µT, sensor x, y, z), soft iron (xx, yy, zz, xy, xz, yz),
# declination and inclination (rad), latency (s), motor interference (µT per A or µT at full
# throttle, sensor x, y, z).
NAMES: Final = (
    "hx", "hy", "hz", "sxx", "syy", "szz", "sxy", "sxz", "syz", "declination", "inclination",
    "latency", "kx", "ky", "kz",
)  # fmt: skip
_MOTOR: Final = slice(12, 15)
# The prior's 1σ of each unknown, in the fit's units: what "the flight informed it" is
# measured against (a hard iron of tens of µT is common on a small airframe; motor wiring
# near the compass gives of the order of 1 µT/A, tens of µT at full throttle). The motor
# terms' σ is per basis (:data:`MOTOR_PRIOR_SD`).
PRIOR_SD: Final = np.array(
    [20.0, 20.0, 20.0, 0.1, 0.1, 0.1, 0.05, 0.05, 0.05, 0.2, 0.1, 0.05, 2.0, 2.0, 2.0]
)
# The prior's 1σ of the site's field intensity against the model's, as a ratio: the
# World Magnetic Model's own error in F is ~0.3 % (145 nT), but crustal anomalies of a few
# hundred nT and a sensor's gain error (which the ratio takes too) make a few % common.
INTENSITY_PRIOR_SD: Final = 0.05
# What the motor coefficient is fitted against: the power stream's column, its key, the
# unit of the key, the prior σ (µT per unit) and the spread (5–95 %) that excites it.
MIN_CURRENT_SPREAD_A: Final = 2.0
MIN_THROTTLE_SPREAD: Final = 0.1


@dataclass(frozen=True)
class MotorBasis:
    """One basis of the motor interference: the ``power`` stream's ``column``, the
    configuration ``key`` and its ``unit``, the prior σ in µT per unit, the spread (5–95 %
    of the readings' power) from which the coefficient is placed."""

    column: str
    key: str
    unit: str
    prior_sd: float
    min_spread: float
    spread_unit: str


MOTOR_BASES: Final = {
    "current_a": MotorBasis("current_a", "mag.motor_t_per_a", "T/A", 2.0, MIN_CURRENT_SPREAD_A, "A"),
    "throttle": MotorBasis("throttle", "mag.motor_full_throttle_t", "T", 20.0, MIN_THROTTLE_SPREAD, ""),
}  # fmt: skip
_HORIZONTAL: Final = frozenset({"hx", "hy", "sxx", "syy", "sxy"})
_TURNS: Final = f"turns through at least {MIN_YAW_COVERAGE_DEG:.0f}° place the horizontal iron"
_TILTS: Final = "roll and pitch through ±30° separate the vertical terms"
# What would excite each unknown, for the note of one that was not.
_EXCITE_NOTES: Final = {
    **dict.fromkeys(("hx", "hy", "sxx", "syy", "sxy"), _TURNS),
    **dict.fromkeys(("hz", "szz", "sxz", "syz", "inclination"), _TILTS),
    "declination": "turns that place the hard iron, under a reference heading from GPS "
    "(horizontal acceleration), fix the compass's heading bias",
    "latency": "fast turns (yaw rates above 1 rad/s) time the compass",
    **dict.fromkeys(
        ("kx", "ky", "kz"),
        "climbs and descents with throttle changes (the power varying well beyond its noise) "
        "place the motor interference",
    ),
}
_SOFT_INDEX: Final = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


@dataclass(frozen=True)
class CompassFit:
    """The calibration and what it changed.

    ``parameters``: ``mag.hard_iron_t`` (T, sensor axes), ``mag.soft_iron`` (the 6 distinct
    elements of the symmetric S: xx, yy, zz, xy, xz, yz), ``mag.declination_rad`` and the
    field's inclination (rad, no configuration key: the flight code's heading update does
    not use it), ``mag.latency_s`` (s, arrival − validity), ``intensity_t`` (the site's
    field intensity F if the configured soft iron's scale is right, T:
    :func:`_site_intensity`; no configuration key) and ``motor`` (the motor
    interference per sensor axis under the key of its basis, ``mag.motor_t_per_a`` (T/A) or
    ``mag.motor_full_throttle_t`` (T); its note says which), each method ``compass``.
    ``heading_rms_deg``: RMS of the tilt-compensated compass heading minus the reference's,
    ``{"before", "after"}`` (the configuration's calibration, the fitted one);
    ``field_rms_ut``: RMS of |calibrated field| − F (µT), before and after.
    ``yaw_coverage_deg``: the circle the reference heading covered in 10° bins;
    ``readings`` used and ``outliers`` dropped; ``intensity_t`` (the attribute): the
    model's F, which the fit holds (T).
    """

    parameters: dict[str, Parameter]
    heading_rms_deg: dict[str, float]
    field_rms_ut: dict[str, float]
    yaw_coverage_deg: float
    readings: int
    outliers: int
    intensity_t: float
    reference: str = ""  # what the attitude came from (:data:`REFERENCES`)
    motor_basis: str = ""  # the power column the motor term is fitted against ("": none)
    power_spread: float = 0.0  # its 5–95 % spread over the readings (A or throttle)
    # What :func:`compass_curves` draws from: the fit's readings (outliers dropped), the
    # configuration's unknowns and the fitted ones (not part of the JSON).
    fitted: tuple[_Problem, F64, F64] | None = dataclasses.field(
        default=None, repr=False, compare=False
    )

    def to_json(self) -> dict[str, Any]:
        """``nav-tune tune --json``'s ``compass``: each parameter by name, ``heading_rms_deg``
        and ``field_rms_ut`` ``{before, after}``, ``yaw_coverage_deg``, ``readings``,
        ``outliers`` and ``reference``."""
        return {
            **{name: p.to_json() for name, p in self.parameters.items()},
            "heading_rms_deg": self.heading_rms_deg,
            "field_rms_ut": self.field_rms_ut,
            "yaw_coverage_deg": self.yaw_coverage_deg,
            "readings": self.readings,
            "outliers": self.outliers,
            "reference": self.reference,
            "motor_basis": self.motor_basis,
            "power_spread": self.power_spread,
        }

    def config_values(self) -> dict[str, object]:
        """The configuration keys the calibration sets (excited elements fitted, the rest the
        configuration's)."""
        p = self.parameters
        s = p["soft_iron"].value
        matrix = [[s[0], s[3], s[4]], [s[3], s[1], s[5]], [s[4], s[5], s[2]]]
        values: dict[str, object] = {
            "mag.hard_iron_t": list(p["hard_iron_t"].value),
            "mag.soft_iron": matrix,
            "mag.declination_rad": p["declination_rad"].value[0],
            "mag.latency_s": max(p["latency_s"].value[0], 0.0),
        }
        if p["motor"].key:
            values[p["motor"].key] = list(p["motor"].value)
        return values


def yaw_coverage_deg(yaw_rad: F64) -> float:
    """How much of the circle (deg) the headings ``yaw_rad`` visit, in 10° bins."""
    if len(yaw_rad) == 0:
        return 0.0
    bins = np.floor(np.degrees(np.mod(yaw_rad, 2 * math.pi)) / _YAW_BIN_DEG).astype(int)
    return float(len(np.unique(bins)) * _YAW_BIN_DEG)


def _earth_field(declination: float, inclination: float, intensity_t: float) -> F64:
    """The earth field NED (µT)."""
    ci = math.cos(inclination)
    b = [ci * math.cos(declination), ci * math.sin(declination), math.sin(inclination)]
    return np.asarray(b, dtype=np.float64) * (intensity_t / _UT)


def _soft_matrix(s: F64) -> F64:
    m = np.zeros((3, 3))
    for value, (i, j) in zip(s, _SOFT_INDEX, strict=True):
        m[i, j] = m[j, i] = value
    return m


def _prior_vector(config: FilterConfig, inclination_rad: float, basis: MotorBasis | None) -> F64:
    s = np.asarray(config.mag.soft_iron, dtype=np.float64)
    soft = [s[i, j] if i == j else 0.5 * (s[i, j] + s[j, i]) for i, j in _SOFT_INDEX]
    h = np.asarray(config.mag.hard_iron_t, dtype=np.float64) / _UT
    k = np.zeros(3) if basis is None else np.asarray(config.get(basis.key), dtype=np.float64) / _UT
    return np.array(
        [*h, *soft, config.mag.declination_rad, inclination_rad, config.mag.latency_s, *k]
    )


@dataclass(frozen=True)
class _Problem:
    """Readings (µT, sensor axes) arriving at ``t_s`` (s) with the motors' power at each
    (A or throttle; 0 without a power stream), the reference attitude (body → NED) as a
    function of time, the mount M (sensor → body) and each unknown's prior σ."""

    t_s: F64
    reading_ut: F64  # n × 3
    power: F64  # n
    reference: Slerp
    span_s: tuple[float, float]
    mount: F64
    intensity_t: float
    prior_sd: F64
    ref_sd: F64  # n × 3: the reference's roll, pitch (body) and heading σ (rad; 0: truth)

    def attitude(self, latency_s: float) -> Rotation:
        """The reference attitude at each reading's validity time, arrival − ``latency_s``."""
        return self.reference(np.clip(self.t_s - latency_s, *self.span_s))

    def predicted(self, x: F64) -> F64:
        """The readings the unknowns ``x`` (all of :data:`NAMES`) predict, n × 3 (µT)."""
        b = _earth_field(x[9], x[10], self.intensity_t)
        sensor_to_ned = self.attitude(x[11]).as_matrix() @ self.mount
        field_sensor = np.einsum("nji,j->ni", sensor_to_ned, b)
        motors = self.power[:, None] * x[_MOTOR]
        return np.asarray(field_sensor @ _soft_matrix(x[3:9]).T + x[:3] + motors, dtype=np.float64)

    def calibrated(self, x: F64) -> F64:
        """The readings calibrated with ``x``: S⁻¹ (m − h − k·p), n × 3 (µT, sensor axes)."""
        bare = self.reading_ut - x[:3] - self.power[:, None] * x[_MOTOR]
        return np.asarray(np.linalg.solve(_soft_matrix(x[3:9]), bare.T).T, dtype=np.float64)

    def residual(self, x: F64) -> F64:
        return np.asarray((self.predicted(x) - self.reading_ut).ravel(), dtype=np.float64)

    def jacobian(self, x: F64, free: npt.NDArray[np.intp], step: float = 1e-6) -> F64:
        """∂residual/∂x[free] by central differences (the model is smooth and cheap)."""
        cols = []
        for i in free:
            hi, lo = x.copy(), x.copy()
            hi[i] += step
            lo[i] -= step
            cols.append((self.residual(hi) - self.residual(lo)) / (2 * step))
        return np.stack(cols, axis=1)

    def subset(self, keep: npt.NDArray[np.bool_]) -> _Problem:
        return dataclasses.replace(
            self, t_s=self.t_s[keep], reading_ut=self.reading_ut[keep], power=self.power[keep],
            ref_sd=self.ref_sd[keep],
        )  # fmt: skip


def _fit(problem: _Problem, x0: F64, free: npt.NDArray[np.intp]) -> F64:
    def fun(u: F64) -> F64:
        x = x0.copy()
        x[free] = u
        return problem.residual(x)

    solution = least_squares(fun, x0[free], method="lm", x_scale="jac")
    x = x0.copy()
    x[free] = solution.x
    return x


def _sandwich(problem: _Problem, x: F64, free: npt.NDArray[np.intp]) -> tuple[F64, F64]:
    """(covariance of x[free] from 5 s blocks of scores, the Gauss–Newton information JᵀJ/σ²)."""
    jac = problem.jacobian(x, free)
    r = problem.residual(x)
    sigma2 = float(np.mean(r**2))
    info = jac.T @ jac / sigma2
    block = np.repeat(np.floor((problem.t_s - problem.t_s[0]) / _BLOCK_S).astype(int), 3)
    scores = np.zeros((block.max() + 1, len(free)))
    np.add.at(scores, block, jac * r[:, None])
    nb = int(np.count_nonzero(np.any(scores != 0, axis=1)))
    meat = scores.T @ scores * (nb / max(nb - 1, 1))
    bread = np.linalg.pinv(jac.T @ jac)
    return bread @ meat @ bread, info


def _no_narrower(cov: F64, info: F64) -> F64:
    """``cov`` with each element's variance at least the Gauss–Newton one (info⁻¹), its
    correlations kept: with few informative blocks (a motor term placed by one climb and a
    few dashes) the sandwich can come out narrower than the white noise alone allows."""
    floor = np.diag(np.linalg.pinv(info))
    var = np.diag(cov)
    scale = np.sqrt(np.maximum(floor / np.where(var > 0, var, np.inf), 1.0))
    widened: F64 = cov * np.outer(scale, scale)
    return widened


def _with_held_priors(problem: _Problem, x: F64, free: npt.NDArray[np.intp], cov: F64) -> F64:
    """``cov`` of x[free] plus what the held unknowns' priors leave open: a fitted term absorbs
    a held one's error (a level flight's vertical offset takes the held vertical scale's), so
    its interval is D Σ_held Dᵀ wider, D = ∂x̂_free/∂x_held = −(J_fᵀJ_f)⁻¹ J_fᵀ J_h."""
    # A held motor term is not counted: the hard iron then is the offset as flown, the
    # interference at the flight's (near constant) power included.
    held = np.setdiff1d(np.arange(_MOTOR.start), free)
    if len(held) == 0:
        return cov
    j_free, j_held = problem.jacobian(x, free), problem.jacobian(x, held)
    d = -np.linalg.pinv(j_free.T @ j_free) @ (j_free.T @ j_held)
    widened: F64 = cov + d @ np.diag(problem.prior_sd[held] ** 2) @ d.T
    return widened


def attitude_sensitivity(problem: _Problem, x: F64, free: npt.NDArray[np.intp]) -> F64:
    """G (n × 3 × len(free)): how x̂[free] moves per radian the reference attitude at reading
    i alone turns about its body x (roll), body y (pitch) and NED down (heading):
    G_i = −(JᵀJ)⁻¹ J_iᵀ ∂r_i/∂φ (the implicit function theorem at the least-squares optimum,
    where Jᵀr = 0). The reference turned by φ (NED) predicts the field Rᵀ(B − φ × B) in the
    body, so ∂r_i/∂φ_k = S Mᵀ (Rᵢᵀ B × e_k) for a body axis e_k and S Mᵀ Rᵢᵀ (B × e_down)
    for the heading: minus the declination's, so a constant heading error moves the
    declination by as much and nothing else."""
    n, p = len(problem.t_s), len(free)
    rot = problem.attitude(x[11]).as_matrix()
    b = _earth_field(x[9], x[10], problem.intensity_t)
    body = np.einsum("nji,j->ni", rot, b)
    turned = np.stack(
        [np.cross(body, np.eye(3)[0]), np.cross(body, np.eye(3)[1]),
         np.einsum("nji,j->ni", rot, np.cross(b, np.eye(3)[2]))], axis=2,
    )  # fmt: skip  # n × 3 (body) × 3 (roll, pitch, heading)
    d_r = np.einsum("ij,kj,nkl->nil", _soft_matrix(x[3:9]), problem.mount, turned)
    jac = problem.jacobian(x, free).reshape(n, 3, p)
    per_reading = np.einsum("nkp,nkl->nlp", jac, d_r)
    bread = np.linalg.pinv(jac.reshape(-1, p).T @ jac.reshape(-1, p))
    return np.asarray(-per_reading @ bread.T, dtype=np.float64)


def _reference_correlation(dt_s: F64) -> F64:
    """The correlation (3 × … : roll, pitch, heading) of the reference's attitude error
    between readings ``dt_s`` apart: :data:`_REF_CONSTANT_SHARE` of its variance constant
    over the flight, the rest decaying over :data:`_REF_CORRELATION_S`."""
    shape = (3,) + (1,) * np.ndim(dt_s)
    w, tau = _REF_CONSTANT_SHARE.reshape(shape), _REF_CORRELATION_S.reshape(shape)
    return np.asarray(w + (1.0 - w) * np.exp(-np.abs(dt_s) / tau))


def _with_reference_attitude(
    problem: _Problem, x: F64, free: npt.NDArray[np.intp], cov: F64
) -> F64:
    """``cov`` plus what the reference's own attitude error moves x̂[free] by: Σ_k G_k C_k
    G_kᵀ over its roll, pitch and heading (:func:`attitude_sensitivity`), each error
    σ_ik z_k(t_i) with σ the reference's marginal (:attr:`_Problem.ref_sd`) and z_k
    independent, of correlation ρ_k (:func:`_reference_correlation`). Summed over 1 s bins
    of readings: n² terms would not fit a long flight, and the errors vary over longer than
    a bin but for the tilt's fast part, which a bin counts as constant (wider, not
    narrower)."""
    if not np.any(problem.ref_sd > 0):
        return cov
    g = attitude_sensitivity(problem, x, free) * problem.ref_sd[:, :, None]
    bins = np.floor((problem.t_s - problem.t_s[0]) / _REF_BIN_S).astype(int)
    summed = np.zeros((bins.max() + 1, 3, len(free)))
    np.add.at(summed, bins, g)
    centre = (np.arange(len(summed)) + 0.5) * _REF_BIN_S
    rho = _reference_correlation(centre[:, None] - centre[None, :])
    widened: F64 = cov + sum(summed[:, k].T @ rho[k] @ summed[:, k] for k in range(3))
    return widened


_SOFT: Final = slice(3, 9)


def _uniform_scale(soft: F64, prior_soft: F64) -> float:
    """The uniform scale c of the soft iron ``soft`` over ``prior_soft`` (6 elements each):
    (det S / det S_prior)^⅓."""
    return float(
        np.cbrt(np.linalg.det(_soft_matrix(soft)) / np.linalg.det(_soft_matrix(prior_soft)))
    )


def _site_intensity(
    x: F64, prior: F64, cov: F64, free: npt.NDArray[np.intp], model_t: float
) -> tuple[float, float]:
    """The site's field intensity, (F in T, its σ), if the configuration's soft iron has the
    right uniform scale: F = c·F_model (``model_t``) with c = (det S / det S_prior)^⅓.
    The readings fix S·F only: the fit holds F at the model's and S takes the rest (as
    an autopilot's calibration scales its field to the model's), which the exported soft
    iron keeps; F here is what the field magnitude says of the site against a compass whose
    gain the configuration already knew (a simulated compass under a 47.5 µT field, its S
    configured, gave 47.49 µT against the model's 48.49). Only when the whole of S is
    free (σ NaN otherwise). σ through the map's Jacobian, by central differences."""
    if not np.isin(np.arange(_SOFT.start, _SOFT.stop), free).all():
        return model_t, math.nan
    grad = np.zeros(len(free))
    for j, i in enumerate(free):
        step = 1e-7 * max(1.0, abs(float(x[i])))
        hi, lo = x.copy(), x.copy()
        hi[i] += step
        lo[i] -= step
        grad[j] = _uniform_scale(hi[_SOFT], prior[_SOFT]) - _uniform_scale(lo[_SOFT], prior[_SOFT])
        grad[j] /= 2 * step
    c = _uniform_scale(x[_SOFT], prior[_SOFT])
    return c * model_t, math.sqrt(max(float(grad @ cov @ grad), 0.0)) * model_t


def _intensity_parameter(site: tuple[float, float], model_t: float) -> Parameter:
    """The site's field intensity (T; no configuration key: the filter uses the field's
    direction only), excited when the fit placed it well inside its prior."""
    value, sd = site
    excited = bool(math.isfinite(sd) and sd < _EXCITED_SHRINK * INTENSITY_PRIOR_SD * model_t)
    ci = (value - _Z95 * sd, value + _Z95 * sd) if excited else (math.nan, math.nan)
    note = (
        "against the World Magnetic Model's, with the configuration's soft-iron scale: the "
        "readings fix soft iron × intensity only, so a gain error of the compass the "
        "configuration does not know shows here as the site's"
    )
    return Parameter(
        "intensity_t", "", "T", (value if excited else model_t,), (ci,), (excited,),
        "compass", (model_t,), note if excited else f"kept at the World Magnetic Model's: "
        f"it needs the whole soft iron placed ({_TURNS}; {_TILTS})",
    )  # fmt: skip


def _fit_held(
    problem: _Problem, x: F64, prior: F64, free: npt.NDArray[np.intp]
) -> tuple[F64, F64, npt.NDArray[np.intp]]:
    """Fit ``free`` with the rest held at ``prior``; hold also any term whose interval, with
    the held terms' priors in it, stays above a third of its prior's.
    Returns the unknowns, the covariance of the free ones and the free ones."""
    while True:  # ends: every round that does not return frees fewer unknowns
        start = prior.copy()
        start[free] = x[free]
        x = _fit(problem, start, free) if len(free) else start
        if not len(free):
            return x, np.zeros((0, 0)), free
        cov = _no_narrower(*_sandwich(problem, x, free))
        cov = _with_reference_attitude(problem, x, free, _with_held_priors(problem, x, free, cov))
        informed = np.sqrt(np.diag(cov)) < _EXCITED_SHRINK * problem.prior_sd[free]
        if informed.all():
            return x, cov, free
        free = free[informed]


def _excited(
    info: F64, free: npt.NDArray[np.intp], yaw_coverage: float, prior_sd: F64
) -> npt.NDArray[np.bool_]:
    """Per free unknown: the information with the prior shrinks its sd below a third, and a
    horizontal iron term had the turns to place it."""
    prior_info = np.diag(1.0 / prior_sd[free] ** 2)
    posterior_sd = np.sqrt(np.diag(np.linalg.inv(info + prior_info)))
    ok = posterior_sd < _EXCITED_SHRINK * prior_sd[free]
    turns = yaw_coverage >= MIN_YAW_COVERAGE_DEG
    return np.array(
        [o and (turns or NAMES[i] not in _HORIZONTAL) for o, i in zip(ok, free, strict=True)]
    )


def _robust_keep(problem: _Problem, x: F64) -> npt.NDArray[np.bool_]:
    r = np.abs(problem.residual(x).reshape(-1, 3))
    scale = _MAD_TO_SIGMA * np.median(np.abs(r - np.median(r, axis=0)), axis=0)
    return np.asarray(np.all(r <= _OUTLIER_SIGMAS * np.maximum(scale, 1e-3), axis=1))


def _levelled(problem: _Problem, field_ut: F64, latency_s: float) -> tuple[F64, F64]:
    """(``field_ut`` (n × 3, sensor axes) in the body frame turned by the reference's roll
    and pitch only — x forward, y right, z down, levelled —, the reference heading (rad))."""
    reference = problem.attitude(latency_s)
    yaw = reference.as_euler("ZYX")[:, 0]
    level = Rotation.from_euler("Z", yaw[:, None]).inv() * reference
    return np.asarray(level.apply(field_ut @ problem.mount.T), dtype=np.float64), yaw


def _tilt_heading(problem: _Problem, x: F64) -> F64:
    """Compass heading (rad) from readings calibrated with ``x``, levelled by the reference's
    roll and pitch, minus the reference heading (wrapped to ±π)."""
    levelled, yaw = _levelled(problem, problem.calibrated(x), x[11])
    heading = np.arctan2(-levelled[:, 1], levelled[:, 0]) + x[9]
    return np.asarray(np.angle(np.exp(1j * (heading - yaw))), dtype=np.float64)


def _field_residual(problem: _Problem, x: F64) -> F64:
    """|field calibrated with ``x``| − F per reading (µT)."""
    magnitude = np.linalg.norm(problem.calibrated(x), axis=1)
    return np.asarray(magnitude - problem.intensity_t / _UT, dtype=np.float64)


def _field_rms(problem: _Problem, x: F64) -> float:
    return float(np.sqrt(np.mean(_field_residual(problem, x) ** 2)))


def _reference(ref_t_s: F64, ref_q_wxyz: F64) -> tuple[Slerp, tuple[float, float]]:
    """The reference attitude (body → NED) as a slerp over its finite rows, and its span (s)."""
    order = np.argsort(ref_t_s, kind="stable")
    t_ref, first = np.unique(ref_t_s[order], return_index=True)
    q = ref_q_wxyz[order][first]
    finite = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0)
    t_ref, q = t_ref[finite], q[finite]
    if len(t_ref) < 2:
        raise NavTuneError("compass calibration: the reference attitude has fewer than 2 samples")
    return Slerp(t_ref, Rotation.from_quat(q[:, [1, 2, 3, 0]])), (float(t_ref[0]), float(t_ref[-1]))


def _reference_sd(ref_t_s: F64, var_rad2: F64, at_s: F64, attitude: Rotation) -> F64:
    """The reference's σ (rad) at ``at_s`` about the body x and y of ``attitude`` there and
    about NED down (n × 3), from its NED variances (N, E, D) at ``ref_t_s`` (its finite
    rows; none: 0). Its tilt is taken in the body because what a reference's tilt error
    comes from (an accelerometer bias against the gravity it levels to) is fixed there."""
    t_ref = np.asarray(ref_t_s, dtype=np.float64)
    var = np.asarray(var_rad2, dtype=np.float64)
    finite = np.isfinite(var).all(axis=1) & np.isfinite(t_ref)
    if not finite.any():
        return np.zeros((len(at_s), 3))
    order = np.argsort(t_ref[finite], kind="stable")
    ned = np.stack([np.interp(at_s, t_ref[finite][order], v[order]) for v in var[finite].T], 1)
    rot = attitude.as_matrix()
    body = np.einsum("nki,nk,nki->ni", rot, np.maximum(ned, 0.0), rot)  # diag of Rᵀ P R
    sd = np.sqrt(np.stack([body[:, 0], body[:, 1], np.maximum(ned[:, 2], 0.0)], axis=1))
    return np.asarray(sd, dtype=np.float64)


def _motor_context(basis: MotorBasis | None, spread: float) -> str:
    """Why the motor terms were held, for their note."""
    if basis is None:
        return "the log has no power stream: no battery current, no throttle"
    what = "battery current" if basis.column == "current_a" else "throttle"
    unit = f" {basis.spread_unit}" if basis.spread_unit else ""
    return (
        f"against the {what}, which spread over {spread:.2f}{unit} (5–95 %; a spread of at "
        f"least {basis.min_spread:g}{unit} places it)"
    )


def _parameters(
    x: F64, prior: F64, cov: F64, free: npt.NDArray[np.intp], *, coverage: float,
    motor: tuple[MotorBasis | None, float],
) -> dict[str, Parameter]:  # fmt: skip
    sd = np.full(len(NAMES), math.nan)
    sd[free] = np.sqrt(np.maximum(np.diag(cov), 0.0))
    is_excited = np.zeros(len(NAMES), dtype=bool)
    is_excited[free] = True  # the free unknowns are the excited ones
    basis, spread = motor
    turned = f"the heading covered {coverage:.0f}° of the circle"

    def group(
        name: str, key: str, unit: str, idx: range, scale: float, *, context: str = turned
    ) -> Parameter:
        ci = tuple(
            (float((x[i] - _Z95 * sd[i]) * scale), float((x[i] + _Z95 * sd[i]) * scale))
            if is_excited[i] else (math.nan, math.nan)
            for i in idx
        )  # fmt: skip
        held = [NAMES[i] for i in idx if not is_excited[i]]
        advice = dict.fromkeys(_EXCITE_NOTES[h] for h in held)
        note = (
            f"{', '.join(held)} kept at the configuration's value ({context}): {'; '.join(advice)}"
            if held
            else ""
        )
        if not held and idx == range(12, 15):
            note = _motor_context(basis, spread)
        return Parameter(
            name, key, unit, tuple(float(x[i] * scale) for i in idx), ci,
            tuple(bool(is_excited[i]) for i in idx), "compass",
            tuple(float(prior[i] * scale) for i in idx), note,
        )  # fmt: skip

    return {
        "hard_iron_t": group("hard_iron_t", "mag.hard_iron_t", "T", range(3), _UT),
        "soft_iron": group("soft_iron", "mag.soft_iron", "1", range(3, 9), 1.0),
        "declination_rad": group(
            "declination_rad", "mag.declination_rad", "rad", range(9, 10), 1.0
        ),
        "inclination_rad": group("inclination_rad", "", "rad", range(10, 11), 1.0),
        "latency_s": group("latency_s", "mag.latency_s", "s", range(11, 12), 1.0),
        "motor": group(
            "motor", basis.key if basis else "", basis.unit if basis else "T",
            range(12, 15), _UT, context=_motor_context(basis, spread),
        ),
    }  # fmt: skip


def calibrate_compass(
    t_s: F64,
    reading_t: F64,
    ref_t_s: F64,
    ref_q_wxyz: F64,
    config: FilterConfig,
    *,
    intensity_t: float,
    inclination_rad: float,
    power: F64 | None = None,
    basis: str = "",
    ref_var_rad2: F64 | None = None,
) -> CompassFit:
    """Fit the compass (module docstring) from raw readings ``reading_t`` (n × 3, T, sensor
    axes, before any calibration) arriving at ``t_s`` (s, replay clock; their validity is
    ``t_s − mag.latency_s``), against the reference attitude ``ref_q_wxyz`` (body → NED,
    scalar first) at ``ref_t_s``. ``config``: the mount, latency and the calibration the fit
    starts from and keeps where the flight does not inform it. ``intensity_t`` (T) and
    ``inclination_rad`` (down positive): the World Magnetic Model's at the site; the
    inclination is fitted where excited. ``power``: the motors' power at each reading
    (``basis`` the power column it is, a key of :data:`MOTOR_BASES`: battery current in A
    or throttle 0…1); without it the motor terms keep the configuration's (zero).
    ``ref_var_rad2``: the reference attitude's marginal variances about N, E, D at
    ``ref_t_s`` (n × 3, rad²), which the intervals hold (:func:`_with_reference_attitude`);
    None: a reference without error (the truth).

    Raises :class:`~nav_tune.errors.NavTuneError` when fewer than 50 readings fall in the
    reference's span."""
    t = np.asarray(t_s, dtype=np.float64)
    reading = np.asarray(reading_t, dtype=np.float64)
    slerp, span = _reference(np.asarray(ref_t_s, dtype=np.float64), np.asarray(ref_q_wxyz))
    valid = t - config.mag.latency_s
    use = np.isfinite(reading).all(axis=1) & (valid >= span[0]) & (valid <= span[1])
    if np.count_nonzero(use) < MIN_READINGS:
        raise NavTuneError(
            f"compass calibration: {np.count_nonzero(use)} readings inside the reference's "
            f"span, fewer than {MIN_READINGS}"
        )
    mount = np.asarray(config.mag.rotation, dtype=np.float64)
    motor = MOTOR_BASES[basis] if power is not None and basis else None
    p = np.zeros(len(t)) if motor is None else np.asarray(power, dtype=np.float64)
    use &= np.isfinite(p)
    prior_sd = PRIOR_SD.copy()
    prior_sd[_MOTOR] = motor.prior_sd if motor else PRIOR_SD[_MOTOR]
    ref_sd = np.zeros((np.count_nonzero(use), 3))
    if ref_var_rad2 is not None:
        ref_sd = _reference_sd(ref_t_s, ref_var_rad2, valid[use], slerp(valid[use]))
    problem = _Problem(
        t[use], reading[use] / _UT, p[use], slerp, span, mount, intensity_t, prior_sd, ref_sd
    )
    coverage = yaw_coverage_deg(problem.attitude(config.mag.latency_s).as_euler("ZYX")[:, 0])
    prior = _prior_vector(config, inclination_rad, motor)
    spread = float(np.subtract(*np.percentile(problem.power, [95, 5])))
    free = np.arange(len(NAMES))
    if motor is None or spread < motor.min_spread:  # a constant power is one more offset
        free = free[: _MOTOR.start]
    x = _fit(problem, prior, free)
    keep = _robust_keep(problem, x)
    clean = problem.subset(keep)
    x = _fit(clean, x, free)
    _, info = _sandwich(clean, x, free)
    free = free[_excited(info, free, coverage, prior_sd)]
    x, cov, free = _fit_held(clean, x, prior, free)
    intensity = _intensity_parameter(_site_intensity(x, prior, cov, free, intensity_t), intensity_t)
    before, after = (_tilt_heading(clean, v) for v in (prior, x))
    parameters = _parameters(x, prior, cov, free, coverage=coverage, motor=(motor, spread))
    return CompassFit(
        parameters={**parameters, "intensity_t": intensity},
        heading_rms_deg={
            "before": float(np.degrees(np.sqrt(np.mean(before**2)))),
            "after": float(np.degrees(np.sqrt(np.mean(after**2)))),
        },
        field_rms_ut={"before": _field_rms(clean, prior), "after": _field_rms(clean, x)},
        yaw_coverage_deg=coverage,
        readings=int(np.count_nonzero(keep)),
        outliers=int(np.count_nonzero(~keep)),
        intensity_t=intensity_t,
        motor_basis=basis if motor else "",
        power_spread=spread,
        fitted=(clean, prior, x),
    )


# The most readings :func:`compass_curves` keeps (evenly strided, the last kept): twice
# what the report draws of a trace (reports/figures.py, DISPLAY_POINTS), so that a
# 30-minute, 75 Hz log's sidecar holds ~0.5 MB of compass curves rather than ~24 MB
# (eight numbers a reading, ~180 B of JSON).
CURVE_POINTS: Final = 3000


def compass_curves(fit: CompassFit, points: int | None = CURVE_POINTS) -> dict[str, Any]:
    """What the report plots of a calibration, at the readings the fit used (outliers
    dropped) — at most about ``points`` of them, evenly strided in reading order with the
    last kept (None: every one) — before (the configuration's calibration) and after (the
    fitted one): ``t_s`` (s, replay clock: from the log start), ``heading_error_deg`` (the
    tilt-compensated compass heading minus the reference's, deg), ``field_residual_ut``
    (|calibrated field| − F, µT), and ``horizontal_ut``: the field levelled by the
    reference's roll and pitch (x forward, y right; µT) of the ``raw`` readings and the
    ``calibrated`` ones, which lie on a circle of radius ``horizontal_radius_ut`` = F cos I
    (the fitted inclination). ``readings``: how many the fit used (the RMS figures of
    :class:`CompassFit` are over all of them), ``stride``: every how many one is kept.
    Empty for a fit without its data."""
    if fit.fitted is None:
        return {}
    problem, prior, x = fit.fitted
    n = len(problem.t_s)
    idx = strided_index(n, n if points is None else points)
    raw, _ = _levelled(problem, problem.reading_ut, x[11])
    calibrated, _ = _levelled(problem, problem.calibrated(x), x[11])
    intensity_ut = problem.intensity_t / _UT

    def kept(values: F64) -> list[float]:
        return [float(v) for v in values[idx]]

    return {
        "readings": n,
        "stride": int(idx[1] - idx[0]) if len(idx) > 1 else 1,
        "t_s": kept(problem.t_s),
        "heading_error_deg": {
            "before": kept(np.degrees(_tilt_heading(problem, prior))),
            "after": kept(np.degrees(_tilt_heading(problem, x))),
        },
        "field_residual_ut": {
            "before": kept(_field_residual(problem, prior)),
            "after": kept(_field_residual(problem, x)),
        },
        "horizontal_ut": {
            "raw": [kept(raw[:, 0]), kept(raw[:, 1])],
            "calibrated": [kept(calibrated[:, 0]), kept(calibrated[:, 1])],
        },
        "horizontal_radius_ut": float(intensity_ut * math.cos(x[10])),
    }


REFERENCES: Final = ("smoother", "ekf", "truth")
# ``nav-tune tune --compass``'s other choices: decide from the log (:func:`auto_reference`),
# or keep the configuration's calibration.
AUTO: Final = "auto"
NONE: Final = "none"
# The reference ``auto`` calibrates against: the product's own (GPS against the IMU).
AUTO_REFERENCE: Final = "smoother"


def auto_reference(log: Log, resolved: ResolvedConfig) -> tuple[str | None, str]:
    """What ``--compass auto`` does with ``log``: (the reference to calibrate against, or
    None to keep the configuration's calibration; why, in words). It calibrates when the
    filter fuses the log's magnetometer, the log has GPS (the reference's heading) and an
    origin (the model's field), and the heading of a replay with ``resolved`` covered at
    least :data:`MIN_YAW_COVERAGE_DEG` of the circle: without the turns the horizontal iron
    — what a calibration is mostly for — keeps its prior, and the calibration would cost
    two more tunes for the declination alone (``--compass smoother`` still asks for it)."""
    config = resolved.config
    inputs = driver.replay_inputs(log, config, resolved.sources)
    forced = f"--compass {AUTO_REFERENCE} calibrates anyway"
    if len(inputs.mag.t_s) == 0 or not config.mag.enabled:
        what = (
            "the log has no magnetometer readings"
            if len(inputs.mag.t_s) == 0
            else ("the configuration does not fuse the magnetometer ([mag] enabled = false)")
        )
        return None, f"not calibrated: {what}"
    if len(inputs.gps_position.t_s) == 0 or log.origin is None:
        return None, "not calibrated: the log has no GPS (the reference's heading) or no origin"
    result = driver.replay(inputs, config, driver.initial_state(log, inputs, config))
    q = result.x[:, 6:10]
    ok = np.isfinite(q).all(axis=1) & (np.linalg.norm(q, axis=1) > 0)
    yaw = Rotation.from_quat(q[ok][:, [1, 2, 3, 0]]).as_euler("ZYX")[:, 0] if ok.any() else q[:0, 0]
    coverage = yaw_coverage_deg(yaw)
    turned = f"the heading covered {coverage:.0f}° of the circle"
    if coverage < MIN_YAW_COVERAGE_DEG:
        return None, (
            f"not calibrated: {turned}, under the {MIN_YAW_COVERAGE_DEG:.0f}° that place the "
            f"horizontal iron ({forced})"
        )
    return AUTO_REFERENCE, f"calibrated against the {AUTO_REFERENCE} ({turned})"


@dataclass(frozen=True)
class ReferenceAttitude:
    """A reference attitude: ``t_s`` (s, replay clock), ``q_wxyz`` (n × 4, body → NED, scalar
    first) and ``att_var_rad2`` (n × 3, rad²): the marginal variance of its attitude about
    N, E and D (0 for the truth)."""

    t_s: F64
    q_wxyz: F64
    att_var_rad2: F64


def compass_reference(
    log: Log, resolved: ResolvedConfig, source: str, t0_ns: int, progress: Progress | None = None
) -> ReferenceAttitude:
    """The attitude on the replay clock that starts at ``t0_ns`` of a reference whose
    heading does not come from the compass: ``smoother`` (the GTSAM smoother with the
    magnetometer off: the heading from GPS against the IMU), ``ekf`` (the EKF so, faster and
    weaker: no future data), or ``truth`` (a simulation's), with its heading variance (the
    smoother's marginal, the EKF's covariance)."""
    if source not in REFERENCES:
        raise NavTuneError(
            f"compass reference must be one of {', '.join(REFERENCES)}, not {source!r}"
        )
    blind = resolved.config.with_values({"mag.enabled": False})
    if source == "truth":
        if "truth" not in log:
            raise NavTuneError("compass reference 'truth': the log has no truth stream")
        truth = log["truth"]
        q = np.stack(
            [np.asarray(truth[c], dtype=np.float64) for c in ("qw", "qx", "qy", "qz")], axis=1
        )
        return ReferenceAttitude(
            (truth.t_ns - t0_ns).astype(np.float64) * 1e-9, q, np.zeros((len(q), 3))
        )
    if source == "ekf":
        inputs = driver.replay_inputs(log, blind)
        result = driver.replay(inputs, blind, driver.initial_state(log, inputs, blind))
    else:
        blind_resolved = ResolvedConfig(blind, resolved.sources, resolved.path)
        # The GPS antenna position is estimated with the heading: one fitted while the
        # compass was wrong carries its heading error (an antenna at r from the IMU, rotated
        # by δψ, is off sideways by r·δψ), and a reference that held it would hand that
        # error back to the compass. On the demo's flight (nav-tune demo, seed 1; truth
        # −2.48°) the declination came out −3.05° with the antenna held 6 cm sideways off
        # and −2.50° with it free, at the same cost.
        smoother = resolve_smoother_config(resolved.path)
        free_arm = dataclasses.replace(smoother.config, calibrate_gps_lever_arm=True)
        # The magnetometer is off on purpose here: its "not used" warning is not the user's.
        smoothed = run_smoother(
            log, resolved=blind_resolved, smoother_config=ResolvedSmootherConfig(
                free_arm, smoother.sources
            ), progress=progress, log_warnings=False,
        )  # fmt: skip
        result = smoothed.result
    return ReferenceAttitude(result.t_s, result.x[:, 6:10], result.att_var)


def site_field(log: Log) -> EarthField:
    """The World Magnetic Model's field at the log's origin and date."""
    if log.origin is None:
        raise NavTuneError("compass calibration needs the log's origin (for the earth field)")
    o = log.origin
    return wmm_field(o.lat_deg, o.lon_deg, o.height_m, decimal_year(log_date(log)))


def calibrate_log(
    log: Log, resolved: ResolvedConfig, reference: str, progress: Progress | None = None
) -> CompassFit:
    """:func:`calibrate_compass` of ``log``'s raw magnetometer readings against the
    ``reference`` attitude (:func:`compass_reference`), starting from ``resolved``."""
    config = resolved.config
    power = driver.power_series(log, config, driver.clock_start_ns(log, config))
    # Against the current where the log has it (what the motors draw), else the throttle.
    basis = next((c for c in MOTOR_BASES if c in power), "")
    # The raw readings: no calibration, and no motor correction on the basis that is fitted
    # (one on the other basis, if configured, stays applied: it is not refitted).
    bare = {"mag.hard_iron_t": [0.0, 0.0, 0.0], "mag.soft_iron": np.eye(3).tolist()}
    if basis:
        bare[MOTOR_BASES[basis].key] = [0.0, 0.0, 0.0]
    uncalibrated = driver.replay_inputs(log, config.with_values(bare))
    raw = uncalibrated.mag
    if len(raw.t_s) == 0:
        raise NavTuneError("compass calibration: the log has no magnetometer readings")
    ref = compass_reference(log, resolved, reference, uncalibrated.t0_ns, progress)
    site = site_field(log)
    at = np.interp(raw.t_s, *power[basis]) if basis else None
    fit = calibrate_compass(
        raw.t_s, np.stack(raw.value, axis=1), ref.t_s, ref.q_wxyz, config,
        intensity_t=site.intensity_t, inclination_rad=site.inclination_rad,
        power=at, basis=basis, ref_var_rad2=ref.att_var_rad2,
    )  # fmt: skip
    return dataclasses.replace(fit, reference=reference)


def _as_matrix(p: Parameter) -> Parameter:
    """The soft iron's 6 distinct elements as the 9 of ``mag.soft_iron`` (row major), so that
    its source note numbers the elements as the key does."""
    where = {
        **{ij: k for k, ij in enumerate(_SOFT_INDEX)},
        **{ij[::-1]: k for k, ij in enumerate(_SOFT_INDEX)},
    }
    order = [where[(r, c)] for r in range(3) for c in range(3)]
    return dataclasses.replace(
        p,
        value=tuple(p.value[k] for k in order),
        ci95=tuple(p.ci95[k] for k in order),
        excited=tuple(p.excited[k] for k in order),
        prior=tuple(p.prior[k] for k in order),
    )


def calibrated_resolved(
    resolved: ResolvedConfig, fit: CompassFit, keep: tuple[str, ...] = ()
) -> ResolvedConfig:
    """``resolved`` with the calibration's values, each key's source its method and interval
    (:meth:`~nav_tune.tuning.parameter.Parameter.source_note`); the keys ``keep`` stay
    ``resolved``'s."""
    values = {k: v for k, v in fit.config_values().items() if k not in keep}
    sources = dict(resolved.sources)
    for p in fit.parameters.values():
        if p.key in values:
            sources[p.key] = (_as_matrix(p) if p.key == "mag.soft_iron" else p).source_note()
    return ResolvedConfig(resolved.config.with_values(values), sources, resolved.path)
