"""Declared position references (nav_tune.log.PositionReference) and their conversion to
the log origin (nav_tune.parsers.assemble.refer_to_log_origin).

Each reference kind is fed through the real assembler (records as a decoder makes them,
the reference in the port's meta as a decoder declares it) or through a hand-built tlog,
and the positions are checked against pymap3d's to the millimetre; what the log does not
say (an unstated NED origin, MSL heights without an undulation) must come out flagged
"not comparable", never as a number.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from nav_tune.errors import FormatError
from nav_tune.log import (
    ELLIPSOID,
    GEODETIC,
    HEIGHT_IS_LOG_DATUM,
    HEIGHT_WHY,
    MSL,
    NED,
    NED_UNSTATED,
    ONBOARD_ORIGIN_IS_LOG_ORIGIN,
    ORIGIN_WHY,
    UNKNOWN,
    Log,
    Origin,
    PositionReference,
    own_meta,
)
from nav_tune.parsers import gnss, mavlink
from nav_tune.parsers.assemble import StreamAssembler
from nav_tune.parsers.base import Decoder
from nav_tune.parsers.records import GpsPosition, NavState
from nav_tune.summary import onboard_against_truth

from .conftest import shared_data
from .test_cli import nav_tune
from .test_gnss import decode as decode_gnss
from .test_gnss import nav_pvt_payload, ubx
from .test_novatel import decode as decode_novatel
from .test_ros2 import read as read_bag
from .test_ros2 import write_scenario
from .test_tlog import _encoder, _frame, _gps, _heartbeat, _read, _tlog, _write
from .test_truth_logs import px4_log, sitl_log

LOG_ORIGIN = Origin(52.80, -4.12, 60.0)  # ellipsoidal
# A stated origin 1.1 km north-east of the log origin and 25 m above it.
STATED = Origin(52.807, -4.11, 85.0)
N_M = 50.51  # a geoid undulation (ellipsoid − MSL) as a GPS states it, m
MM = 1e-3


def _assemble(records: list[NavState], reference: PositionReference) -> Log:
    """The onboard estimate of ``records`` about ``LOG_ORIGIN``, its reference declared in
    the port meta as a decoder does."""
    assembler = StreamAssembler()
    assembler.add("port", records, reference.to_port_meta("onboard_estimate"))
    log = Log(origin=LOG_ORIGIN)
    assembler.build(log)
    return log


def _local(pn: float, pe: float, pd: float) -> NavState:
    return NavState(0, pn_m=pn, pe_m=pe, pd_m=pd, vn_mps=0.0, ve_mps=0.0, vd_mps=0.0)


def _ned(stream_row: dict[str, float]) -> tuple[float, float, float]:
    return stream_row["pn_m"], stream_row["pe_m"], stream_row["pd_m"]


def _row(log: Log, i: int = 0) -> dict[str, float]:
    s = log["onboard_estimate"]
    return {k: float(v[i]) for k, v in s.columns.items()}


def _expected(lat: float, lon: float, h: float) -> tuple[float, float, float]:
    n, e, d = pymap3d.geodetic2ned(
        lat, lon, h, LOG_ORIGIN.lat_deg, LOG_ORIGIN.lon_deg, LOG_ORIGIN.height_m
    )
    return float(n), float(e), float(d)


def test_origin_states_its_height_datum_and_old_records_read_as_ellipsoidal() -> None:
    msl = Origin(52.8, -4.1, 17.5, MSL)
    assert Origin.from_dict(msl.as_dict()) == msl
    old = {"lat_deg": 52.8, "lon_deg": -4.1, "height_m": 68.0}  # a file from before the datum
    assert Origin.from_dict(old).height_datum == ELLIPSOID
    with pytest.raises(FormatError, match="height datum"):
        Origin.from_dict({**old, "height_datum": "egm96"})


def test_a_reference_round_trips_through_stream_meta() -> None:
    ref = PositionReference(NED, MSL, STATED, N_M, "LOCAL_POSITION_NED")
    assert PositionReference.from_meta(ref.to_meta()) == ref
    with pytest.raises(FormatError, match="origin exactly when"):
        PositionReference(NED_UNSTATED, None, STATED)


def test_geodetic_msl_heights_with_a_stated_undulation() -> None:
    lat, lon, msl = 52.801, -4.121, 20.0
    ref = PositionReference(GEODETIC, MSL, undulation_m=N_M)
    log = _assemble([NavState(0, lat, lon, msl)], ref)
    assert _ned(_row(log)) == pytest.approx(_expected(lat, lon, msl + N_M), abs=MM)
    assert HEIGHT_IS_LOG_DATUM not in log["onboard_estimate"].meta
    # 111 m north, and 60 − 70.51 m: 10.51 m below the origin (curvature adds 1 mm)
    assert _row(log)["pd_m"] == pytest.approx(60.0 - (msl + N_M), abs=2e-3)


def test_geodetic_msl_heights_without_an_undulation_are_not_comparable_vertically() -> None:
    lat, lon, msl = 52.801, -4.121, 20.0
    log = _assemble([NavState(0, lat, lon, msl)], PositionReference(GEODETIC, MSL))
    meta = log["onboard_estimate"].meta
    assert meta[HEIGHT_IS_LOG_DATUM] == "false"
    assert "no geoid undulation" in meta[HEIGHT_WHY]
    assert ONBOARD_ORIGIN_IS_LOG_ORIGIN not in meta  # horizontally it stands
    n, e, _ = _expected(lat, lon, msl)
    assert _row(log)["pn_m"] == pytest.approx(n, abs=MM)
    assert _row(log)["pe_m"] == pytest.approx(e, abs=MM)


@pytest.mark.parametrize(
    ("stated", "undulation", "shift"),
    [(STATED, None, 0.0), (Origin(52.807, -4.11, 85.0 - N_M, MSL), N_M, N_M)],
    ids=["ellipsoidal origin", "MSL origin with the undulation"],
)
def test_ned_about_a_stated_origin(stated: Origin, undulation: float | None, shift: float) -> None:
    local = (12.0, -30.0, -4.0)
    log = _assemble([_local(*local)], PositionReference(NED, MSL, stated, undulation))
    lat, lon, h = pymap3d.ned2geodetic(*local, stated.lat_deg, stated.lon_deg, stated.height_m)
    assert _ned(_row(log)) == pytest.approx(_expected(lat, lon, h + shift), abs=MM)
    # the stated origin is 778 m north and 680 m east of the log origin, 25 m above it
    assert _row(log)["pn_m"] == pytest.approx(778.5 + 12.0, abs=1.0)
    assert _row(log)["pe_m"] == pytest.approx(675.0 - 30.0, abs=10.0)
    assert _row(log)["pd_m"] == pytest.approx(-25.0 - 4.0, abs=0.2)
    assert HEIGHT_IS_LOG_DATUM not in log["onboard_estimate"].meta


def test_ned_about_an_msl_origin_without_an_undulation_is_not_comparable_vertically() -> None:
    stated = Origin(52.807, -4.11, 34.0, MSL)
    log = _assemble([_local(12.0, -30.0, -4.0)], PositionReference(NED, MSL, stated))
    assert log["onboard_estimate"].meta[HEIGHT_IS_LOG_DATUM] == "false"
    assert ONBOARD_ORIGIN_IS_LOG_ORIGIN not in log["onboard_estimate"].meta


@pytest.mark.parametrize("kind", [NED_UNSTATED, UNKNOWN])
def test_ned_about_an_origin_the_log_does_not_give_is_flagged(kind: str) -> None:
    log = _assemble([_local(12.0, -30.0, -4.0)], PositionReference(kind, None, note="odometry"))
    meta = log["onboard_estimate"].meta
    assert meta[ONBOARD_ORIGIN_IS_LOG_ORIGIN] == "false"
    assert "odometry" in meta[ORIGIN_WHY]
    assert _ned(_row(log)) == (12.0, -30.0, -4.0)  # as logged, never moved by a guess


def test_a_gps_on_msl_makes_an_msl_log_origin() -> None:
    assembler = StreamAssembler()
    ref = PositionReference(GEODETIC, MSL, note="GGA without separation")
    fix = GpsPosition(0, 52.8, -4.1, 17.5, fix_type=3)
    assembler.add("gps", [fix], ref.to_port_meta("gps_position"))
    assert assembler.first_fix() == Origin(52.8, -4.1, 17.5, MSL)


# ---------------------------------------------------------------------- hand-built tlogs


def _global_position(lat: float, lon: float, msl: float) -> bytes:
    msg = _encoder().global_position_int_encode(
        1000, round(lat * 1e7), round(lon * 1e7), round(msl * 1000), 0, 0, 0, 0, 0
    )
    return _frame(msg)


def test_tlog_global_position_heights_are_moved_onto_the_log_datum(tmp_path: Path) -> None:
    origin = _frame(_encoder().gps_global_origin_encode(528_070_000, -41_222_000, 17_530))
    onboard = _global_position(52.8071, -4.1221, 27.53)  # 10 m above the origin, MSL
    frames = [_heartbeat(), origin, _gps(14.66, 65.17), onboard]
    log_ = _read(_write(tmp_path, _tlog(frames)[0]))
    assert log_.origin is not None and log_.origin.height_datum == ELLIPSOID
    n = 65.17 - 14.66  # the undulation GPS_RAW_INT states
    est = log_["onboard_estimate"]
    expected = pymap3d.geodetic2ned(
        52.8071, -4.1221, 27.53 + n, *(log_.origin.lat_deg, log_.origin.lon_deg),
        log_.origin.height_m,
    )  # fmt: skip
    got = (est["pn_m"][0], est["pe_m"][0], est["pd_m"][0])
    assert got == pytest.approx(tuple(float(x) for x in expected), abs=MM)
    assert est["pd_m"][0] == pytest.approx(-10.0, abs=2e-3)  # not −10 + 50.51
    assert est.meta["reference.kind"] == NED


def test_tlog_local_position_without_gps_global_origin_is_flagged(tmp_path: Path) -> None:
    local = mavlink.encode(_local(3.0, -4.0, -1.0))
    log_ = _read(_write(tmp_path, _tlog([_heartbeat(), _gps(14.66, 65.17), local])[0]))
    est = log_["onboard_estimate"]
    assert est.meta[ONBOARD_ORIGIN_IS_LOG_ORIGIN] == "false"
    assert "GPS_GLOBAL_ORIGIN" in est.meta[ORIGIN_WHY]
    assert (est["pn_m"][0], est["pe_m"][0], est["pd_m"][0]) == (3.0, -4.0, -1.0)


def test_tlog_gps_global_origin_on_msl_without_an_ellipsoidal_gps(tmp_path: Path) -> None:
    origin = _frame(_encoder().gps_global_origin_encode(528_070_000, -41_222_000, 17_530))
    local = mavlink.encode(_local(3.0, -4.0, -1.0))
    log_ = _read(_write(tmp_path, _tlog([_heartbeat(), origin, _gps(14.66, 0.0), local])[0]))
    assert log_.origin == Origin(52.807, -4.1222, 17.53, MSL)
    est = log_["onboard_estimate"]
    assert (est["pn_m"][0], est["pe_m"][0], est["pd_m"][0]) == (3.0, -4.0, -1.0)
    assert HEIGHT_IS_LOG_DATUM not in est.meta and ONBOARD_ORIGIN_IS_LOG_ORIGIN not in est.meta


# ----------------------------------------------------------------- the summary says so


def test_an_onboard_estimate_about_an_unstated_origin_gives_no_number(tmp_path: Path) -> None:
    log = px4_log(tmp_path, truth_ref_alt=500.0, onboard_global=False)
    onboard = log["onboard_estimate"]
    assert onboard.meta["reference.kind"] == NED_UNSTATED
    errors = onboard_against_truth(log, onboard)
    assert errors is not None
    as_json = json.loads(json.dumps(errors))  # what --json writes
    for key in ("position_rms_m", "horizontal_rms_m", "vertical_rms_m", "position_max_m"):
        assert as_json[key] is None
    assert as_json["position"].startswith("position not comparable")
    assert as_json["velocity_rms_mps"] == pytest.approx(0.1, abs=1e-6)  # the truth's +0.1 m/s
    assert np.isfinite(onboard["pn_m"]).all()  # the positions are there, just not comparable


# ------------------------------------------------------------- serial GNSS receivers


def _gga(sep: str) -> bytes:
    body = f"GNGGA,130058.00,5327.03598945,N,00214.41467156,W,1,08,7.5,36.3017,M,{sep},M,,"
    return f"${body}*{gnss.nmea_checksum(body.encode()):02X}\r\n".encode()


def _gps_reference(dec: Decoder) -> PositionReference | None:
    return PositionReference.from_meta(own_meta("gps_position", dec.stream_meta))


def test_gga_with_a_geoid_separation_is_ellipsoidal_with_its_undulation() -> None:
    _, dec = decode_gnss(_gga("51.6775"))
    assert _gps_reference(dec) == PositionReference(
        GEODETIC, ELLIPSOID, None, 51.6775, "GGA altitude + geoid separation"
    )


def test_gga_without_a_geoid_separation_gives_an_msl_log_origin() -> None:
    records, dec = decode_gnss(_gga(""))
    reference = _gps_reference(dec)
    assert reference is not None and reference.height_datum == MSL
    assert reference.undulation_m is None
    assembler = StreamAssembler()
    assembler.add("gps", records, dec.stream_meta)
    origin = assembler.first_fix()
    assert origin is not None and origin.height_datum == MSL
    assert origin.height_m == pytest.approx(36.3017)


def test_nav_pvt_states_its_undulation() -> None:
    _, dec = decode_gnss(ubx(0x01, 0x07, nav_pvt_payload(height=72_134, hmsl=54_642)))
    reference = _gps_reference(dec)
    assert reference is not None and reference.height_datum == ELLIPSOID
    assert reference.undulation_m == pytest.approx(17.492)  # height − hMSL


# ------------------------------------------------------------------ ROS 2 MCAP bags


def test_ros_odometry_is_about_its_frame_and_navsatfix_is_ellipsoidal(tmp_path: Path) -> None:
    log = read_bag(write_scenario(tmp_path / "bag.mcap"))
    est, gps = log["onboard_estimate"], log["gps_position"]
    assert est.meta["reference.kind"] == NED_UNSTATED
    assert est.meta[ONBOARD_ORIGIN_IS_LOG_ORIGIN] == "false"
    assert "'odom'" in est.meta[ORIGIN_WHY]
    assert (est["pn_m"][0], est["pe_m"][0], est["pd_m"][0]) == (2.0, 1.0, -3.0)  # as logged
    assert gps.meta["reference.height_datum"] == ELLIPSOID
    assert log.origin is not None
    lat, lon, h = (float(gps[c][-1]) for c in ("lat_deg", "lon_deg", "height_m"))
    o = log.origin
    expected = pymap3d.geodetic2ned(lat, lon, h, o.lat_deg, o.lon_deg, o.height_m)
    got = (gps["pn_m"][-1], gps["pe_m"][-1], gps["pd_m"][-1])
    assert got == pytest.approx(tuple(float(x) for x in expected), abs=MM)


def test_a_raw_mavlink_port_declares_local_position_about_an_unstated_origin() -> None:
    dec = mavlink.MavlinkDecoder()
    fix = GpsPosition(0, 52.8, -4.1, 60.0, fix_type=3, sensor_time_ns=1_000_000)
    records = dec.feed(mavlink.encode(fix) + mavlink.encode(_local(3.0, -4.0, -1.0)), 10)
    records += dec.finish()
    assert dec.stream_meta["onboard_estimate.reference.kind"] == NED_UNSTATED
    assembler = StreamAssembler()
    assembler.add("telemetry", records, dec.stream_meta)
    log = Log(origin=assembler.first_fix())
    assembler.build(log)
    assert log["onboard_estimate"].meta[ONBOARD_ORIGIN_IS_LOG_ORIGIN] == "false"
    assert "reference.kind" not in log["gps_position"].meta  # GPS_RAW_INT: ellipsoidal


def test_replay_json_says_not_comparable_for_an_unstated_onboard_origin(tmp_path: Path) -> None:
    """An ArduPilot SITL log without ORGN: its onboard XKF1 positions are about an EKF
    origin the log does not give, so `nav-tune replay --json` gives no onboard position
    figure against the truth, only the reason (velocity and attitude stand)."""
    log_path = sitl_log(tmp_path / "sitl.bin", orgn=False)
    config = tmp_path / "onboard.toml"
    config.write_text('[init]\nmode = "onboard"\n', encoding="utf-8")
    run = nav_tune("replay", str(log_path), "--config", str(config), "--json", "-q")
    assert run.returncode == 0, run.stderr
    onboard = json.loads(run.stdout)["truth"]["onboard"]
    for key in ("position_rms_m", "horizontal_rms_m", "vertical_rms_m", "position_max_m"):
        assert onboard[key] is None
    assert onboard["position"].startswith("position not comparable: the EKF origin")
    assert onboard["velocity_rms_mps"] == pytest.approx(0.2, abs=1e-4)  # as the log was written


def test_px4_groundtruth_declares_its_reference(tmp_path: Path) -> None:
    truth = px4_log(tmp_path, truth_ref_alt=500.0, onboard_global=False)["truth"]
    assert PositionReference.from_meta(truth.meta) == PositionReference(
        GEODETIC,
        ELLIPSOID,
        note="vehicle_local_position_groundtruth about its ref_lat/ref_lon/ref_alt",
    )


def test_bestpos_states_its_undulation() -> None:
    """The real OEMV capture: BESTPOS hgt 964.6 m MSL beside undulation 39.25 m."""
    data = shared_data("novatel-ubx-rtklib", "oemv_200911218.gps").read_bytes()
    _, dec = decode_novatel(data, chunk=997)
    reference = _gps_reference(dec)
    assert reference is not None and reference.height_datum == ELLIPSOID
    assert reference.undulation_m == pytest.approx(39.25, abs=0.01)
