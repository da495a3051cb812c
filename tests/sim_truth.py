"""The latencies a replay of a simulated log should identify, from the simulator's own record.

A simulated sample's *validity* instant is simulation time t (the truth stream's t_ns is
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
from dataclasses import dataclass
from typing import Any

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
    ``radar0..2``, ``accel_sigma``, ``gyro_sigma``)."""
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
    return out
