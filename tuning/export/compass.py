"""The compass calibration as each autopilot's absolute parameters: nav_tune's fit composed
with the calibration the log's field already had.

An autopilot corrects the raw field before it logs it, so nav_tune's fit (hard iron h, soft
iron S: :mod:`nav_tune.tuning.compass`, applied as field = S⁻¹·(reading − h),
:func:`nav_tune.replay.driver.calibrate_field`) is a correction ON TOP of the log's
calibration. The absolute parameters come from composing the two in the autopilot's own
correction order:

* **ArduPilot** (``AP_Compass_Backend::correct_field``, 4.x): the raw field r, already turned
  into the body frame (board and ``COMPASS_ORIENT`` rotations come first), becomes
  ``field = W·s·(r + o) + mot`` with o = ``COMPASS_OFS_*`` (added, mGauss), s =
  ``COMPASS_SCALE`` (0: no scaling), W the symmetric ``[[DIA_X, ODI_X, ODI_Y], [ODI_X, DIA_Y,
  ODI_Z], [ODI_Y, ODI_Z, DIA_Z]]`` (all DIA zero: I) and mot the motor compensation, added
  after the matrix. The DataFlash ``MAG`` message logs that field (``MagX..Z``).
  nav_tune's correction of it is S⁻¹·(field − h) = S⁻¹W·s·(r + o − (sW)⁻¹h) + S⁻¹·mot, so
  ``W' = S⁻¹·W`` and ``o' = o − (s·W)⁻¹·h``, s kept; the motor term would need S⁻¹·mot
  (its parameters are not written here: a warning says when S⁻¹ moves them). ArduPilot 3.x
  (the forum logs' 3.4.4) added the motor term before the matrix and had no scale: with
  ``COMPASS_MOTCT`` 0 and no ``COMPASS_SCALE`` the two orders are the same correction.
* **PX4** (``calibration::Magnetometer::Correct``): ``field = R·W·(r + comp·power − o)``, o =
  ``CAL_MAGn_XOFF..`` (subtracted, gauss), W the symmetric ``[[XSCALE, XODIAG, YODIAG],
  [XODIAG, YSCALE, ZODIAG], [YODIAG, ZODIAG, ZSCALE]]``, R the sensor → body rotation,
  applied last; ``vehicle_magnetometer`` logs that field. Composed: ``W' = Rᵀ·S⁻¹·R·W`` and
  ``o' = o + W⁻¹·Rᵀ·h``; the power compensation, applied before W, is unchanged.

W' is symmetric only when S⁻¹ and W commute; the autopilots take a symmetric matrix, so W'
is replaced by the symmetric positive-definite factor P of its polar decomposition W' = Q·P
(Q a rotation): P·x has the magnitude of W'·x exactly and its direction differs by Q, whose
angle (a second-order quantity, the commutator of two near-identity matrices) is reported
and warned about above :data:`ASYMMETRY_WARN_DEG`.

Where the log says nothing about its calibration (a simulation, a raw capture, or no log
given) the fit is exported as is — the same formulas with o = 0, W = I, s = 1, R = I — and a
warning in the file says so.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from scipy.linalg import polar
from scipy.spatial.transform import Rotation

from nav_tune.estimation import F64
from nav_tune.log import Log

MGAUSS_T: Final = 1e-7  # 1 mGauss in T
GAUSS_T: Final = 1e-4
# Below this the dropped rotation turns the heading by less than a tenth of a degree, far
# inside any compass's noise: said in the file, not warned about.
ASYMMETRY_WARN_DEG: Final = 0.1
_AXES: Final = "XYZ"


@dataclass(frozen=True)
class OnboardCompass:
    """The calibration the autopilot applied to the logged field (module docstring).

    ``autopilot``: ``"ArduPilot"`` | ``"PX4"``. ``offset_t``: o in T, in the autopilot's sign
    convention (ArduPilot adds it, PX4 subtracts it). ``matrix``: W. ``scale``: ArduPilot's
    s (PX4: 1). ``rotation``: PX4's R, sensor → body (ArduPilot: I, its rotation comes
    before the correction). ``motor``: ArduPilot's ``COMPASS_MOT_*`` as logged (mGauss per
    throttle or per A), for the warning only. ``source``: the parameters read, in words."""

    autopilot: str
    offset_t: F64
    matrix: F64
    source: str
    scale: float = 1.0
    rotation: F64 = field(default_factory=lambda: np.eye(3))
    motor: F64 = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class Composed:
    """The absolute calibration to export: ``offset_t`` (T, the autopilot's sign
    convention), ``matrix`` (symmetric), ``product`` (W' before it was made symmetric),
    ``dropped_rotation_deg`` (the polar factor left out) and the ``warnings`` the file
    carries."""

    offset_t: F64
    matrix: F64
    product: F64
    dropped_rotation_deg: float
    warnings: tuple[str, ...]


def identity(autopilot: str) -> OnboardCompass:
    """No calibration: what a raw reading had."""
    return OnboardCompass(autopilot, np.zeros(3), np.eye(3), "")


def symmetric_part(matrix: F64) -> tuple[F64, float]:
    """(P, angle of Q in degrees) of the polar decomposition ``matrix`` = Q·P."""
    q, p = polar(matrix, side="right")
    if np.linalg.det(q) < 0:  # an improper W' (a flipped axis) is no soft iron
        raise ValueError("composed soft-iron matrix has a negative determinant")
    angle = float(np.degrees(Rotation.from_matrix(q).magnitude()))
    return np.asarray(0.5 * (p + p.T), dtype=np.float64), angle


def compose(
    onboard: OnboardCompass | None, autopilot: str, hard_iron_t: F64, soft_iron: F64
) -> Composed:
    """nav_tune's ``hard_iron_t`` (T) and ``soft_iron`` (S) on top of ``onboard`` (None: the
    log's calibration is not known), as ``autopilot``'s absolute parameters."""
    warnings: list[str] = []
    if onboard is None:
        warnings.append(
            f"compass: the log's own {autopilot} calibration is not known (a simulation, a raw "
            "capture, or no --log given): the fit is exported as is, right only for readings "
            "that no autopilot had corrected"
        )
        onboard = identity(autopilot)
    h = np.asarray(hard_iron_t, dtype=np.float64)
    s_inv = np.linalg.inv(np.asarray(soft_iron, dtype=np.float64))
    w, r = onboard.matrix, onboard.rotation
    if autopilot == "ArduPilot":
        full = s_inv @ w
        offset = onboard.offset_t - np.linalg.solve(onboard.scale * w, h)
        moved = np.abs(s_inv @ onboard.motor - onboard.motor)
        if np.any(moved >= 0.5):  # mGauss: the parameter's increment is 1
            warnings.append(
                "compass: COMPASS_MOT_* are applied after the soft-iron matrix, so with the new "
                f"matrix they should be S⁻¹·mot = {np.round(s_inv @ onboard.motor, 1).tolist()} "
                "(not written here)"
            )
    else:
        full = r.T @ s_inv @ r @ w
        offset = onboard.offset_t + np.linalg.solve(w, r.T @ h)
    matrix, angle = symmetric_part(full)
    if angle > ASYMMETRY_WARN_DEG:
        warnings.append(
            f"compass: the composed soft-iron matrix is not symmetric; exported its symmetric "
            f"polar factor, which turns the corrected field by {angle:.2f}° (its magnitude is "
            "kept)"
        )
    return Composed(offset, matrix, full, angle, tuple(warnings))


# --- the autopilots' own corrections (module docstring), for checking the composition ---


def ardupilot_correct(raw_t: F64, onboard: OnboardCompass) -> F64:
    """ArduPilot's ``correct_field`` of raw body-frame readings (n × 3, T), motor term off."""
    return np.asarray(onboard.scale * (raw_t + onboard.offset_t) @ onboard.matrix.T)


def px4_correct(raw_t: F64, onboard: OnboardCompass) -> F64:
    """PX4's ``Magnetometer::Correct`` of raw sensor-frame readings (n × 3, T), power off."""
    return np.asarray((raw_t - onboard.offset_t) @ (onboard.rotation @ onboard.matrix).T)


def correct(raw_t: F64, onboard: OnboardCompass) -> F64:
    """``onboard``'s autopilot's correction of ``raw_t``."""
    fn = ardupilot_correct if onboard.autopilot == "ArduPilot" else px4_correct
    return fn(raw_t, onboard)


# --- the log's calibration --------------------------------------------------------------


def _vec(params: Mapping[str, Any], names: list[str], default: float) -> F64:
    return np.array([float(params.get(n, default)) for n in names], dtype=np.float64)


def _symmetric(diag: F64, off: F64) -> F64:
    """[[d0, o0, o1], [o0, d1, o2], [o1, o2, d2]]: both autopilots' element order."""
    return np.array(
        [[diag[0], off[0], off[1]], [off[0], diag[1], off[2]], [off[1], off[2], diag[2]]]
    )


def _ardupilot(params: Mapping[str, Any]) -> OnboardCompass | None:
    if not all(f"COMPASS_OFS_{a}" in params for a in _AXES):
        return None
    diag = _vec(params, [f"COMPASS_DIA_{a}" for a in _AXES], 0.0)
    if not diag.any():  # correct_field takes all-zero diagonals as 1
        diag = np.ones(3)
    off = _vec(params, [f"COMPASS_ODI_{a}" for a in _AXES], 0.0)
    scale = float(params.get("COMPASS_SCALE", 0.0))
    return OnboardCompass(
        "ArduPilot",
        _vec(params, [f"COMPASS_OFS_{a}" for a in _AXES], 0.0) * MGAUSS_T,
        _symmetric(diag, off),
        "the log's COMPASS_OFS_*, COMPASS_DIA_*, COMPASS_ODI_*, COMPASS_SCALE (MAG instance 0)",
        scale=scale if scale > 0 else 1.0,
        motor=_vec(params, [f"COMPASS_MOT_{a}" for a in _AXES], 0.0),
    )


def _px4_slot(params: Mapping[str, Any], device: str | None) -> int | None:
    """The CAL_MAGn slot of the logged magnetometer: its device id, else the one slot."""
    ids = {n: int(params[f"CAL_MAG{n}_ID"]) for n in range(4) if f"CAL_MAG{n}_ID" in params}
    if device is not None:
        match = [n for n, i in ids.items() if i != 0 and str(i) == device]
        return match[0] if match else None
    used = [n for n, i in ids.items() if i != 0]
    return used[0] if len(used) == 1 else None


def _px4_identity_rotation(params: Mapping[str, Any], n: int) -> bool:
    """R = I: an external sensor with ``CAL_MAGn_ROT`` 0, or an internal one (-1) on a board
    with no rotation (``SENS_BOARD_ROT`` 0, no level offsets ``SENS_BOARD_X/Y_OFF``)."""
    rot = int(params.get(f"CAL_MAG{n}_ROT", -1))
    if rot == 0:
        return True
    board = [float(params.get(k, 0.0)) for k in ("SENS_BOARD_X_OFF", "SENS_BOARD_Y_OFF")]
    return rot == -1 and int(params.get("SENS_BOARD_ROT", 0)) == 0 and not any(board)


def _px4(params: Mapping[str, Any], device: str | None) -> OnboardCompass | None:
    n = _px4_slot(params, device)
    if n != 0 or not _px4_identity_rotation(params, n):
        # Another slot's names, or a rotation this table does not carry: not composable here.
        return None
    p = f"CAL_MAG{n}_"
    return OnboardCompass(
        "PX4",
        _vec(params, [f"{p}{a}OFF" for a in _AXES], 0.0) * GAUSS_T,
        _symmetric(
            _vec(params, [f"{p}{a}SCALE" for a in _AXES], 1.0),
            _vec(params, [f"{p}{a}ODIAG" for a in _AXES], 0.0),
        ),
        f"the log's {p}XOFF.., {p}XSCALE.., {p}XODIAG.. (device {device or 'the one slot'})",
    )


def onboard_compass(log: Log, autopilot: str) -> OnboardCompass | None:
    """The calibration ``log``'s magnetometer stream already had, when the log is
    ``autopilot``'s and its parameters say (None otherwise: then the fit is exported as
    is). PX4: only slot 0 with no rotation (see :func:`_px4_identity_rotation`)."""
    vehicle = log.vehicle.get("autopilot")
    if not isinstance(vehicle, Mapping) or vehicle.get("type") != autopilot:
        return None
    params = log.metadata.get("parameters", {})
    if autopilot == "ArduPilot":
        return _ardupilot(params)
    device = log["mag"].meta.get("device_id") if "mag" in log else None
    return _px4(params, None if device is None else str(device))
