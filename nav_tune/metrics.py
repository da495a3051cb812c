"""Accuracy and consistency of an estimate: errors against a reference, RMS, NIS and NEES.

:func:`errors_against` interpolates a reference trajectory (a ``truth`` or
``onboard_estimate`` stream) onto the estimate's sample times and forms the errors
estimate − reference: position and velocity NED (m, m/s) and attitude as the rotation
vector δθ (rad, NED axes) with q_est = exp(δθ) ⊗ q_ref, i.e. R_est = R(δθ) · R_ref.
Position and velocity are interpolated linearly, attitude by slerp; only estimate
samples inside the reference's time span are compared (no extrapolation).

What the positions refer to: nav_tune's estimate is the centre of gravity; simulator
truth is the centre of gravity too, an autopilot's onboard estimate is its IMU / body
reference point. Both are about the same log origin (an onboard estimate whose origin the
log does not give, meta ``ned_origin_is_log_origin`` "false", is compared after removing
the mean position difference, reported as ``origin_offset_m``), and no lever-arm shift is applied
here, so against an autopilot's estimate the position error includes the CG-to-IMU
offset rotated into NED (and the velocity error ω × that offset).

:func:`rms_summary`, :func:`sensor_summary` and :func:`consistency` reduce the errors and
innovation records to JSON-compatible numbers (None where a figure is undefined).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation, Slerp
from scipy.stats import chi2

from nav_tune.estimation import (
    ACCEPTED,
    F64,
    GATE_REJECTED,
    SENSOR_DIMS,
    STATUS_NAMES,
    InnovationColumns,
)
from nav_tune.log import HEIGHT_IS_LOG_DATUM, ONBOARD_ORIGIN_IS_LOG_ORIGIN

log = logging.getLogger(__name__)

POSITION: tuple[str, str, str] = ("pn_m", "pe_m", "pd_m")
VELOCITY: tuple[str, str, str] = ("vn_mps", "ve_mps", "vd_mps")
QUATERNION: tuple[str, str, str, str] = ("qw", "qx", "qy", "qz")
_NEEDED = (*POSITION, *VELOCITY, *QUATERNION)
REFERENCE_KINDS = ("truth", "onboard_estimate")


class Columns(Protocol):
    """Anything whose columns index by name: a :class:`~nav_tune.log.Stream`, a dict of arrays."""

    def __getitem__(self, column: str, /) -> npt.NDArray[Any]: ...


@dataclass(frozen=True)
class ErrorSeries:
    """Estimate − reference at the estimate samples inside the reference's time span.

    ``index`` (n) the rows of the estimate compared (to pick its covariance rows);
    ``t_ns`` (n) their times; ``position`` (n×3, m) and ``velocity`` (n×3, m/s) NED;
    ``attitude`` (n×3, rad) the NED rotation vector δθ with q_est = exp(δθ) ⊗ q_ref;
    ``angle_rad`` (n) its norm, in [0, π]. ``origin_offset_m``: the constant NED offset
    (m) removed from ``position`` because the reference's origin is not the log's (None:
    nothing removed).
    """

    index: npt.NDArray[np.int64]
    t_ns: npt.NDArray[np.int64]
    position: F64
    velocity: F64
    attitude: F64
    angle_rad: F64
    origin_offset_m: tuple[float, float, float] | None = None

    def __len__(self) -> int:
        return len(self.t_ns)


def _stack(data: Columns, names: tuple[str, ...]) -> F64:
    return np.stack([np.asarray(data[c], dtype=np.float64) for c in names], axis=1)


def _rotations(q_wxyz: F64) -> Rotation:
    """scipy rotations of scalar-first body→NED quaternions (scipy wants scalar last)."""
    return Rotation.from_quat(q_wxyz[:, [1, 2, 3, 0]])


def _usable_reference(reference: Columns) -> tuple[npt.NDArray[np.int64], F64, F64, F64]:
    """(t_ns, p, v, q) of the reference rows with finite p, v, q and strictly increasing time."""
    t = np.asarray(reference["t_ns"], dtype=np.int64)
    p, v = _stack(reference, POSITION), _stack(reference, VELOCITY)
    q = _stack(reference, QUATERNION)
    keep = np.isfinite(p).all(axis=1) & np.isfinite(v).all(axis=1) & np.isfinite(q).all(axis=1)
    keep &= np.linalg.norm(q, axis=1) > 0.0
    if (~keep).any():
        log.info(
            "reference: %d of %d rows without a full finite state skipped", (~keep).sum(), len(t)
        )
    t, p, v, q = t[keep], p[keep], v[keep], q[keep]
    order = np.argsort(t, kind="stable")
    # Slerp needs strictly increasing times: of equal stamps keep the first row.
    _, first = np.unique(t[order], return_index=True)
    rows = order[first]
    return t[rows], p[rows], v[rows], q[rows]


def _empty_errors() -> ErrorSeries:
    z = np.zeros((0, 3))
    return ErrorSeries(np.zeros(0, np.int64), np.zeros(0, np.int64), z, z, z, np.zeros(0))


def errors_against(estimate: Columns, reference: Columns) -> ErrorSeries:
    """Errors of ``estimate`` (t_ns, pn..pd, vn..vd, qw..qz) against ``reference``.

    ``reference`` is a ``truth`` or ``onboard_estimate`` stream (or the same columns);
    rows without a finite position, velocity and attitude are skipped, as are estimate
    rows without one. The reference is interpolated onto the estimate times inside
    [first, last] reference time: linearly for position and velocity, by slerp for
    attitude. Times are differenced in int64 ns before conversion to float, so the
    interpolation weights keep ns resolution whatever the absolute time.
    """
    kind = getattr(reference, "kind", None)
    if kind is not None and kind not in REFERENCE_KINDS:
        raise ValueError(f"a reference must be a truth or onboard_estimate stream, not {kind}")
    t_ref, p_ref, v_ref, q_ref = _usable_reference(reference)
    t_est = np.asarray(estimate["t_ns"], dtype=np.int64)
    p_est, v_est = _stack(estimate, POSITION), _stack(estimate, VELOCITY)
    q_est = _stack(estimate, QUATERNION)
    if len(t_ref) == 0:
        return _empty_errors()
    finite = np.isfinite(p_est).all(1) & np.isfinite(v_est).all(1) & np.isfinite(q_est).all(1)
    finite &= np.linalg.norm(q_est, axis=1) > 0.0
    inside = (t_est >= t_ref[0]) & (t_est <= t_ref[-1]) & finite
    index = np.flatnonzero(inside).astype(np.int64)
    if len(index) == 0:
        return _empty_errors()
    x_ref = (t_ref - t_ref[0]).astype(np.float64)
    x_est = (t_est[index] - t_ref[0]).astype(np.float64)
    p_i = np.stack([np.interp(x_est, x_ref, p_ref[:, k]) for k in range(3)], axis=1)
    v_i = np.stack([np.interp(x_est, x_ref, v_ref[:, k]) for k in range(3)], axis=1)
    r_ref = _rotations(q_ref)
    r_i = Slerp(x_ref, r_ref)(x_est) if len(x_ref) > 1 else r_ref[np.zeros(len(index), int)]
    dtheta = np.asarray((_rotations(q_est[index]) * r_i.inv()).as_rotvec(), dtype=np.float64)
    position = p_est[index] - p_i
    offset = None
    if getattr(reference, "meta", {}).get(ONBOARD_ORIGIN_IS_LOG_ORIGIN) == "false":
        # The autopilot's own origin, which the log does not give: its positions differ
        # from ours by a constant the data alone fix (the mean difference), not an error.
        mean = position.mean(axis=0)
        position = position - mean
        offset = (float(mean[0]), float(mean[1]), float(mean[2]))
    return ErrorSeries(
        index=index,
        t_ns=t_est[index],
        position=position,
        origin_offset_m=offset,
        velocity=v_est[index] - v_i,
        attitude=dtheta,
        angle_rad=np.linalg.norm(dtheta, axis=1),
    )


# The figures of an error summary that depend on where the two positions are referred to:
# all of them on the origin, all but the horizontal one on the height datum.
POSITION_FIGURES: tuple[str, ...] = (
    "position_rms_m",
    "position_max_m",
    "horizontal_rms_m",
    "vertical_rms_m",
    "position_within_3sigma",
    "nees_position_mean",
)
HEIGHT_FIGURES: tuple[str, ...] = tuple(f for f in POSITION_FIGURES if f != "horizontal_rms_m")


def position_frame(stream: Any) -> str:
    """What is known of the frame of a stream's positions, by its meta: "known" (NED about
    the log origin), "horizontal" (the origin is known but the heights are on another
    datum: ``height_is_log_datum`` "false"), "unknown" (an autopilot's or a simulator's own
    origin that the log does not give: ``ned_origin_is_log_origin`` "false")."""
    meta = getattr(stream, "meta", {})
    if meta.get(ONBOARD_ORIGIN_IS_LOG_ORIGIN) == "false":
        return "unknown"
    return "horizontal" if meta.get(HEIGHT_IS_LOG_DATUM) == "false" else "known"


def not_comparable(summary: dict[str, Any], frame: str, why: str) -> dict[str, Any]:
    """``summary`` with the figures that ``frame`` (of :func:`position_frame`) does not
    support set to None and the reason under ``position``: where a frame is unknown a wrong
    number would look like an error, so none is given."""
    if frame == "known":
        return summary
    figures = POSITION_FIGURES if frame == "unknown" else HEIGHT_FIGURES
    out = {k: (None if k in figures else v) for k, v in summary.items()}
    out.pop("origin_offset_m", None)
    what = "position" if frame == "unknown" else "height"
    out["position"] = f"{what} not comparable: {why}"
    return out


def _rms(values: F64) -> float | None:
    return math.sqrt(float(np.mean(values))) if len(values) else None


def rms_summary(err: ErrorSeries) -> dict[str, Any]:
    """RMS of the 3-D error norms (m, m/s, deg), the horizontal and vertical position RMS (m),
    the largest position error (m) and the sample count; figures are None with no samples."""
    pos2 = np.sum(err.position**2, axis=1)
    n = len(err)
    att = _rms(err.angle_rad**2)
    return {
        "position_rms_m": _rms(pos2),
        "velocity_rms_mps": _rms(np.sum(err.velocity**2, axis=1)),
        "attitude_rms_deg": math.degrees(att) if att is not None else None,
        "position_max_m": math.sqrt(float(pos2.max())) if n else None,
        "horizontal_rms_m": _rms(np.sum(err.position[:, :2] ** 2, axis=1)),
        "vertical_rms_m": _rms(err.position[:, 2] ** 2),
        "samples": n,
        **({} if err.origin_offset_m is None else {"origin_offset_m": list(err.origin_offset_m)}),
    }


def _status_name(code: int) -> str:
    return STATUS_NAMES[code] if 0 <= code < len(STATUS_NAMES) else f"status_{code}"


def sensor_summary(innov: InnovationColumns) -> dict[str, Any]:
    """Update counts and NIS statistics of one sensor.

    ``updates`` records, ``accepted``, ``rejected`` (by a gate, wholly or in part:
    :func:`nav_tune.estimation.gate_rejected`, so a GPS fix whose height alone was rejected,
    or that reset the state, counts), ``rejected_by`` (the rejected records' count per
    status name: rejected_gate, rejected_vertical, rejected_horizontal, reset; those seen
    only), ``other`` (count per status name of the rest, those seen only), ``mean_nis`` over accepted updates and
    ``nis_95_fraction``: the fraction of accepted NIS below the chi-square 95 % quantile
    for ``nis_dof`` = the sensor's dimension (expected 0.95 for a consistent filter).
    Both are over accepted updates only, so a tight gate biases them (mean low, fraction
    high); the gate ratio of rejected updates is in the records. None with no update.
    """
    status = np.asarray(innov.status, dtype=np.int64)
    codes, counts = np.unique(status, return_counts=True)
    by_code = dict(zip(codes.tolist(), counts.tolist(), strict=True))
    dim = SENSOR_DIMS.get(innov.sensor)
    if dim is None:
        dim = int(np.asarray(innov.innovation).reshape(len(innov), -1).shape[1])
    nis = np.asarray(innov.nis, dtype=np.float64)[status == 0]
    rejected_by = {_status_name(c): k for c, k in sorted(by_code.items()) if c in GATE_REJECTED}
    return {
        "updates": len(status),
        "accepted": by_code.get(0, 0),
        "rejected": sum(rejected_by.values()),
        "rejected_by": rejected_by,
        "other": {
            _status_name(c): k
            for c, k in sorted(by_code.items())
            if c != ACCEPTED and c not in GATE_REJECTED
        },
        "mean_nis": float(np.mean(nis)) if len(nis) else None,
        "nis_dof": dim,
        "nis_95_fraction": float(np.mean(nis < chi2.ppf(0.95, dim))) if len(nis) else None,
    }


def _mean(values: F64 | npt.NDArray[np.bool_]) -> float | None:
    """The mean (of booleans: the fraction true), None when empty."""
    return float(np.mean(values)) if len(values) else None


def consistency(err: ErrorSeries, p_diag: F64, att_var: F64) -> dict[str, Any]:
    """How well the filter's own covariance covers its errors.

    ``p_diag`` (N×17) and ``att_var`` (N×3, about N, E, D) are the estimate's rows that
    ``err.index`` points into. ``<group>_within_3sigma``: the fraction of samples with
    every axis |e_i| ≤ 3σ_i; ``nees_<group>_mean``: the mean of Σ e_i²/σ_i² over the
    three axes (diagonal NEES, expected 3 for a consistent filter; correlations between
    axes ignored). None with no samples (or no finite σ).
    """
    p = np.asarray(p_diag, dtype=np.float64)[err.index]
    a = np.asarray(att_var, dtype=np.float64)[err.index]
    groups = {
        "position": (err.position, p[:, 0:3]),
        "velocity": (err.velocity, p[:, 3:6]),
        "attitude": (err.attitude, a),
    }
    out: dict[str, Any] = {}
    for name, (e, var) in groups.items():
        known = np.all(np.isfinite(var), axis=1)  # rows without σ (no marginals) don't count
        within = np.all(np.abs(e[known]) <= 3.0 * np.sqrt(var[known]), axis=1)
        out[f"{name}_within_3sigma"] = _mean(np.asarray(within, dtype=bool))
        with np.errstate(divide="ignore", invalid="ignore"):
            out[f"nees_{name}_mean"] = _mean(np.sum(e[known] ** 2 / var[known], axis=1))
    return out
