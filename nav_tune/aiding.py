"""The aid sources: one row per sensor the filter fuses besides the IMU.

Every place that used to spell a sensor out — the replay's sensor names, innovation
dimensions and units, the streams the replay reads and the columns it hands the C++
binding, the numpy oracle's update dispatch, the smoother's factor choice, the
configuration sections and the keys tuning fits — is derived from :data:`AID_SOURCES`.
Adding a sensor is adding a row here (and the code the row names: its configuration
section, its numpy oracle update, its smoother factor builder, its C++ update).

Why here, in the core package and not in ``nav_tune.replay``: replay, smoother and
tuning all read the table, and a stage imports only from the stages above it
(DESIGN.md). Placed in the core, the smoother and tuning read it without reaching into
the replay's internals, and the table itself imports nothing of any stage — which is
why a row names its configuration keys, oracle update and smoother factor by
string; the stages look them up and their tests check every name resolves.

The order of the rows is the C++ ``SensorId`` order (cpp/include/nav_tune/ekf/
innovation.hpp): a row's :attr:`AidSource.sensor_id` is its index, the id the
innovation records carry, the index of its series in the binding's ``ReplayInputs`` and
the id ``Replayer.take_records`` takes, and the order in which
the driver processes measurements that arrive at the same instant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

# How a row's measurements are laid out, in the replay's columns (nav_tune.estimation) and
# in the binding's series (native.cpp: Vector3Series, RangeSeries, ScalarSeries):
# "vector3": a 3-vector per sample with an optional receiver-reported 1σ per axis;
# "range": one range along the sensor axis, m, with a valid-echo flag;
# "scalar": one value per sample (the barometer's static pressure, Pa).
Layout = Literal["vector3", "range", "scalar"]
# The motion that makes a source's latency observable (what tuning checks the flight for
# before it fits the latency: nav_tune.tuning.excitation): horizontal acceleration for the
# GPS (a latency τ shows as a·τ), yaw rate for a heading, vertical acceleration for a height.
LatencyExcitation = Literal["horizontal_acceleration", "yaw_rate", "vertical_acceleration"]


@dataclass(frozen=True)
class Gate:
    """One NIS gate of an aid source: its configuration key (a χ² threshold) and the
    innovation rows it gates, on the NIS of their block of S; its degrees of freedom are
    ``len(rows)``."""

    key: str
    rows: tuple[int, ...]


@dataclass(frozen=True)
class AidSource:
    """One aid source: what it is called, measures, reads and is configured by.

    Fields:

    * ``name`` — the sensor's name: the ``innovation.<name>`` stream, the
      :class:`~nav_tune.estimation.ReplayInputs` attribute and the C++ source's
      ``kName`` (the binding's messages name the source by it).
    * ``sensor_id`` — the C++ ``SensorId`` value; ``cpp_enumerator`` its enumerator.
    * ``dim`` — components of its innovation; ``unit`` their unit (S and R in unit²).
    * ``stream_kind`` — the normalized-log stream kind it reads (``[replay]
      <stream_kind>_stream`` chooses the instance); ``value_columns`` the measurement
      columns of that stream (SI units, frames as :mod:`nav_tune.log`),
      ``sigma_columns`` the receiver-reported 1σ per axis (empty: none),
      ``valid_column`` the valid-echo flag of a range sensor (empty: none).
    * ``layout`` — how the replay and the binding hold the samples (:data:`Layout`).
    * ``section`` — its configuration section (``[gps]`` holds both GPS rows).
    * ``latency_key`` — the dotted key of its latency, arrival − validity, s;
      ``noise_keys`` of its measurement noise (a variance, or a range sensor's
      σ = sigma0_m + sigma_fraction · range); ``mount_keys`` of its mounting: a
      position in body FRD about the CG, m, or (the magnetometer) the sensor → body
      rotation, dimensionless. These are the keys tuning fits; every one carries its
      unit in its name.
    * ``gates`` — its NIS gates (:class:`Gate`): one over the whole innovation, or the
      GPS position's two, horizontal (N, E) and vertical (D), each fused when its own
      gate passes (the C++ ``Observation::split_vertical``).
    * ``smoother_factor`` — the smoother's factor builder for it
      (``nav_tune.smoother.graph`` looks the name up).
    * ``latency_excitation`` — the motion that makes its latency observable
      (:data:`LatencyExcitation`).
    """

    name: str
    sensor_id: int
    cpp_enumerator: str
    dim: int
    unit: str
    stream_kind: str
    value_columns: tuple[str, ...]
    sigma_columns: tuple[str, ...]
    valid_column: str
    layout: Layout
    section: str
    latency_key: str
    noise_keys: tuple[str, ...]
    mount_keys: tuple[str, ...]
    gates: tuple[Gate, ...]
    smoother_factor: str
    latency_excitation: LatencyExcitation

    @property
    def stream_key(self) -> str:
        """The dotted configuration key naming the log stream it reads."""
        return f"replay.{self.stream_kind}_stream"

    @property
    def innovation_kind(self) -> str:
        """The stream kind of its innovation records (``innovation.<name>``)."""
        return f"innovation.{self.name}"


def _range_sensor(name: str, sensor_id: int, enumerator: str) -> AidSource:
    """A range altimeter row (sonar, radar: thesis eq. 19-21, one shape of config)."""
    return AidSource(
        name=name,
        sensor_id=sensor_id,
        cpp_enumerator=enumerator,
        dim=1,
        unit="m",
        stream_kind=name,
        value_columns=("range_m",),
        sigma_columns=(),
        valid_column="valid",
        layout="range",
        section=name,
        latency_key=f"{name}.latency_s",
        noise_keys=(f"{name}.sigma0_m", f"{name}.sigma_fraction"),
        mount_keys=(f"{name}.position_m",),
        gates=(Gate(f"{name}.gate_chi2", (0,)),),
        smoother_factor="range",
        latency_excitation="vertical_acceleration",
    )


AID_SOURCES: Final[tuple[AidSource, ...]] = (
    AidSource(
        name="gps_position",
        sensor_id=0,
        cpp_enumerator="kGpsPosition",
        dim=3,
        unit="m",
        stream_kind="gps_position",
        value_columns=("pn_m", "pe_m", "pd_m"),
        sigma_columns=("sigma_n_m", "sigma_e_m", "sigma_d_m"),
        valid_column="",
        layout="vector3",
        section="gps",
        latency_key="gps.position_latency_s",
        noise_keys=("gps.position_var_m2",),
        mount_keys=("gps.antenna_position_m",),
        gates=(
            Gate("gps.horizontal_position_gate_chi2", (0, 1)),
            Gate("gps.vertical_position_gate_chi2", (2,)),
        ),
        smoother_factor="gps_position",
        latency_excitation="horizontal_acceleration",
    ),
    AidSource(
        name="gps_velocity",
        sensor_id=1,
        cpp_enumerator="kGpsVelocity",
        dim=3,
        unit="m/s",
        stream_kind="gps_velocity",
        value_columns=("vn_mps", "ve_mps", "vd_mps"),
        sigma_columns=("sigma_vn_mps", "sigma_ve_mps", "sigma_vd_mps"),
        valid_column="",
        layout="vector3",
        section="gps",
        latency_key="gps.velocity_latency_s",
        noise_keys=("gps.velocity_var_m2ps2",),
        mount_keys=("gps.antenna_position_m",),
        gates=(Gate("gps.velocity_gate_chi2", (0, 1, 2)),),
        smoother_factor="gps_velocity",
        latency_excitation="horizontal_acceleration",
    ),
    AidSource(
        name="mag",
        sensor_id=2,
        cpp_enumerator="kMagHeading",
        dim=1,
        unit="rad",  # heading-only update: the innovation is a yaw angle
        stream_kind="mag",
        value_columns=("mag_x_t", "mag_y_t", "mag_z_t"),
        sigma_columns=(),
        valid_column="",
        layout="vector3",
        section="mag",
        latency_key="mag.latency_s",
        noise_keys=("mag.heading_var_rad2",),
        mount_keys=("mag.rotation",),
        gates=(Gate("mag.gate_chi2", (0,)),),
        smoother_factor="heading",
        latency_excitation="yaw_rate",
    ),
    _range_sensor("sonar", 3, "kSonar"),
    _range_sensor("radar", 4, "kRadar"),
    AidSource(
        name="baro",
        sensor_id=5,
        cpp_enumerator="kBaro",
        dim=1,
        unit="m",  # the innovation is a pressure height less the predicted height
        stream_kind="baro",
        value_columns=("pressure_pa",),
        sigma_columns=(),
        valid_column="",
        layout="scalar",
        section="baro",
        latency_key="baro.latency_s",
        noise_keys=("baro.height_var_m2", "baro.offset_drift_var_m2ps"),
        mount_keys=(),  # a pressure port's lever arm is below what the offset absorbs
        gates=(Gate("baro.gate_chi2", (0,)),),
        smoother_factor="baro",
        latency_excitation="vertical_acceleration",
    ),
)

BY_NAME: Final[dict[str, AidSource]] = {row.name: row for row in AID_SOURCES}
NAMES: Final[tuple[str, ...]] = tuple(row.name for row in AID_SOURCES)


def aid_source(name: str) -> AidSource:
    """The row of sensor ``name`` (KeyError naming the known sensors when there is none)."""
    try:
        return BY_NAME[name]
    except KeyError:
        raise KeyError(f"no aid source {name!r} (known: {', '.join(NAMES)})") from None


def sections() -> tuple[str, ...]:
    """The configuration sections of the aid sources, each once, in table order."""
    return tuple(dict.fromkeys(row.section for row in AID_SOURCES))


def _check_ids() -> None:
    # The id is the row's index everywhere (records, take_records, the merge order):
    # a table edited out of order would silently mislabel every innovation.
    for index, row in enumerate(AID_SOURCES):
        if row.sensor_id != index:
            raise AssertionError(f"aid source {row.name!r} has id {row.sensor_id} at row {index}")


_check_ids()
