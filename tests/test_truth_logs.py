"""Simulator ground truth in autopilot logs: PX4 SITL's ``*_groundtruth`` topics and
ArduPilot SITL's ``SIM``/``SIM2`` messages become the ``truth`` stream, and the replay's
summary measures the log's onboard estimate against it beside nav_tune's own
(``truth.onboard``). Hand-built logs with truth of known values, and the shared PX4 SITL
log with its own ground truth."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pymap3d
import pytest
from pyulog import ULog
from scipy.spatial.transform import Rotation

from nav_tune.log import HEIGHT_IS_LOG_DATUM, ONBOARD_ORIGIN_IS_LOG_ORIGIN, Log
from nav_tune.parsers import ardupilot
from nav_tune.parsers.ingest import ingest
from nav_tune.parsers.mavlink import euler_to_quaternion
from nav_tune.replay.run import run_replay
from nav_tune.smoother.run import run_smoother
from nav_tune.summary import onboard_against_truth

from .conftest import shared_data
from .test_ardupilot import (
    EULER_DEG,
    MODERN,
    MULTS,
    NED,
    ORIGIN,
    PARAMS,
    T0_US,
    UND,
    UNITS,
    VEL,
    DataFlashWriter,
    _write_common,
)
from .test_ulog import ATTITUDE, GPS_OLD, LOCAL_POSITION, ULogWriter

SITL = ("px4-ulog", "sample_logging_tagged_and_default_params.ulg")

# ------------------------------------------------------------------ ArduPilot SITL: SIM, SIM2

SIM = ("QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4", "sddhmDU????", "FBBB0GG????")
SIM2 = ("Qdddffff", "TimeUS,PN,PE,PD,VN,VE,VD,As", "smmmnnnn", "F0000000")
# The truth, against the onboard estimate the log's XKF1 holds (NED, VEL, EULER_DEG + trim):
# 0.5 m off horizontally, 0.2 m/s off east, the attitude 2° further in yaw.
TRUTH_NED = (NED[0] - 0.3, NED[1] - 0.4, NED[2])
TRUTH_VEL = (VEL[0], VEL[1] + 0.2, VEL[2])
YAW_EXTRA_DEG = 2.0


def _truth_quaternion() -> tuple[float, float, float, float]:
    roll, pitch, yaw = (math.radians(a) for a in EULER_DEG)
    return euler_to_quaternion(
        roll + PARAMS["AHRS_TRIM_X"], pitch + PARAMS["AHRS_TRIM_Y"], yaw + math.radians(2.0)
    )


SIM_ROWS = 120  # 2.4 s: while the GPS track (1 m up per fix) is within 20 m of the truth


def sitl_log(
    path: Path, *, alt_offset_m: float = 0.0, vn_slope: float = 0.0, orgn: bool = True
) -> Path:
    """The synthetic ArduCopter 4.3 log of test_ardupilot plus SIM at 50 Hz (TimeUS as the
    IMU's) and SIM2 at 50 Hz 7 ms later over its first 2.4 s; ``alt_offset_m`` moves SIM's
    Alt off the GPS datum, ``vn_slope`` (m/s²) makes SIM2's VN grow with time so that
    interpolation shows; ``orgn`` False leaves the EKF origin out of the log."""
    w = DataFlashWriter()
    w.units(UNITS, MULTS)
    for name, (fmt, cols, ids) in {**MODERN, "SIM": (SIM[0], SIM[1], SIM[2:]),
                                   "SIM2": (SIM2[0], SIM2[1], SIM2[2:])}.items():  # fmt: skip
        w.fmt(name, fmt, cols)
        if ids is not None:
            w.fmtu(name, *ids)
    if orgn:
        w.msg("ORGN", TimeUS=T0_US, Type=0, Lat=ORIGIN[0], Lng=ORIGIN[1], Alt=ORIGIN[2])
    _write_common(w, modern=True)
    # the truth's geodetic position: MSL heights, as the simulated GPS reports them
    lat, lon, alt = pymap3d.ned2geodetic(*TRUTH_NED, ORIGIN[0], ORIGIN[1], ORIGIN[2])
    q = _truth_quaternion()
    roll, pitch, yaw = EULER_DEG
    for i in range(SIM_ROWS):
        t = T0_US + i * 20_000
        w.msg("SIM", TimeUS=t, Roll=roll, Pitch=pitch, Yaw=yaw + YAW_EXTRA_DEG,
              Alt=float(alt) + alt_offset_m, Lat=float(lat), Lng=float(lon),
              Q1=q[0], Q2=q[1], Q3=q[2], Q4=q[3])  # fmt: skip
        t2 = t + 7_000
        vn = TRUTH_VEL[0] + vn_slope * (t2 - T0_US) * 1e-6
        w.msg("SIM2", TimeUS=t2, PN=0.0, PE=0.0, PD=0.0, VN=vn, VE=TRUTH_VEL[1],
              VD=TRUTH_VEL[2], As=0.0)  # fmt: skip
    return w.save(path)


def test_sim_messages_become_the_truth_in_the_log_frame(tmp_path: Path) -> None:
    log = ardupilot.read_dataflash(sitl_log(tmp_path / "sitl.bin", vn_slope=0.5), lambda n: 0)
    truth = log["truth"]
    assert len(truth) == SIM_ROWS
    assert truth.meta[ONBOARD_ORIGIN_IS_LOG_ORIGIN] == "true"
    assert HEIGHT_IS_LOG_DATUM not in truth.meta  # SIM Alt on the GPS's datum
    # NED about the log origin (ORGN, MSL − Und as the GPS heights): back to TRUTH_NED to
    # the 1e-7° (1.1 cm) the log stores Lat/Lng in
    for c, v in zip(("pn_m", "pe_m", "pd_m"), TRUTH_NED, strict=True):
        assert truth[c] == pytest.approx(np.full(SIM_ROWS, v), abs=0.012)
    assert truth["height_m"][0] == pytest.approx(ORIGIN[2] - TRUTH_NED[2] - UND, abs=1e-3)
    # SIM2 at +7 ms, VN = 1 + 0.5·t: interpolated onto SIM's times (t − 7 ms), exact for a line;
    # the first SIM row precedes SIM2 and has none
    t_s = (truth.t_ns - T0_US * 1000) * 1e-9
    assert np.isnan(truth["vn_mps"][0])
    assert truth["vn_mps"][1:] == pytest.approx(TRUTH_VEL[0] + 0.5 * t_s[1:], abs=1e-5)
    assert truth["ve_mps"][1:] == pytest.approx(np.full(SIM_ROWS - 1, TRUTH_VEL[1]), abs=1e-6)
    q = [truth[c][10] for c in ("qw", "qx", "qy", "qz")]
    assert q == pytest.approx(_truth_quaternion(), abs=1e-6)


def test_sim_heights_on_another_datum_are_flagged(tmp_path: Path) -> None:
    log = ardupilot.read_dataflash(
        sitl_log(tmp_path / "sitl.bin", alt_offset_m=-488.0), lambda n: 0
    )
    truth = log["truth"]
    assert truth.meta[HEIGHT_IS_LOG_DATUM] == "false"
    # the GPS track climbs 1 m per fix (test_ardupilot._gps_point), the truth stays 1.5 m
    # above the origin: the fixes 1…11 in its span (fix 0 has none), median 6 m; 4.5 + 488 m
    assert "sit -492.5 m from the GPS's" in truth.meta["height_datum"]


def test_replay_reports_the_onboard_estimate_against_the_truth(tmp_path: Path) -> None:
    log = ingest([sitl_log(tmp_path / "sitl.bin")])
    config = tmp_path / "onboard.toml"  # from the start, where the truth is
    config.write_text('[init]\nmode = "onboard"\n', encoding="utf-8")
    s = run_replay(log, config).summary
    onboard = s["truth"]["onboard"]
    # what the log was written with: 0.5 m horizontally, 0 vertically, 0.2 m/s, 2° of yaw
    assert onboard["horizontal_rms_m"] == pytest.approx(0.5, abs=0.012)
    assert onboard["vertical_rms_m"] == pytest.approx(0.0, abs=0.01)
    assert onboard["position_rms_m"] == pytest.approx(0.5, abs=0.012)
    assert onboard["velocity_rms_mps"] == pytest.approx(0.2, abs=1e-4)
    assert onboard["attitude_rms_deg"] == pytest.approx(2.0, abs=0.01)
    # the onboard rows (10 Hz) inside nav_tune's span and the truth's 2.4 s
    assert 20 <= onboard["samples"] <= 25
    # nav_tune's own errors keep their keys beside it
    for key in ("position_rms_m", "velocity_rms_mps", "attitude_rms_deg", "samples"):
        assert key in s["truth"]
    assert s["position_rms_m"] == s["truth"]["position_rms_m"]


# ------------------------------------------------------------------ PX4 SITL: *_groundtruth

_A, _E2 = 6_378_137.0, 6.69437999014e-3  # WGS-84


def _east_3m(height_m: float) -> float:
    """3 m east on PX4's sphere of 6 371 km at 47° N, in metres on WGS-84 at ``height_m``:
    3·(N + h)/R, N the prime-vertical radius of curvature."""
    n = _A / math.sqrt(1 - _E2 * math.sin(math.radians(47.0)) ** 2)
    return 3.0 * (n + height_m) / 6_371_000.0


def px4_log(
    tmp_path: Path, *, truth_ref_alt: float, truth_global: bool = True,
    onboard_global: bool = True,
) -> Log:  # fmt: skip
    """Onboard estimate and ground truth about one reference (47° N, 8° E), the truth 3 m
    east of the estimate, 0.1 m/s faster north and 5° further in yaw; GPS at 500 m
    (ellipsoid = MSL). ``truth_global``/``onboard_global`` false: that stream has no
    global reference (xy_global false, no ref_lat)."""
    w = ULogWriter()
    for name in ("vehicle_local_position", "vehicle_local_position_groundtruth"):
        w.format(name, LOCAL_POSITION)
    for name in ("vehicle_attitude", "vehicle_attitude_groundtruth"):
        w.format(name, ATTITUDE)
    w.format("vehicle_gps_position", GPS_OLD)
    ref = {"ref_lat": 47.0, "ref_lon": 8.0, "ref_alt": 500.0}
    for k in range(21):
        t_us = 1_000_000 + k * 100_000
        common = dict(timestamp=t_us, timestamp_sample=t_us, vx=1.0, vy=0.0, vz=0.0)
        onboard_ref = ref if onboard_global else dict.fromkeys(ref, math.nan)
        w.write("vehicle_local_position", x=10.0 + 0.1 * k, y=0.0, z=-2.0,
                xy_global=onboard_global, z_global=onboard_global, **onboard_ref,
                **common)  # fmt: skip
        truth_ref = {**ref, "ref_alt": truth_ref_alt} if truth_global else {
            "ref_lat": math.nan, "ref_lon": math.nan, "ref_alt": math.nan}  # fmt: skip
        w.write("vehicle_local_position_groundtruth", x=10.0 + 0.1 * k, y=3.0, z=-2.0,
                xy_global=truth_global, z_global=truth_global, **truth_ref,
                **{**common, "vx": 1.1})  # fmt: skip
        w.write("vehicle_attitude", timestamp=t_us, timestamp_sample=t_us, q=[1.0, 0, 0, 0])
        yaw = math.radians(5.0)
        w.write("vehicle_attitude_groundtruth", timestamp=t_us, timestamp_sample=0,
                q=[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)])  # fmt: skip
        w.write("vehicle_gps_position", timestamp=t_us, time_utc_usec=0, lat=470_000_000,
                lon=80_000_000, alt=502_000, alt_ellipsoid=502_000, eph=1.0, epv=1.5,
                fix_type=3, vel_ned_valid=True, satellites_used=12)  # fmt: skip
    path = w.save(tmp_path / "sitl.ulg")
    return ingest([path])


def test_px4_groundtruth_is_mapped_like_the_onboard_estimate(tmp_path: Path) -> None:
    log = px4_log(tmp_path, truth_ref_alt=500.0)
    truth, onboard = log["truth"], log["onboard_estimate"]
    assert len(truth) == 21 and truth.meta.get(ONBOARD_ORIGIN_IS_LOG_ORIGIN) != "false"
    assert HEIGHT_IS_LOG_DATUM not in truth.meta
    # the same reprojection as the onboard estimate: 3 m east of it in PX4's frame, which is
    # 3 m on PX4's sphere: 3.009 m on WGS-84 at the vehicle's 502 m
    assert truth["pe_m"] - onboard["pe_m"] == pytest.approx(np.full(21, _east_3m(502.0)), abs=1e-5)
    assert truth["pn_m"] == pytest.approx(onboard["pn_m"], abs=1e-6)
    assert truth["pd_m"] == pytest.approx(onboard["pd_m"], abs=1e-5)  # curvature: 3²/2R
    assert truth["vn_mps"] == pytest.approx(np.full(21, 1.1), abs=1e-6)
    # timestamp_sample 0 on the attitude truth: its publication time is used
    assert truth["qz"] == pytest.approx(np.full(21, math.sin(math.radians(2.5))), abs=1e-6)
    errors = onboard_against_truth(log, onboard)
    assert errors is not None
    assert errors["horizontal_rms_m"] == pytest.approx(_east_3m(502.0), abs=1e-5)
    assert errors["vertical_rms_m"] == pytest.approx(0.0, abs=1e-6)
    assert errors["velocity_rms_mps"] == pytest.approx(0.1, abs=1e-6)
    assert errors["attitude_rms_deg"] == pytest.approx(5.0, abs=1e-4)
    assert "position" not in errors


def test_px4_groundtruth_on_another_height_datum_gives_no_height_figures(tmp_path: Path) -> None:
    log = px4_log(tmp_path, truth_ref_alt=0.0)  # jMAVSim: the truth starts at 0 m
    assert log["truth"].meta[HEIGHT_IS_LOG_DATUM] == "false"
    errors = onboard_against_truth(log, log["onboard_estimate"])
    assert errors is not None
    # the truth's heights are 500 m low: its east offset is 3 m on WGS-84 at 2 m (the scale
    # error of a wrong height is 1e-4: far below what a horizontal figure needs)
    assert errors["horizontal_rms_m"] == pytest.approx(_east_3m(2.0), abs=1e-5)
    for key in ("vertical_rms_m", "position_rms_m", "position_max_m"):
        assert errors[key] is None
    assert errors["position"].startswith("height not comparable")
    assert "-500.0 m from the GPS" in errors["position"]


def test_px4_groundtruth_without_a_reference_is_not_comparable(tmp_path: Path) -> None:
    log = px4_log(tmp_path, truth_ref_alt=500.0, truth_global=False)
    assert log["truth"].meta[ONBOARD_ORIGIN_IS_LOG_ORIGIN] == "false"
    errors = onboard_against_truth(log, log["onboard_estimate"])
    assert errors is not None
    assert errors["horizontal_rms_m"] is None and errors["position_rms_m"] is None
    assert errors["position"].startswith("position not comparable")
    assert errors["velocity_rms_mps"] == pytest.approx(0.1, abs=1e-6)  # frames known


# ------------------------------------------------------------------ the shared PX4 SITL log


@pytest.fixture(scope="module")
def sitl() -> tuple[Path, Log]:
    path = shared_data(*SITL)
    return path, ingest([path])


def test_shared_sitl_truth_frames_on_known_samples(sitl: tuple[Path, Log]) -> None:
    """The reprojected local ground truth lands where PX4's global ground truth says, and
    its heights are flagged: jMAVSim's altitude is 0 m where its simulated GPS says 488 m."""
    path, log = sitl
    truth = log["truth"]
    u = ULog(str(path), ["vehicle_global_position_groundtruth"])
    g = u.get_dataset("vehicle_global_position_groundtruth").data
    t_g = g["timestamp"].astype(np.int64) * 1000
    at = np.searchsorted(truth.t_ns, t_g)
    same = at < len(truth)
    same[same] &= truth.t_ns[at[same]] == t_g[same]
    assert same.sum() > 100  # both topics published at the same simulator steps
    # lat/lon agree to the global topic's float precision (1e-7° ≈ 1 cm)
    assert truth["lat_deg"][at[same]] == pytest.approx(g["lat"][same], abs=2e-7)
    assert truth["lon_deg"][at[same]] == pytest.approx(g["lon"][same], abs=2e-7)
    n, e, _ = pymap3d.geodetic2ned(g["lat"][same], g["lon"][same], truth["height_m"][at[same]],
                                   log.origin.lat_deg, log.origin.lon_deg, log.origin.height_m)  # type: ignore[union-attr]  # fmt: skip
    assert truth["pn_m"][at[same]] == pytest.approx(n, abs=0.03)
    assert truth["pe_m"][at[same]] == pytest.approx(e, abs=0.03)
    assert truth.meta[HEIGHT_IS_LOG_DATUM] == "false"
    assert "-488.0 m" in truth.meta["height_datum"]
    # the vehicle sits on the ground level: the truth's attitude within 1° of level
    tilt = Rotation.from_quat(np.stack([truth[c] for c in ("qx", "qy", "qz", "qw")], 1))
    assert np.degrees(tilt.magnitude()).max() < 1.0


def test_shared_sitl_replay_shows_both_filters_against_the_truth(sitl: tuple[Path, Log]) -> None:
    _, log = sitl
    s = run_replay(log).summary
    truth, onboard = s["truth"], s["truth"]["onboard"]
    # measured: nav_tune 0.016 m / 0.040 m/s / 0.27°, EKF2 0.018 m / 0.004 m/s / 0.21°
    # (the vehicle stands unarmed for the whole 10.8 s)
    for errors in (truth, onboard):
        assert 0.0 < errors["horizontal_rms_m"] < 0.05
        assert 0.0 < errors["attitude_rms_deg"] < 0.5
        assert errors["vertical_rms_m"] is None and errors["position_rms_m"] is None
        assert "height not comparable" in errors["position"]
    assert 0.0 < onboard["velocity_rms_mps"] < 0.02
    assert 0.0 < truth["velocity_rms_mps"] < 0.1
    assert onboard["samples"] > 100


def test_shared_sitl_smoothing_shows_both_filters_against_the_truth(
    sitl: tuple[Path, Log],
) -> None:
    """The smoother's summary is the replay's (nav_tune.summary): the same truth.onboard."""
    _, log = sitl
    s = run_smoother(log).summary
    onboard = s["truth"]["onboard"]
    # measured: smoother 0.012 m / 0.026 m/s / 0.26°, EKF2 0.018 m / 0.004 m/s / 0.21°
    assert 0.0 < s["truth"]["horizontal_rms_m"] < 0.05
    assert 0.0 < onboard["horizontal_rms_m"] < 0.05
    assert 0.0 < onboard["velocity_rms_mps"] < 0.02
    assert 0.0 < onboard["attitude_rms_deg"] < 0.5
    assert onboard["vertical_rms_m"] is None
