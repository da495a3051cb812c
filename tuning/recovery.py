"""What a tune of a simulated log should recover, from the simulator's own record, and the
table that sets the tune's findings beside it (``nav-tune demo``, bench/bench_tune.py).

**The latencies.** A simulated sample's *validity* instant is simulation time t (the truth stream's t_ns is
``time.host_epoch_ns`` + t); its record's host time is when the recorder's poll read its
last byte: the configured latency, then the wait for the next poll of that port
(``recorder.read_period_s``, phase ``drawn["recorder.read_phase_s"]``) plus the poll's
half-normal scheduling delay (σ ``recorder.read_jitter_s``). So the host time minus the
validity instant is the configured latency plus a read delay of up to a period, and the
IMU's is too: a replay that subtracts ``imu_latency_s`` from the IMU's host times runs
its clock ``imu delay − imu_latency_s`` after the truth, and the latency it should find
for an aid source is that source's mean delay less that offset. The GPS position's
nominal 0.05 s reads 0.0509 on seed 1 (GPS read delay 2.6 ms, IMU read delay 1.7 ms),
and the velocity's 0.12 s reads 0.1243 (its frame ends 6.6 ms after the position's, so
its read delay is 6.0 ms): a check against the nominal values is off by up to a period.

:func:`effective_latencies` measures the delays exactly, per record, from the records'
sensor time tags (the IMU's boot clock, the GPS time tag of the epoch) and the
simulation's clocks; :func:`nominal_read_delay_s` is the same from the settings alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from nav_tune.log import Log

NS = 1_000_000_000


@dataclass(frozen=True)
class EffectiveLatencies:
    """Mean host-time delays after the validity instant (s), and what a replay with the
    IMU's latency set to ``imu_latency_s`` should identify for the GPS (s)."""

    imu_delay_s: float
    gps_position_delay_s: float
    gps_velocity_delay_s: float
    imu_latency_s: float

    @property
    def clock_offset_s(self) -> float:
        """The replay's IMU clock minus the truth's: imu delay − configured imu latency."""
        return self.imu_delay_s - self.imu_latency_s

    @property
    def gps_position_latency_s(self) -> float:
        return self.gps_position_delay_s - self.clock_offset_s

    @property
    def gps_velocity_latency_s(self) -> float:
        return self.gps_velocity_delay_s - self.clock_offset_s


def simulation_record(log_: Log) -> dict[str, Any]:
    sim = log_.metadata.get("simulation")
    if not isinstance(sim, dict):
        raise ValueError("the log has no simulation record (not a simulated flight)")
    return sim


def effective_latencies(log_: Log, imu_latency_s: float | None = None) -> EffectiveLatencies:
    """The delays of a simulated log's IMU and GPS records, measured record by record.

    IMU validity: ``host_epoch + (sensor_time − boot)``; GPS position validity: the epoch,
    ``host_epoch + (time tag − gps_epoch)``; GPS velocity validity: the epoch plus
    ``derived["gps.velocity_validity_offset_s"]`` (its record carries the epoch's tag).
    ``imu_latency_s`` defaults to the simulator's ``imu.latency_s`` (what
    examples/simulator_latencies.toml configures).
    """
    sim = simulation_record(log_)
    clocks = sim["time"]
    host, boot, gps_epoch = (
        int(clocks["host_epoch_ns"]),
        int(clocks["boot_ns"]),
        int(clocks["gps_epoch_ns"]),
    )
    imu = log_["imu"]
    imu_delay = imu.t_ns - (host + (imu["sensor_time_ns"].astype(np.int64) - boot))
    pos = log_["gps_position"]
    pos_delay = pos.t_ns - (host + (pos["sensor_time_ns"].astype(np.int64) - gps_epoch))
    vel = log_["gps_velocity"]
    offset_ns = round(float(sim["derived"]["gps.velocity_validity_offset_s"]) * NS)
    vel_delay = vel.t_ns - (host + (vel["sensor_time_ns"].astype(np.int64) - gps_epoch) + offset_ns)
    configured = float(sim["imu.latency_s"]) if imu_latency_s is None else imu_latency_s
    return EffectiveLatencies(
        float(np.mean(imu_delay)) / NS,
        float(np.mean(pos_delay)) / NS,
        float(np.mean(vel_delay)) / NS,
        configured,
    )


def nominal_read_delay_s(sim: dict[str, Any], port: str, end_s: float) -> float:
    """The recorder's mean delay (s) for a frame of ``port`` whose last byte arrives at
    simulation time ``end_s`` (mod the read period): the wait for the next poll plus the
    mean half-normal scheduling delay σ·√(2/π) (approximate within a jitter of a poll)."""
    period = float(sim["recorder.read_period_s"])
    phase = float(sim["drawn"]["recorder.read_phase_s"][port])
    wait = (phase - end_s) % period
    return wait + float(sim["recorder.read_jitter_s"]) * math.sqrt(2.0 / math.pi)


def nominal_latencies(log_: Log, imu_latency_s: float | None = None) -> EffectiveLatencies:
    """:func:`effective_latencies` from the settings alone (latencies, read phases, the GPS
    velocity frame's offset), for sample instants on whole read periods (the IMU's and the
    GPS's rates divide the period's multiples, as the simulator's defaults do)."""
    sim = simulation_record(log_)
    imu_lat = float(sim["imu.latency_s"])
    pos_lat = float(sim["gps.position_latency_s"])
    vel_lat = float(sim["gps.velocity_latency_s"])
    vel_end = float(sim["derived"]["gps.velocity_validity_offset_s"]) + vel_lat
    return EffectiveLatencies(
        imu_lat + nominal_read_delay_s(sim, "imu", imu_lat),
        pos_lat + nominal_read_delay_s(sim, "gps", pos_lat),
        vel_lat + nominal_read_delay_s(sim, "gps", vel_end),
        imu_lat if imu_latency_s is None else imu_latency_s,
    )


def periodic_delay_s(log_: Log, stream: str, rate_hz: float) -> float:
    """Mean host-time delay (s) of a sensor sampled at whole periods of simulation time
    (the magnetometer, the altimeters): its records' host time since the simulation's
    start, modulo the period."""
    host = int(simulation_record(log_)["time"]["host_epoch_ns"])
    period = round(NS / rate_hz)
    delay = (log_[stream].t_ns.astype(np.int64) - host) % period
    if delay.max() > 0.9 * period:  # a delay near a whole period would alias
        raise ValueError(
            f"{stream}: delays reach {delay.max() / NS:.3f} s of a {period / NS} s period"
        )
    return float(delay.mean()) / NS


def tuning_truths(log_: Log, imu_latency_s: float) -> dict[str, float]:
    """What a tune of a simulated log should find, by name: the GPS latencies
    (:func:`effective_latencies`), the magnetometer's and the altimeters' latencies the
    same way from their records' host times, and the mounts and per-sample noise σ the
    simulator injected (``arm0..2``, ``pos_sigma0..2``, ``vel_sigma0..2``, ``sonar0..2``,
    ``radar0..2``, ``accel_sigma``, ``gyro_sigma``), the compass's hard iron
    (``hard_iron0..2``, T, body FRD) and the site's declination (``declination``, rad)."""
    sim = simulation_record(log_)
    eff = effective_latencies(log_, imu_latency_s)
    out = {
        "gps_pos_lat": eff.gps_position_latency_s,
        "gps_vel_lat": eff.gps_velocity_latency_s,
        "accel_sigma": float(sim["imu.accel_noise_mps2"]),
        "gyro_sigma": float(sim["imu.gyro_noise_radps"]),
    }
    for sensor, key in (("mag", "mag_lat"), ("sonar", "sonar_lat"), ("radar", "radar_lat")):
        delay = periodic_delay_s(log_, sensor, float(sim[f"{sensor}.rate_hz"]))
        out[key] = delay - eff.clock_offset_s
    for i in range(3):
        out[f"arm{i}"] = float(sim["gps.antenna_position_m"][i])
        out[f"pos_sigma{i}"] = float(sim["gps.position_noise_m"][i])
        out[f"vel_sigma{i}"] = float(sim["gps.velocity_noise_mps"][i])
        out[f"sonar{i}"] = float(sim["sonar.position_m"][i])
        out[f"radar{i}"] = float(sim["radar.position_m"][i])
        out[f"hard_iron{i}"] = float(sim["mag.hard_iron_t"][i])
    out["declination"] = math.radians(float(sim["mag.declination_deg"]))
    return out


# --- the findings against the injected values -------------------------------------------------


@dataclass(frozen=True)
class Row:
    """One recovered value: the ``nav-tune tune --json`` entry ``group.name`` (element
    ``axis``), its truth's name in :func:`tuning_truths`, and how it is shown (``unit`` and
    ``scale`` from SI; ``relative``: judged as a fraction of the truth, as a σ is).
    ``sigma_of_var``: the entry is a variance-like configuration key (the ``acls``
    estimates) and the row shows σ = √(value · sigma_of_var) (1 for a variance, the IMU's
    rate for an accelerometer's density, 4 × the rate for the gyro's quaternion density).
    ``tolerance``: the tuning issue's accuracy target (SI, or a fraction when ``relative``);
    None where it sets none."""

    label: str
    group: str
    name: str
    axis: int | None
    truth: str
    unit: str
    scale: float
    relative: bool = False
    sigma_of_var: float = 0.0
    tolerance: float | None = None


_AXES: Final = ("N", "E", "D")
_BODY: Final = ("x", "y", "z")
IMU_RATE_HZ: Final = 100.0  # the simulator's IMU (an ACLS row's density → per-sample σ)
# The tuning issue's targets: GPS latencies within 5 ms, the antenna within 3 cm per axis,
# IMU and GPS noise σ within 15 %.
LATENCY_TOLERANCE_S: Final = 0.005
LEVER_ARM_TOLERANCE_M: Final = 0.03
SIGMA_TOLERANCE: Final = 0.15
ROWS: Final = (
    Row("GPS position latency", "gps", "position_latency_s", None, "gps_pos_lat", "ms", 1e3,
        tolerance=LATENCY_TOLERANCE_S),
    Row("GPS velocity latency", "gps", "velocity_latency_s", None, "gps_vel_lat", "ms", 1e3,
        tolerance=LATENCY_TOLERANCE_S),
    *(Row(f"GPS lever arm {a}", "gps", "lever_arm_m", i, f"arm{i}", "cm", 1e2,
          tolerance=LEVER_ARM_TOLERANCE_M) for i, a in enumerate(_BODY)),
    *(Row(f"GPS position σ {a}", "gps", "position_sigma_m", i, f"pos_sigma{i}", "mm", 1e3, True,
          tolerance=SIGMA_TOLERANCE) for i, a in enumerate(_AXES)),
    *(Row(f"GPS velocity σ {a}", "gps", "velocity_sigma_mps", i, f"vel_sigma{i}", "mm/s", 1e3,
          True, tolerance=SIGMA_TOLERANCE) for i, a in enumerate(_AXES)),
    *(Row(f"IMU accel σ {a}", "imu", "accel_sigma_mps2", i, "accel_sigma", "m/s²", 1.0, True,
          tolerance=SIGMA_TOLERANCE) for i, a in enumerate(_AXES)),
    Row("IMU gyro σ", "imu", "gyro_sigma_radps", None, "gyro_sigma", "mrad/s", 1e3, True,
        tolerance=SIGMA_TOLERANCE),
    Row("mag latency", "mag", "latency_s", None, "mag_lat", "ms", 1e3),
    Row("sonar latency", "sonar", "latency_s", None, "sonar_lat", "ms", 1e3),
    Row("radar latency", "radar", "latency_s", None, "radar_lat", "ms", 1e3),
    *(Row(f"sonar position {a}", "sonar", "position_m", i, f"sonar{i}", "cm", 1e2)
      for i, a in enumerate(_BODY[:2])),
    *(Row(f"radar position {a}", "radar", "position_m", i, f"radar{i}", "cm", 1e2)
      for i, a in enumerate(_BODY[:2])),
    # The compass calibration (tune --compass), judged by its interval.
    *(Row(f"compass hard iron {a}", "compass", "hard_iron_t", i, f"hard_iron{i}", "µT", 1e6)
      for i, a in enumerate(_BODY)),
    Row("compass declination", "compass", "declination_rad", 0, "declination", "°",
        180.0 / math.pi),
    # The third estimate (autocovariance least squares at the tuned configuration).
    *(Row(f"ACLS GPS position σ {a}", "acls", "gps.position_var_m2", i, f"pos_sigma{i}", "mm",
          1e3, True, 1.0) for i, a in enumerate(_AXES)),
    *(Row(f"ACLS GPS velocity σ {a}", "acls", "gps.velocity_var_m2ps2", i, f"vel_sigma{i}",
          "mm/s", 1e3, True, 1.0) for i, a in enumerate(_AXES)),
    *(Row(f"ACLS IMU accel σ {a}", "acls", "process.accel_var_m2ps3", i, "accel_sigma", "m/s²",
          1.0, True, IMU_RATE_HZ) for i, a in enumerate(_AXES)),
    Row("ACLS IMU gyro σ", "acls", "process.quat_var_ps", None, "gyro_sigma", "mrad/s", 1e3, True,
        4.0 * IMU_RATE_HZ),
)  # fmt: skip


def row_entry(summary: Mapping[str, Any], row: Row) -> dict[str, Any] | None:
    """The tune summary's value, 95 % interval and excitation for ``row`` (SI; a σ for a
    variance-like row), or None when the tune did not fit it (or its group: a tune without
    ``--compass`` has ``"compass": null``)."""
    p = (summary.get(row.group) or {}).get(row.name)
    if p is None:
        return None
    value, ci, excited = p["value"], p["ci95"], p["excited"]
    if row.axis is not None and isinstance(value, list):  # else a one-element vector's scalar
        value, ci, excited = value[row.axis], ci[row.axis], excited[row.axis]
    lo, hi = ci

    def shown(x: float | None) -> float:
        if x is None:
            return math.nan
        return math.sqrt(max(float(x), 0.0) * row.sigma_of_var) if row.sigma_of_var else float(x)

    return {
        "value": shown(value),
        "lo": shown(lo),
        "hi": shown(hi),
        "excited": bool(excited),
    }


def within_tolerance(row: Row, value: float, truth: float) -> bool | None:
    """Whether ``value`` meets ``row``'s accuracy target against ``truth`` (None: no target)."""
    if row.tolerance is None:
        return None
    error = abs(value - truth)
    return bool(error <= row.tolerance * (abs(truth) if row.relative else 1.0))


# --- where a tune of a simulated log starts -----------------------------------------------

# Simulator settings that leave every injected error with one true value: no vibration, no
# Gauss–Markov GPS error, no GPS outliers (the σ a tune fits are then the white noise's).
KNOWN_ERRORS_ONLY: Final[dict[str, Any]] = {
    "imu.vibration_amplitude_mps2": 0.0,
    "imu.vibration_amplitude_radps": 0.0,
    "gps.gauss_markov_sigma_m": [0.0, 0.0, 0.0],
    "gps.outlier_rate": 0.0,
}
# The simulator's default imu.latency_s: the clock the other latencies are timed by.
SIM_IMU_LATENCY_S: Final = 0.008


def unmeasured_start_toml(title: str, declination_rad: float | None = None) -> str:
    """The configuration a user starts from who has measured nothing: the thesis' Table 2
    noise, every aid source's latency 0, the GPS antenna at the CG (a simulated log's
    vehicle facts hold the true values, which such a user would not have), the IMU's
    latency the simulator's. With ``declination_rad``: also a compass never calibrated
    (no hard iron, S = I) at that declination (rad, east positive)."""
    compass = (
        ""
        if declination_rad is None
        else "hard_iron_t = [0.0, 0.0, 0.0]\n"
        "soft_iron = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n"
        f"declination_rad = {declination_rad!r}\n"
    )
    return f"""\
# {title}
[filter]
imu_latency_s = {SIM_IMU_LATENCY_S}

[gps]
antenna_position_m = [0.0, 0.0, 0.0]
position_latency_s = 0.0
velocity_latency_s = 0.0

[mag]
latency_s = 0.0
{compass}
[sonar]
latency_s = 0.0

[radar]
latency_s = 0.0
"""
