"""Sensor error models: pseudo-measurements from the true motion (the thesis §3.3.1).

Each model samples a :class:`~nav_tune.sim.truth.Trajectory` at its own instants, turns
the truth into what the sensor measures (the corrections of the thesis §3.2 applied in
reverse: lever arms, mounting rotation, latencies), adds its errors, and returns
:class:`Message` objects: the records (:mod:`nav_tune.parsers.records`) that one wire
unit carries, and when its last byte reaches the recorder's port. Everything is
vectorised with NumPy and seeded: :func:`simulate_sensors` gives each sensor its own
child of ``numpy.random.SeedSequence(seed)`` (IMU, GPS, magnetometer, sonar, radar, in
that order), and each model draws a fixed sequence of arrays whatever its settings, so
switching one error off leaves every other draw unchanged. Every value drawn from the
seed (actual biases, phases, Gauss–Markov start, outlier and echo events) is returned in
``drawn`` for the capture's ``simulation`` record.

Time. Simulation time t (s, ns as int64) runs from 0 to the trajectory's duration.
A sample's *validity* instant is when the truth is taken; its message's last byte reaches
the recorder's port ``latency`` later (keys ``*.latency_s``), so "the measurement whose
last byte arrives at t is the truth at t − latency". Sensor clocks: MAVLink time fields
count from a boot ``time.boot_offset_s`` before t = 0; GPS time tags are the GPS time of
the validity instant (:class:`Timebase`).

Models (units SI, NED / body FRD, quaternions body→NED):

* IMU (:func:`imu_measurements`): specific force at the IMU, ``f = Rᵀ(a − g) + ω̇×r +
  ω×(ω×r)`` (the thesis' eq. 3 solved for the measurement), rate ω; then
  ``(1 + scale)·x + bias(t) + vibration + white noise``, quantized. bias(t) = turn-on
  bias + random walk + step at ``imu.bias_step_time_s``; the vibration is a sinusoid per
  axis (phases drawn) while ``engine.running``.
* GPS (:func:`gps_measurements`): antenna position ``p + R·r`` at the epoch (exactly the
  message's GPS time tag), velocity ``v + R·(ω×r)`` at its own validity instant; white +
  first-order Gauss–Markov position error, white velocity error, outliers, fix-type
  changes scaling errors and reported σ, outages (silent, or no-fix messages).
  Position and velocity latencies are separate: the position message ends at epoch +
  position latency; the velocity message ends a fixed gap later (the velocity frame's
  maximum length at the line rate; 0 for UBX, where NAV-PVT carries both), and its
  velocity is the truth at that end − velocity latency. NovAtel BESTVEL reports the
  difference to the epoch in its latency field.
* Magnetometer (:func:`mag_measurements`): the earth field from declination,
  inclination and intensity in NED, rotated to body (Rᵀ) and to sensor axes (Mᵀ, M the
  sensor→body mounting rotation), then ``S·B + hard iron + k·I + noise`` (k
  ``mag.motor_t_per_a``, I the true battery current below), clipped at ±2 gauss.
* Power (:func:`power_measurements`): the thrust ratio r = −f_z/g (f the specific force
  at the centre of gravity, body z: the rotor thrust along body −z; 1 in hover, 0 with
  the engine off), throttle = ``power.hover_throttle``·r clipped to [0, 1], battery
  current = ``power.idle_current_a`` + ``power.hover_current_a``·r^1.5 (rotor power ∝
  thrust^1.5) — the true current the motor interference follows — and the logged
  current with white noise. Sent as MAVLink BATTERY_STATUS + VFR_HUD. On the ground the
  trajectory's rest states need hover thrust too: the model keeps r = 1 there.
* Sonar and radar (:func:`range_measurements`): straight down from the sensor's mount
  ``p + R·r`` to the terrain (the thesis §3.2.3 assumes the beam finds the closest
  ground, straight down, whatever the attitude): no echo beyond the maximum range or on
  a dropout, closer than the minimum reads the minimum, spurious short echoes uniform
  between the minimum and the true range, noise ``σ0 + fraction·range``. Radar ranges
  are quantized to its resolution; beyond DISTANCE_SENSOR's 655.35 m they are no-return.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pymap3d
from scipy.signal import lfilter

from nav_tune.atmosphere import isa_pressure_pa
from nav_tune.log import FIX_NONE
from nav_tune.parsers.records import (
    BaroSample,
    GpsPosition,
    GpsVelocity,
    ImuSample,
    MagSample,
    PowerSample,
    RadarRange,
    Record,
    SonarRange,
)
from nav_tune.sim.config import FIX_NOISE_SCALE, SimConfig
from nav_tune.sim.truth import GRAVITY_MPS2, FloatArray, Trajectory, TruthSamples

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

NS = 1_000_000_000
GPS_UNIX_OFFSET_S = 315_964_800  # UNIX time of the GPS epoch, 1980-01-06 00:00 UTC
GPS_LEAP_SECONDS = 18  # GPS − UTC since 2017-01-01 (no leap second announced since)
HMR2300_FULL_SCALE_T = 2e-4  # ±2 gauss
DISTANCE_SENSOR_MAX_M = 655.35  # MAVLink DISTANCE_SENSOR.current_distance: uint16 cm
# Longest velocity frame each GNSS protocol sends after its position frame, bytes: NovAtel
# BESTVEL (28-byte header + 44 + CRC), an NMEA sentence (82 characters, the standard's
# limit); UBX NAV-PVT carries position and velocity in one frame.
VELOCITY_FRAME_MAX_BYTES = {"novatel-oem": 76, "nmea": 82, "ubx": 0}
BITS_PER_BYTE = 10  # 8N1: start bit, 8 data bits, stop bit


def byte_ns(baud: int) -> int:
    """Duration of one byte on an 8N1 serial line, whole ns."""
    return round(BITS_PER_BYTE * NS / baud)


@dataclass(frozen=True)
class Timebase:
    """The clocks of a simulation, each as ns at simulation time 0.

    ``host_epoch_ns``: host (UNIX) time; ``gps_epoch_ns``: GPS time (ns since the GPS
    epoch, GPS time scale) of the same instant; ``boot_ns``: the sensors' boot clocks.
    """

    host_epoch_ns: int
    gps_epoch_ns: int
    boot_ns: int

    @classmethod
    def from_config(cls, cfg: SimConfig) -> Timebase:
        host = cfg.integer("time.host_epoch_s") * NS
        gps = host - GPS_UNIX_OFFSET_S * NS + GPS_LEAP_SECONDS * NS
        return cls(host, gps, round(cfg.number("time.boot_offset_s") * NS))

    def as_dict(self) -> dict[str, int]:
        return {
            "host_epoch_ns": self.host_epoch_ns,
            "gps_epoch_ns": self.gps_epoch_ns,
            "boot_ns": self.boot_ns,
        }


@dataclass(frozen=True)
class Message:
    """One wire unit of a port: its records and the simulation time (ns) its last byte
    reaches the recorder's port."""

    end_ns: int
    records: tuple[Record, ...]


@dataclass
class SensorOutput:
    """A sensor's messages in time order and the values drawn for it (JSON-compatible)."""

    messages: list[Message]
    drawn: dict[str, Any] = field(default_factory=dict)
    derived: dict[str, Any] = field(default_factory=dict)


# ------------------------------------------------------------------ geometry


def rotation_matrices(q: FloatArray) -> FloatArray:
    """(N, 3, 3) body→NED rotation matrices of (N, 4) unit quaternions (w, x, y, z)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    r = np.empty((len(q), 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def body_to_ned(r: FloatArray, v: FloatArray) -> FloatArray:
    """R·v for each sample (v (N, 3) or one (3,) vector)."""
    out: FloatArray = np.einsum("nij,nj->ni", r, np.broadcast_to(v, (len(r), 3)))
    return out


def ned_to_body(r: FloatArray, v: FloatArray) -> FloatArray:
    """Rᵀ·v for each sample."""
    out: FloatArray = np.einsum("nji,nj->ni", r, np.broadcast_to(v, (len(r), 3)))
    return out


def euler_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    """``Rz(yaw)·Ry(pitch)·Rx(roll)`` (radians)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    out: FloatArray = rz @ ry @ rx
    return out


def mag_rotation(cfg: SimConfig) -> FloatArray:
    """The magnetometer's sensor→body rotation from ``mag.mounting_rpy_deg``."""
    roll, pitch, yaw = np.radians(cfg.vector("mag.mounting_rpy_deg"))
    return euler_matrix(float(roll), float(pitch), float(yaw))


def mount_position(truth: TruthSamples, r_body: FloatArray) -> tuple[FloatArray, FloatArray]:
    """NED position and velocity of a point at ``r_body`` (body FRD about the CG)."""
    r = rotation_matrices(truth.quat_body_to_ned)
    p = truth.position_ned_m + body_to_ned(r, r_body)
    v = truth.velocity_ned_mps + body_to_ned(
        r, np.cross(truth.omega_body_radps, np.broadcast_to(r_body, (len(truth), 3)))
    )
    return p, v


def specific_force(truth: TruthSamples, r_imu: FloatArray) -> FloatArray:
    """Specific force at an IMU mounted at ``r_imu`` (body FRD), body axes, m/s².

    The inverse of the thesis' eq. 3: ``f = Rᵀ(a − g) + ω̇×r + ω×(ω×r)`` with
    ``g = (0, 0, GRAVITY_MPS2)`` in NED (flat earth, no earth rate).
    """
    r = rotation_matrices(truth.quat_body_to_ned)
    g = np.array([0.0, 0.0, GRAVITY_MPS2])
    w, wdot = truth.omega_body_radps, truth.omega_dot_body_radps2
    arm = np.broadcast_to(r_imu, w.shape)
    return (
        ned_to_body(r, truth.accel_ned_mps2 - g)
        + np.cross(wdot, arm)
        + np.cross(w, np.cross(w, arm))
    )


def sample_times_ns(rate_hz: float, duration_s: float) -> IntArray:
    """Sample instants k·period (ns) in [0, duration]; period rounded to whole ns."""
    period = round(NS / rate_hz)
    count = round(duration_s * NS) // period + 1
    return np.arange(count, dtype=np.int64) * period


def _seconds(t_ns: IntArray) -> FloatArray:
    return t_ns.astype(np.float64) / NS


def _quantize(x: FloatArray, step: float) -> FloatArray:
    return np.round(x / step) * step if step > 0 else x


def gauss_markov(
    n: int, dt_s: float, sigma: FloatArray, tau_s: float, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """``n`` samples (n, k) of first-order Gauss–Markov processes, stationary σ ``sigma``
    (k,), correlation time ``tau_s``, sampled every ``dt_s``: x₀ ~ N(0, σ²),
    ``x_{i+1} = φ·x_i + σ·√(1 − φ²)·w_i``, φ = exp(−dt/τ). Returns (samples, x₀)."""
    phi = math.exp(-dt_s / tau_s)
    w = rng.standard_normal((max(n, 1), len(sigma)))
    unit = np.empty_like(w)
    unit[0] = w[0]
    if n > 1:
        unit[1:] = lfilter(
            [math.sqrt(1.0 - phi * phi)], [1.0, -phi], w[1:], axis=0, zi=[phi * w[0]]
        )[0]
    x = unit[:n] * sigma
    return x, unit[0] * sigma


# ------------------------------------------------------------------ IMU


@dataclass
class ImuOutput(SensorOutput):
    """IMU messages plus the truth at the IMU instants and the biases injected there."""

    t_ns: IntArray = field(default_factory=lambda: np.zeros(0, np.int64))
    truth: TruthSamples | None = None
    accel_bias: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    gyro_bias: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))


@dataclass(frozen=True)
class ImuMeasurements:
    """Measured specific force and rate (N, 3), the biases in them, and the drawn values."""

    accel: FloatArray
    gyro: FloatArray
    accel_bias: FloatArray
    gyro_bias: FloatArray
    drawn: dict[str, Any]


def _bias_path(
    initial: FloatArray, z: FloatArray, dt: float, *, walk: float, step: FloatArray, at: BoolArray
) -> FloatArray:
    """Turn-on bias + random walk (density ``walk``, from 0 at the first sample, unit
    normal draws ``z``) + ``step`` where ``at``."""
    increments = np.vstack([np.zeros((1, 3)), z[1:] * (walk * math.sqrt(dt))])
    out: FloatArray = initial + np.cumsum(increments, axis=0) + step * at[:, None]
    return out


def imu_measurements(
    truth: TruthSamples, cfg: SimConfig, rng: np.random.Generator
) -> ImuMeasurements:
    """The IMU's measured specific force and rate at ``truth``'s instants (module docstring)."""
    n, t = len(truth), truth.t_s
    dt = 1.0 / cfg.number("imu.rate_hz")
    drawn: dict[str, Any] = {}
    biases = {}
    for name, key, sigma_key in (
        ("accel", "imu.accel_bias_mps2", "imu.accel_bias_sigma_mps2"),
        ("gyro", "imu.gyro_bias_radps", "imu.gyro_bias_sigma_radps"),
    ):
        z = rng.standard_normal(3)  # drawn even when the bias is given: fixed draw sequence
        given = cfg.optional_vector(key)
        biases[name] = given if given is not None else z * cfg.number(sigma_key)
        drawn[key] = biases[name].tolist()
    phases = rng.uniform(0.0, 2.0 * math.pi, (2, 3))
    z_walk_a, z_walk_g, z_noise_a, z_noise_g = (rng.standard_normal((n, 3)) for _ in range(4))
    step_time = cfg.optional_number("imu.bias_step_time_s")
    step_mask = t >= step_time if step_time is not None else np.zeros(n, dtype=bool)
    accel_bias = _bias_path(
        biases["accel"], z_walk_a, dt, walk=cfg.number("imu.accel_bias_walk_mps2_per_sqrt_s"),
        step=cfg.vector("imu.accel_bias_step_mps2"), at=step_mask,
    )  # fmt: skip
    gyro_bias = _bias_path(
        biases["gyro"], z_walk_g, dt, walk=cfg.number("imu.gyro_bias_walk_radps_per_sqrt_s"),
        step=cfg.vector("imu.gyro_bias_step_radps"), at=step_mask,
    )  # fmt: skip
    engine = 1.0 if cfg.flag("engine.running") else 0.0
    arg = 2.0 * math.pi * cfg.number("imu.vibration_frequency_hz") * t[:, None]
    vib_a = engine * cfg.number("imu.vibration_amplitude_mps2") * np.sin(arg + phases[0])
    vib_g = engine * cfg.number("imu.vibration_amplitude_radps") * np.sin(arg + phases[1])
    f = specific_force(truth, cfg.vector("imu.position_m"))
    accel = (1.0 + cfg.vector("imu.accel_scale_error")) * f + accel_bias + vib_a
    accel = accel + z_noise_a * cfg.number("imu.accel_noise_mps2")
    gyro = (1.0 + cfg.vector("imu.gyro_scale_error")) * truth.omega_body_radps + gyro_bias + vib_g
    gyro = gyro + z_noise_g * cfg.number("imu.gyro_noise_radps")
    drawn["imu.vibration_phase_accel_rad"] = phases[0].tolist()
    drawn["imu.vibration_phase_gyro_rad"] = phases[1].tolist()
    drawn["imu.accel_bias_end_mps2"] = accel_bias[-1].tolist()
    drawn["imu.gyro_bias_end_radps"] = gyro_bias[-1].tolist()
    return ImuMeasurements(
        _quantize(accel, cfg.number("imu.accel_resolution_mps2")),
        _quantize(gyro, cfg.number("imu.gyro_resolution_radps")),
        accel_bias,
        gyro_bias,
        drawn,
    )


def simulate_imu(
    trajectory: Trajectory, cfg: SimConfig, time: Timebase, rng: np.random.Generator
) -> ImuOutput:
    """IMU samples at ``imu.rate_hz`` as MAVLink-ready :class:`ImuSample` messages."""
    t_ns = sample_times_ns(cfg.number("imu.rate_hz"), trajectory.duration_s)
    truth = trajectory.sample(_seconds(t_ns))
    m = imu_measurements(truth, cfg, rng)
    latency = round(cfg.number("imu.latency_s") * NS)
    host, boot = time.host_epoch_ns, time.boot_ns
    messages = []
    for tk, end, f, w in zip(
        t_ns.tolist(), (t_ns + latency).tolist(), m.accel.tolist(), m.gyro.tolist(), strict=True
    ):
        imu = ImuSample(host + end, f[0], f[1], f[2], w[0], w[1], w[2], sensor_time_ns=boot + tk)
        messages.append(Message(end, (imu,)))
    return ImuOutput(messages, m.drawn, {}, t_ns, truth, m.accel_bias, m.gyro_bias)


# ------------------------------------------------------------------ GPS


@dataclass(frozen=True)
class GpsEpochs:
    """Per-epoch GPS measurement arrays (K epochs), NED about the origin.

    ``t_ns``: epochs (validity of the position); ``velocity_t_ns``: validity of the
    velocity (``has_velocity``: within the trajectory, so measured); ``position`` /
    ``velocity``: measured antenna position (m) and velocity (m/s), NED; ``sigma_p`` /
    ``sigma_v``: reported 1σ; ``fix``: fix type; ``outage``: in an outage; ``outlier``:
    an outlier epoch.
    """

    t_ns: IntArray
    velocity_t_ns: IntArray
    has_velocity: BoolArray
    position: FloatArray
    velocity: FloatArray
    sigma_p: FloatArray
    sigma_v: FloatArray
    fix: IntArray
    outage: BoolArray
    outlier: BoolArray
    drawn: dict[str, Any]
    derived: dict[str, Any]


def _fix_schedule(
    cfg: SimConfig, t_s: FloatArray
) -> tuple[IntArray, FloatArray, list[list[float]]]:
    """Fix type and noise scale per epoch, and the effective change list [t, fix, scale].

    The configured errors are those of ``gps.fix_type``; a change without its own noise
    scale takes the ratio of :data:`FIX_NOISE_SCALE` between its fix type and that one.
    """
    start = cfg.integer("gps.fix_type")
    fix = np.full(len(t_s), start, dtype=np.int64)
    scale = np.ones(len(t_s))
    effective = []
    for row in cfg.rows("gps.fix_changes"):
        t0, f = row[0], int(row[1])
        s = row[2] if len(row) == 3 else FIX_NOISE_SCALE[f] / FIX_NOISE_SCALE[start]
        fix[t_s >= t0], scale[t_s >= t0] = f, s
        effective.append([t0, f, s])
    return fix, scale, effective


def _in_intervals(t_s: FloatArray, intervals: list[list[float]]) -> BoolArray:
    mask = np.zeros(len(t_s), dtype=bool)
    for start, end in intervals:
        mask |= (t_s >= start) & (t_s < end)
    return mask


def gps_measurements(trajectory: Trajectory, cfg: SimConfig, rng: np.random.Generator) -> GpsEpochs:
    """The GPS receiver's measurements at each epoch (module docstring), before encoding."""
    protocol = cfg.text("gps.protocol")
    duration_ns = round(trajectory.duration_s * NS)
    t_ns = sample_times_ns(cfg.number("gps.rate_hz"), trajectory.duration_s)
    gap = VELOCITY_FRAME_MAX_BYTES[protocol] * byte_ns(cfg.integer("gps.baud"))
    vel_offset = (
        round(cfg.number("gps.position_latency_s") * NS)
        + gap
        - round(cfg.number("gps.velocity_latency_s") * NS)
    )
    vel_t_ns = t_ns + vel_offset
    k, t_s = len(t_ns), _seconds(t_ns)
    dt = 1.0 / cfg.number("gps.rate_hz")
    z_white, z_vel, z_out = (rng.standard_normal((k, 3)) for _ in range(3))
    gm, gm0 = gauss_markov(
        k, dt, cfg.vector("gps.gauss_markov_sigma_m"), cfg.number("gps.gauss_markov_time_s"), rng
    )
    u_out = rng.random(k)
    fix, scale, changes = _fix_schedule(cfg, t_s)
    outage = _in_intervals(t_s, cfg.rows("gps.outages_s"))
    outlier = (u_out < cfg.number("gps.outlier_rate")) & ~outage
    white = cfg.vector("gps.position_noise_m")
    arm = cfg.vector("gps.antenna_position_m")
    p_ant, _ = mount_position(trajectory.sample(t_s), arm)
    in_span = (vel_t_ns >= 0) & (vel_t_ns <= duration_ns)
    vel_truth = trajectory.sample(np.clip(_seconds(vel_t_ns), 0.0, trajectory.duration_s))
    _, v_ant = mount_position(vel_truth, arm)
    jumps = z_out * cfg.number("gps.outlier_sigma_m") * outlier[:, None]
    position = p_ant + (z_white * white + gm) * scale[:, None] + jumps
    v_noise = cfg.vector("gps.velocity_noise_mps")
    velocity = v_ant + z_vel * v_noise * scale[:, None]
    reported_p = cfg.optional_vector("gps.reported_position_sigma_m")
    if reported_p is None:
        reported_p = np.hypot(white, cfg.vector("gps.gauss_markov_sigma_m"))
    reported_v = cfg.optional_vector("gps.reported_velocity_sigma_mps")
    reported_v = v_noise if reported_v is None else reported_v
    drawn = {
        "gps.gauss_markov_initial_m": gm0.tolist(),
        "gps.outliers": [
            [float(t_s[i]), *jumps[i].tolist()] for i in np.flatnonzero(outlier).tolist()
        ],
    }
    derived = {
        "gps.velocity_validity_offset_s": vel_offset / NS,
        "gps.fix_changes": changes,
        "gps.velocity_epochs_outside_trajectory": int(np.count_nonzero(~in_span)),
    }
    return GpsEpochs(
        t_ns, vel_t_ns, in_span, position, velocity,
        reported_p * scale[:, None], reported_v * scale[:, None], fix, outage, outlier,
        drawn, derived,
    )  # fmt: skip


def _geodetic(ned: FloatArray, cfg: SimConfig) -> tuple[FloatArray, FloatArray, FloatArray]:
    lat, lon, h = pymap3d.ned2geodetic(
        ned[:, 0], ned[:, 1], ned[:, 2],
        cfg.number("origin.lat_deg"), cfg.number("origin.lon_deg"), cfg.number("origin.height_m"),
    )  # fmt: skip
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(h, float)


def simulate_gps(
    trajectory: Trajectory, cfg: SimConfig, time: Timebase, rng: np.random.Generator
) -> SensorOutput:
    """GPS messages: per epoch a position message, then a velocity message (one NAV-PVT
    message carrying both for UBX); outages silent or no-fix (``gps.outage_mode``)."""
    g = gps_measurements(trajectory, cfg, rng)
    protocol = cfg.text("gps.protocol")
    lat, lon, h = _geodetic(g.position, cfg)
    pos_latency = round(cfg.number("gps.position_latency_s") * NS)
    vel_latency = round(cfg.number("gps.velocity_latency_s") * NS)
    sats, no_fix = cfg.integer("gps.satellites"), cfg.text("gps.outage_mode") == "no_fix"
    held: tuple[float, float, float] | None = None
    messages: list[Message] = []
    for i, tk in enumerate(g.t_ns.tolist()):
        tag, end_p = time.gps_epoch_ns + tk, tk + pos_latency
        sn, se, sd = g.sigma_p[i].tolist()
        if g.outage[i]:
            if no_fix:
                at = held if held is not None else (float(lat[i]), float(lon[i]), float(h[i]))
                pos = GpsPosition(
                    time.host_epoch_ns + end_p, at[0], at[1], at[2], sn, se, sd, FIX_NONE, 0,
                    sensor_time_ns=tag,
                )  # fmt: skip
                messages.append(Message(end_p, (pos,)))
            continue
        held = (float(lat[i]), float(lon[i]), float(h[i]))
        pos = GpsPosition(
            time.host_epoch_ns + end_p, held[0], held[1], held[2], sn, se, sd, int(g.fix[i]),
            sats, sensor_time_ns=tag,
        )  # fmt: skip
        if not g.has_velocity[i]:
            messages.append(Message(end_p, (pos,)))
            continue
        tv = int(g.velocity_t_ns[i])
        end_v = tv + vel_latency
        vn, ve, vd = g.velocity[i].tolist()
        svn, sve, svd = g.sigma_v[i].tolist()
        vel = GpsVelocity(
            time.host_epoch_ns + end_v, vn, ve, vd, svn, sve, svd, latency_s=(tk - tv) / NS,
            sensor_time_ns=tag,
        )  # fmt: skip
        if protocol == "ubx":  # one NAV-PVT: the velocity's end is the position's
            messages.append(Message(end_p, (pos, vel)))
        else:
            messages += [Message(end_p, (pos,)), Message(end_v, (vel,))]
    return SensorOutput(messages, g.drawn, g.derived)


# ------------------------------------------------------------------ magnetometer


def earth_field_ned(
    declination_deg: float, inclination_deg: float, intensity_t: float
) -> FloatArray:
    """The earth field (T) in NED from declination (east +), inclination (down +), intensity."""
    d, i = math.radians(declination_deg), math.radians(inclination_deg)
    unit = [math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)]
    return np.array(unit, dtype=np.float64) * intensity_t


def thrust_ratio(truth: TruthSamples, cfg: SimConfig) -> FloatArray:
    """Rotor thrust over hover thrust at ``truth``'s instants: −f_z/g, f the specific force
    at the centre of gravity in body axes (0 with the engine off)."""
    if not cfg.flag("engine.running"):
        return np.zeros(len(truth))
    f = specific_force(truth, np.zeros(3))
    return np.asarray(np.maximum(-f[:, 2] / GRAVITY_MPS2, 0.0), dtype=np.float64)


def true_current_a(truth: TruthSamples, cfg: SimConfig) -> FloatArray:
    """The battery current (A) the vehicle draws at ``truth``'s instants (module docstring)."""
    r = thrust_ratio(truth, cfg)
    out: FloatArray = (
        cfg.number("power.idle_current_a") + cfg.number("power.hover_current_a") * r**1.5
    )
    return out


def mag_measurements(
    truth: TruthSamples, cfg: SimConfig, rng: np.random.Generator
) -> tuple[FloatArray, int]:
    """Measured field (N, 3) in sensor axes, T, and how many samples were clipped."""
    field_ned = earth_field_ned(
        cfg.number("mag.declination_deg"),
        cfg.number("mag.inclination_deg"),
        cfg.number("mag.intensity_t"),
    )
    body = ned_to_body(rotation_matrices(truth.quat_body_to_ned), field_ned)
    sensor = body @ mag_rotation(cfg)  # rows: Mᵀ·b
    z = rng.standard_normal((len(truth), 3))
    m = sensor @ cfg.matrix("mag.soft_iron").T + cfg.vector("mag.hard_iron_t")
    motor = cfg.vector("mag.motor_t_per_a")
    if motor.any():  # only then: a flight without interference stays bit-identical
        m = m + true_current_a(truth, cfg)[:, None] * motor
    m = m + z * cfg.number("mag.noise_t")
    clipped = np.abs(m) > HMR2300_FULL_SCALE_T
    return np.clip(m, -HMR2300_FULL_SCALE_T, HMR2300_FULL_SCALE_T), int(
        np.count_nonzero(clipped.any(axis=1))
    )


def simulate_mag(
    trajectory: Trajectory, cfg: SimConfig, time: Timebase, rng: np.random.Generator
) -> SensorOutput:
    """Magnetometer messages (one :class:`MagSample` each)."""
    t_ns = sample_times_ns(cfg.number("mag.rate_hz"), trajectory.duration_s)
    m, clipped = mag_measurements(trajectory.sample(_seconds(t_ns)), cfg, rng)
    ends = t_ns + round(cfg.number("mag.latency_s") * NS)
    messages = [
        Message(end, (MagSample(time.host_epoch_ns + end, v[0], v[1], v[2]),))
        for end, v in zip(ends.tolist(), m.tolist(), strict=True)
    ]
    return SensorOutput(messages, {}, {"mag.clipped_samples": clipped})


# ------------------------------------------------------------------ power


def simulate_power(
    trajectory: Trajectory, cfg: SimConfig, time: Timebase, rng: np.random.Generator
) -> SensorOutput:
    """Power messages: per sample one BATTERY_STATUS (current, with noise) and one VFR_HUD
    (throttle), in one wire unit."""
    t_ns = sample_times_ns(cfg.number("power.rate_hz"), trajectory.duration_s)
    truth = trajectory.sample(_seconds(t_ns))
    noise = rng.standard_normal(len(t_ns)) * cfg.number("power.current_noise_a")
    true_current = true_current_a(truth, cfg)
    current = true_current + noise
    throttle = np.clip(cfg.number("power.hover_throttle") * thrust_ratio(truth, cfg), 0.0, 1.0)
    ends = t_ns + round(cfg.number("power.latency_s") * NS)
    messages = [
        Message(end, (PowerSample(time.host_epoch_ns + end, current_a=i),
                      PowerSample(time.host_epoch_ns + end, throttle=u)))
        for end, i, u in zip(ends.tolist(), current.tolist(), throttle.tolist(), strict=True)
    ]  # fmt: skip
    derived = {
        "power.true_current_range_a": [float(true_current.min()), float(true_current.max())],
        "power.throttle_range": [float(throttle.min()), float(throttle.max())],
    }
    return SensorOutput(messages, {}, derived)


# ------------------------------------------------------------------ sonar and radar


def terrain_height(cfg: SimConfig, north: FloatArray, east: FloatArray) -> FloatArray:
    """Terrain height above the NED origin (up +), m, at each (north, east)."""
    h = (
        cfg.number("terrain.height_m")
        + cfg.number("terrain.slope_north") * north
        + cfg.number("terrain.slope_east") * east
    )
    profile = cfg.rows("terrain.profile_m")
    if profile:
        pts = np.array(profile)
        h = h + np.interp(north, pts[:, 0], pts[:, 1])
    return np.asarray(h, dtype=np.float64)


@dataclass(frozen=True)
class Ranges:
    """Range measurements: ``range_m``, ``valid``, the true range and the drawn events."""

    range_m: FloatArray
    valid: BoolArray
    true_m: FloatArray
    dropout: BoolArray
    spurious: BoolArray


def true_range(truth: TruthSamples, cfg: SimConfig, sensor: str) -> FloatArray:
    """Vertical distance from the sensor's mount down to the terrain, m (negative below it)."""
    p, _ = mount_position(truth, cfg.vector(f"{sensor}.position_m"))
    return np.asarray(-terrain_height(cfg, p[:, 0], p[:, 1]) - p[:, 2], dtype=np.float64)


def range_measurements(
    true_m: FloatArray, cfg: SimConfig, sensor: str, rng: np.random.Generator
) -> Ranges:
    """Range readings of ``sensor`` (``sonar`` or ``radar``) for true ranges ``true_m``."""
    n = len(true_m)
    z, u_drop, u_spur, u_where = (
        rng.standard_normal(n),
        rng.random(n),
        rng.random(n),
        rng.random(n),
    )
    lo, hi = cfg.number(f"{sensor}.min_range_m"), cfg.number(f"{sensor}.max_range_m")
    sigma = cfg.number(f"{sensor}.noise_m") + cfg.number(f"{sensor}.noise_fraction") * np.abs(
        true_m
    )
    measured = true_m + z * sigma
    dropout = u_drop < cfg.number(f"{sensor}.dropout_rate")
    rate = cfg.number("sonar.spurious_rate") if sensor == "sonar" else 0.0
    spurious = u_spur < rate
    short = lo + u_where * np.clip(np.minimum(true_m, hi) - lo, 0.0, None)
    valid = (spurious | ~dropout) & ((true_m <= hi) | spurious)
    reading = np.clip(np.where(spurious, short, measured), lo, hi)
    return Ranges(np.where(valid, reading, hi), valid, true_m, dropout & ~spurious, spurious)


def _range_drawn(sensor: str, t_s: FloatArray, r: Ranges) -> dict[str, Any]:
    drawn: dict[str, Any] = {f"{sensor}.dropout_times_s": t_s[r.dropout].tolist()}
    if sensor == "sonar":
        drawn["sonar.spurious"] = [
            [float(t_s[i]), float(r.range_m[i])] for i in np.flatnonzero(r.spurious).tolist()
        ]
    return drawn


def simulate_range(
    trajectory: Trajectory, cfg: SimConfig, time: Timebase, rng: np.random.Generator, sensor: str
) -> SensorOutput:
    """Sonar (:class:`SonarRange`) or radar (:class:`RadarRange`, quantized to
    ``radar.resolution_m``, MAVLink boot time tags) messages."""
    t_ns = sample_times_ns(cfg.number(f"{sensor}.rate_hz"), trajectory.duration_s)
    t_s = _seconds(t_ns)
    r = range_measurements(true_range(trajectory.sample(t_s), cfg, sensor), cfg, sensor, rng)
    ranges, valid = r.range_m, r.valid
    derived: dict[str, Any] = {}
    if sensor == "radar":
        ranges = _quantize(ranges, cfg.number("radar.resolution_m"))
        beyond = ranges > DISTANCE_SENSOR_MAX_M
        derived["radar.beyond_distance_sensor"] = int(np.count_nonzero(beyond & valid))
        valid = valid & ~beyond
        ranges = np.minimum(ranges, DISTANCE_SENSOR_MAX_M)
    ends = t_ns + round(cfg.number(f"{sensor}.latency_s") * NS)
    make: Callable[[int, float, bool, int], Record] = (
        (lambda h, x, ok, tk: RadarRange(h, x, ok, sensor_time_ns=time.boot_ns + tk))
        if sensor == "radar"
        else (lambda h, x, ok, tk: SonarRange(h, x, ok))
    )
    messages = [
        Message(end, (make(time.host_epoch_ns + end, x, ok, tk),))
        for tk, end, x, ok in zip(
            t_ns.tolist(), ends.tolist(), ranges.tolist(), valid.tolist(), strict=True
        )
    ]
    return SensorOutput(messages, _range_drawn(sensor, t_s, r), derived)


# ------------------------------------------------------------------ barometer


def baro_offsets(n: int, dt_s: float, cfg: SimConfig, rng: np.random.Generator) -> FloatArray:
    """The offset pressure height − true height at each of n samples dt_s apart, m: the
    configured start plus a random walk (``baro.offset_walk_m_per_sqrt_s``)."""
    steps = rng.standard_normal(n) * (cfg.number("baro.offset_walk_m_per_sqrt_s") * math.sqrt(dt_s))
    steps[0] = 0.0
    return np.asarray(cfg.number("baro.offset_m") + np.cumsum(steps))


def simulate_baro(
    trajectory: Trajectory, cfg: SimConfig, time: Timebase, rng: np.random.Generator
) -> SensorOutput:
    """Barometer messages (one :class:`BaroSample` each, sent as MAVLink SCALED_PRESSURE):
    the ISA pressure of origin height + CG height + offset + white noise. The drawn record
    keeps the offset's start and end (the truth a replay's offset estimate is held to)."""
    rate = cfg.number("baro.rate_hz")
    t_ns = sample_times_ns(rate, trajectory.duration_s)
    truth = trajectory.sample(_seconds(t_ns))
    offsets = baro_offsets(len(t_ns), 1.0 / rate, cfg, rng)
    noise = rng.standard_normal(len(t_ns)) * cfg.number("baro.noise_m")
    height = cfg.number("origin.height_m") - truth.position_ned_m[:, 2] + offsets + noise
    pressure = isa_pressure_pa(height, cfg.number("baro.qnh_pa"))
    ends = t_ns + round(cfg.number("baro.latency_s") * NS)
    temperature = cfg.number("baro.temperature_c")
    messages = [
        Message(end, (BaroSample(time.host_epoch_ns + end, p, temperature,
                                 sensor_time_ns=time.boot_ns + tk),))
        for tk, end, p in zip(t_ns.tolist(), ends.tolist(), pressure.tolist(), strict=True)
    ]  # fmt: skip
    drawn = {"baro.offset_start_m": float(offsets[0]), "baro.offset_end_m": float(offsets[-1])}
    return SensorOutput(messages, drawn)


# ------------------------------------------------------------------ all sensors


@dataclass
class SensorSuite:
    """Every simulated sensor's output (None: disabled)."""

    imu: ImuOutput
    gps: SensorOutput | None
    mag: SensorOutput | None
    sonar: SensorOutput | None
    radar: SensorOutput | None
    baro: SensorOutput | None = None
    power: SensorOutput | None = None

    def _outputs(self) -> tuple[ImuOutput | SensorOutput | None, ...]:
        return (self.imu, self.gps, self.mag, self.sonar, self.radar, self.baro, self.power)

    def drawn(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for s in self._outputs():
            if s is not None:
                out.update(s.drawn)
        return out

    def derived(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for s in self._outputs():
            if s is not None:
                out.update(s.derived)
        return out


SENSOR_STREAMS = ("imu", "gps", "mag", "sonar", "radar", "baro", "power")
"""The simulated sensors, in port order."""
SEED_CHILD = {
    "imu": 0, "gps": 1, "mag": 2, "sonar": 3, "radar": 4, "recorder": 5, "baro": 6, "power": 7,
}  # fmt: skip
"""The seed's child stream each sensor (and the recorder's read timing) draws from:
``child_rng(seed, SEED_CHILD[name])``. A sensor added later takes the next free child, so
that a seed keeps drawing the same flight for the sensors it had."""


def child_rng(seed: int, *key: int) -> np.random.Generator:
    """The generator of child ``key`` of ``seed`` (independent of every other child)."""
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=key))


def simulate_sensors(trajectory: Trajectory, cfg: SimConfig, seed: int) -> SensorSuite:
    """Every sensor of ``cfg`` over ``trajectory``, seeded by ``seed``: sensor i of
    :data:`SENSOR_STREAMS` draws from ``child_rng(seed, i)``."""
    time = Timebase.from_config(cfg)
    rngs = [child_rng(seed, SEED_CHILD[name]) for name in SENSOR_STREAMS]
    return SensorSuite(
        imu=simulate_imu(trajectory, cfg, time, rngs[0]),
        gps=simulate_gps(trajectory, cfg, time, rngs[1]) if cfg.flag("gps.enabled") else None,
        mag=simulate_mag(trajectory, cfg, time, rngs[2]) if cfg.flag("mag.enabled") else None,
        sonar=(
            simulate_range(trajectory, cfg, time, rngs[3], "sonar")
            if cfg.flag("sonar.enabled")
            else None
        ),
        radar=(
            simulate_range(trajectory, cfg, time, rngs[4], "radar")
            if cfg.flag("radar.enabled")
            else None
        ),
        baro=simulate_baro(trajectory, cfg, time, rngs[5]) if cfg.flag("baro.enabled") else None,
        power=(
            simulate_power(trajectory, cfg, time, rngs[6]) if cfg.flag("power.enabled") else None
        ),
    )
