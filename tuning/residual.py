"""Measurement noise from the smoother's residuals: the tuning issue's item 2, first half.

The smoother (:func:`nav_tune.smoother.run.run_smoother`) writes, per aid source, the
unwhitened residual ``e = z − h(x̂)`` of every measurement factor at the solution, with
``s = r = R`` the configured measurement covariance of that factor (smoother/output.py:
the covariance of the smoothed residual itself is not formed). x̂ is the smoothed estimate,
which *used* z. For a linear-Gaussian smoother e = (I − H K)(z − H x̄) with K the gain of z
given everything else, and its covariance is

    E[e eᵀ] = R − H P_ref Hᵀ            (not R + H P Hᵀ, the innovation's of a filter)

with P_ref the smoother's posterior covariance (the marginals the output carries as
``p_diag`` and ``att_var``): the estimate has been pulled towards z, so the residual is
*smaller* than the noise by the part of the noise the estimate absorbed. Hence per record

    R ≈ e eᵀ + H P_ref Hᵀ,

and R is fitted to these per-record moments. H P_ref Hᵀ per aid source: GPS position from
the fix's keyframe's joint pose marginal, attitude–position cross-terms kept
(:func:`_antenna_pose_covariance`: R J Σ Jᵀ Rᵀ, J = [−[a]×, I], a the antenna lever arm; on
the simulator's 1.3 m arm the diagonals alone, diag(P_pos) + [Ra]× diag(P_att) [Ra]×ᵀ, the
fallback without marginals, overstate it and R by 20–30 %); the rest from the result's
marginal *diagonals* (its cross-covariances are not kept): GPS velocity diag(P_vel)
(keyframe marginals interpolated linearly to the fix); heading P_att,D (the rotation-vector variance about down); range P_pd + P_terrain
(their correlation ignored: an overestimate of H P Hᵀ where the range itself fixes the
terrain); barometer P_pd (the offset's marginal, small over a flight, is not in the result).
The GPS velocity factor's lever-arm term v + R(ω×r) takes ω from the gyro, so its
residuals also carry the gyro's white noise through the arm (1.3 m × 0.01 rad/s is 13 mm/s,
the size of a receiver's velocity noise): that known part, G = R_nb [r]× Σ_ω [r]×ᵀ R_nbᵀ with
Σ_ω the gyro's per-sample variance measured from the IMU data
(:func:`gyro_white_variance`), is subtracted, R ≈ e eᵀ + H P Hᵀ − G, so the key holds the
receiver's noise. (A filter that wants the effective noise adds it back: it is reported.)
The identity holds for the Gaussian smoother at the true R: :func:`residual_noise_of_log`
therefore smooths without a robust kernel (the χ² gate below takes its place), and with
``iterations`` > 1 smooths again with the fitted R, since P_ref is the posterior *for the
configured R* (a configured R much larger than the truth inflates H P Hᵀ).

The fit (:func:`fit_covariance`), in cvxpy: each record i of a sensor gives a moment
N_i = (e_i e_iᵀ/κ + H P_ref,i Hᵀ)/u_i, where u_i is the record's R relative to the unit R
being fitted (1 for the GPS; 1/n for a heading factor that averages n magnetometer samples).
R minimises the Frobenius misfit Σ_i ‖R − N_i‖²_F — which is ‖R − N̄‖²_F·n + const, so the
problem is posed on the mean moment N̄, a cvxpy Parameter, and re-solved cheaply — subject to
R diagonal with R_jj ≥ floor_j (``structure="diag"``, the default) or R symmetric with
R − diag(floor) ⪰ 0 (``"full"``). Robustness: a χ² gate drops the records whose
e_iᵀ(u_i R − H P Hᵀ)⁻¹e_i exceeds the ``gate_probability`` quantile (iterated with the fit
from a median-based start), and κ = F_{k+2}(c)/F_k(c) undoes the bias of truncating a
Gaussian at d < c (E[e eᵀ 1(d<c)] = C·F_{χ²,k+2}(c)), so a clean flight loses ~0.1 % of
its records and nothing of its variance.

Intervals: a moving-block bootstrap over time, blocks of ``block_s`` = 5 s (shortened to a
tenth of the span on short flights, so there are at least ten), the gate's kept records
resampled block-wise and the cvxpy problem re-solved per replicate; the 2.5 and 97.5 %
percentiles per element, then widened about the estimate by 1/(1 − f), f = H P Hᵀ/R the
fraction of the noise the reference absorbed (per axis, √(f_i f_j) off the diagonal, f held
≤ 0.9): P_ref is the posterior for the configured R, and where the sensor dominates its
states P scales with R, so the fixed point R* = E[e eᵀ] + H P(R*) Hᵀ — what
``iterations`` > 1 converges to — moves 1/(1 − f) times as far as the moments do (the
residual-variance estimate's n − p degrees of freedom). Why not the asymptotic 2R²/n: the
residuals are serially correlated (neighbouring records share the smoothed state's error,
the GPS's error is partly Gauss–Markov, the magnetometer's and the altimeters' factors
average samples), so the effective sample count is below n by an unknown factor; blocks
much longer than that correlation (the keyframe spacing, tenths of a second) carry it into
the interval. The interval is the sampling one: it does not cover a wrong P_ref — a
configured process noise far from the truth (Table 2's accelerometer Q is 100× the
simulator's IMU) inflates H P Hᵀ, and R with it, until Q is tuned too.

The parameters (:func:`residual_noise`), one per configuration key of the aid-source rows
(:data:`nav_tune.aiding.AID_SOURCES`, not a list of sensors of its own), method
``"residual"``: the variance keys (``gps.position_var_m2`` and ``gps.velocity_var_m2ps2`` per
axis, ``mag.heading_var_rad2``, ``baro.height_var_m2``) are the diagonal of R; a range
sensor's σ = sigma0_m + sigma_fraction · range is fitted on range bins (≤ 8 quantile bins of
≥ 30 records, σ_b = √(bin mean moment)) by weighted least squares (weights n_b/σ_b², the
inverse variance of σ_b), both ≥ 0, in cvxpy — both coefficients when the bins span a range
ratio ≥ 2, otherwise sigma0_m alone with the fraction held at its configured value (and
reported unexcited). ``baro.offset_drift_var_m2ps`` is process noise: not fitted here.
``excited`` per element: the interval is finite, positive, and spans less than a factor
:data:`EXCITED_SPAN` (half the prior's two decades — a factor of 10 either way — in log); an
unexcited element keeps its prior value (the fitted one is in ``extra["fitted"]``).

Not done: the second half of item 2, process noise from the reference's state increments
against the IMU prediction. It needs the IMU propagated between keyframes *with its
covariance* (the preintegration's, per interval) and the keyframe marginals' cross-terms
between neighbouring keyframes (Δx's covariance is P_a + P_b − 2 P_ab), which the smoother's
result does not keep (it has the marginal diagonals only).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

import cvxpy
import numpy as np
from gtsam.symbol_shorthand import X
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from nav_tune.aiding import AID_SOURCES, AidSource
from nav_tune.estimation import F64, InnovationColumns, RangeColumns, ReplayInputs, ReplayResult
from nav_tune.log import Log
from nav_tune.replay.config import SPECS, FilterConfig, ResolvedConfig
from nav_tune.replay.run import resolve_for_log
from nav_tune.smoother.config import ResolvedSmootherConfig, resolve_smoother_config
from nav_tune.smoother.run import SmootherOutcome, run_smoother
from nav_tune.tuning.parameter import Parameter

# cvxpy's annotations are partial (no ``diag``/``sum_squares`` on the module, an untyped
# ``solve``): the module is used as Any.
cp: Any = cvxpy

Structure = Literal["diag", "full"]

METHOD: Final = "residual"
BLOCK_S: Final = 5.0  # bootstrap block length, s
MIN_BLOCKS: Final = 10  # blocks shortened to span / this on short flights
N_BOOTSTRAP: Final = 200
GATE_PROBABILITY: Final = 0.999
GATE_ITERATIONS: Final = 4
FLOOR_FRACTION: Final = 1e-4  # R ⪰ this · prior (or ABSOLUTE_FLOOR where the prior is 0)
ABSOLUTE_FLOOR: Final = 1e-12
HIGH_ABSORBED: Final = 0.5  # f above this: the note says to iterate
MAX_ABSORBED: Final = 0.9  # f above this: the interval widened as if f were this
EXCITED_SPAN: Final = 10.0  # hi/lo below this: excited
MIN_RECORDS: Final = 20
RANGE_BINS: Final = 8
RANGE_BIN_MIN: Final = 30
RANGE_SPAN_FOR_FRACTION: Final = 2.0  # max/min bin range for fitting sigma_fraction too


# --- the fit ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class CovarianceFit:
    """A fitted unit R (d×d) with its per-element 95 % interval (``lo``, ``hi``, d×d), the
    mean moment N̄ it was fitted to, the records used and gated out, the bootstrap
    replicates (B×d×d) and the fraction f of R the reference absorbed, per axis."""

    r: F64
    lo: F64
    hi: F64
    moment: F64
    used: int
    rejected: int
    replicates: F64
    absorbed: tuple[float, ...] = ()


class _Problem:
    """min ‖R − N̄‖²_F s.t. the structure's constraints, N̄ a cvxpy Parameter (re-solved per
    bootstrap replicate)."""

    def __init__(self, dim: int, floor: F64, structure: Structure) -> None:
        self.moment = cp.Parameter((dim, dim), symmetric=True)
        if structure == "diag":
            self.diag = cp.Variable(dim)
            r = cp.diag(self.diag)
            constraints = [self.diag >= floor]
        elif structure == "full":
            r = cp.Variable((dim, dim), symmetric=True)
            constraints = [r - np.diag(floor) >> 0]
        else:
            raise ValueError(f"structure {structure!r}: 'diag' or 'full'")
        self.r = r
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(r - self.moment)), constraints)

    def solve(self, moment: F64) -> F64:
        self.moment.value = 0.5 * (moment + moment.T)
        self.problem.solve()
        if self.problem.status not in ("optimal", "optimal_inaccurate"):
            raise RuntimeError(f"residual fit: cvxpy status {self.problem.status}")
        out = np.asarray(self.r.value, dtype=np.float64)
        return 0.5 * (out + out.T)


def _moments(e: F64, hph: F64, u: F64, kappa: float) -> F64:
    """N_i = (e eᵀ/κ + H P Hᵀ − G)/u (n×d×d); ``hph`` here already less G."""
    out = (np.einsum("ni,nj->nij", e, e) / kappa + hph) / u[:, None, None]
    return np.asarray(out, dtype=np.float64)


def _gate_distance(e: F64, hph: F64, u: F64, r: F64) -> F64:
    """e_iᵀ C_i⁻¹ e_i with C_i = u_i R − H P Hᵀ + G, its eigenvalues held ≥ 5 % of u_i R's
    least (where H P Hᵀ is as large as R, a wrong R, the gate stays finite)."""
    c = u[:, None, None] * r[None] - hph
    w, v = np.linalg.eigh(c)
    least = u * max(float(np.linalg.eigvalsh(r)[0]), ABSOLUTE_FLOOR)
    w = np.maximum(w, 0.05 * least[:, None])
    proj = np.einsum("nji,nj->ni", v, e)
    return np.asarray(np.sum(proj**2 / w, axis=1), dtype=np.float64)


def _robust_start(e: F64, hph: F64, u: F64, floor: F64) -> F64:
    """A diagonal R from the median absolute residual per axis (a start for the gate)."""
    scaled = e / np.sqrt(u)[:, None]
    mad = 1.4826 * np.median(np.abs(scaled - np.median(scaled, axis=0)), axis=0)
    extra = np.median(np.diagonal(hph, axis1=1, axis2=2) / u[:, None], axis=0)
    return np.diag(np.maximum(mad**2 + extra, floor))


def _blocks(t_s: F64, block_s: float) -> list[np.ndarray]:
    """Record indices per time block (blocks of ``block_s``, shortened so that there are at
    least :data:`MIN_BLOCKS`)."""
    span = float(t_s.max() - t_s.min()) if len(t_s) else 0.0
    length = min(block_s, span / MIN_BLOCKS) if span > 0 else 1.0
    label = np.floor((t_s - t_s.min()) / max(length, 1e-9)).astype(np.int64)
    return [np.flatnonzero(label == b) for b in np.unique(label)]


def _bootstrap_index(blocks: list[np.ndarray], rng: np.random.Generator) -> np.ndarray:
    pick = rng.integers(0, len(blocks), size=len(blocks))
    return np.concatenate([blocks[int(b)] for b in pick])


def fit_covariance(
    e: F64,
    hph: F64,
    t_s: F64,
    *,
    u: F64 | None = None,
    known: F64 | None = None,
    floor: F64 | float = ABSOLUTE_FLOOR,
    structure: Structure = "diag",
    gate_probability: float = GATE_PROBABILITY,
    block_s: float = BLOCK_S,
    n_bootstrap: int = N_BOOTSTRAP,
    seed: int = 0,
) -> CovarianceFit:
    """R from smoothed residuals ``e`` (n×d) with their reference's H P Hᵀ (n×d×d), at times
    ``t_s`` (n), each record's R being ``u`` (n, default 1) times the fitted one; ``known``
    (n×d×d) a noise in the residuals that is not the sensor's (G: the gyro noise through the
    GPS lever arm), subtracted from the moments (module doc: the moments, the gate, the
    problem, the block bootstrap, the interval's widening by 1/(1 − f))."""
    e = np.asarray(e, dtype=np.float64).reshape(len(e), -1)
    n, dim = e.shape
    hph = np.asarray(hph, dtype=np.float64).reshape(n, dim, dim)
    t_s = np.asarray(t_s, dtype=np.float64)
    u = np.ones(n) if u is None else np.asarray(u, dtype=np.float64)
    absorbed = hph
    if known is not None:
        hph = hph - np.asarray(known, dtype=np.float64).reshape(n, dim, dim)
    floors = np.broadcast_to(np.asarray(floor, dtype=np.float64), (dim,)).copy()
    ok = np.isfinite(e).all(axis=1) & np.isfinite(hph).all(axis=(1, 2)) & (u > 0)
    e, hph, t_s, u, absorbed = e[ok], hph[ok], t_s[ok], u[ok], absorbed[ok]
    if len(e) < MIN_RECORDS:
        raise ValueError(f"{len(e)} usable residuals: at least {MIN_RECORDS} are needed")
    problem = _Problem(dim, floors, structure)
    c = float(chi2.ppf(gate_probability, dim))
    kappa = float(chi2.cdf(c, dim + 2) / chi2.cdf(c, dim))
    r = _robust_start(e, hph, u, floors)
    keep = np.ones(len(e), dtype=bool)
    for _ in range(GATE_ITERATIONS):
        new = _gate_distance(e, hph, u, r) <= c
        if new.sum() < MIN_RECORDS:
            break
        changed = not np.array_equal(new, keep)
        keep = new
        r = problem.solve(_moments(e[keep], hph[keep], u[keep], kappa).mean(axis=0))
        if not changed:
            break
    moments = _moments(e[keep], hph[keep], u[keep], kappa)
    moment = moments.mean(axis=0)
    r = problem.solve(moment)
    blocks = _blocks(t_s[keep], block_s)
    rng = np.random.default_rng(seed)
    reps = np.empty((n_bootstrap, dim, dim))
    for b in range(n_bootstrap):
        reps[b] = problem.solve(moments[_bootstrap_index(blocks, rng)].mean(axis=0))
    lo, hi = np.percentile(reps, [2.5, 97.5], axis=0)
    # The fraction of R the reference absorbed, f = H P Hᵀ / R per axis: P is the posterior
    # for the configured R, and where the sensor dominates its states P scales with R, so
    # the fixed point R* = E[e eᵀ] + H P(R*) Hᵀ moves 1/(1 − f) times as far as the moments.
    d = np.sqrt(np.maximum(np.diag(r), ABSOLUTE_FLOOR))
    f_axis = np.diag((absorbed[keep] / u[keep, None, None]).mean(axis=0)) / d**2
    f = np.clip(f_axis, 0.0, MAX_ABSORBED)
    widen = 1.0 / (1.0 - np.sqrt(np.outer(f, f)))
    lo, hi = r - (r - lo) * widen, r + (hi - r) * widen
    lo = np.where(np.eye(dim, dtype=bool), np.maximum(lo, 0.0), lo)
    return CovarianceFit(
        r, lo, hi, moment, int(keep.sum()), int((~keep).sum()), reps, tuple(f_axis.tolist())
    )


# --- H P_ref Hᵀ per aid source ---------------------------------------------------------------


def _at(result: ReplayResult, columns: F64, t: F64) -> F64:
    tt = result.t_s
    return np.stack([np.interp(t, tt, columns[:, j]) for j in range(columns.shape[1])], axis=1)


def _skew(a: F64) -> F64:
    z = np.zeros(len(a))
    return np.stack(
        [
            np.stack([z, -a[:, 2], a[:, 1]], axis=1),
            np.stack([a[:, 2], z, -a[:, 0]], axis=1),
            np.stack([-a[:, 1], a[:, 0], z], axis=1),
        ],
        axis=1,
    )


def _antenna_pose_covariance(
    records: InnovationColumns, outcome: SmootherOutcome, arm: F64
) -> F64 | None:
    """The GPS antenna position's covariance at each fix's keyframe, from the keyframe's
    joint pose marginal (cross-terms between attitude and position kept): with the pose
    perturbed as p + R δt, R Exp(δθ), the antenna p + R a moves by R (δt − [a]× δθ), so
    H P Hᵀ = R J Σ Jᵀ Rᵀ with J = [−[a]×, I]. None without marginals or keyframes on the fixes."""
    sol, kf = outcome.solution, outcome.graph.keyframe_t_s
    if sol.marginals is None or len(kf) == 0:
        return None
    t = records.valid_t_s
    k = np.clip(np.searchsorted(kf, t), 0, len(kf) - 1)
    k = np.where(np.abs(kf[k] - t) > 1e-6, np.clip(k - 1, 0, len(kf) - 1), k)
    if np.any(np.abs(kf[k] - t) > 1e-6):
        return None
    jac = np.hstack([-_skew(arm[None])[0], np.eye(3)])
    out = np.empty((len(t), 3, 3))
    cache: dict[int, F64] = {}
    for i, kk in enumerate(k.tolist()):
        if kk not in cache:
            rot = np.asarray(sol.values.atPose3(X(kk)).rotation().matrix())
            sigma = np.asarray(sol.covariance(X(kk)), dtype=np.float64)
            m = rot @ jac
            cache[kk] = m @ sigma @ m.T
        out[i] = cache[kk]
    return out


def projected_covariance(
    row: AidSource, records: InnovationColumns, outcome: SmootherOutcome, config: FilterConfig
) -> F64:
    """H P_ref Hᵀ (n×dim×dim) of each record of ``row`` at its validity time (module doc)."""
    result = outcome.result
    t = records.valid_t_s
    p = _at(result, np.nan_to_num(result.p_diag, nan=0.0), t)
    att = _at(result, np.nan_to_num(result.att_var, nan=0.0), t)
    n = len(t)
    if row.name == "gps_position":
        arm = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
        exact = _antenna_pose_covariance(records, outcome, arm) if n else None
        if exact is not None:
            return exact
        out = np.stack([np.diag(v) for v in p[:, 0:3]]) if n else np.zeros((0, 3, 3))
        if n and np.any(arm != 0.0):  # without the marginals' cross-terms: an upper bound
            quat = _at(result, result.x[:, 6:10], t)  # (w, x, y, z)
            a = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).apply(arm)
            s = _skew(a)
            out = out + np.einsum("nij,nj,nkj->nik", s, att, s)
        return np.asarray(out, dtype=np.float64)
    if row.name == "gps_velocity":
        return np.stack([np.diag(v) for v in p[:, 3:6]]) if n else np.zeros((0, 3, 3))
    if row.smoother_factor == "heading":
        return att[:, 2].reshape(n, 1, 1)
    if row.layout == "range":
        return (p[:, 2] + p[:, 16]).reshape(n, 1, 1)
    if row.layout == "scalar":  # the barometer's height
        return p[:, 2].reshape(n, 1, 1)
    raise ValueError(f"no H P Hᵀ for aid source {row.name!r}")


def gyro_white_variance(inputs: ReplayInputs) -> F64:
    """The gyro's per-sample white noise variance per body axis, (rad/s)², from the data:
    the second differences of the samples, var(Δ²ω) = 6σ² for white noise (the motion's
    part, ω̈·dt², is far below it at IMU rate), by the median absolute deviation. It includes
    what vibration puts on the gyro, which the lever-arm term carries as well."""
    out = np.zeros(3)
    for j in range(3):
        g = np.asarray(inputs.imu.gyro[j], dtype=np.float64)
        if len(g) < 5:
            return np.full(3, np.nan)
        d2 = np.diff(g, n=2)
        out[j] = (1.4826 * float(np.median(np.abs(d2 - np.median(d2))))) ** 2 / 6.0
    return out


def lever_arm_gyro_noise(
    records: InnovationColumns, outcome: SmootherOutcome, config: FilterConfig
) -> F64 | None:
    """G (n×3×3): the gyro's white noise through the GPS velocity factor's lever-arm term
    v + R(ω×r), ω the gyro interpolated at the fix's validity instant — a noise of the
    residual that is not the receiver's: R_nb [r]× diag(σ²_g·w) [r]×ᵀ R_nbᵀ, w = (1−α)² + α²
    the linear interpolation's share of the samples' variance. None without a lever arm."""
    arm = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
    t_imu = outcome.inputs.imu.t_s
    if not np.any(arm != 0.0) or len(t_imu) < 5 or len(records) == 0:
        return None
    var = gyro_white_variance(outcome.inputs)
    t = records.valid_t_s
    i = np.clip(np.searchsorted(t_imu, t) - 1, 0, len(t_imu) - 2)
    alpha = np.clip((t - t_imu[i]) / np.maximum(t_imu[i + 1] - t_imu[i], 1e-12), 0.0, 1.0)
    w = (1.0 - alpha) ** 2 + alpha**2
    skew = _skew(arm[None])[0]
    body = np.einsum("ij,nj,kj->nik", skew, w[:, None] * var[None], skew)
    quat = _at(outcome.result, outcome.result.x[:, 6:10], t)  # (w, x, y, z)
    rot = Rotation.from_quat(quat[:, [1, 2, 3, 0]]).as_matrix()
    return np.asarray(np.einsum("nij,njk,nlk->nil", rot, body, rot), dtype=np.float64)


# --- the parameters --------------------------------------------------------------------------


def _floor(prior: F64) -> F64:
    return np.where(prior > 0, FLOOR_FRACTION * prior, ABSOLUTE_FLOOR)


def interval_excited(lo: float, hi: float) -> bool:
    """An interval that pins a positive value down: finite, above 0, hi/lo < EXCITED_SPAN."""
    return bool(math.isfinite(lo) and math.isfinite(hi) and lo > 0 and hi / lo < EXCITED_SPAN)


def _parameter(
    key: str, value: F64, lo: F64, hi: F64, prior: F64, *, note: str, extra: dict[str, Any]
) -> Parameter:
    excited = tuple(interval_excited(float(a), float(b)) for a, b in zip(lo, hi, strict=True))
    shown = tuple(
        float(v) if x else float(p) for v, p, x in zip(value, prior, excited, strict=True)
    )
    return Parameter(
        name=key.split(".", 1)[1],
        key=key,
        unit=SPECS[key].unit,
        value=shown,
        ci95=tuple((float(a), float(b)) for a, b in zip(lo, hi, strict=True)),
        excited=excited,
        method=METHOD,
        prior=tuple(float(v) for v in prior),
        note=note,
        extra={"fitted": [float(v) for v in value], **extra},
    )


def _variance_parameter(
    row: AidSource,
    records: InnovationColumns,
    outcome: SmootherOutcome,
    config: FilterConfig,
    *,
    structure: Structure,
    seed: int,
) -> Parameter:
    key = row.noise_keys[0]
    prior = np.atleast_1d(np.asarray(config.get(key), dtype=np.float64))
    # Each record's R relative to the key's (1/n for a heading factor of n samples).
    ref = records.r[:, 0, 0]
    u = ref / prior[0] if row.dim == 1 and prior[0] > 0 else np.ones(len(records))
    hph = projected_covariance(row, records, outcome, config)
    known = lever_arm_gyro_noise(records, outcome, config) if row.name == "gps_velocity" else None
    floor = _floor(prior) if len(prior) == row.dim else _floor(np.full(row.dim, prior[0]))
    fit = fit_covariance(
        records.innovation, hph, records.valid_t_s, u=u, known=known, floor=floor,
        structure=structure,
        seed=seed,
    )  # fmt: skip
    extra: dict[str, Any] = {
        "records": fit.used,
        "gated_out": fit.rejected,
        "absorbed_fraction": list(fit.absorbed),
    }
    if known is not None:
        extra["lever_arm_gyro_var"] = np.diagonal(known, axis1=1, axis2=2).mean(axis=0).tolist()
    if structure == "full" and row.dim > 1:
        extra["covariance"] = fit.r.tolist()
        extra["covariance_ci95"] = [fit.lo.tolist(), fit.hi.tolist()]
    note = f"e eᵀ + H P_ref Hᵀ from {fit.used} smoothed residuals ({fit.rejected} gated out)"
    if max(fit.absorbed, default=0.0) > HIGH_ABSORBED:
        note += (
            f"; the reference absorbed {max(fit.absorbed):.0%} of R: smooth again with the"
            " fitted R (iterations), and check the process noise"
        )
    return _parameter(
        key, np.diag(fit.r), np.diag(fit.lo), np.diag(fit.hi), prior, note=note, extra=extra
    )


@dataclass(frozen=True)
class RangeFit:
    """σ = sigma0 + fraction · range fitted on range bins: the values, intervals (bootstrap
    percentiles), whether the fraction was fitted, the bins (centre m, σ m, count)."""

    sigma0_m: float
    fraction: float
    sigma0_ci95: tuple[float, float]
    fraction_ci95: tuple[float, float]
    fitted_fraction: bool
    bins: list[tuple[float, float, int]]


def _bin_edges(rng: F64) -> F64:
    nbins = max(1, min(RANGE_BINS, len(rng) // RANGE_BIN_MIN))
    return np.asarray(np.unique(np.quantile(rng, np.linspace(0, 1, nbins + 1))), np.float64)


def _bin_stats(rng: F64, m: F64, edges: F64) -> tuple[F64, F64, F64]:
    label = np.clip(np.searchsorted(edges, rng, side="right") - 1, 0, len(edges) - 2)
    count = np.bincount(label, minlength=len(edges) - 1).astype(np.float64)
    total = np.bincount(label, weights=m, minlength=len(edges) - 1)
    centre = np.bincount(label, weights=rng, minlength=len(edges) - 1)
    good = count > 0
    c = count[good]
    return centre[good] / c, np.sqrt(np.maximum(total[good] / c, 0.0)), c


class _RangeProblem:
    """min Σ_b w_b (σ0 + f·ρ_b − σ_b)², σ0 ≥ 0, f ≥ 0 (or f held): weighted least squares,
    posed once on ``nbins`` bins with the bins' statistics as cvxpy Parameters."""

    def __init__(self, nbins: int, fraction: float | None) -> None:
        self.s0 = cp.Variable(nonneg=True)
        self.f = cp.Variable(nonneg=True) if fraction is None else None
        self.held = float(fraction or 0.0)
        self.w = cp.Parameter(nbins, nonneg=True)
        self.wc = cp.Parameter(nbins)  # w · ρ_b
        self.ws = cp.Parameter(nbins)  # w · σ_b
        slope = self.wc * self.f if self.f is not None else self.held * self.wc
        misfit = self.s0 * self.w + slope - self.ws
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(misfit)))

    def solve(self, centre: F64, sigma: F64, count: F64) -> tuple[float, float]:
        w = np.sqrt(count) / np.maximum(sigma, 1e-9)
        self.w.value, self.wc.value, self.ws.value = w, w * centre, w * sigma
        self.problem.solve()
        fv = float(self.f.value) if self.f is not None else self.held
        return float(self.s0.value), fv


def fit_range_sigma(
    rng: F64, e: F64, hph: F64, t_s: F64, prior_fraction: float, *, seed: int = 0
) -> RangeFit:
    """σ(range) of a range sensor from its residuals ``e`` and H P Hᵀ at ranges ``rng``
    (module doc: bins, weighted least squares, sigma0 alone on a narrow range span); the
    same χ² gate as :func:`fit_covariance` against a constant R first."""
    e = np.asarray(e, dtype=np.float64).reshape(-1)
    hph = np.asarray(hph, dtype=np.float64).reshape(-1)
    ok = np.isfinite(e) & np.isfinite(hph) & np.isfinite(rng)
    rng, e, hph, t_s = rng[ok], e[ok], hph[ok], t_s[ok]
    gate = fit_covariance(e[:, None], hph[:, None, None], t_s, n_bootstrap=1, seed=seed)
    c = float(chi2.ppf(GATE_PROBABILITY, 1))
    kappa = float(chi2.cdf(c, 3) / chi2.cdf(c, 1))
    # Gate per record against its own bin's variance would be finer; a constant R gate
    # only drops gross outliers (the fraction · range spread is far inside it).
    d = e**2 / np.maximum(gate.r[0, 0] * 4.0 - hph, 1e-12)
    keep = d <= c
    rng, e, hph, t_s = rng[keep], e[keep], hph[keep], t_s[keep]
    m = e**2 / kappa + hph
    edges = _bin_edges(rng)
    centre, sigma, count = _bin_stats(rng, m, edges)
    fit_fraction = len(centre) >= 3 and centre.max() >= RANGE_SPAN_FOR_FRACTION * centre.min()
    problem = _RangeProblem(len(centre), None if fit_fraction else prior_fraction)
    s0, f = problem.solve(centre, sigma, count)
    blocks = _blocks(t_s, BLOCK_S)
    generator = np.random.default_rng(seed)
    reps = np.empty((N_BOOTSTRAP, 2))
    for b in range(N_BOOTSTRAP):
        idx = _bootstrap_index(blocks, generator)
        stats = _bin_stats(rng[idx], m[idx], edges)
        if len(stats[0]) != len(centre):  # a bin the replicate left empty
            reps[b] = np.nan
            continue
        reps[b] = problem.solve(*stats)
    lo, hi = np.nanpercentile(reps, [2.5, 97.5], axis=0)
    bins = [(float(a), float(b), int(k)) for a, b, k in zip(centre, sigma, count, strict=True)]
    nan = (math.nan, math.nan)
    return RangeFit(
        s0, f, (float(lo[0]), float(hi[0])),
        (float(lo[1]), float(hi[1])) if fit_fraction else nan, bool(fit_fraction), bins,
    )  # fmt: skip


def _record_ranges(row: AidSource, records: InnovationColumns, result: SmootherOutcome) -> F64:
    """The measured range of each record, by its arrival time in the replay's inputs."""
    columns = result.inputs.aid(row.name)
    if not isinstance(columns, RangeColumns):
        raise TypeError(f"{row.name}: a {row.layout} aid source has no ranges")
    i = np.clip(np.searchsorted(columns.t_s, records.t_s), 0, len(columns.t_s) - 1)
    return np.asarray(columns.range_m[i], dtype=np.float64)


def _range_parameters(
    row: AidSource, records: InnovationColumns, outcome: SmootherOutcome, config: FilterConfig,
    seed: int,
) -> dict[str, Parameter]:  # fmt: skip
    key0, key_f = row.noise_keys
    prior0, prior_f = float(config.get(key0)), float(config.get(key_f))
    hph = projected_covariance(row, records, outcome, config)
    rng = _record_ranges(row, records, outcome)
    fit = fit_range_sigma(
        rng, records.innovation[:, 0], hph[:, 0, 0], records.valid_t_s, prior_f, seed=seed
    )
    how = "sigma0 and fraction" if fit.fitted_fraction else "sigma0 only (narrow range span)"
    note = f"σ = sigma0 + fraction·range on {len(fit.bins)} range bins, {how}"
    extra: dict[str, Any] = {"bins": [list(b) for b in fit.bins]}

    def one(key: str, value: float, ci: tuple[float, float], prior: float) -> Parameter:
        return _parameter(
            key, np.array([value]), np.array([ci[0]]), np.array([ci[1]]), np.array([prior]),
            note=note, extra=extra,
        )  # fmt: skip

    return {
        key0: one(key0, fit.sigma0_m, fit.sigma0_ci95, prior0),
        key_f: one(key_f, fit.fraction, fit.fraction_ci95, prior_f),
    }


def residual_noise(
    outcome: SmootherOutcome,
    config: FilterConfig | None = None,
    *,
    structure: Structure = "diag",
    seed: int = 0,
) -> dict[str, Parameter]:
    """The measurement-noise keys of every aid source with at least :data:`MIN_RECORDS`
    smoothed residuals, by dotted key (module doc); ``config`` the configuration the
    smoother ran with (default: the outcome's)."""
    cfg = config if config is not None else outcome.resolved.config
    out: dict[str, Parameter] = {}
    for row in AID_SOURCES:
        records = outcome.result.innovations.get(row.name)
        if records is None or len(records) < MIN_RECORDS:
            continue
        if row.layout == "range":
            out.update(_range_parameters(row, records, outcome, cfg, seed))
        else:
            p = _variance_parameter(row, records, outcome, cfg, structure=structure, seed=seed)
            out[p.key] = p
    return out


def _with_fitted(resolved: ResolvedConfig, params: Mapping[str, Parameter]) -> ResolvedConfig:
    values: dict[str, Any] = {}
    for key, p in params.items():
        fitted = [max(float(v), 0.0) for v in p.extra.get("fitted", p.value)]
        values[key] = tuple(fitted) if isinstance(resolved.config.get(key), tuple) else fitted[0]
    sources = dict(resolved.sources)
    sources.update({key: f"tuned: {METHOD}" for key in params})
    return ResolvedConfig(resolved.config.with_values(values), sources, resolved.path)


def residual_noise_of_log(
    log: Log,
    resolved: ResolvedConfig | None = None,
    *,
    config_path: Path | None = None,
    smoother_config: ResolvedSmootherConfig | None = None,
    structure: Structure = "diag",
    iterations: int = 1,
    seed: int = 0,
) -> tuple[dict[str, Parameter], SmootherOutcome]:
    """Smooth ``log`` (``resolved``: the filter configuration, default the log's from
    ``config_path``; the ``[smoother]`` section's, its robust kernel off — the identity is the
    Gaussian smoother's) and fit the noise (:func:`residual_noise`); ``iterations`` > 1
    smooths again with the fitted R each time. The parameters' priors are the input
    configuration's. Returns the parameters and the last smoothing."""
    base = resolved or resolve_for_log(log, config_path)
    sm = smoother_config or resolve_smoother_config(config_path)
    sm = ResolvedSmootherConfig(
        dataclasses.replace(sm.config, robust_kernel="none", marginals=True), dict(sm.sources)
    )
    current = base
    params: dict[str, Parameter] = {}
    outcome: SmootherOutcome | None = None
    for _ in range(max(iterations, 1)):
        outcome = run_smoother(log, resolved=current, smoother_config=sm)
        params = residual_noise(outcome, current.config, structure=structure, seed=seed)
        current = _with_fitted(base, params)
    assert outcome is not None
    for key, p in list(params.items()):
        prior = np.atleast_1d(np.asarray(base.config.get(key), dtype=np.float64))
        prior = np.broadcast_to(prior, (len(p.value),))
        fitted = np.asarray(p.extra["fitted"], dtype=np.float64)
        lo = np.array([a for a, _ in p.ci95])
        hi = np.array([b for _, b in p.ci95])
        extra = {k: v for k, v in p.extra.items() if k != "fitted"}
        params[key] = _parameter(key, fitted, lo, hi, prior, note=p.note, extra=extra)
    return params, outcome
