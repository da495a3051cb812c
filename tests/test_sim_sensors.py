"""The simulator's sensor models and recorder, checked through the real parsers.

Every check uses this file's own analytic trajectories (derivatives written by hand),
its own rotation matrices and kinematics, and its own strapdown integrator; the
simulator's output is read back with :func:`nav_tune.parsers.ingest.ingest`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pymap3d
import pytest

from nav_tune.errors import NavTuneError
from nav_tune.log import Log
from nav_tune.parsers.capture import RawCapture
from nav_tune.parsers.ingest import ingest
from nav_tune.sim import config, recorder, sensors
from nav_tune.sim.truth import TruthSamples

FloatArray = npt.NDArray[np.float64]
G = 9.80665
ORIGIN = (33.7765, -84.3980, 290.0)

# ------------------------------------------------------------------ test trajectories


def qmul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product of (N, 4) quaternions."""
    aw, ax, ay, az = a.T
    bw, bx, by, bz = b.T
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=1,
    )


def _axis_quat(angle: FloatArray, axis: int) -> FloatArray:
    q = np.zeros((len(angle), 4))
    q[:, 0] = np.cos(angle / 2)
    q[:, 1 + axis] = np.sin(angle / 2)
    return q


@dataclass(frozen=True)
class Circle:
    """A circle of ``radius`` at ``rate`` rad/s, ``height`` m up with a heave, the nose
    along the track plus a yaw wobble, and roll and pitch oscillations; the attitude is
    q = q_z(ψ)·q_y(θ)·q_x(φ) and ω, ω̇ follow from the ZYX Euler kinematics by hand."""

    duration_s: float = 60.0
    radius: float = 20.0
    rate: float = 0.25
    height: float = 8.0
    heave: float = 1.5
    heave_rate: float = 0.4
    roll_amp: float = 0.3
    roll_rate: float = 0.9
    pitch_amp: float = 0.2
    pitch_rate: float = 0.7
    yaw_amp: float = 0.4
    yaw_rate: float = 1.1

    def sample(self, t: FloatArray) -> TruthSamples:
        t = np.asarray(t, dtype=np.float64)
        r, w, hv, nu = self.radius, self.rate, self.heave, self.heave_rate
        c, s = np.cos(w * t), np.sin(w * t)
        p = np.stack([r * c, r * s, -self.height - hv * np.sin(nu * t)], axis=1)
        v = np.stack([-r * w * s, r * w * c, -hv * nu * np.cos(nu * t)], axis=1)
        a = np.stack([-r * w * w * c, -r * w * w * s, hv * nu * nu * np.sin(nu * t)], axis=1)

        def osc(amp: float, rate: float) -> tuple[FloatArray, FloatArray, FloatArray]:
            x = rate * t
            return amp * np.sin(x), amp * rate * np.cos(x), -amp * rate**2 * np.sin(x)

        phi, dphi, ddphi = osc(self.roll_amp, self.roll_rate)
        th, dth, ddth = osc(self.pitch_amp, self.pitch_rate)
        wob, dwob, ddwob = osc(self.yaw_amp, self.yaw_rate)
        psi, dpsi, ddpsi = w * t + math.pi / 2 + wob, w + dwob, ddwob
        q = qmul(qmul(_axis_quat(psi, 2), _axis_quat(th, 1)), _axis_quat(phi, 0))
        sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
        om = np.stack(
            [dphi - dpsi * st, dth * cf + dpsi * ct * sf, -dth * sf + dpsi * ct * cf], axis=1
        )
        omd = np.stack(
            [
                ddphi - ddpsi * st - dpsi * ct * dth,
                ddth * cf - dth * sf * dphi + ddpsi * ct * sf - dpsi * st * dth * sf
                + dpsi * ct * cf * dphi,
                -ddth * sf - dth * cf * dphi + ddpsi * ct * cf - dpsi * st * dth * cf
                - dpsi * ct * sf * dphi,
            ],
            axis=1,
        )  # fmt: skip
        return TruthSamples(t, p, v, a, q, om, omd)


@dataclass(frozen=True)
class Still:
    """Standing still ``height`` m up, nose ``yaw`` rad east of north."""

    duration_s: float = 60.0
    height: float = 0.0
    yaw: float = 0.5

    def sample(self, t: FloatArray) -> TruthSamples:
        t = np.asarray(t, dtype=np.float64)
        z = np.zeros((len(t), 3))
        p = z.copy()
        p[:, 2] = -self.height
        return TruthSamples(
            t, p, z.copy(), z.copy(), _axis_quat(np.full(len(t), self.yaw), 2), z.copy(), z.copy()
        )


def test_the_test_trajectory_is_consistent() -> None:
    """Central differences of the hand-written Circle agree with its derivatives."""
    traj, h = Circle(), 1e-5
    t = np.linspace(1.0, 50.0, 40)
    mid, lo, hi = traj.sample(t), traj.sample(t - h), traj.sample(t + h)
    np.testing.assert_allclose(
        (hi.position_ned_m - lo.position_ned_m) / (2 * h), mid.velocity_ned_mps, atol=1e-6
    )
    np.testing.assert_allclose(
        (hi.velocity_ned_mps - lo.velocity_ned_mps) / (2 * h), mid.accel_ned_mps2, atol=1e-6
    )
    np.testing.assert_allclose(
        (hi.omega_body_radps - lo.omega_body_radps) / (2 * h), mid.omega_dot_body_radps2, atol=1e-6
    )
    qdot = (hi.quat_body_to_ned - lo.quat_body_to_ned) / (2 * h)
    omega_q = 2 * qmul(mid.quat_body_to_ned * [1, -1, -1, -1], qdot)  # 2 q* ⊗ q̇ = (0, ω)
    np.testing.assert_allclose(omega_q[:, 1:], mid.omega_body_radps, atol=1e-6)


# ------------------------------------------------------------------ independent kinematics


def rotation(q: FloatArray) -> FloatArray:
    """(N, 3, 3) body→NED matrices (written here independently of the simulator)."""
    w, x, y, z = q.T
    rows = [
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ]
    return np.stack([np.stack(r, axis=1) for r in rows], axis=1)


def at_mount(truth: TruthSamples, r: list[float]) -> tuple[FloatArray, FloatArray]:
    """NED position and velocity of the body point ``r``."""
    rot = rotation(truth.quat_body_to_ned)
    arm = np.array(r)
    p = truth.position_ned_m + rot @ arm
    v = truth.velocity_ned_mps + np.einsum("nij,nj->ni", rot, np.cross(truth.omega_body_radps, arm))
    return p, v


def expected_specific_force(truth: TruthSamples, r: list[float]) -> FloatArray:
    rot = rotation(truth.quat_body_to_ned)
    arm = np.array(r)
    w, wd = truth.omega_body_radps, truth.omega_dot_body_radps2
    f: FloatArray = np.einsum("nji,nj->ni", rot, truth.accel_ned_mps2 - [0.0, 0.0, G])
    return f + np.cross(wd, arm) + np.cross(w, np.cross(w, arm))


def strapdown(
    t: FloatArray, accel: FloatArray, gyro: FloatArray, r_imu: list[float], start: TruthSamples
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """RK4 over pairs of IMU intervals (samples k, k+1, k+2 are a step's start, middle
    and end) of the thesis' eq. 3, ω̇ from central differences of the gyro; p, v, q at
    the even samples."""
    dt, arm = t[1] - t[0], np.array(r_imu)
    wdot = np.gradient(gyro, dt, axis=0, edge_order=2)

    def deriv(k: int, v: FloatArray, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        w = gyro[k]
        f = accel[k] - np.cross(wdot[k], arm) - np.cross(w, np.cross(w, arm))
        a = rotation(q[None])[0] @ f + [0.0, 0.0, G]
        return v, a, 0.5 * qmul(q[None], np.array([[0.0, *w]]))[0]

    p, v, q = start.position_ned_m[0], start.velocity_ned_mps[0], start.quat_body_to_ned[0]
    out = [(p, v, q)]
    h = 2 * dt
    for k in range(0, len(t) - 2, 2):
        k1 = deriv(k, v, q)
        k2 = deriv(k + 1, v + h / 2 * k1[1], q + h / 2 * k1[2])
        k3 = deriv(k + 1, v + h / 2 * k2[1], q + h / 2 * k2[2])
        k4 = deriv(k + 2, v + h * k3[1], q + h * k3[2])
        p, v, q = (
            x + h / 6 * (a + 2 * b + 2 * c + d)
            for x, a, b, c, d in zip((p, v, q), k1, k2, k3, k4, strict=True)
        )
        q = q / np.linalg.norm(q)
        out.append((p, v, q))
    ps, vs, qs = zip(*out, strict=True)
    return np.array(ps), np.array(vs), np.array(qs)


# ------------------------------------------------------------------ running the simulator


@dataclass
class Run:
    """A simulated capture, read back."""

    path: Path
    log: Log
    sim: dict[str, Any]
    trajectory: Any

    @property
    def host(self) -> int:
        return int(self.sim["time"]["host_epoch_ns"])

    def gps_t(self, stream: str) -> FloatArray:
        """Simulation time of a GPS stream's time tags, s."""
        t: FloatArray = (
            self.log[stream]["sensor_time_ns"] - self.sim["time"]["gps_epoch_ns"]
        ) / 1e9
        return t

    def boot_t(self, stream: str) -> FloatArray:
        """Simulation time of a MAVLink stream's boot-clock time tags, s."""
        t: FloatArray = (self.log[stream]["sensor_time_ns"] - self.sim["time"]["boot_ns"]) / 1e9
        return t

    def host_t(self, stream: str) -> FloatArray:
        """Host receive time of a stream, s of simulation time."""
        return (self.log[stream].t_ns - self.host) / 1e9


def simulate(
    path: Path, trajectory: Any, settings: dict[str, Any], seed: int = 1, ideal: bool = False
) -> Run:
    cfg = config.build_config([config.IDEAL, settings] if ideal else [settings])
    recorder.simulate(trajectory, cfg, seed, path, scenario="test")
    log = ingest([path])
    return Run(path, log, log.metadata["simulation"], trajectory)


READ_BOUND_S = 0.005 + 6 * 0.0004  # read period + six σ of the scheduling delay
DITCH = [[0.0, 0.0], [10.0, -4.0]]  # terrain 4 m lower north of 10 m: the sonar loses the ground
MAG_RPY_DEG = (10.0, -5.0, 90.0)


def mount_matrix(roll_deg: float, pitch_deg: float, yaw_deg: float) -> FloatArray:
    """Sensor→body rotation Rz(yaw)·Ry(pitch)·Rx(roll)."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    out: FloatArray = rz @ ry @ rx
    return out


@pytest.fixture(scope="module")
def ideal(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """60 s of the circle with every error off, all sensors, a ditch in the terrain."""
    path = tmp_path_factory.mktemp("ideal") / "ideal.mcap"
    settings = {
        "terrain.profile_m": DITCH, "recorder.read_period_s": 0.005,
        "mag.mounting_rpy_deg": list(MAG_RPY_DEG),
    }  # fmt: skip
    return simulate(path, Circle(), settings, ideal=True)


def test_noise_free_capture_decodes_cleanly(ideal: Run) -> None:
    assert set(ideal.log.streams) == {
        "truth", "imu", "gps_position", "gps_velocity", "mag", "sonar", "radar",
    }  # fmt: skip
    for name, port in ideal.log.ports.items():
        assert (port.crc_errors, port.skipped_bytes, port.implausible, port.truncated) == (
            0, 0, 0, 0,
        ), name  # fmt: skip
    assert len(ideal.log["imu"]) == 6001 and len(ideal.log["gps_position"]) == 301
    assert ideal.log.origin is not None and ideal.log.origin.as_dict() == {
        **dict(zip(("lat_deg", "lon_deg", "height_m"), ORIGIN, strict=True)),
        "height_datum": "ellipsoid",  # the simulator's GPS heights are ellipsoidal
    }
    assert ideal.log.vehicle["imu_position_m"] == [0.05, 0.0, 0.1]
    assert ideal.log.vehicle["gps_antenna_position_m"] == [-1.2, 0.0, -0.6]
    np.testing.assert_allclose(ideal.log.vehicle["mag_rotation"], mount_matrix(*MAG_RPY_DEG))


def test_truth_channel_is_the_trajectory(ideal: Run) -> None:
    truth = ideal.log["truth"]
    t = (truth.t_ns - ideal.host) / 1e9
    np.testing.assert_array_equal(t, np.arange(6001) / 100)
    ref = ideal.trajectory.sample(t)
    ned = np.stack([truth["pn_m"], truth["pe_m"], truth["pd_m"]], axis=1)
    np.testing.assert_allclose(ned, ref.position_ned_m, atol=1e-12)
    vel = np.stack([truth["vn_mps"], truth["ve_mps"], truth["vd_mps"]], axis=1)
    np.testing.assert_allclose(vel, ref.velocity_ned_mps, atol=1e-12)
    quat = np.stack([truth[c] for c in ("qw", "qx", "qy", "qz")], axis=1)
    np.testing.assert_allclose(quat, ref.quat_body_to_ned, atol=1e-12)
    n, e, d = pymap3d.geodetic2ned(truth["lat_deg"], truth["lon_deg"], truth["height_m"], *ORIGIN)
    np.testing.assert_allclose(np.stack([n, e, d], axis=1), ref.position_ned_m, atol=1e-6)
    for c in ("accel_bias_x_mps2", "gyro_bias_z_radps"):
        assert not truth[c].any()  # no bias injected


def test_noise_free_imu_is_the_truth_to_float32(ideal: Run) -> None:
    imu = ideal.log["imu"]
    t = ideal.boot_t("imu")
    np.testing.assert_allclose(t, np.arange(6001) / 100, atol=1e-9)
    truth = ideal.trajectory.sample(t)
    accel = np.stack([imu[f"accel_{a}_mps2"] for a in "xyz"], axis=1)
    gyro = np.stack([imu[f"gyro_{a}_radps"] for a in "xyz"], axis=1)
    f = expected_specific_force(truth, [0.05, 0.0, 0.1])
    np.testing.assert_allclose(accel, f, rtol=6e-8, atol=1e-12)  # HIGHRES_IMU float32
    np.testing.assert_allclose(gyro, truth.omega_body_radps, rtol=6e-8, atol=1e-12)
    # The lever-arm terms are there: without them the residual is millimetres per s².
    assert np.abs(accel - expected_specific_force(truth, [0.0, 0.0, 0.0])).max() > 0.02
    delay = ideal.host_t("imu") - (t + 0.008)
    assert delay.min() >= 0 and delay.max() < READ_BOUND_S


def test_noise_free_imu_integrates_onto_the_truth(ideal: Run) -> None:
    imu = ideal.log["imu"]
    t = ideal.boot_t("imu")
    accel = np.stack([imu[f"accel_{a}_mps2"] for a in "xyz"], axis=1)
    gyro = np.stack([imu[f"gyro_{a}_radps"] for a in "xyz"], axis=1)
    p, v, q = strapdown(t, accel, gyro, [0.05, 0.0, 0.1], ideal.trajectory.sample(t[:1]))
    ref = ideal.trajectory.sample(t[::2])
    # After 60 s of circling (measured: 0.1 mm, 4 µm/s, 1e-8 rad; RK4 and float32 limits).
    assert np.abs(p - ref.position_ned_m).max() < 1e-3
    assert np.abs(v - ref.velocity_ned_mps).max() < 5e-5
    dq = qmul(ref.quat_body_to_ned * [1, -1, -1, -1], q)
    assert np.abs(2 * dq[:, 1:]).max() < 1e-7  # attitude error, rad


def test_noise_free_mag_sonar_radar_are_the_truth(ideal: Run) -> None:
    mag = ideal.log["mag"]
    t_mag = (mag.t_ns - ideal.host) / 1e9
    # Mag samples are 50 ms apart and arrive 10 ms + a read after their instant.
    t = np.round((t_mag - 0.01) / 0.05) * 0.05
    assert np.all((t_mag - t - 0.01 >= 0) & (t_mag - t - 0.01 < READ_BOUND_S))
    truth = ideal.trajectory.sample(t)
    d, i = math.radians(-5.0), math.radians(62.0)
    field = 4.75e-5 * np.array([math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)])
    body = np.einsum("nji,j->ni", rotation(truth.quat_body_to_ned), field)
    sensor_axes = body @ mount_matrix(*MAG_RPY_DEG)  # Mᵀ·b, M the sensor→body rotation
    measured = np.stack([mag[f"mag_{a}_t"] for a in "xyz"], axis=1)
    np.testing.assert_allclose(measured, sensor_axes, atol=0.5e-4 / 15000)  # half a count

    for sensor, arm, latency in (
        ("sonar", [-1.0, 0.0, 0.3], 0.02),
        ("radar", [0.0, 0.0, 0.35], 0.02),
    ):
        s = ideal.log[sensor]
        t = np.round((ideal.host_t(sensor) - latency) / 0.1) * 0.1
        p, _ = at_mount(ideal.trajectory.sample(t), arm)
        ground = np.interp(p[:, 0], [0.0, 10.0], [0.0, -4.0])
        true = -ground - p[:, 2]
        inside = true < 10.668 - 0.01 if sensor == "sonar" else np.ones(len(t), bool)
        outside = true > 10.668 + 0.01 if sensor == "sonar" else np.zeros(len(t), bool)
        assert inside.sum() > 100 and (sensor == "radar" or outside.sum() > 100)
        assert s["valid"][inside].all() and not s["valid"][outside].any()
        np.testing.assert_allclose(s["range_m"][inside], true[inside], atol=0.005 + 1e-9)


@pytest.mark.parametrize("protocol", ["novatel-oem", "ubx", "nmea"])
def test_noise_free_gps_is_the_truth_at_its_time_tags(tmp_path: Path, protocol: str) -> None:
    """Position at the time tag, velocity at the tag minus its validity offset, after the
    antenna lever arm; outages (no-fix mode), fix changes with their σ, and outliers of
    exactly the drawn size."""
    settings = {
        "gps.protocol": protocol, "imu.rate_hz": 10.0, "mag.enabled": False,
        "sonar.enabled": False, "radar.enabled": False, "gps.outages_s": [[10.0, 15.0]],
        "gps.outage_mode": "no_fix", "gps.fix_changes": [[20.0, 5]],
        "gps.reported_position_sigma_m": [0.02, 0.02, 0.04],
        "gps.reported_velocity_sigma_mps": [0.03, 0.03, 0.05],
        "gps.outlier_rate": 0.05, "gps.outlier_sigma_m": 1.0, "recorder.read_period_s": 0.005,
    }  # fmt: skip
    run = simulate(tmp_path / "gps.mcap", Circle(duration_s=40.0), settings, ideal=True)
    pos, vel = run.log["gps_position"], run.log["gps_velocity"]
    t = run.gps_t("gps_position")
    np.testing.assert_allclose(t, np.arange(201) * 0.2, atol=1e-9)
    p_ant, _ = at_mount(run.trajectory.sample(t), [-1.2, 0.0, -0.6])
    measured = np.stack([pos["pn_m"], pos["pe_m"], pos["pd_m"]], axis=1)
    jumps = np.zeros_like(measured)
    for t_out, *jump in run.sim["drawn"]["gps.outliers"]:
        jumps[np.argmin(np.abs(t - t_out))] = jump
    assert 3 <= len(run.sim["drawn"]["gps.outliers"]) <= 20
    outage = (t >= 10.0) & (t < 15.0)
    tol_h, tol_d = {"novatel-oem": (1e-6, 1e-6), "ubx": (0.0056, 5e-4), "nmea": (1e-4, 5e-5)}[
        protocol
    ]
    error = measured - p_ant - jumps
    assert np.abs(error[~outage, :2]).max() < tol_h and np.abs(error[~outage, 2]).max() < tol_d
    assert (pos["fix_type"][outage] == 1).all()  # no fix, the last position held
    held = measured[np.flatnonzero(outage)[0] - 1]
    np.testing.assert_allclose(measured[outage], np.broadcast_to(held, (outage.sum(), 3)))
    assert (pos["fix_type"][(t < 10) | ((t >= 15) & (t < 20))] == 6).all()
    assert (pos["fix_type"][t >= 20] == 5).all()
    if protocol == "ubx":  # hAcc = |σ_h|, decoded as hAcc/√2 per axis
        assert pos["sigma_n_m"][t < 10] == pytest.approx(0.02, abs=1e-3)
    else:
        assert pos["sigma_d_m"][t < 10] == pytest.approx(0.04, abs=1e-4)
        assert pos["sigma_d_m"][t >= 20] == pytest.approx(0.4, abs=1e-3)  # RTK float: ×10
    delay = run.host_t("gps_position") - (t + 0.05)
    assert delay.min() >= 0 and delay.max() < READ_BOUND_S

    tv = run.gps_t("gps_velocity")
    offset = run.sim["derived"]["gps.velocity_validity_offset_s"]
    if protocol == "novatel-oem":  # BESTVEL says how much older the velocity is
        np.testing.assert_allclose(vel["latency_s"], -offset, rtol=1e-6)
        assert offset == pytest.approx(0.05 + 76 * 10 / 115200 - 0.12, abs=1e-6)
    _, v_ant = at_mount(run.trajectory.sample(tv + offset), [-1.2, 0.0, -0.6])
    v = np.stack([vel["vn_mps"], vel["ve_mps"], vel["vd_mps"]], axis=1)
    tol_v = {"novatel-oem": 1e-7, "ubx": 5e-4, "nmea": 1e-4}[protocol]
    if protocol == "nmea":  # RMC has no vertical speed
        assert np.isnan(v[:, 2]).all()
        v, v_ant = v[:, :2], v_ant[:, :2]
    assert np.abs(v - v_ant).max() < tol_v
    assert not ((tv >= 10) & (tv < 15)).any()  # no velocity while there is no fix
    delay = run.host_t("gps_velocity") - (tv + offset + 0.12)
    assert delay.min() >= 0 and delay.max() < READ_BOUND_S


def test_outages_silent(tmp_path: Path) -> None:
    settings = {"gps.outages_s": [[4.0, 9.5]], "imu.rate_hz": 10.0, "mag.enabled": False}
    run = simulate(tmp_path / "o.mcap", Circle(duration_s=15.0), settings)
    t = run.gps_t("gps_position")
    assert not ((t >= 4.0) & (t < 9.5)).any()
    assert len(t) == 76 - 28


def test_range_events_and_radar_resolution(tmp_path: Path) -> None:
    settings = {
        "sonar.dropout_rate": 0.1, "sonar.spurious_rate": 0.1, "radar.resolution_m": 0.127,
        "imu.rate_hz": 10.0, "gps.enabled": False, "mag.enabled": False,
    }  # fmt: skip
    run = simulate(tmp_path / "r.mcap", Circle(duration_s=60.0), settings, ideal=True)
    sonar, drawn = run.log["sonar"], run.sim["drawn"]
    t = np.round((run.host_t("sonar") - 0.02) / 0.1) * 0.1
    drop = np.isin(np.round(t, 6), np.round(drawn["sonar.dropout_times_s"], 6))
    assert 30 < drop.sum() < 90 and not sonar["valid"][drop].any()
    for t_s, r in drawn["sonar.spurious"]:
        i = int(np.argmin(np.abs(t - t_s)))
        assert sonar["valid"][i] and sonar["range_m"][i] == pytest.approx(r, abs=0.005 + 1e-9)
    assert 30 < len(drawn["sonar.spurious"]) < 90
    radar = run.log["radar"]
    tr = run.boot_t("radar")
    p, _ = at_mount(run.trajectory.sample(tr), [0.0, 0.0, 0.35])
    steps = radar["range_m"] / 0.127
    assert np.abs(radar["range_m"] - np.round(steps) * 0.127).max() <= 0.005 + 1e-9
    assert np.abs(radar["range_m"] + p[:, 2]).max() <= 0.0635 + 0.005 + 1e-9


def test_same_arguments_same_bytes(tmp_path: Path) -> None:
    cfg = config.build_config([{"gps.protocol": "nmea", "imu.rate_hz": 50.0}])
    paths = [tmp_path / f"{k}.mcap" for k in range(3)]
    for path, seed in zip(paths, (5, 5, 6), strict=True):
        recorder.simulate(Circle(duration_s=8.0), cfg, seed, path, scenario="x")
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert paths[0].read_bytes() != paths[2].read_bytes()


def test_line_too_slow_is_a_user_error(tmp_path: Path) -> None:
    cfg = config.build_config([{"imu.baud": 9600}])
    with pytest.raises(NavTuneError, match=r"imu\.baud: 9600 bit/s cannot carry"):
        recorder.simulate(Circle(duration_s=2.0), cfg, 0, tmp_path / "x.mcap")
    assert not (tmp_path / "x.mcap").exists()


def test_simulation_record_holds_settings_and_draws(ideal: Run) -> None:
    sim = RawCapture(ideal.path).metadata["simulation"]
    assert sim["scenario"] == "test" and sim["seed"] == 1 and sim["duration_s"] == 60.0
    assert sim["terrain.profile_m"] == DITCH and sim["imu.accel_noise_mps2"] == 0.0
    assert all(s.dotted in sim for s in config.SETTINGS)
    assert sim["drawn"]["imu.accel_bias_mps2"] == [0.0, 0.0, 0.0]
    assert set(sim["drawn"]["recorder.read_phase_s"]) == {"imu", "gps", "mag", "sonar", "radar"}
    assert sim["time"]["gps_epoch_ns"] == (1_700_000_000 - 315_964_800 + 18) * 10**9


# ------------------------------------------------------------------ injected errors recovered


def _fit(y: FloatArray, regressors: list[FloatArray]) -> tuple[FloatArray, FloatArray, float]:
    """Least squares y ≈ X·β: (β, standard errors, residual σ)."""
    x = np.stack(regressors, axis=1)
    beta = np.asarray(np.linalg.lstsq(x, y, rcond=None)[0], dtype=np.float64)
    resid = y - x @ beta
    sigma = float(np.std(resid, ddof=x.shape[1]))
    se: FloatArray = sigma * np.sqrt(np.diag(np.linalg.inv(x.T @ x)))
    return beta, se, sigma


def _recovered(estimate: float, true: float, se: float, rel: float = 0.03) -> None:
    """Within ``rel`` of the truth (or 4 standard errors), and the test resolves it to 5 %."""
    assert abs(estimate - true) <= max(rel * abs(true), 4 * se), (estimate, true, se)
    assert 4 * se <= 0.05 * abs(true), (true, se)


IMU_ERRORS: dict[str, Any] = {
    "gps.enabled": False, "sonar.enabled": False, "radar.enabled": False,
    "imu.accel_noise_mps2": 0.08, "imu.gyro_noise_radps": 0.006,
    "imu.accel_bias_mps2": [0.12, -0.08, 0.06], "imu.gyro_bias_radps": [0.006, -0.005, 0.004],
    "imu.accel_bias_walk_mps2_per_sqrt_s": 0.0, "imu.gyro_bias_walk_radps_per_sqrt_s": 0.0,
    "imu.bias_step_time_s": 150.0, "imu.accel_bias_step_mps2": [0.15, 0.0, -0.12],
    "imu.gyro_bias_step_radps": [0.0, 0.008, 0.0],
    "imu.accel_scale_error": [0.03, -0.025, 0.03], "imu.gyro_scale_error": [0.01, -0.02, 0.015],
    "engine.running": True, "imu.vibration_amplitude_mps2": 0.3,
    "imu.vibration_amplitude_radps": 0.02, "imu.vibration_frequency_hz": 22.0,
    "mag.noise_t": 1e-7, "mag.hard_iron_t": [2e-6, -1e-6, 3e-6],
}  # fmt: skip


@pytest.fixture(scope="module")
def imu_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """300 s of a circle rolling ±2.5 rad and pitching ±0.7 rad: the specific force
    swings on every axis, so scale errors and biases separate."""
    path = tmp_path_factory.mktemp("imu") / "imu.mcap"
    traj = Circle(duration_s=300.0, roll_amp=2.5, pitch_amp=0.7)
    return simulate(path, traj, IMU_ERRORS, seed=3)


@pytest.mark.parametrize("kind", ["accel", "gyro"])
def test_imu_errors_recovered(imu_run: Run, kind: str) -> None:
    """Scale error, bias, bias step, vibration and white noise from the residuals."""
    imu, sim = imu_run.log["imu"], imu_run.sim
    t = imu_run.boot_t("imu")
    truth = imu_run.trajectory.sample(t)
    if kind == "accel":
        true, unit = expected_specific_force(truth, [0.05, 0.0, 0.1]), "mps2"
        measured = np.stack([imu[f"accel_{a}_mps2"] for a in "xyz"], axis=1)
    else:
        true, unit = truth.omega_body_radps, "radps"
        measured = np.stack([imu[f"gyro_{a}_radps"] for a in "xyz"], axis=1)
    arg = 2 * math.pi * 22.0 * t
    step = (t >= 150.0).astype(float)
    for axis in range(3):
        regressors = [true[:, axis], np.ones_like(t), step, np.sin(arg), np.cos(arg)]
        beta, se, sigma = _fit(measured[:, axis] - true[:, axis], regressors)
        _recovered(beta[0], sim[f"imu.{kind}_scale_error"][axis], se[0])
        _recovered(beta[1], sim[f"imu.{kind}_bias_{unit}"][axis], se[1])
        step_true = sim[f"imu.{kind}_bias_step_{unit}"][axis]
        if step_true:
            _recovered(beta[2], step_true, se[2])
        else:
            assert abs(beta[2]) < 4 * se[2]
        amplitude = math.hypot(beta[3], beta[4])
        _recovered(amplitude, sim[f"imu.vibration_amplitude_{unit}"], float(se[3]))
        phase = math.atan2(beta[4], beta[3])  # A·sin(x + φ) = A cos φ sin x + A sin φ cos x
        drawn = sim["drawn"][f"imu.vibration_phase_{kind}_rad"][axis]
        assert abs((phase - drawn + math.pi) % (2 * math.pi) - math.pi) < 0.02
        assert sigma == pytest.approx(sim[f"imu.{kind}_noise_{unit}"], rel=0.02)


def test_mag_errors_recovered(imu_run: Run) -> None:
    mag = imu_run.log["mag"]
    t = np.round(((mag.t_ns - imu_run.host) / 1e9 - 0.01) / 0.05) * 0.05
    truth = imu_run.trajectory.sample(t)
    d, i = math.radians(-5.0), math.radians(62.0)
    field = 4.75e-5 * np.array([math.cos(i) * math.cos(d), math.cos(i) * math.sin(d), math.sin(i)])
    body = np.einsum("nji,j->ni", rotation(truth.quat_body_to_ned), field)
    soft = np.array(imu_run.sim["mag.soft_iron"])
    measured = np.stack([mag[f"mag_{a}_t"] for a in "xyz"], axis=1)
    resid = measured - body @ soft.T
    n = len(t)
    for axis in range(3):
        _recovered(resid[:, axis].mean(), IMU_ERRORS["mag.hard_iron_t"][axis], 1e-7 / math.sqrt(n))
        assert resid[:, axis].std() == pytest.approx(1e-7, rel=0.03)


GPS_ERRORS: dict[str, Any] = {
    "imu.rate_hz": 10.0, "mag.enabled": False, "sonar.enabled": False, "radar.enabled": False,
    "gps.position_noise_m": [0.03, 0.03, 0.05], "gps.gauss_markov_sigma_m": [0.0, 0.0, 0.0],
    "gps.velocity_noise_mps": [0.05, 0.05, 0.08], "gps.outlier_rate": 0.0,
    "gps.position_latency_s": 0.1, "gps.velocity_latency_s": 0.2,
    "recorder.read_period_s": 0.001, "recorder.read_jitter_s": 0.0001,
}  # fmt: skip


@pytest.fixture(scope="module")
def gps_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    path = tmp_path_factory.mktemp("gps") / "gps.mcap"
    return simulate(path, Circle(duration_s=600.0), GPS_ERRORS, seed=11)


def _latency(t_host: FloatArray, measured: FloatArray, model: Any) -> tuple[float, float]:
    """The delay τ for which ``model(t_host − τ)`` fits ``measured`` best (Gauss–Newton on
    measured ≈ value(t_host − τ) − rate·δτ), and its standard error."""
    tau = 0.0
    for _ in range(4):
        value, rate = model(t_host - tau)
        tau -= np.sum(rate * (measured - value)) / np.sum(rate * rate)
    value, rate = model(t_host - tau)
    resid = measured - value
    return tau, float(resid.std() / math.sqrt(np.sum(rate * rate)))


def test_gps_noise_and_latencies_recovered(gps_run: Run) -> None:
    pos, vel = gps_run.log["gps_position"], gps_run.log["gps_velocity"]
    arm = [-1.2, 0.0, -0.6]
    traj = gps_run.trajectory
    t = gps_run.gps_t("gps_position")
    p_ant, _ = at_mount(traj.sample(t), arm)
    measured_p = np.stack([pos["pn_m"], pos["pe_m"], pos["pd_m"]], axis=1)
    err = measured_p - p_ant
    assert err[:, :2].std() == pytest.approx(0.03, rel=0.04)
    assert err[:, 2].std() == pytest.approx(0.05, rel=0.04)
    tv = gps_run.gps_t("gps_velocity") - vel["latency_s"]
    _, v_ant = at_mount(traj.sample(tv), arm)
    measured_v = np.stack([vel["vn_mps"], vel["ve_mps"], vel["vd_mps"]], axis=1)
    verr = measured_v - v_ant
    assert verr[:, :2].std() == pytest.approx(0.05, rel=0.04)
    assert verr[:, 2].std() == pytest.approx(0.08, rel=0.04)
    assert pos["sigma_n_m"] == pytest.approx(0.03, rel=1e-6)  # reported: the true σ

    # Latencies against host receive time, from the data alone (fit of t_host − τ).
    def position(ts: FloatArray) -> tuple[FloatArray, FloatArray]:
        return at_mount(traj.sample(ts), arm)

    def velocity(ts: FloatArray) -> tuple[FloatArray, FloatArray]:
        s = traj.sample(ts)
        h = 1e-4
        _, v1 = at_mount(traj.sample(ts + h), arm)
        _, v0 = at_mount(traj.sample(ts - h), arm)
        return at_mount(s, arm)[1], (v1 - v0) / (2 * h)

    read = 0.001 + 6 * 0.0001  # the recorder's read delay is at most this
    for stream, measured, model, latency in (
        ("gps_position", measured_p, position, 0.1),
        ("gps_velocity", measured_v, velocity, 0.2),
    ):
        tau, se = _latency(gps_run.host_t(stream), measured, model)
        assert latency - 4 * se <= tau <= latency + read + 4 * se, (stream, tau, se)
        assert tau == pytest.approx(latency, rel=0.03) and 4 * se < 0.02 * latency


# ------------------------------------------------------------------ error models, long series


def test_gauss_markov_sigma_and_correlation_time() -> None:
    rng = np.random.default_rng(4)
    sigma = np.array([0.5, 2.0])
    x, x0 = sensors.gauss_markov(1_000_000, 0.2, sigma, 5.0, rng)
    np.testing.assert_array_equal(x[0], x0)
    np.testing.assert_allclose(x.std(axis=0), sigma, rtol=0.03)
    for axis in range(2):
        a = x[:, axis] / sigma[axis]
        phi = np.dot(a[1:], a[:-1]) / np.dot(a[:-1], a[:-1])
        assert -0.2 / math.log(phi) == pytest.approx(5.0, rel=0.03)


def test_bias_random_walk_density() -> None:
    cfg = config.build_config(
        [
            config.IDEAL,
            {
                "imu.accel_bias_walk_mps2_per_sqrt_s": 0.002,
                "imu.gyro_bias_walk_radps_per_sqrt_s": 3e-4,
            },
        ]
    )
    truth = Still(duration_s=2000.0).sample(np.arange(200_000) / 100.0)
    m = sensors.imu_measurements(truth, cfg, np.random.default_rng(8))
    for bias, density in ((m.accel_bias, 0.002), (m.gyro_bias, 3e-4)):
        assert (bias[0] == 0).all()
        steps = np.diff(bias, axis=0) / math.sqrt(0.01)
        np.testing.assert_allclose(steps.std(axis=0), density, rtol=0.02)
    # The walk is in the measurement, and only the walk (everything else is off).
    np.testing.assert_allclose(m.gyro, m.gyro_bias, atol=1e-15)


@pytest.mark.parametrize("sensor", ["sonar", "radar"])
def test_range_error_rates(sensor: str) -> None:
    rates = {"noise_m": 0.02, "noise_fraction": 0.01, "dropout_rate": 0.05}
    settings = {f"{sensor}.{k}": v for k, v in rates.items()}
    settings["sonar.spurious_rate"] = 0.03
    cfg = config.build_config([settings])
    n = 200_000
    true = np.full(n, 5.0)
    r = sensors.range_measurements(true, cfg, sensor, np.random.default_rng(2))
    spurious = 0.03 if sensor == "sonar" else 0.0
    assert r.spurious.mean() == pytest.approx(spurious, rel=0.04, abs=1e-9)
    assert (~r.valid).mean() == pytest.approx(0.05 * (1 - spurious), rel=0.04)
    normal = r.valid & ~r.spurious
    assert (r.range_m[normal] - 5.0).std() == pytest.approx(0.02 + 0.01 * 5.0, rel=0.02)
    if sensor == "sonar":
        short = r.range_m[r.spurious]
        assert short.min() >= 0.15 and short.max() <= 5.0
        assert short.mean() == pytest.approx((0.15 + 5.0) / 2, rel=0.03)
    beyond = sensors.range_measurements(np.full(100, 40.0), cfg, sensor, np.random.default_rng(2))
    if sensor == "sonar":
        assert not beyond.valid[~beyond.spurious].any()
    else:
        assert beyond.valid.mean() > 0.9


@pytest.mark.parametrize(("unit", "reading"), [("cm", 765), ("mm", 5000)])
def test_sonar_reads_the_stock_no_target_values(tmp_path: Path, unit: str, reading: int) -> None:
    """With ``max_range`` set, 765 cm and 5000 mm are ordinary readings on the port."""
    per_m = {"cm": 100, "mm": 1000}[unit]
    settings = {
        "sonar.range_unit": unit, "sonar.max_range_m": 9.0, "imu.rate_hz": 10.0,
        "gps.enabled": False, "mag.enabled": False, "radar.enabled": False,
    }  # fmt: skip
    still = Still(duration_s=3.0, height=reading / per_m + 0.3)  # the sonar is 0.3 m below
    run = simulate(tmp_path / "s.mcap", still, settings, ideal=True)
    assert RawCapture(run.path).ports[1].metadata["max_range"] == str(9 * per_m + 1)
    sonar = run.log["sonar"]
    assert sonar["valid"].all() and len(sonar) == 31
    np.testing.assert_allclose(sonar["range_m"], reading / per_m, atol=1e-12)
