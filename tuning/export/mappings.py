"""The parameter mappings: one table per autopilot of configuration key → autopilot parameter.

Each :class:`Row` names the autopilot parameter (by the first version that has the name),
the configuration elements it is computed from, the conversion both ways, the parameter's
unit and documented range, and the source of those facts. :func:`evaluate` turns a
:class:`~nav_tune.tuning.export.provenance.TunedConfig` into the values of one table, clamped
to the documented ranges with a warning, each with its provenance; the format modules
(:mod:`~nav_tune.tuning.export.px4`, :mod:`~nav_tune.tuning.export.ardupilot`) only write them.

Units and conversions (nav_tune's side: :mod:`nav_tune.replay.config`'s docstrings; SI, body
FRD about the centre of gravity, latencies arrival − validity):

* **Positions** (IMU, GPS antenna, range finder): both autopilots take body-frame X forward, Y
  right, Z down, in metres, about the vehicle's centre of gravity (PX4 "origin relative to
  vehicle centre of gravity"; ArduPilot "body frame origin") — nav_tune's body FRD about the
  CG as it is.
* **Delays**: both autopilots' delays are "relative to IMU measurements", in ms; nav_tune's
  latencies are each arrival − validity, the IMU's too (``filter.imu_latency_s``), so a
  sensor's delay behind the IMU is ``(latency − imu_latency) · 1000``. Each autopilot has one
  GPS delay for position and velocity: :func:`gps_delay_ms` reconciles the two.
* **IMU noise**: both EKFs add, each prediction step of length dt, the variance (σ·dt)² on
  the delta velocity / delta angle, and (σ_b·dt)² on a bias state in m/s² or rad/s
  (PX4 ``src/modules/ekf2/EKF/covariance.cpp`` ``predictCovariance()``; ArduPilot EKF3
  ``CovariancePrediction()``: ``dVelBiasSigma = sq(dt)·ABIAS_P_NSE`` on a delta-velocity bias
  state, the same (σ_b·dt)² per step on the bias in m/s²). A variance growth of σ²·dt² per
  step of dt is σ²·dt per second, which is what nav_tune's continuous-time Q holds: q = σ²·dt,
  σ = √(q/dt). The gyro: config.hpp puts σ²_ω on each quaternion element where a body-rate
  noise density d gives σ²_ω = d²/4 (``process.quat_var_ps``), so σ_gyro = √(4·q/dt). dt is
  the onboard filter's step: PX4 EKF2 ``EKF2_PREDICT_US`` = 10000 µs (0.01 s), ArduPilot EKF3
  ``EKF_TARGET_DT`` = 0.012 s (:data:`nav_tune.replay.config.PREDICTION_DT_S`, the same facts
  the vehicle-fact import inverts). A vector of per-axis q is exported as the RMS σ.
* **Measurement noise**: the autopilots take a 1σ, nav_tune a variance: σ = √var. GPS
  horizontal: the RMS of N and E. Heading: PX4 ``EKF2_HEAD_NOISE`` and ArduPilot
  ``EK3_YAW_M_NSE`` are the heading fusion's 1σ in rad, nav_tune's ``mag.heading_var_rad2``
  its variance. The 3-axis field noise (``EKF2_MAG_NOISE``, ``EK3_MAG_M_NSE``, gauss) is the
  heading σ times the horizontal field H (a field error σ_B across H turns the heading by
  σ_B/H): exported only when H is given (``--mag-horizontal-gauss``).
* **Declination**: PX4 ``EKF2_MAG_DECL`` in degrees, ArduPilot ``COMPASS_DEC`` in radians;
  both east positive as nav_tune's.
* **Names by version**: ArduPilot 4.6 renamed ``GPS_DELAY_MS`` / ``GPS_POS1_*`` to
  ``GPS1_DELAY_MS`` / ``GPS1_POS_*``; PX4 v1.18 moved ``EKF2_GPS_DELAY`` / ``EKF2_GPS_POS_*``
  to ``SENS_GPS0_DELAY`` (an int32) / ``SENS_GPS0_OFF*``. A row lists its names by the first
  version that has each (``--autopilot-version``; default ArduPilot 4.6, PX4 1.17).
* **Range finder**: PX4's noise model is σ² = ``EKF2_RNG_NOISE``² + (``EKF2_RNG_SFE``·range)²,
  nav_tune's σ = sigma0 + sigma_fraction·range; sigma0 → ``EKF2_RNG_NOISE``, sigma_fraction →
  ``EKF2_RNG_SFE`` (equal at zero range and in the far limit; the sum is up to √2 larger
  between). ArduPilot's ``EK3_RNG_M_NSE`` is one σ: sigma0.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from nav_tune.errors import NavTuneError
from nav_tune.replay.config import PREDICTION_DT_S, SCHEMA
from nav_tune.tuning.export.compass import GAUSS_T, MGAUSS_T, Composed, OnboardCompass, compose
from nav_tune.tuning.export.provenance import Provenance, TunedConfig

Version = tuple[int, int, int]
INF: Final = math.inf

# The onboard filters' prediction steps, s (replay/config.py's table, its sources there).
PX4_DT_S: Final = PREDICTION_DT_S[("PX4", None)]
ARDUPILOT_DT_S: Final = PREDICTION_DT_S[("ArduPilot", None)]

PX4_SOURCE: Final = (
    "PX4-Autopilot src/modules/ekf2/module.yaml, params_gnss.yaml, params_magnetometer.yaml, "
    "params_barometer.yaml, params_range_finder.yaml, params_accel_bias.yaml, "
    "params_gyro_bias.yaml, params_volatile.yaml; ekf2_params.c for EKF2_GPS_DELAY/_POS_*; "
    "src/modules/sensors/vehicle_gps_position/module.yaml for SENS_GPS0_* (v1.18)"
)
ARDUPILOT_SOURCE: Final = (
    "ardupilot libraries/AP_NavEKF3/AP_NavEKF3.cpp (EK3_*), libraries/AP_GPS/AP_GPS.cpp and "
    "AP_GPS_Params.cpp (GPS_*, GPS1_*), libraries/AP_InertialSensor/AP_InertialSensor.cpp "
    "(INS_POS1_*), libraries/AP_Compass/AP_Compass.cpp (COMPASS_DEC)"
)


_VERSION: Final = re.compile(r"^[vV]?(\d+)\.(\d+)(?:\.(\d+))?(?:[-+~ ].*)?$")


def parse_version(text: str) -> Version:
    """``"4.6"``, ``"V4.5.7"``, ``"4.6.0-beta2"`` as (major, minor, patch); NavTuneError
    for anything else."""
    m = _VERSION.match(text.strip())
    if m is None:
        raise NavTuneError(f"--autopilot-version {text!r}: expected a version such as 4.6 or 4.5.7")
    return (int(m.group(1)), int(m.group(2)), int(m.group(3) or 0))


_FIRMWARE_VERSION: Final = re.compile(r"\b[vV]?(\d+)\.(\d+)(?:\.(\d+))?\b")
# The autopilot type a log's vehicle facts name (nav_tune.vehicle AUTOPILOT) per format.
AUTOPILOT_TYPES: Final = {"px4": "PX4", "ardupilot": "ArduPilot"}


def firmware_version(vehicle: Mapping[str, Any], fmt: str) -> Version | None:
    """The firmware version a log's vehicle facts give for format ``fmt``'s autopilot:
    ArduPilot's ``VER``/``MSG`` string (``"ArduCopter V4.5.7 (2a3dc4b7)"``), PX4's
    ``ver_sw_release`` (``"v1.14.0"``); None when the log is another autopilot's or says
    no version."""
    autopilot = vehicle.get("autopilot")
    if not isinstance(autopilot, Mapping) or autopilot.get("type") != AUTOPILOT_TYPES.get(fmt):
        return None
    m = _FIRMWARE_VERSION.search(str(autopilot.get("firmware", "")))
    return (int(m.group(1)), int(m.group(2)), int(m.group(3) or 0)) if m else None


def show_version(v: Version) -> str:
    return f"{v[0]}.{v[1]}.{v[2]}"


@dataclass
class Context:
    """What a conversion needs besides the configuration, and what it has to say."""

    tuned: TunedConfig
    dt_s: float  # the onboard filter's prediction step
    mag_horizontal_gauss: float | None = None
    range_section: str | None = None  # "sonar" | "radar": the one range finder exported
    warnings: list[str] = field(default_factory=list)
    autopilot: str = ""  # Autopilot.name, for the compass composition
    onboard: OnboardCompass | None = None  # the log's own compass calibration, when known
    _composed: Composed | None = None

    @property
    def imu_latency_s(self) -> float:
        return float(self.tuned.resolved.config.get("filter.imu_latency_s"))

    def compass(self) -> Composed:
        """The fit composed with the log's calibration (:mod:`.compass`), computed once."""
        if self._composed is None:
            config = self.tuned.resolved.config
            self._composed = compose(
                self.onboard,
                self.autopilot,
                np.asarray(config.get("mag.hard_iron_t"), dtype=np.float64),
                np.asarray(config.get("mag.soft_iron"), dtype=np.float64),
            )
        return self._composed


@dataclass(frozen=True)
class Element:
    """One configuration number a row reads: its reference, value and provenance."""

    ref: str  # "gps.antenna_position_m[0]", or "mag.declination_rad"
    value: float
    provenance: Provenance


def split_ref(ref: str) -> tuple[str, int | None]:
    """``"gps.antenna_position_m[1]"`` → (``"gps.antenna_position_m"``, 1)."""
    m = re.fullmatch(r"(.+)\[(\d)\]", ref)
    return (m.group(1), int(m.group(2))) if m else (ref, None)


def element(tuned: TunedConfig, ref: str) -> Element:
    dotted, index = split_ref(ref)
    value = tuned.resolved.config.get(dotted)
    if index is not None:  # a vector's element, or a matrix's in row-major order
        value = np.asarray(value, dtype=np.float64).reshape(-1)[index]
    number = float(value)
    return Element(ref, number, tuned.of(dotted, index))


Forward = Callable[[Sequence[Element], Context], float | None]
Inverse = Callable[[float, Context], dict[str, float]]


@dataclass(frozen=True)
class Row:
    """One autopilot parameter.

    ``names``: ``(first version, name)`` pairs, oldest first (a parameter renamed in a
    release). ``refs``: the configuration elements it is computed from (``{rng}`` stands for
    the exported range finder's section). ``forward(elements, context)`` gives the value in
    ``unit`` (None: it cannot be given, the reason is in the context's warnings),
    ``inverse(value, context)`` the configuration elements back (the round trip).
    ``lo``/``hi``: the documented range (±inf: none documented). ``how``: the conversion
    in words, for the file's comment. ``integer_since``: the first version whose parameter
    is an integer (None: always a float; its value is then rounded to whole units).
    ``enabled``: the switch that must be on. ``informed_only``: see the field."""

    names: tuple[tuple[Version, str], ...]
    refs: tuple[str, ...]
    unit: str
    forward: Forward
    inverse: Inverse
    how: str
    lo: float = -INF
    hi: float = INF
    integer_since: Version | None = None
    enabled: str | None = None
    # Whether ``forward`` leaves the unexcited elements out when any element is excited
    # (:func:`_informed`): the value comment then says so.
    informed_only: bool = False

    def name(self, version: Version) -> str:
        return [n for since, n in self.names if since <= version][-1]

    def integer(self, version: Version) -> bool:
        return self.integer_since is not None and self.integer_since <= version

    def keys(self, ctx: Context) -> tuple[str, ...]:
        return tuple(r.format(rng=ctx.range_section) for r in self.refs)


@dataclass(frozen=True)
class Value:
    """One exported parameter: name, value (clamped), and what the file says about it."""

    name: str
    value: float
    row: Row
    elements: tuple[Element, ...]
    how: str  # the row's conversion in words, the range finder's section filled in
    integer: bool = False  # an integer parameter (in the autopilot version exported for)
    clamped_from: float | None = None

    @property
    def unexcited(self) -> bool:
        return any(e.provenance.unexcited for e in self.elements)


@dataclass(frozen=True)
class LeftOut:
    name: str
    reason: str


# --- conversions ------------------------------------------------------------------------


def _one(name: str) -> tuple[tuple[Version, str], ...]:
    return (((0, 0, 0), name),)  # one name in every version


def _same(e: Sequence[Element], ctx: Context) -> float:
    return e[0].value


def _same_back(ref: str) -> Inverse:
    return lambda v, ctx: {ref: v}


def _sqrt(e: Sequence[Element], ctx: Context) -> float:
    return math.sqrt(e[0].value)


def _square_back(ref: str) -> Inverse:
    return lambda v, ctx: {ref: v * v}


def _informed(e: Sequence[Element]) -> list[Element]:
    """The elements the flight informed (all of them when it informed none): what a value
    over several axes is made of. An axis kept at the fit's prior says nothing of the
    others — copter43's east GPS variance, at its prior 0.25 m² against the north's fitted
    1.6e-5 m², made EKF2_GPS_P_NOISE 0.35 m instead of 4 mm."""
    informed = [x for x in e if not x.provenance.unexcited]
    return informed or list(e)


def _rms_sqrt(e: Sequence[Element], ctx: Context) -> float:
    """√ of the mean of the variances the flight informed: the RMS σ of several axes."""
    use = _informed(e)
    return math.sqrt(sum(x.value for x in use) / len(use))


def _square_all_back(refs: Sequence[str]) -> Inverse:
    return lambda v, ctx: dict.fromkeys(refs, v * v)


def _density_sigma(factor: float) -> Forward:
    """q (variance per second, RMS over the elements) → per-step σ = √(factor·q/dt)."""

    def forward(e: Sequence[Element], ctx: Context) -> float:
        use = _informed(e)
        return math.sqrt(factor * sum(x.value for x in use) / len(use) / ctx.dt_s)

    return forward


def _density_back(refs: Sequence[str], factor: float) -> Inverse:
    return lambda v, ctx: dict.fromkeys(refs, v * v * ctx.dt_s / factor)


def _delay_ms(e: Sequence[Element], ctx: Context) -> float:
    """(latency − IMU latency) in ms: the delay behind the IMU."""
    return (e[0].value - ctx.imu_latency_s) * 1000.0


def _delay_back(ref: str) -> Inverse:
    return lambda v, ctx: {ref: v / 1000.0 + ctx.imu_latency_s}


def gps_delay_ms(e: Sequence[Element], ctx: Context) -> float:
    """One GPS delay for position and velocity, ms behind the IMU.

    Equal latencies: that one. Otherwise the excited ones' inverse-variance weighted mean
    (σ from each 95 % interval's half width) when both have an interval; else the excited
    one; else the mean. Said in a warning whenever the two differ."""
    pos, vel = e
    ms = [(x.value - ctx.imu_latency_s) * 1000.0 for x in e]
    if pos.value == vel.value:
        return ms[0]
    excited = [x for x in e if not x.provenance.unexcited]
    sigmas = [_half_width(x.provenance) for x in excited]
    if len(excited) == 2 and all(s is not None and s > 0 for s in sigmas):
        w = [1.0 / (s * s) for s in sigmas if s is not None]
        value = (w[0] * ms[0] + w[1] * ms[1]) / (w[0] + w[1])
        how = "their inverse-variance weighted mean (σ from the 95 % intervals)"
    elif len(excited) == 1:
        value = ms[0] if excited[0] is pos else ms[1]
        how = f"the excited {'position' if excited[0] is pos else 'velocity'} latency's"
    else:
        value = 0.5 * (ms[0] + ms[1])
        how = "their mean"
    ctx.warnings.append(
        f"one GPS delay for position ({ms[0]:.1f} ms) and velocity ({ms[1]:.1f} ms) behind the "
        f"IMU: exported {value:.1f} ms, {how}"
    )
    return value


def _half_width(p: Provenance) -> float | None:
    if p.ci95 is None:
        return None
    return 0.5 * (p.ci95[1] - p.ci95[0]) / 1.959963984540054


def _gps_delay_back(v: float, ctx: Context) -> dict[str, float]:
    latency = v / 1000.0 + ctx.imu_latency_s
    return {"gps.position_latency_s": latency, "gps.velocity_latency_s": latency}


def _degrees(e: Sequence[Element], ctx: Context) -> float:
    return math.degrees(e[0].value)


def _mag_field_noise(e: Sequence[Element], ctx: Context) -> float | None:
    if ctx.mag_horizontal_gauss is None:
        return None
    return math.sqrt(e[0].value) * ctx.mag_horizontal_gauss


def _mag_field_back(v: float, ctx: Context) -> dict[str, float]:
    h = ctx.mag_horizontal_gauss or math.nan
    return {"mag.heading_var_rad2": (v / h) ** 2}


# --- motor interference (COMPASS_MOT*, CAL_MAG0_*COMP) -----------------------------------
#
# nav_tune's model (replay/config.py [mag]): reading = S·field + hard_iron + k·p in the
# sensor's axes, p the battery current (mag.motor_t_per_a, T/A) or the throttle 0…1
# (mag.motor_full_throttle_t, T at full throttle). Both autopilots ADD their coefficient
# times p, so theirs is −k:
# * ArduPilot (AP_Compass_Backend::correct_field, after rotate_field to the body frame):
#   field = mat·(raw_body + COMPASS_OFS) + COMPASS_MOT·p, p = current (A, COMPASS_MOTCT 2) or
#   throttle 0…1 (COMPASS_MOTCT 1); mGauss. With raw_body = M·reading that is
#   COMPASS_MOT = −M·S⁻¹·k (M = mag.rotation, S = mag.soft_iron), × 1e7 mGauss/T.
# * PX4 (MagnetometerCalibration::Correct, sensor frame, before offset and scale):
#   field = R·(scale·((raw + p·CAL_MAG0_xCOMP) − CAL_MAG0_xOFF)), p = current in kA
#   (CAL_MAG_COMP_TYP 2: battery 0) or throttle 0…1 (1); G/kA or G. So CAL_MAG0_xCOMP = −k,
#   × 1e7 (G/kA per T/A) or × 1e4 (G per T).
_MOTOR_CURRENT: Final = ("mag.motor_t_per_a[0]", "mag.motor_t_per_a[1]", "mag.motor_t_per_a[2]")
_MOTOR_THROTTLE: Final = tuple(f"mag.motor_full_throttle_t[{i}]" for i in range(3))
_MOTOR_REFS: Final = (*_MOTOR_CURRENT, *_MOTOR_THROTTLE)
_MGAUSS_PER_T: Final = 1e7
_GAUSS_PER_T: Final = 1e4


def _motor_basis(e: Sequence[Element], ctx: Context) -> tuple[bool, list[float]]:
    """(against the current?, k per sensor axis): the current's coefficient where it is set
    (both autopilots compensate against one of the two; said in a warning when both are)."""
    current, throttle = [x.value for x in e[:3]], [x.value for x in e[3:6]]
    if any(current) and any(throttle):
        ctx.warnings.append(
            "mag.motor_t_per_a and mag.motor_full_throttle_t are both set: exported the "
            "current's (the autopilot compensates against one)"
        )
    return (True, current) if any(current) or not any(throttle) else (False, throttle)


def _motor_type(codes: tuple[int, int, int]) -> Forward:
    """The compensation type: ``codes`` = (disabled, throttle, current)."""

    def forward(e: Sequence[Element], ctx: Context) -> float:
        against_current, k = _motor_basis(e, ctx)
        if not any(k):
            return float(codes[0])
        return float(codes[2] if against_current else codes[1])

    return forward


def _motor_type_back(v: float, ctx: Context) -> dict[str, float]:
    return {}  # the type only says which coefficient the axis rows carry


def _body_compensation(ctx: Context, k: Sequence[float]) -> list[float]:
    """−M·S⁻¹·k: ArduPilot's body-frame compensation of a sensor-axes interference k."""
    config = ctx.tuned.resolved.config
    m = config.get("mag.rotation")
    s = config.get("mag.soft_iron")
    inv = _inverse3(s)
    sk = [sum(inv[i][j] * k[j] for j in range(3)) for i in range(3)]
    return [-sum(m[i][j] * sk[j] for j in range(3)) for i in range(3)]


def _inverse3(a: Sequence[Sequence[float]]) -> list[list[float]]:
    """The inverse of a 3×3 matrix (the schema holds the soft iron invertible)."""
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = a
    det = a0 * (b1 * c2 - b2 * c1) - a1 * (b0 * c2 - b2 * c0) + a2 * (b0 * c1 - b1 * c0)
    cof = [
        [b1 * c2 - b2 * c1, a2 * c1 - a1 * c2, a1 * b2 - a2 * b1],
        [b2 * c0 - b0 * c2, a0 * c2 - a2 * c0, a2 * b0 - a0 * b2],
        [b0 * c1 - b1 * c0, a1 * c0 - a0 * c1, a0 * b1 - a1 * b0],
    ]
    return [[x / det for x in row] for row in cof]


def _motor_key(ctx: Context) -> str:
    """The key the axis rows' values go back to: the current's unless only the throttle's
    is set in the configuration the file was exported from."""
    config = ctx.tuned.resolved.config
    throttle_only = any(config.get("mag.motor_full_throttle_t")) and not any(
        config.get("mag.motor_t_per_a")
    )
    return "mag.motor_full_throttle_t" if throttle_only else "mag.motor_t_per_a"


def _ardupilot_mot(axis: int) -> tuple[Forward, Inverse]:
    def forward(e: Sequence[Element], ctx: Context) -> float:
        _, k = _motor_basis(e, ctx)
        return _body_compensation(ctx, k)[axis] * _MGAUSS_PER_T

    def back(v: float, ctx: Context) -> dict[str, float]:
        # Exact where M·S⁻¹ is diagonal (no mount rotation, no off-diagonal soft iron): one
        # axis's parameter cannot undo a mixing of axes.
        config = ctx.tuned.resolved.config
        d = [[float(x) for x in r] for r in config.get("mag.rotation")]
        ms = _inverse3(config.get("mag.soft_iron"))
        gain = sum(d[axis][j] * ms[j][axis] for j in range(3))
        return {f"{_motor_key(ctx)}[{axis}]": -v / _MGAUSS_PER_T / gain}

    return forward, back


def _px4_comp(axis: int) -> tuple[Forward, Inverse]:
    def forward(e: Sequence[Element], ctx: Context) -> float:
        against_current, k = _motor_basis(e, ctx)
        return -k[axis] * (_MGAUSS_PER_T if against_current else _GAUSS_PER_T)

    def back(v: float, ctx: Context) -> dict[str, float]:
        key = _motor_key(ctx)
        scale = _MGAUSS_PER_T if key == "mag.motor_t_per_a" else _GAUSS_PER_T
        return {f"{key}[{axis}]": -v / scale}

    return forward, back


def _ardupilot_motor_rows() -> list[Row]:
    """COMPASS_MOTCT and COMPASS_MOT_X/Y/Z (libraries/AP_Compass/AP_Compass_Params.cpp:
    MOT_* range ±1000, mGauss/A or mGauss at full throttle; MOTCT 0 disabled, 1 throttle,
    2 current)."""
    rows = [
        Row(_one("COMPASS_MOTCT"), _MOTOR_REFS, "", _motor_type((0, 1, 2)), _motor_type_back,
            "2 (current) where mag.motor_t_per_a is set, 1 (throttle) where only "
            "mag.motor_full_throttle_t is, else 0 (disabled)",
            0.0, 2.0, integer_since=V0, enabled="mag.enabled"),
    ]  # fmt: skip
    for axis, name in enumerate(_XYZ):
        forward, back = _ardupilot_mot(axis)
        rows.append(
            Row(
                _one(f"COMPASS_MOT_{name}"),
                _MOTOR_REFS,
                "mGauss/A",
                forward,
                back,
                f"−(M·S⁻¹·k)[{axis}]·1e7: body frame, ArduPilot adds it (k: motor_t_per_a "
                "per A, or motor_full_throttle_t per full throttle as COMPASS_MOTCT says; "
                "M mag.rotation, S mag.soft_iron)",
                -1000.0,
                1000.0,
                enabled="mag.enabled",
            )
        )
    return rows


def _px4_motor_rows() -> list[Row]:
    """CAL_MAG_COMP_TYP and CAL_MAG0_X/Y/ZCOMP (src/modules/sensors/module.yaml: COMP_TYP 0
    disabled, 1 throttle, 2 current of battery 0, 3 of battery 1; xCOMP G/kA for current, G
    for throttle, no range documented)."""
    rows = [
        Row(_one("CAL_MAG_COMP_TYP"), _MOTOR_REFS, "", _motor_type((0, 1, 2)), _motor_type_back,
            "2 (current, battery 0) where mag.motor_t_per_a is set, 1 (throttle) where only "
            "mag.motor_full_throttle_t is, else 0 (disabled)",
            0.0, 3.0, integer_since=V0, enabled="mag.enabled"),
    ]  # fmt: skip
    for axis, name in enumerate(_XYZ):
        forward, back = _px4_comp(axis)
        rows.append(
            Row(
                _one(f"CAL_MAG0_{name}COMP"),
                _MOTOR_REFS,
                "G/kA",
                forward,
                back,
                f"−k[{axis}] in sensor axes, PX4 adds it before the offset: motor_t_per_a·1e7 "
                "(G/kA), or motor_full_throttle_t·1e4 (G at full throttle) as "
                "CAL_MAG_COMP_TYP says",
                enabled="mag.enabled",
            )
        )
    return rows


# --- the element lists ------------------------------------------------------------------

_XYZ: Final = ("X", "Y", "Z")


def _axes(key: str) -> tuple[str, str, str]:
    return (f"{key}[0]", f"{key}[1]", f"{key}[2]")


def _position_rows(
    names: Callable[[str], tuple[tuple[Version, str], ...]],
    key: str,
    enabled: str | None,
    lo: float = -INF,
    hi: float = INF,
) -> list[Row]:
    return [
        Row(
            names(axis),
            (f"{key}[{i}]",),
            "m",
            _same,
            _same_back(f"{key}[{i}]"),
            f"{key}[{i}], body FRD about the CG (same frame and unit)",
            lo,
            hi,
            enabled=enabled,
        )
        for i, axis in enumerate(_XYZ)
    ]


_ACCEL: Final = _axes("process.accel_var_m2ps3")
_GPS_NE_POS: Final = ("gps.position_var_m2[0]", "gps.position_var_m2[1]")
_GPS_NE_VEL: Final = ("gps.velocity_var_m2ps2[0]", "gps.velocity_var_m2ps2[1]")
_GPS_LATENCIES: Final = ("gps.position_latency_s", "gps.velocity_latency_s")
_DT_HOW: Final = "dt = {dt} s, the onboard filter's prediction step"


def _imu_rows(
    names: Sequence[str], ranges: Sequence[tuple[float, float]], dt_s: float
) -> list[Row]:
    """The four IMU process-noise rows (accel, gyro, accel bias, gyro bias)."""
    dt = _DT_HOW.format(dt=dt_s)
    specs = [
        (_ACCEL, "m/s²", 1.0, f"√(mean(accel_var_m2ps3)/dt), {dt} (RMS of N, E, D)"),
        (("process.quat_var_ps",), "rad/s", 4.0, f"√(4·quat_var_ps/dt), {dt}"),
        (("process.accel_bias_var_m2ps5",), "m/s³", 1.0, f"√(accel_bias_var_m2ps5/dt), {dt}"),
        (("process.gyro_bias_var_rad2ps3",), "rad/s²", 1.0, f"√(gyro_bias_var_rad2ps3/dt), {dt}"),
    ]
    return [
        Row(
            _one(name),
            refs,
            unit,
            _density_sigma(f),
            _density_back(refs, f),
            how,
            lo,
            hi,
            informed_only=True,
        )
        for name, (lo, hi), (refs, unit, f, how) in zip(names, ranges, specs, strict=True)
    ]


# --- compass calibration: the fit composed with the log's own (tuning/export/compass.py) ---
# Not in the configuration's terms one element at a time: each parameter depends on the whole
# fit and the log's calibration, so the rows have no inverse (their check is the composition
# test: the autopilot's correction with these values equals nav_tune's on top of the log's).
_HARD: Final = "mag.hard_iron_t"
_SOFT: Final = "mag.soft_iron"
COMPASS_KEYS: Final = (_HARD, _SOFT)
# The soft-iron matrix elements each autopilot names, (row, column), and their index in
# mag.soft_iron (row major) whose provenance the parameter reports.
_DIAGONAL: Final = ((0, 0), (1, 1), (2, 2))
_OFF_DIAGONAL: Final = ((0, 1), (0, 2), (1, 2))


def _no_inverse(v: float, ctx: Context) -> dict[str, float]:
    return {}


def _compass_offset(i: int, unit_t: float) -> Forward:
    return lambda e, ctx: float(ctx.compass().offset_t[i] / unit_t)


def _compass_matrix(rc: tuple[int, int]) -> Forward:
    return lambda e, ctx: float(ctx.compass().matrix[rc])


def _compass_rows(
    offsets: Sequence[str], diagonal: Sequence[str], off_diagonal: Sequence[str], *,
    offset_unit: tuple[str, float], offset_how: str, matrix_how: str,
    offset_range: tuple[float, float], diagonal_range: tuple[float, float],
) -> list[Row]:  # fmt: skip
    """The nine rows of one autopilot's compass calibration: offsets (in ``offset_unit``,
    (name, T per unit)), the soft-iron diagonal and off-diagonal, with their ranges."""
    unit, unit_t = offset_unit
    rows = [
        Row(_one(name), (f"{_HARD}[{i}]",), unit, _compass_offset(i, unit_t), _no_inverse,
            offset_how, *offset_range, enabled="mag.enabled")
        for i, name in enumerate(offsets)
    ]  # fmt: skip
    for names, cells, (lo, hi) in (
        (diagonal, _DIAGONAL, diagonal_range),
        (off_diagonal, _OFF_DIAGONAL, (-INF, INF)),
    ):
        rows += [
            Row(_one(name), (f"{_SOFT}[{3 * r + c}]",), "1", _compass_matrix((r, c)),
                _no_inverse, matrix_how, lo, hi, enabled="mag.enabled")
            for name, (r, c) in zip(names, cells, strict=True)
        ]  # fmt: skip
    return rows


_POLAR: Final = "(the symmetric polar factor when the product is not symmetric)"


def _ardupilot_compass_rows() -> list[Row]:
    """COMPASS_OFS_* (mGauss, added to the raw field; AP_Compass.cpp @Range -400 400),
    COMPASS_DIA_*, COMPASS_ODI_* (no documented range), instance 0."""
    return _compass_rows(
        [f"COMPASS_OFS_{a}" for a in _XYZ],
        [f"COMPASS_DIA_{a}" for a in _XYZ],
        [f"COMPASS_ODI_{a}" for a in _XYZ],
        offset_unit=("mGauss", MGAUSS_T),
        offset_how="o' = o − (s·W)⁻¹·h: the log's COMPASS_OFS (o), COMPASS_SCALE (s) and "
        "soft-iron matrix (W) with nav_tune's hard iron h on top, mGauss, added to the "
        "body-frame field",
        matrix_how=f"W' = S⁻¹·W: nav_tune's soft iron S on top of the log's matrix W {_POLAR}",
        offset_range=(-400.0, 400.0),
        diagonal_range=(-INF, INF),
    )


def _px4_compass_rows() -> list[Row]:
    """CAL_MAG0_XOFF.. (gauss, subtracted; module.yaml gives no range, and lists the unit as
    m, a slip: the field is gauss), CAL_MAG0_XSCALE.. (module.yaml min 0.1, max 3.0),
    CAL_MAG0_XODIAG.. (no range): src/modules/sensors/module.yaml."""
    return _compass_rows(
        [f"CAL_MAG0_{a}OFF" for a in _XYZ],
        [f"CAL_MAG0_{a}SCALE" for a in _XYZ],
        [f"CAL_MAG0_{a}ODIAG" for a in _XYZ],
        offset_unit=("gauss", GAUSS_T),
        offset_how="o' = o + W⁻¹·Rᵀ·h: the log's CAL_MAG0 offsets (o), scale matrix (W) and "
        "rotation (R) with nav_tune's hard iron h on top, gauss, subtracted from the raw field",
        matrix_how="W' = Rᵀ·S⁻¹·R·W: nav_tune's soft iron S on top of the log's scale matrix W "
        f"{_POLAR}",
        offset_range=(-INF, INF),
        diagonal_range=(0.1, 3.0),
    )


V0: Final = (0, 0, 0)
# PX4 v1.18 moved the GPS delay and antenna offset from EKF2 to the GPS sensor module
# (EKF2_GPS_DELAY → SENS_GPS0_DELAY, int32 ms [0, 300]; EKF2_GPS_POS_X/Y/Z →
# SENS_GPS0_OFFX/Y/Z, float m: src/modules/sensors/vehicle_gps_position/module.yaml; the
# offsets' old names are translated on load by src/lib/parameters/param_translation.cpp).
PX4_V1_18: Final = (1, 18, 0)


def _px4_table() -> tuple[Row, ...]:
    gps, mag, baro = "gps.enabled", "mag.enabled", "baro.enabled"
    rng = "{rng}.enabled"
    return (
        Row(((V0, "EKF2_GPS_DELAY"), (PX4_V1_18, "SENS_GPS0_DELAY")), _GPS_LATENCIES, "ms",
            gps_delay_ms, _gps_delay_back,
            "one delay for GPS position and velocity, (latency − imu_latency_s)·1000 "
            "(from PX4 v1.18 SENS_GPS0_DELAY, an int32)",
            0.0, 300.0, integer_since=PX4_V1_18, enabled=gps, informed_only=True),
        *_position_rows(
            lambda a: ((V0, f"EKF2_GPS_POS_{a}"), (PX4_V1_18, f"SENS_GPS0_OFF{a}")),
            "gps.antenna_position_m", gps,
        ),
        *_position_rows(lambda a: _one(f"EKF2_IMU_POS_{a}"), "filter.imu_position_m", None),
        *_imu_rows(
            ("EKF2_ACC_NOISE", "EKF2_GYR_NOISE", "EKF2_ACC_B_NOISE", "EKF2_GYR_B_NOISE"),
            ((0.01, 1.0), (0.0001, 0.1), (0.0, 0.01), (0.0, 0.01)),
            PX4_DT_S,
        ),
        Row(_one("EKF2_GPS_P_NOISE"), _GPS_NE_POS, "m", _rms_sqrt, _square_all_back(_GPS_NE_POS),
            "√(mean of position_var_m2 N, E); PX4 has no separate vertical value",
            0.01, 10.0, enabled=gps, informed_only=True),
        Row(_one("EKF2_GPS_V_NOISE"), _GPS_NE_VEL, "m/s", _rms_sqrt,
            _square_all_back(_GPS_NE_VEL),
            "√(mean of velocity_var_m2ps2 N, E); PX4 has no separate vertical value",
            0.01, 5.0, enabled=gps, informed_only=True),
        Row(_one("EKF2_HEAD_NOISE"), ("mag.heading_var_rad2",), "rad", _sqrt,
            _square_back("mag.heading_var_rad2"), "√heading_var_rad2 (heading fusion 1σ)",
            0.01, 1.0, enabled=mag),
        Row(_one("EKF2_MAG_NOISE"), ("mag.heading_var_rad2",), "gauss", _mag_field_noise,
            _mag_field_back, "√heading_var_rad2 · H (horizontal field, --mag-horizontal-gauss)",
            0.001, 1.0, enabled=mag),
        Row(_one("EKF2_MAG_DECL"), ("mag.declination_rad",), "deg", _degrees,
            lambda v, ctx: {"mag.declination_rad": math.radians(v)},
            "declination_rad in degrees, east positive (PX4 uses it when EKF2_DECL_TYPE bit 0, "
            "the WMM lookup, is off)", -180.0, 180.0, enabled=mag),
        Row(_one("EKF2_MAG_DELAY"), ("mag.latency_s",), "ms", _delay_ms,
            _delay_back("mag.latency_s"), "(latency_s − imu_latency_s)·1000",
            0.0, 300.0, enabled=mag),
        Row(_one("EKF2_BARO_NOISE"), ("baro.height_var_m2",), "m", _sqrt,
            _square_back("baro.height_var_m2"), "√height_var_m2", 0.01, 15.0, enabled=baro),
        Row(_one("EKF2_BARO_DELAY"), ("baro.latency_s",), "ms", _delay_ms,
            _delay_back("baro.latency_s"), "(latency_s − imu_latency_s)·1000",
            0.0, 300.0, enabled=baro),
        Row(_one("EKF2_RNG_NOISE"), ("{rng}.sigma0_m",), "m", _same, _same_back("{rng}.sigma0_m"),
            "{rng}.sigma0_m (PX4 adds EKF2_RNG_SFE·range in quadrature, nav_tune linearly)",
            0.01, INF, enabled=rng),
        Row(_one("EKF2_RNG_SFE"), ("{rng}.sigma_fraction",), "m/m", _same,
            _same_back("{rng}.sigma_fraction"), "{rng}.sigma_fraction", 0.0, 0.2, enabled=rng),
        Row(_one("EKF2_RNG_DELAY"), ("{rng}.latency_s",), "ms", _delay_ms,
            _delay_back("{rng}.latency_s"), "(latency_s − imu_latency_s)·1000",
            0.0, 300.0, enabled=rng),
        *_position_rows(lambda a: _one(f"EKF2_RNG_POS_{a}"), "{rng}.position_m", rng),
        *_px4_compass_rows(),
        *_px4_motor_rows(),
    )  # fmt: skip


V4_6: Final = (4, 6, 0)


def _ardupilot_table() -> tuple[Row, ...]:
    gps, mag, baro = "gps.enabled", "mag.enabled", "baro.enabled"
    return (
        Row(((V0, "GPS_DELAY_MS"), (V4_6, "GPS1_DELAY_MS")), _GPS_LATENCIES, "ms",
            gps_delay_ms, _gps_delay_back,
            "one delay for GPS position and velocity, (latency − imu_latency_s)·1000, whole ms",
            0.0, 250.0, integer_since=V0, enabled=gps, informed_only=True),
        *_position_rows(
            lambda a: ((V0, f"GPS_POS1_{a}"), (V4_6, f"GPS1_POS_{a}")),
            "gps.antenna_position_m", gps, -5.0, 5.0,
        ),
        *_position_rows(lambda a: _one(f"INS_POS1_{a}"), "filter.imu_position_m", None, -5.0, 5.0),
        *_imu_rows(
            ("EK3_ACC_P_NSE", "EK3_GYRO_P_NSE", "EK3_ABIAS_P_NSE", "EK3_GBIAS_P_NSE"),
            ((0.01, 1.0), (0.0001, 0.1), (0.00001, 0.005), (0.00001, 0.001)),
            ARDUPILOT_DT_S,
        ),
        Row(_one("EK3_VELNE_M_NSE"), _GPS_NE_VEL, "m/s", _rms_sqrt, _square_all_back(_GPS_NE_VEL),
            "√(mean of velocity_var_m2ps2 N, E)", 0.05, 5.0, enabled=gps, informed_only=True),
        Row(_one("EK3_VELD_M_NSE"), ("gps.velocity_var_m2ps2[2]",), "m/s", _sqrt,
            _square_back("gps.velocity_var_m2ps2[2]"), "√velocity_var_m2ps2 D",
            0.05, 5.0, enabled=gps),
        Row(_one("EK3_POSNE_M_NSE"), _GPS_NE_POS, "m", _rms_sqrt, _square_all_back(_GPS_NE_POS),
            "√(mean of position_var_m2 N, E)", 0.1, 10.0, enabled=gps, informed_only=True),
        Row(_one("EK3_YAW_M_NSE"), ("mag.heading_var_rad2",), "rad", _sqrt,
            _square_back("mag.heading_var_rad2"), "√heading_var_rad2 (yaw fusion 1σ)",
            0.05, 1.0, enabled=mag),
        Row(_one("EK3_MAG_M_NSE"), ("mag.heading_var_rad2",), "gauss", _mag_field_noise,
            _mag_field_back, "√heading_var_rad2 · H (horizontal field, --mag-horizontal-gauss)",
            0.01, 0.5, enabled=mag),
        Row(_one("COMPASS_DEC"), ("mag.declination_rad",), "rad", _same,
            _same_back("mag.declination_rad"),
            "declination_rad, east positive (used when COMPASS_AUTODEC is 0)", -3.142, 3.142,
            enabled=mag),
        Row(_one("EK3_ALT_M_NSE"), ("baro.height_var_m2",), "m", _sqrt,
            _square_back("baro.height_var_m2"), "√height_var_m2", 0.1, 10.0, enabled=baro),
        Row(_one("EK3_HGT_DELAY"), ("baro.latency_s",), "ms", _delay_ms,
            _delay_back("baro.latency_s"), "(latency_s − imu_latency_s)·1000, whole ms",
            0.0, 250.0, integer_since=V0, enabled=baro),
        Row(_one("EK3_RNG_M_NSE"), ("{rng}.sigma0_m",), "m", _same, _same_back("{rng}.sigma0_m"),
            "{rng}.sigma0_m (EKF3 has no range-proportional term)", 0.1, 10.0,
            enabled="{rng}.enabled"),
        *_ardupilot_compass_rows(),
        *_ardupilot_motor_rows(),
    )  # fmt: skip


@dataclass(frozen=True)
class Autopilot:
    """One autopilot's table and facts."""

    name: str
    rows: tuple[Row, ...]
    dt_s: float
    newest: Version
    source: str
    not_exported: tuple[str, ...]  # configuration values this autopilot has no parameter for


PX4: Final = Autopilot(
    "PX4",
    _px4_table(),
    PX4_DT_S,
    # The default: the last release line with the EKF2_GPS_* names the issue lists.
    (1, 17, 0),
    PX4_SOURCE,
    (
        "gps vertical position/velocity variance (PX4's GPS noise is one position and one "
        "velocity parameter)",
    ),
)
ARDUPILOT: Final = Autopilot(
    "ArduPilot",
    _ardupilot_table(),
    ARDUPILOT_DT_S,
    V4_6,
    ARDUPILOT_SOURCE,
    (
        "gps vertical position variance (EKF3 takes height from the barometer by default)",
        "mag.latency_s (EKF3 has no magnetometer delay parameter)",
        "range finder position and latency (RNGFND1_POS_* and its delay are not in this table)",
    ),
)
AUTOPILOTS: Final = {"px4": PX4, "ardupilot": ARDUPILOT}


def range_section(tuned: TunedConfig, warnings: list[str]) -> str | None:
    """The range finder the autopilot's one rangefinder row takes: the sonar if enabled,
    else the radar; None when neither is. A second enabled one that the configuration says
    anything about (a value not nav_tune's default) is left out with a warning."""
    config = tuned.resolved.config
    enabled = [s for s in ("sonar", "radar") if config.get(f"{s}.enabled")]
    for other in enabled[1:]:
        if any(
            p.source != "default"
            for key, ps in tuned.provenance.items()
            if key.startswith(f"{other}.")
            for p in ps
        ):
            warnings.append(
                f"the autopilot parameters hold one range finder: exported the {enabled[0]}, "
                f"not the {other}"
            )
    return enabled[0] if enabled else None


def evaluate(
    autopilot: Autopilot,
    tuned: TunedConfig,
    *,
    version: Version,
    include_defaults: bool = False,
    include_unexcited: bool = False,
    mag_horizontal_gauss: float | None = None,
    onboard: OnboardCompass | None = None,
) -> tuple[list[Value], list[LeftOut], list[str]]:
    """The values of ``autopilot``'s table for ``tuned``: the exported ones (clamped to
    their documented ranges, with a warning), the ones left out and why, and the warnings.

    A row whose every element is nav_tune's default is left out unless
    ``include_defaults``: a default says nothing about this vehicle (a compass row: when the
    whole calibration, hard and soft iron, is the default). A row that only unexcited
    tuned values (and defaults) inform — the flight said nothing of it, the fit kept its
    prior — is left out unless ``include_unexcited``; in a row that an excited value
    informs too, an unexcited element is exported at its prior, and its comment says so
    (the one GPS delay of two latencies takes the excited one's). ``onboard``: the log's own compass
    calibration the compass rows compose the fit with (None: not known, the fit as is)."""
    warnings: list[str] = []
    ctx = Context(
        tuned, autopilot.dt_s, mag_horizontal_gauss, range_section(tuned, warnings),
        autopilot=autopilot.name, onboard=onboard,
    )  # fmt: skip
    values: list[Value] = []
    left: list[LeftOut] = []
    config = tuned.resolved.config
    for row in autopilot.rows:
        name = row.name(version)
        if row.enabled is not None:
            if "{rng}" in row.enabled and ctx.range_section is None:
                left.append(LeftOut(name, "no range finder enabled in the configuration"))
                continue
            switch = row.enabled.format(rng=ctx.range_section)
            if not config.get(switch):
                left.append(LeftOut(name, f"{switch} is false"))
                continue
        elements = tuple(element(tuned, ref) for ref in row.keys(ctx))
        if not include_defaults and _is_default(row, elements, tuned):
            left.append(LeftOut(name, "nav_tune's default: nothing known about this vehicle"))
            continue
        if not include_unexcited and _is_unexcited(row, elements, tuned):
            left.append(LeftOut(name, UNEXCITED_REASON))
            continue
        ctx.warnings = []
        raw = row.forward(elements, ctx)
        warnings += [f"{name}: {w}" for w in ctx.warnings]
        if raw is None:
            left.append(LeftOut(name, f"needs the horizontal field ({row.how})"))
            continue
        value = min(max(raw, row.lo), row.hi)
        integer = row.integer(version)
        if integer:
            value = float(round(value))
        clamped = None if row.lo <= raw <= row.hi else raw
        if clamped is not None:
            warnings.append(
                f"{name}: {raw:.6g} {row.unit} is outside the documented range "
                f"[{row.lo:g}, {row.hi:g}]: clamped to {value:g}"
            )
        how = row.how.replace("{rng}", ctx.range_section or "range")
        values.append(Value(name, value, row, elements, how, integer, clamped))
    if any(_is_compass(v.row) for v in values):
        warnings += ctx.compass().warnings
    return values, left, warnings


def _is_compass(row: Row) -> bool:
    return split_ref(row.refs[0])[0] in COMPASS_KEYS


UNEXCITED_REASON: Final = (
    "not excited by the flight: the fit kept its prior (--include-unexcited writes it)"
)


def _is_unexcited(row: Row, elements: Sequence[Element], tuned: TunedConfig) -> bool:
    """Whether only unexcited tuned values (and defaults) inform ``row``."""
    if _is_compass(row):
        provenances = [p for key in COMPASS_KEYS for p in tuned.provenance[key]]
    else:
        provenances = [e.provenance for e in elements]
    return any(p.unexcited for p in provenances) and all(
        p.unexcited or p.source == "default" for p in provenances
    )


def _is_default(row: Row, elements: Sequence[Element], tuned: TunedConfig) -> bool:
    if _is_compass(row):
        return all(p.source == "default" for key in COMPASS_KEYS for p in tuned.provenance[key])
    return all(e.provenance.source == "default" for e in elements)


def inverse(autopilot: Autopilot, params: dict[str, float], tuned: TunedConfig,
            *, version: Version, mag_horizontal_gauss: float | None = None) -> dict[str, float]:  # fmt: skip
    """The configuration elements (by reference, ``"gps.antenna_position_m[0]"``) that the
    parameters ``params`` (name → value, as read back from a file) give through the table;
    ``tuned`` supplies what a conversion needs besides (the IMU latency, the range finder)."""
    ctx = Context(tuned, autopilot.dt_s, mag_horizontal_gauss, range_section(tuned, []))
    out: dict[str, float] = {}
    for row in autopilot.rows:
        name = row.name(version)
        if name in params:
            back = row.inverse(params[name], ctx)
            out.update({k.format(rng=ctx.range_section): v for k, v in back.items()})
    return out


def describe_elements(value: Value) -> str:
    """The comment of an exported value: where each element came from."""
    parts = []
    seen: dict[str, list[str]] = {}
    for e in value.elements:
        seen.setdefault(e.provenance.describe(), []).append(e.ref)
    for text, refs in seen.items():
        unit = SCHEMA[split_ref(refs[0])[0]].unit
        where = refs[0] if len(refs) == 1 else ", ".join(refs)
        parts.append(f"{where} [{unit}]: {text}")
    return "; ".join(parts)
