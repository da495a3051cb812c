"""Write a simulated flight as a raw-capture MCAP, as a recorder on the vehicle would.

The sensors' messages (:mod:`nav_tune.sim.sensors`) are packed into each sensor's own
protocol by the registered encoders (``registry.protocols()[name].encode``; UBX NAV-PVT
by :func:`~nav_tune.parsers.gnss.encode_nav_pvt` so one frame carries position and
velocity; NMEA by :func:`~nav_tune.parsers.gnss.encode_nmea`), put on one serial line
per port so that each frame's last byte arrives when its sensor model says and the
bytes before it at the line rate (8N1, :func:`~nav_tune.sim.sensors.byte_ns`), and read
by a recorder that polls every port each ``recorder.read_period_s`` (phase drawn per
port) with a half-normal scheduling delay of σ ``recorder.read_jitter_s``: each read
returns the bytes that have arrived and is written with that host time, so frames span
reads as on a real serial port. Reads of all ports go into the file in host-time order.

Ports (DESIGN.md's raw-capture profile): ``/raw/imu`` (``mavlink``, HIGHRES_IMU),
``/raw/gps`` (``novatel-oem`` BESTPOS + BESTVEL, ``ubx`` or ``nmea``), ``/raw/mag``
(``hmr2300-binary`` or ``-ascii``), ``/raw/sonar`` (``maxbotix``, ``range_unit`` and
``max_range`` options: the no-echo reading is one count above ``sonar.max_range_m``),
``/raw/radar`` (``mavlink`` DISTANCE_SENSOR, sensor ``radar``), ``/raw/baro`` (``mavlink``
SCALED_PRESSURE), ``/raw/power`` (``mavlink`` BATTERY_STATUS + VFR_HUD, when
``power.enabled``). A port whose traffic
does not fit its line rate is a user error naming its ``*.baud`` key.

The capture also gets ``/truth`` (a ``truth`` stream at the IMU instants, t_ns = host
time of the validity instant, with the IMU biases injected there), the ``vehicle``
record (origin, sensor positions, magnetometer rotation, sensor models) and the
``simulation`` record: every setting under its dotted key, plus ``scenario``, ``seed``,
``duration_s``, ``time`` (the clocks at simulation time 0, :class:`Timebase`),
``drawn`` (every value drawn from the seed) and ``derived`` (values that follow from
the settings, e.g. the GPS velocity's validity offset). The same trajectory, settings
and seed give a byte-identical file.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d

from nav_tune import vehicle
from nav_tune.errors import NavTuneError
from nav_tune.log import Stream
from nav_tune.parsers import maxbotix, registry
from nav_tune.parsers.capture import CaptureWriter
from nav_tune.parsers.gnss import encode_nav_pvt, encode_nmea
from nav_tune.parsers.records import GpsPosition, GpsVelocity, Record
from nav_tune.progress import Advance
from nav_tune.sim.config import UNIT_PER_M, SimConfig
from nav_tune.sim.sensors import (
    NS,
    SEED_CHILD,
    SENSOR_STREAMS,
    ImuOutput,
    IntArray,
    Message,
    SensorOutput,
    Timebase,
    byte_ns,
    child_rng,
    mag_rotation,
    simulate_sensors,
)
from nav_tune.sim.truth import Trajectory

RECORDER_STREAM = SEED_CHILD["recorder"]  # the recorder's child of the seed: (this, port index)
DEVICES = {
    "imu": "Inertial Science ISIS-IMU (simulated)",
    "gps": "NovAtel Millennium RT-2 (simulated)",
    "mag": "Honeywell HMR2300 (simulated)",
    "sonar": "Polaroid 6500 sonar altimeter, MaxBotix serial lines (simulated)",
    "radar": "Roke Manor MRA Mk IV radar altimeter (simulated)",
    "baro": "MAVLink barometer, SCALED_PRESSURE (simulated)",
    "power": "MAVLink battery monitor and throttle, BATTERY_STATUS + VFR_HUD (simulated)",
}
GPS_DEVICES = {"ubx": "u-blox receiver (simulated)", "nmea": "NMEA 0183 receiver (simulated)"}

Encoder = Callable[[tuple[Record, ...]], bytes]


@dataclass(frozen=True)
class PortTraffic:
    """One port to record: name, channel metadata and its messages."""

    name: str
    protocol: str
    sensor: str
    baud: int
    options: dict[str, str]
    device: str
    encode: Encoder
    messages: list[Message]


# ------------------------------------------------------------------ encoders


def _registered(protocol: str) -> Encoder:
    encode = registry.protocols()[protocol].encode
    return lambda records: b"".join(encode(r) for r in records)


def _nav_pvt(records: tuple[Record, ...]) -> bytes:
    pos = next((r for r in records if isinstance(r, GpsPosition)), None)
    vel = next((r for r in records if isinstance(r, GpsVelocity)), None)
    return encode_nav_pvt(pos, vel)


def _nmea(records: tuple[Record, ...]) -> bytes:
    return b"".join(encode_nmea(r) for r in records)


def _sonar_encoder(unit: str, no_echo: int) -> Encoder:
    """MaxBotix lines in ``unit`` on a port whose ``max_range`` option is ``no_echo``."""
    port_unit = maxbotix.range_unit({"range_unit": unit, "max_range": str(no_echo)})

    def encode(records: tuple[Record, ...]) -> bytes:
        return b"".join(maxbotix.encode(r, port_unit) for r in records)

    return encode


def _gps_encoder(protocol: str) -> Encoder:
    if protocol == "ubx":
        return _nav_pvt
    if protocol == "nmea":
        return _nmea
    return _registered(protocol)


# ------------------------------------------------------------------ ports


def _sonar_options(cfg: SimConfig) -> tuple[dict[str, str], int]:
    unit = cfg.text("sonar.range_unit")
    no_echo = round(cfg.number("sonar.max_range_m") * UNIT_PER_M[unit]) + 1
    return {"range_unit": unit, "max_range": str(no_echo)}, no_echo


def plan_ports(cfg: SimConfig, outputs: dict[str, SensorOutput | None]) -> list[PortTraffic]:
    """The ports of the enabled sensors, in :data:`SENSOR_STREAMS` order."""
    ports = []
    for name in SENSOR_STREAMS:
        out = outputs[name]
        if out is None:
            continue
        options: dict[str, str] = {}
        device = DEVICES[name]
        if name == "imu":
            protocol, encode = "mavlink", _registered("mavlink")
        elif name == "gps":
            protocol = cfg.text("gps.protocol")
            encode, device = _gps_encoder(protocol), GPS_DEVICES.get(protocol, device)
        elif name == "mag":
            protocol = cfg.text("mag.protocol")
            encode = _registered(protocol)
        elif name == "sonar":
            protocol = "maxbotix"
            options, no_echo = _sonar_options(cfg)
            encode = _sonar_encoder(options["range_unit"], no_echo)
        else:
            protocol, encode = "mavlink", _registered("mavlink")
        baud = cfg.integer(f"{name}.baud")
        ports.append(PortTraffic(name, protocol, name, baud, options, device, encode, out.messages))
    return ports


@dataclass(frozen=True)
class PortReads:
    """What the recorder read from one port: the simulation time (ns) each read returned,
    its bytes, the number of frames sent and the port's read phase (s)."""

    t_ns: list[int]
    data: list[bytes]
    frames: int
    phase_s: float


def _schedule(port: PortTraffic, frames: list[bytes]) -> tuple[IntArray, IntArray, IntArray]:
    """(first-byte arrival, last-byte arrival, length) of each frame, sim ns; checks that
    the frames fit the line one after the other."""
    b = byte_ns(port.baud)
    ends = np.array([m.end_ns for m in port.messages], dtype=np.int64)
    lengths = np.array([len(f) for f in frames], dtype=np.int64)
    starts = ends - (lengths - 1) * b
    clash = np.flatnonzero(starts[1:] < ends[:-1] + b)
    if clash.size:
        i = int(clash[0]) + 1
        raise NavTuneError(
            f"setting {port.name}.baud: {port.baud} bit/s cannot carry the {port.name} port's "
            f"traffic (frame {i} at t = {ends[i] / NS:.3f} s would start before frame {i - 1} "
            "ends); raise the baud, lower the rate or spread the latencies"
        )
    return starts, ends, lengths


def read_port(port: PortTraffic, cfg: SimConfig, rng: np.random.Generator) -> PortReads:
    """Encode ``port``'s messages and read them as the recorder does (module docstring)."""
    frames = [port.encode(m.records) for m in port.messages]
    if not frames:
        return PortReads([], [], 0, 0.0)
    starts, ends, lengths = _schedule(port, frames)
    b = byte_ns(port.baud)
    period = round(cfg.number("recorder.read_period_s") * NS)
    phase = int(rng.integers(0, period))
    first = (int(starts[0]) - phase) // period
    last = -(-(int(ends[-1]) - phase) // period)
    polls = phase + np.arange(first, last + 1, dtype=np.int64) * period
    delay = np.abs(rng.standard_normal(len(polls))) * (cfg.number("recorder.read_jitter_s") * NS)
    polls = np.maximum.accumulate(polls + np.round(delay).astype(np.int64))
    m = np.searchsorted(starts, polls, side="right") - 1
    mm = np.maximum(m, 0)
    waiting = -(-(ends[mm] - polls) // b)  # bytes of frame m still to arrive (ceil)
    arrived = np.clip(lengths[mm] - np.maximum(waiting, 0), 0, lengths[mm])
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    cuts = np.where(m >= 0, offsets[mm] + arrived, 0)
    stream = b"".join(frames)
    previous = np.concatenate([[0], cuts[:-1]])
    keep = np.flatnonzero(cuts > previous)
    data = [stream[int(previous[j]) : int(cuts[j])] for j in keep.tolist()]
    assert int(cuts[-1]) == len(stream), "the last poll must come after the last byte"
    return PortReads(polls[keep].tolist(), data, len(frames), phase / NS)


# ------------------------------------------------------------------ truth, records


def truth_stream(imu: ImuOutput, cfg: SimConfig, time: Timebase) -> Stream:
    """The ``truth`` stream at the IMU instants: CG position (NED and geodetic), velocity,
    attitude and the IMU biases injected at that instant."""
    truth = imu.truth
    assert truth is not None
    p, v, q = truth.position_ned_m, truth.velocity_ned_mps, truth.quat_body_to_ned
    lat, lon, h = pymap3d.ned2geodetic(
        p[:, 0], p[:, 1], p[:, 2],
        cfg.number("origin.lat_deg"), cfg.number("origin.lon_deg"), cfg.number("origin.height_m"),
    )  # fmt: skip
    columns: dict[str, Any] = {
        "t_ns": time.host_epoch_ns + imu.t_ns,
        "lat_deg": lat,
        "lon_deg": lon,
        "height_m": h,
        **{f"p{a}_m": p[:, i] for i, a in enumerate("ned")},
        **{f"v{a}_mps": v[:, i] for i, a in enumerate("ned")},
        **{c: q[:, i] for i, c in enumerate(("qw", "qx", "qy", "qz"))},
        **{f"accel_bias_{a}_mps2": imu.accel_bias[:, i] for i, a in enumerate("xyz")},
        **{f"gyro_bias_{a}_radps": imu.gyro_bias[:, i] for i, a in enumerate("xyz")},
    }
    return Stream("truth", columns, {"source": "nav_tune simulator"})


def vehicle_facts(cfg: SimConfig, ports: list[PortTraffic]) -> dict[str, Any]:
    """The ``vehicle`` record: what the recorder knows about the vehicle."""
    names = {p.name for p in ports}
    facts: dict[str, Any] = {
        vehicle.ORIGIN: {
            "lat_deg": cfg.number("origin.lat_deg"),
            "lon_deg": cfg.number("origin.lon_deg"),
            "height_m": cfg.number("origin.height_m"),
        },
        vehicle.IMU_POSITION_M: cfg.vector("imu.position_m").tolist(),
    }
    if "gps" in names:
        facts[vehicle.GPS_ANTENNA_POSITION_M] = cfg.vector("gps.antenna_position_m").tolist()
    if "sonar" in names:
        facts[vehicle.SONAR_POSITION_M] = cfg.vector("sonar.position_m").tolist()
    if "radar" in names:
        facts[vehicle.RADAR_POSITION_M] = cfg.vector("radar.position_m").tolist()
    if "mag" in names:
        facts[vehicle.MAG_ROTATION] = mag_rotation(cfg).tolist()
        # The site's declination, as an operator looks it up for the flight.
        facts[vehicle.MAG_DECLINATION_RAD] = math.radians(cfg.number("mag.declination_deg"))
        # The compass calibration, as if done perfectly before the flight.
        facts[vehicle.MAG_HARD_IRON_T] = cfg.vector("mag.hard_iron_t").tolist()
        facts[vehicle.MAG_SOFT_IRON] = cfg.matrix("mag.soft_iron").tolist()
    facts[vehicle.SENSOR_MODELS] = {p.name: p.device for p in ports}
    return facts


def _json_floats(value: Any) -> Any:
    """Drawn/derived values with NaN/inf as None (the record must be strict JSON)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _json_floats(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_floats(v) for v in value]
    return value


# ------------------------------------------------------------------ the whole capture


def simulate(
    trajectory: Trajectory,
    cfg: SimConfig,
    seed: int,
    output: Path,
    *,
    scenario: str = "",
    advance: Advance | None = None,
) -> dict[str, Any]:
    """Simulate every sensor over ``trajectory`` and write the raw capture ``output``.

    Returns the summary of :func:`write_capture`. ``advance(n)`` is called with the bytes
    written; for a progress bar with a known total, call :func:`simulate_reads` and
    :func:`write_capture` yourself (the total is :attr:`CapturePlan.total_bytes`).
    """
    plan = simulate_reads(trajectory, cfg, seed, scenario)
    return write_capture(plan, output, advance)


@dataclass(frozen=True)
class CapturePlan:
    """Everything a capture holds, ready to write."""

    ports: list[PortTraffic]
    reads: list[PortReads]
    truth: Stream
    vehicle: dict[str, Any]
    simulation: dict[str, Any]

    @property
    def total_bytes(self) -> int:
        return sum(len(d) for r in self.reads for d in r.data)


def simulate_reads(
    trajectory: Trajectory, cfg: SimConfig, seed: int, scenario: str = ""
) -> CapturePlan:
    """Simulate the sensors, encode their messages and read the ports (nothing written)."""
    suite = simulate_sensors(trajectory, cfg, seed)
    outputs: dict[str, SensorOutput | None] = {
        "imu": suite.imu, "gps": suite.gps, "mag": suite.mag,
        "sonar": suite.sonar, "radar": suite.radar, "baro": suite.baro, "power": suite.power,
    }  # fmt: skip
    ports = plan_ports(cfg, outputs)
    reads = [
        read_port(p, cfg, child_rng(seed, RECORDER_STREAM, SENSOR_STREAMS.index(p.name)))
        for p in ports
    ]
    time = Timebase.from_config(cfg)
    drawn = suite.drawn()
    drawn["recorder.read_phase_s"] = {p.name: r.phase_s for p, r in zip(ports, reads, strict=True)}
    simulation: dict[str, Any] = {
        "scenario": scenario,
        "seed": seed,
        "duration_s": trajectory.duration_s,
        **cfg.as_dict(),
        "time": time.as_dict(),
        "drawn": _json_floats(drawn),
        "derived": _json_floats(suite.derived()),
    }
    return CapturePlan(
        ports, reads, truth_stream(suite.imu, cfg, time), vehicle_facts(cfg, ports), simulation
    )


def write_capture(
    plan: CapturePlan, output: Path, advance: Advance | None = None
) -> dict[str, Any]:
    """Write ``plan`` to ``output`` (atomically); ``advance(n)`` gets the bytes written."""
    host = plan.simulation["time"]["host_epoch_ns"]
    order = sorted((t, i, j) for i, r in enumerate(plan.reads) for j, t in enumerate(r.t_ns))
    with CaptureWriter(output, vehicle=plan.vehicle) as cap:
        for p in plan.ports:
            cap.add_port(
                p.name, protocol=p.protocol, sensor=p.sensor, baud=str(p.baud),
                device=p.device, **p.options,
            )  # fmt: skip
        for t, i, j in order:
            data = plan.reads[i].data[j]
            cap.write(plan.ports[i].name, host + t, data)
            if advance is not None:
                advance(len(data))
        cap.set_truth(plan.truth)
        cap.add_record("simulation", plan.simulation)
    return {
        "output": str(output),
        "ports": {
            p.name: {
                "protocol": p.protocol,
                "frames": r.frames,
                "reads": len(r.data),
                "bytes": sum(len(d) for d in r.data),
            }
            for p, r in zip(plan.ports, plan.reads, strict=True)
        },
        "truth_samples": len(plan.truth),
        "drawn": plan.simulation["drawn"],
    }
