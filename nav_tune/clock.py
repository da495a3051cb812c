"""Clock alignment: map a sensor's own time tags onto host receive time.

Model: ``host = offset + (1 + drift) · (sensor − sensor₀)`` plus a transport
delay that varies from sample to sample (serial buffering, USB polling,
scheduling), occasionally by a lot. The fit is robust (soft-L1 loss, scale
from the median absolute deviation) so that those outliers do not pull it; the
residual spread it reports is the jitter a filter sees when it uses host time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from nav_tune.errors import NavTuneError

_MAD_TO_SIGMA = 1.4826
_IRLS_MAX_ITERATIONS = 200
_IRLS_TOLERANCE = 1e-12  # of the residual scale: sub-picosecond for any real clock


@dataclass(frozen=True)
class ClockFit:
    """A fitted sensor→host clock map.

    ``offset_ns``: host time at sensor time ``sensor_ref_ns``; ``drift``:
    dimensionless rate error (1e-6 = 1 ppm, host runs faster); ``jitter_ns``:
    robust 1σ of the residuals; ``outliers``: residuals beyond 5 jitter.
    """

    sensor_ref_ns: int
    offset_ns: float
    drift: float
    jitter_ns: float
    outliers: int
    samples: int

    def to_host(self, sensor_ns: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """Host time (ns) of sensor time tags ``sensor_ns``."""
        dt = (sensor_ns - self.sensor_ref_ns).astype(np.float64)
        return np.round(self.offset_ns + (1.0 + self.drift) * dt).astype(np.int64)

    def as_dict(self) -> dict[str, float | int]:
        return {
            "offset_s": self.offset_ns * 1e-9,
            "drift_ppm": self.drift * 1e6,
            "jitter_ms": self.jitter_ns * 1e-6,
            "outliers": self.outliers,
            "samples": self.samples,
        }


def fit_clock(sensor_ns: npt.NDArray[np.int64], host_ns: npt.NDArray[np.int64]) -> ClockFit:
    """Robust offset + drift fit of host time against sensor time (both int64 ns)."""
    sensor_ns = np.asarray(sensor_ns, dtype=np.int64)
    host_ns = np.asarray(host_ns, dtype=np.int64)
    if sensor_ns.shape != host_ns.shape or sensor_ns.ndim != 1:
        raise NavTuneError("clock fit needs two equal-length 1-D time arrays")
    if len(sensor_ns) < 3:
        raise NavTuneError(f"clock fit needs at least 3 samples, got {len(sensor_ns)}")
    ref_sensor, ref_host = int(sensor_ns[0]), int(host_ns[0])
    # Work in seconds relative to the first sample: keeps float64 exact to ~ns.
    x = (sensor_ns - ref_sensor).astype(np.float64) * 1e-9
    y = (host_ns - ref_host).astype(np.float64) * 1e-9
    if np.ptp(x) <= 0:
        raise NavTuneError("clock fit needs sensor time tags that advance")
    slope, intercept = np.polyfit(x, y, 1)
    resid = y - (intercept + slope * x)
    scale = max(_MAD_TO_SIGMA * float(np.median(np.abs(resid - np.median(resid)))), 1e-9)

    offset_s, drift = _soft_l1_line(x, y, scale, intercept, slope - 1.0)
    resid = y - (offset_s + (1.0 + drift) * x)
    jitter = _MAD_TO_SIGMA * float(np.median(np.abs(resid - np.median(resid))))
    outliers = int(np.count_nonzero(np.abs(resid) > 5 * max(jitter, 1e-9)))
    return ClockFit(
        sensor_ref_ns=ref_sensor,
        offset_ns=ref_host + offset_s * 1e9,
        drift=drift,
        jitter_ns=jitter * 1e9,
        outliers=outliers,
        samples=len(x),
    )


def _soft_l1_line(
    x: npt.NDArray[np.float64], y: npt.NDArray[np.float64], scale: float, a0: float, b0: float
) -> tuple[float, float]:
    """(a, b) minimising Σ ρ((a + (1 + b)·x − y) / scale), ρ(r) = 2(√(1 + r²) − 1).

    Written by hand rather than with scipy.optimize.least_squares (which this replaced,
    to the same optimum: mapped host times agree to the nanosecond on every recorded log
    in ../shared/data) because importing scipy.optimize cost 1.7 s of every command's
    start-up on a 2-core machine, for one two-parameter fit. The loss is convex, so
    iteratively reweighted least squares (weights ρ'(r)/r = 1/√(1 + r²)) converges to
    its one minimum from the plain least-squares start.
    """
    design = np.stack([np.ones_like(x), x], axis=1)
    target = y - x
    a, b = a0, b0
    tol_a, tol_b = _IRLS_TOLERANCE * scale, _IRLS_TOLERANCE * scale / max(float(np.ptp(x)), 1e-9)
    for _ in range(_IRLS_MAX_ITERATIONS):
        r = (a + (1.0 + b) * x - y) / scale
        root_w = (1.0 + r * r) ** -0.25
        (a_new, b_new), *_ = np.linalg.lstsq(design * root_w[:, None], target * root_w, rcond=None)
        done = abs(a_new - a) <= tol_a and abs(b_new - b) <= tol_b
        a, b = float(a_new), float(b_new)
        if done:
            break
    return a, b
