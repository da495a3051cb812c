"""The data that goes into and comes out of an estimator, as plain NumPy columns.

Every estimator of a log reads and writes these: both replay engines — the C++ batch
driver (:mod:`nav_tune.replay.driver`) and the numpy oracle (:mod:`nav_tune.replay.oracle`)
— take a :class:`ReplayInputs` and an :class:`InitialState` and return a
:class:`ReplayResult`, so their outputs can be compared element by element; the smoother
(:mod:`nav_tune.smoother`) builds its graph from the same inputs and returns its smoothed
trajectory in the same :class:`ReplayResult` shape; the metrics (:mod:`nav_tune.metrics`),
the estimate file (:mod:`nav_tune.estimatefile`) and tuning read them. They live in the
core package, not in a stage, because every stage that estimates imports them (DESIGN.md:
a stage imports only from the stages above it).

Times are float64 seconds from ``ReplayInputs.t0_ns`` (the filter's clock, DESIGN.md:
"float64 seconds from the log start"); each measurement time is its arrival (host
receive) time, and the filter subtracts the configured latency itself. Frames and
units as :mod:`nav_tune.log`: NED about the log origin, body FRD, SI.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from nav_tune import aiding

F64 = npt.NDArray[np.float64]

NUM_STATES: Final = 17
# State order of the thesis' eq. 1 (cpp/include/nav_tune/ekf/state.hpp).
STATE_NAMES: Final = (
    "pn_m", "pe_m", "pd_m",
    "vn_mps", "ve_mps", "vd_mps",
    "qw", "qx", "qy", "qz",
    "accel_bias_x_mps2", "accel_bias_y_mps2", "accel_bias_z_mps2",
    "gyro_bias_x_radps", "gyro_bias_y_radps", "gyro_bias_z_radps",
    "terrain_m",
)  # fmt: skip

# Sensor names by id of the innovation records, and their innovation dimensions: aliases
# derived from the aid-source table (nav_tune.aiding), which fixes their order.
SENSORS: Final = aiding.NAMES
SENSOR_DIMS: Final = {row.name: row.dim for row in aiding.AID_SOURCES}

# When a replay fuses each measurement ([replay] fusion_order; replay.hpp's FusionOrder):
# on arrival, as the flight code must, or right after the state passes its validity time.
FUSION_ORDERS: Final = ("arrival", "validity")

# UpdateStatus of innovation.hpp, by code.
STATUS_NAMES: Final = (
    "accepted",
    "rejected_gate",
    "out_of_range",
    "no_history",
    "not_initialised",
    "degenerate",
    "disabled",
    "started_offset",
    "rejected_vertical",
    "rejected_horizontal",
    "reset",
)
ACCEPTED: Final = STATUS_NAMES.index("accepted")
REJECTED_GATE: Final = STATUS_NAMES.index("rejected_gate")
# The split GPS position gate (aiding.Gate): one group rejected, the other fused.
REJECTED_VERTICAL: Final = STATUS_NAMES.index("rejected_vertical")
REJECTED_HORIZONTAL: Final = STATUS_NAMES.index("rejected_horizontal")
# Rejected after [gps] reset_timeout_s without a fusion: the state reset to the measurement.
RESET: Final = STATUS_NAMES.index("reset")
# Every status in which a gate rejected the measurement or some of its rows.
GATE_REJECTED: Final = (REJECTED_GATE, REJECTED_VERTICAL, REJECTED_HORIZONTAL, RESET)


def gate_rejected(status: npt.NDArray[np.uint8]) -> npt.NDArray[np.bool_]:
    """Which records a gate rejected, wholly or in part (:data:`GATE_REJECTED`)."""
    return np.isin(status, GATE_REJECTED)


def gate_ratios(
    row: aiding.AidSource, innovation: F64, s: F64, thresholds: tuple[float, ...]
) -> F64:
    """Gate ratios as the filter forms them (fusion.hpp): per record the largest, over
    ``row``'s gates, of the NIS of the gate's rows (their block of ``s``) over its χ²
    ``thresholds`` (one per gate, in ``row.gates`` order). ``innovation`` (n×dim) and
    ``s`` (n×dim×dim) in the sensor's units; dimensionless result (n)."""
    out = np.zeros(len(innovation))
    for gate, threshold in zip(row.gates, thresholds, strict=True):
        rows = list(gate.rows)
        y = innovation[:, rows]
        block = s[:, rows][:, :, rows]
        nis = np.einsum("ni,nij,nj->n", y, np.linalg.inv(block), y) if len(y) else out
        out = np.maximum(out, nis / threshold)
    return out


def _empty(n: int = 0) -> F64:
    return np.zeros(n, dtype=np.float64)


@dataclass
class ImuColumns:
    """IMU samples: specific force (m/s²) and rate (rad/s), body FRD."""

    t_s: F64 = field(default_factory=_empty)
    accel: tuple[F64, F64, F64] = (_empty(), _empty(), _empty())
    gyro: tuple[F64, F64, F64] = (_empty(), _empty(), _empty())

    @property
    def rate_hz(self) -> float:
        """Mean sample rate, Hz: (samples − 1) / their span (0 when undefined)."""
        t = self.t_s
        return (len(t) - 1) / float(t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0


@dataclass
class Vector3Columns:
    """A 3-vector measurement with an optional receiver-reported 1σ per axis (NaN: none).

    GPS position: antenna position NED, m; GPS velocity: antenna velocity NED, m/s;
    magnetometer: field in sensor axes, T (sigma unused, NaN).
    """

    t_s: F64 = field(default_factory=_empty)
    value: tuple[F64, F64, F64] = (_empty(), _empty(), _empty())
    sigma: tuple[F64, F64, F64] = (_empty(), _empty(), _empty())


@dataclass
class RangeColumns:
    """Range altimeter readings: range along the sensor axis, m, and the valid-echo flag."""

    t_s: F64 = field(default_factory=_empty)
    range_m: F64 = field(default_factory=_empty)
    valid: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, dtype=bool))


@dataclass
class ScalarColumns:
    """One value per sample: the barometer's static pressure, Pa."""

    t_s: F64 = field(default_factory=_empty)
    value: F64 = field(default_factory=_empty)


AidColumns = Vector3Columns | RangeColumns | ScalarColumns

# The columns type of each aid-source layout (nav_tune.aiding.Layout).
_LAYOUT_COLUMNS: Final[dict[str, type[AidColumns]]] = {
    "vector3": Vector3Columns,
    "range": RangeColumns,
    "scalar": ScalarColumns,
}


@dataclass
class ReplayInputs:
    """Every measurement a replay consumes, each stream sorted by time.

    One attribute per aid source of :data:`nav_tune.aiding.AID_SOURCES`, named as its row,
    of the row's layout (``vector3``: :class:`Vector3Columns`, ``range``:
    :class:`RangeColumns`); typed attributes rather than a dict so that code about one
    sensor (the magnetometer calibration, the terrain guess) reads it by name.
    """

    t0_ns: int
    imu: ImuColumns
    gps_position: Vector3Columns = field(default_factory=Vector3Columns)
    gps_velocity: Vector3Columns = field(default_factory=Vector3Columns)
    mag: Vector3Columns = field(default_factory=Vector3Columns)
    sonar: RangeColumns = field(default_factory=RangeColumns)
    radar: RangeColumns = field(default_factory=RangeColumns)
    baro: ScalarColumns = field(default_factory=ScalarColumns)
    # What the log holds that these inputs leave out, in words with the count and the
    # reason (a stream whose every sample is unusable, a disabled sensor): the summary's
    # warnings, so that nothing is dropped silently.
    unused: list[str] = field(default_factory=list)
    # Which IMU stream feeds the replay and why (the summary's ``imu_stream``), and, when it
    # is too slow for a faithful replay, the log setting that would fix that (a warning).
    imu_stream: dict[str, Any] = field(default_factory=dict)
    imu_fix: str = ""

    @classmethod
    def of(cls, t0_ns: int, imu: ImuColumns, aids: Mapping[str, AidColumns]) -> ReplayInputs:
        """Inputs from the columns of every aid source by row name (TypeError: a source
        missing, unknown, or not of its row's layout)."""
        if set(aids) != set(aiding.NAMES):
            raise TypeError(f"aid sources {sorted(aids)}, expected {sorted(aiding.NAMES)}")
        inputs = cls(t0_ns, imu)
        for row in aiding.AID_SOURCES:
            columns = aids[row.name]
            if not isinstance(columns, _LAYOUT_COLUMNS[row.layout]):
                raise TypeError(f"{row.name}: {row.layout} columns expected")
            setattr(inputs, row.name, columns)
        return inputs

    def aid(self, name: str) -> AidColumns:
        """The columns of aid source ``name`` (a row name of the aid-source table)."""
        columns: AidColumns = getattr(self, aiding.aid_source(name).name)
        return columns


@dataclass
class InitialState:
    """How the filter starts.

    ``mode == "static"``: accumulate IMU, magnetometer, GPS position and sonar samples
    from the first IMU sample for ``static_duration_s`` (and longer, until every
    sensor alignment needs has given one sample), then align (thesis §3.2.4) at that
    IMU sample. ``mode == "given"``: start at ``t_s`` from ``x`` (17) and ``p``
    (17×17); IMU samples before ``t_s`` are skipped.

    ``source`` names the start as ``[init] mode`` does (``static``, ``onboard`` or
    ``truth``; ``gps_velocity`` for the fallback that takes the heading from the GPS
    course; empty for a state built by hand) and ``chosen_by_auto`` says whether
    ``mode = "auto"`` picked it: what the summaries tell the user.
    """

    mode: str = "static"
    static_duration_s: float = 5.0
    t_s: float = 0.0
    x: F64 = field(default_factory=lambda: np.zeros(NUM_STATES))
    p: F64 = field(default_factory=lambda: np.zeros((NUM_STATES, NUM_STATES)))
    source: str = ""
    chosen_by_auto: bool = False
    # Why the start is not the one ``[init] mode`` asked for (the onboard estimate could not
    # give a state, so a fallback was taken); empty when it is.
    fallback: str = ""


@dataclass
class InnovationColumns:
    """Every update of one sensor, accepted or not (the record of DESIGN.md).

    ``innovation`` (n×dim) = z − h(x̂ at valid time); ``s`` and ``r`` (n×dim×dim) the
    innovation and measurement covariances; ``nis`` = yᵀS⁻¹y; ``gate_ratio`` = NIS /
    threshold; ``status`` codes of :data:`STATUS_NAMES`. Units of the sensor (m, m/s,
    rad for the heading, m for ranges and the barometer's height).
    """

    sensor: str
    t_s: F64
    valid_t_s: F64
    status: npt.NDArray[np.uint8]
    nis: F64
    gate_ratio: F64
    innovation: F64
    s: F64
    r: F64

    @property
    def accepted(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.status == 0)

    def __len__(self) -> int:
        return len(self.t_s)


@dataclass
class ReplayResult:
    """What a replay produced.

    ``t_s`` (n) the time of each estimate row (an IMU sample time); ``x`` (n×17) the state
    right after propagating to that sample, in :data:`STATE_NAMES` order; ``p_diag``
    (n×17) the covariance diagonal at that moment (in the 20 Hz covariance mode, the P
    of the last covariance propagation or update). ``innovations`` by sensor name.
    ``init_t_s`` is when the filter initialised (NaN: never). ``source_states``: what the
    aid sources keep beside the 17 states at the end, by sensor name — the barometer's
    ``offset_m`` (pressure height − height above the origin, m), ``offset_var_m2`` and
    ``started`` (1.0 once its first reading set the offset).
    """

    t0_ns: int
    t_s: F64
    x: F64
    p_diag: F64
    att_var: F64
    innovations: dict[str, InnovationColumns]
    init_t_s: float
    imu_samples: int  # IMU samples propagated (after initialisation)
    final_p: F64 = field(default_factory=lambda: np.zeros((NUM_STATES, NUM_STATES)))
    source_states: dict[str, dict[str, float]] = field(default_factory=dict)
