"""A Rerun recording (``.rrd``) of a log and its estimates: the flight in 3-D and every signal.

:func:`write_recording` is what ``nav-tune replay --rerun`` and ``nav-tune smooth --rerun``
call, and what a report or the demo calls in-process. The recording shows, as the thesis'
figure 14 does, the truth (a simulated log's ``truth`` stream) or the smoother's reference
beside the filter's estimate in one 3-D view, each vehicle a box of its own colour with its
body axes, and under it every signal against time:

* ``world`` — the local NED frame about the log origin (x north, y east, z down; declared
  with ``ViewCoordinates``). Under it one entity per trajectory — ``truth``, ``reference``,
  ``estimate``, ``onboard`` (the autopilot's own, ``onboard_estimate``) — each with
  ``path`` (the whole trajectory, static), ``body`` (a ``Transform3D`` per row: translation
  = position NED, m; rotation = the body→NED quaternion; the body frame FRD, drawn as axes
  and a box) and, for an estimate with a covariance, ``position_3sigma``: ``Ellipsoids3D``
  of the position covariance at :data:`ELLIPSOID_SIGMA` σ, decimated to ``ellipsoid_rate_hz``
  (display only: every other entity keeps every row). ``world/<gps stream>`` holds the GPS
  fixes (``Points3D``, the antenna position NED, one row per fix).
* ``sensors/<stream>/<column>`` — every numeric column of every sensor stream of the log
  (IMU, GPS, magnetometer, barometer, sonar, radar, the onboard filter's innovations…) as
  ``Scalars``, in the column's SI unit (named in the series name); a column that is all
  NaN (a σ the receiver does not report) is left out.
* ``innovation/<estimate>/<sensor>/<i>`` — each innovation component as three scalars per
  update: the innovation, +√S and −√S (S the innovation covariance's diagonal element, the
  sensor's unit); ``…/<sensor>/accepted`` 1 for an applied update, 0 otherwise, and
  ``…/<sensor>/nis`` the normalised innovation squared.

One timeline, :data:`TIMELINE`: the log's own ``t_ns`` (int64 ns, host receive time), as a
timestamp; the estimate's rows are on it through the estimate file's time conversion
(:func:`nav_tune.estimatefile.estimate_stream`). Everything is sent with
``send_columns`` (a row-by-row ``log`` of a 10-minute 100 Hz flight would take minutes), and
the content is a function of the inputs only: no wall-clock time is recorded (the recording
properties are not sent), though the file's bytes differ between runs (Rerun's row ids and
the recording id are unique by design).

The estimate's covariance is its diagonal (what the estimate file keeps), so its ellipsoids
are aligned with N, E, D; :func:`covariance_ellipsoids` takes full 3×3 covariances and
orients the ellipsoids along their eigenvectors.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import numpy.typing as npt
import rerun as rr
from rerun.error_utils import catch_and_log_exceptions
from scipy.spatial.transform import Rotation

from nav_tune.atomic import atomic_path
from nav_tune.errors import NavTuneError
from nav_tune.estimatefile import estimate_stream, innovation_stream
from nav_tune.estimation import ReplayResult
from nav_tune.log import KINDS, Log, Stream
from nav_tune.metrics import position_frame

logger = logging.getLogger(__name__)

TIMELINE: Final = "log_t_ns"
APPLICATION_ID: Final = "nav_tune"
ELLIPSOID_SIGMA: Final = 3.0
DEFAULT_ELLIPSOID_RATE_HZ: Final = 1.0
# Drawn in the body frame FRD: the axes (m) and a box about the size of the thesis' R-Max
# (3.6 m long), so that two vehicles side by side are told apart by colour as in figure 14.
AXIS_LENGTH_M: Final = 2.0
VEHICLE_HALF_SIZE_M: Final = (1.8, 0.4, 0.5)
GPS_POINT_RADIUS_M: Final = 0.3
# RGB of each trajectory: truth green, reference blue, estimate orange, onboard grey.
COLORS: Final = {
    "truth": (40, 180, 60),
    "reference": (50, 110, 230),
    "estimate": (245, 140, 20),
    "onboard": (150, 150, 150),
}
GPS_COLOR: Final = (220, 40, 200)
# Streams drawn as trajectories (or written by nav_tune itself), not as sensor scalars.
_NOT_SENSORS: Final = ("truth", "onboard_estimate", "estimate", "innovation")
_NOT_SIGNALS: Final = ("t_ns", "sensor_time_ns")  # the time, and the sensor's own time tag
_POSITION: Final = ("pn_m", "pe_m", "pd_m")
_QUATERNION: Final = ("qw", "qx", "qy", "qz")

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class Trajectory:
    """One vehicle's motion to draw: ``t_ns`` (n, int64 ns on the log's clock), ``position``
    (n×3, NED about the log origin, m), ``quaternion`` (n×4, body→NED, Hamilton, scalar
    first) and ``position_cov`` (n×3×3, m², NED) or None when it has none."""

    name: str
    t_ns: I64
    position: F64
    quaternion: F64
    position_cov: F64 | None = None


def write_recording(
    path: Path,
    *,
    log: Log,
    estimate: ReplayResult | None = None,
    reference: ReplayResult | None = None,
    ellipsoid_rate_hz: float = DEFAULT_ELLIPSOID_RATE_HZ,
    recording_name: str | None = None,
) -> None:
    """Write the Rerun recording of ``log`` and its ``estimate`` (the EKF's) and/or
    ``reference`` (the smoother's) to ``path`` (the module doc lists the entities).

    Written atomically: recorded into a temporary file beside ``path`` and renamed into
    place once complete (an unwritable ``path`` is a :class:`~nav_tune.errors.NavTuneError`
    before any work). ``ellipsoid_rate_hz`` thins the covariance ellipsoids for display.
    ``recording_name`` names the recording in the viewer (none by default: the content
    depends on the inputs only, never on where it is written).
    """
    if not ellipsoid_rate_hz > 0:
        raise ValueError(f"ellipsoid_rate_hz must be > 0, got {ellipsoid_rate_hz}")
    with atomic_path(path) as tmp, _recording(tmp) as rec:
        if recording_name is not None:
            rec.send_recording_name(recording_name)
        _write_world(rec)
        for trajectory in trajectories(log, estimate=estimate, reference=reference):
            _write_trajectory(rec, trajectory, ellipsoid_rate_hz)
        for stream in log:
            if stream.kind == "gps_position":
                _write_gps_fixes(rec, stream)
            if stream.kind not in _NOT_SENSORS:
                _write_signals(rec, stream)
        for name, result in (("estimate", estimate), ("reference", reference)):
            if result is not None:
                _write_innovations(rec, name, result)


@contextlib.contextmanager
def _recording(tmp: Path) -> Iterator[rr.RecordingStream]:
    """A recording stream saving to ``tmp``, in Rerun's strict mode (a misuse raises instead
    of becoming a warning and a silently missing entity), closed with its footer written."""
    # No recording properties: they hold the wall-clock start time, and the content must
    # depend on the inputs only.
    rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
    if not rr.is_enabled(rec):  # it would write a file holding nothing
        raise NavTuneError(
            "cannot write a Rerun recording: the environment variable RERUN switches "
            f"rerun-sdk off (RERUN={os.environ.get('RERUN', '')!r}); unset it"
        )
    rec.save(tmp)
    try:
        with catch_and_log_exceptions(strict=True):
            yield rec
        rec.flush()
    finally:
        rec.disconnect()  # closes the file sink: the footer is written, the file complete


def _time(t_ns: I64) -> list[rr.TimeColumn]:
    # datetime64[ns] keeps every nanosecond; an integer would be read as seconds.
    return [
        rr.TimeColumn(TIMELINE, timestamp=np.asarray(t_ns, dtype=np.int64).astype("datetime64[ns]"))
    ]


def _write_world(rec: rr.RecordingStream) -> None:
    # NED has FRD's axes: x north (forward), y east (right), z down; the viewer's up is −z.
    rec.log("world", rr.ViewCoordinates.FRD, static=True)


def _xyzw(q_wxyz: F64) -> F64:
    """Rerun's quaternion order (x, y, z, w) from nav_tune's scalar-first one."""
    return np.ascontiguousarray(q_wxyz[:, [1, 2, 3, 0]])


def _finite_rows(*arrays: F64) -> npt.NDArray[np.bool_]:
    """The rows (first axis) where every one of ``arrays`` is finite."""
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a.reshape(len(a), -1)).all(axis=1)
    return ok


def decimate(t_ns: I64, rate_hz: float) -> npt.NDArray[np.intp]:
    """Indices of the first row in each 1/``rate_hz`` period from ``t_ns[0]`` (rows sorted
    by time): the rows a display at ``rate_hz`` keeps."""
    if len(t_ns) == 0:
        return np.zeros(0, dtype=np.intp)
    period_ns = 1e9 / rate_hz
    bins = np.floor((t_ns - t_ns[0]) / period_ns).astype(np.int64)
    return np.flatnonzero(np.r_[True, np.diff(bins) > 0])


def covariance_ellipsoids(cov: F64, sigma: float = ELLIPSOID_SIGMA) -> tuple[F64, F64]:
    """Half-sizes (n×3, m) and orientations (n×4 quaternions x, y, z, w, ellipsoid → NED)
    of the ``sigma``-σ ellipsoids of position covariances ``cov`` (n×3×3, m², NED).

    Half-size k is ``sigma · √λ_k`` along eigenvector k (λ_k ≥ 0 the eigenvalues; a
    rounding-negative one counts as 0). The eigenvector matrix is made a proper rotation
    (determinant +1) by flipping its last axis where needed, which leaves the ellipsoid as
    it is.
    """
    eigenvalues, vectors = np.linalg.eigh(cov)
    flip = np.linalg.det(vectors) < 0
    vectors[flip, :, 2] *= -1
    half_sizes = sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))
    return half_sizes, Rotation.from_matrix(vectors).as_quat()


def _from_result(name: str, result: ReplayResult) -> Trajectory:
    """An estimate's trajectory, its times as the estimate file writes them."""
    stream = estimate_stream(result)
    var = np.stack([stream[f"var_{c}"] for c in _POSITION], axis=1)
    cov = np.zeros((len(var), 3, 3))
    cov[:, [0, 1, 2], [0, 1, 2]] = var  # the diagonal is all an estimate keeps
    return Trajectory(
        name,
        stream.t_ns,
        np.stack([stream[c] for c in _POSITION], axis=1),
        np.stack([stream[c] for c in _QUATERNION], axis=1),
        cov,
    )


def _from_stream(name: str, stream: Stream) -> Trajectory:
    """A truth or onboard-estimate stream's trajectory (no covariance drawn)."""
    if position_frame(stream) == "unknown":
        logger.warning(
            "%s: positions are about the %s's own origin, which the log does not place: "
            "drawn as they are, an unknown offset from the others",
            stream.name,
            "simulator" if stream.kind == "truth" else "autopilot",
        )
    return Trajectory(
        name,
        stream.t_ns,
        np.stack([stream[c] for c in _POSITION], axis=1),
        np.stack([stream[c] for c in _QUATERNION], axis=1),
    )


def trajectories(
    log: Log, *, estimate: ReplayResult | None = None, reference: ReplayResult | None = None
) -> list[Trajectory]:
    """What the 3-D view draws, in order: the log's truth, the reference, the estimate, the
    onboard estimate (the first instance) — those there are."""
    out: list[Trajectory] = []
    if "truth" in log:
        out.append(_from_stream("truth", log["truth"]))
    if reference is not None:
        out.append(_from_result("reference", reference))
    if estimate is not None:
        out.append(_from_result("estimate", estimate))
    if "onboard_estimate" in log:
        out.append(_from_stream("onboard", log["onboard_estimate"]))
    return out


def _write_trajectory(rec: rr.RecordingStream, traj: Trajectory, ellipsoid_rate_hz: float) -> None:
    ok = _finite_rows(traj.position, traj.quaternion)  # rows before an initialisation are NaN
    t_ns, position, quaternion = traj.t_ns[ok], traj.position[ok], traj.quaternion[ok]
    root = f"world/{traj.name}"
    color = COLORS[traj.name]
    rec.log(f"{root}/path", rr.LineStrips3D([position], colors=[color]), static=True)
    body = f"{root}/body"
    # FRD body axes; the transform maps body coordinates into its parent, NED.
    rec.log(body, rr.ViewCoordinates.FRD, rr.TransformAxes3D(AXIS_LENGTH_M), static=True)
    box = rr.Boxes3D(half_sizes=[VEHICLE_HALF_SIZE_M], colors=[color])
    rec.log(f"{body}/vehicle", box, static=True)
    norm = np.linalg.norm(quaternion, axis=1, keepdims=True)
    rec.send_columns(
        body,
        indexes=_time(t_ns),
        columns=rr.Transform3D.columns(translation=position, quaternion=_xyzw(quaternion / norm)),
    )
    if traj.position_cov is not None:
        cov = traj.position_cov[ok]
        kept = np.flatnonzero(_finite_rows(cov))
        kept = kept[decimate(t_ns[kept], ellipsoid_rate_hz)]
        entity = f"{root}/position_3sigma"
        _write_ellipsoids(rec, entity, color, t_ns[kept], centers=position[kept], cov=cov[kept])


def _write_ellipsoids(
    rec: rr.RecordingStream,
    entity: str,
    color: tuple[int, int, int],
    t_ns: I64,
    *,
    centers: F64,
    cov: F64,
) -> None:
    """The :data:`ELLIPSOID_SIGMA`-σ ellipsoids of position covariances ``cov`` (n×3×3, m²,
    NED) about ``centers`` (n×3, m, NED)."""
    half_sizes, quaternions = covariance_ellipsoids(cov)
    style = rr.Ellipsoids3D.from_fields(colors=[color], line_radii=[0.02])
    rec.log(entity, style, static=True)
    rec.send_columns(
        entity,
        indexes=_time(t_ns),
        columns=rr.Ellipsoids3D.columns(
            centers=centers, half_sizes=half_sizes, quaternions=quaternions
        ),
    )


def _write_gps_fixes(rec: rr.RecordingStream, stream: Stream) -> None:
    """The fixes of one GPS stream as points, the antenna position NED (every fix, even one
    with a NaN coordinate, so that the rows are the stream's samples)."""
    entity = f"world/{stream.name}"
    rec.log(
        entity, rr.Points3D.from_fields(colors=[GPS_COLOR], radii=[GPS_POINT_RADIUS_M]), static=True
    )
    positions = np.stack([stream[c] for c in _POSITION], axis=1)
    rec.send_columns(
        entity, indexes=_time(stream.t_ns), columns=rr.Points3D.columns(positions=positions)
    )


def _signal_columns(stream: Stream) -> list[tuple[str, str]]:
    """(column, unit) of each signal of ``stream``: every column but its times."""
    units = {c.name: c.unit for c in KINDS[stream.kind]}
    return [(name, units[name]) for name in stream.columns if name not in _NOT_SIGNALS]


def _write_scalars(
    rec: rr.RecordingStream, entity: str, t_ns: I64, values: F64, names: Sequence[str]
) -> None:
    """``values`` (n×k) as k scalars per row on ``entity``, series named ``names``."""
    rec.log(entity, rr.SeriesLines(names=list(names)), static=True)
    rec.send_columns(entity, indexes=_time(t_ns), columns=rr.Scalars.columns(scalars=values))


def _write_signals(rec: rr.RecordingStream, stream: Stream) -> None:
    """Each signal column of ``stream`` as a scalar series; one without a single value (a
    σ the receiver does not report: all NaN) is left out, an empty plot says nothing."""
    for column, unit in _signal_columns(stream):
        values = np.asarray(stream[column], dtype=np.float64).reshape(-1, 1)
        if np.isnan(values).all():
            continue
        entity = f"sensors/{stream.name}/{column}"
        _write_scalars(rec, entity, stream.t_ns, values, [f"{column} [{unit}]"])


def _write_innovations(rec: rr.RecordingStream, name: str, result: ReplayResult) -> None:
    """Every innovation record of ``result``, its times as the estimate file writes them."""
    for sensor, innov in sorted(result.innovations.items()):
        if not len(innov):
            continue
        stream = innovation_stream(innov, result.t0_ns)
        root = f"innovation/{name}/{sensor}"
        dim = int(stream.meta["dim"])
        for i in range(dim):
            y = stream[f"innovation_{i}"]
            sqrt_s = np.sqrt(np.clip(stream[f"s_{i}{i}"], 0.0, None))
            values = np.stack([y, sqrt_s, -sqrt_s], axis=1)
            _write_scalars(rec, f"{root}/{i}", stream.t_ns, values, ["innovation", "+√S", "−√S"])
        accepted = stream["accepted"].astype(np.float64).reshape(-1, 1)
        _write_scalars(rec, f"{root}/accepted", stream.t_ns, accepted, ["accepted"])
        _write_scalars(rec, f"{root}/nis", stream.t_ns, stream["nis"].reshape(-1, 1), ["NIS"])
