"""MAVLink telemetry logs (nav_tune.parsers.tlog).

There is no real tlog in ../shared/data: the tlogs here are written from the MAVLink
encoder of nav_tune.parsers.mavlink and pymavlink's own message encoders, each frame
behind an 8-byte big-endian µs timestamp as MAVProxy and Mission Planner write them.
"""

from __future__ import annotations

import logging
import random
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as dialect

from nav_tune import vehicle as vf
from nav_tune.errors import FormatError
from nav_tune.log import Log
from nav_tune.parsers import logformats, mavlink, tlog
from nav_tune.parsers.assemble import StreamAssembler
from nav_tune.parsers.detect import InputFormat, detect
from nav_tune.parsers.records import GpsPosition, NavState

# A Unix time in 2023 whose low bytes are MAVLink magic bytes: a reader that looked for
# frames inside timestamps would report spurious damage.
T0_US = 0x0005_FDFE_FDFE_FD00
STEP_US = 0x01FE


def _encoder(system: int = 1, component: int = 1) -> dialect.MAVLink:
    return dialect.MAVLink(None, srcSystem=system, srcComponent=component)


def _frame(msg: dialect.MAVLink_message, system: int = 1) -> bytes:
    return bytes(msg.pack(_encoder(system)))


def _param(name: str, value: float, kind: int = dialect.MAV_PARAM_TYPE_REAL32) -> bytes:
    return _frame(_encoder().param_value_encode(name.encode(), value, kind, 100, 0))


def _heartbeat(autopilot: int = dialect.MAV_AUTOPILOT_ARDUPILOTMEGA) -> bytes:
    return _frame(_encoder().heartbeat_encode(dialect.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 0))


def _records(n: int, seed: int = 4) -> list[bytes]:
    return [mavlink.encode(r) for r in mavlink.example_records(random.Random(seed), n)]


def _tlog(frames: list[bytes]) -> tuple[bytes, list[int]]:
    stamps = [T0_US + i * STEP_US for i in range(len(frames))]
    data = b"".join(struct.pack(">Q", t) + f for t, f in zip(stamps, frames, strict=True))
    return data, stamps


def _read(path: Path) -> Log:
    return tlog.read_tlog(path, lambda n: None)


def _write(tmp_path: Path, data: bytes, name: str = "flight.tlog") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _decoder_log(frames: list[bytes], stamps: list[int], name: str) -> Log:
    """The streams nav_tune.parsers.mavlink's decoder makes of the frames, fed one by one
    with the tlog's times."""
    dec = mavlink.MavlinkDecoder()
    records = []
    for t, f in zip(stamps, frames, strict=True):
        records.extend(dec.feed(f, t * 1000))
    records.extend(dec.finish())
    asm = StreamAssembler()
    asm.add(name, records)
    ref = Log(origin=asm.first_fix())
    asm.build(ref)
    return ref


def test_a_tlog_maps_exactly_as_the_mavlink_decoder(tmp_path: Path) -> None:
    frames = [_heartbeat(), *_records(80)]
    data, stamps = _tlog(frames)
    log_ = _read(_write(tmp_path, data))
    ref = _decoder_log(frames, stamps, "flight.tlog")
    assert list(log_.streams) == list(ref.streams) and len(log_.streams) >= 8
    assert log_.origin == ref.origin
    for s in log_:
        for col, values in ref[s.name].columns.items():
            np.testing.assert_array_equal(s[col], values, err_msg=f"{s.name}.{col}")
        assert s.meta["time_reference"] == tlog.TIME_REFERENCE and s.meta["protocol"] == "mavlink"
    times = np.concatenate([s.t_ns for s in log_])
    assert np.isin(times, np.array(stamps) * 1000).all()  # t_ns: the tlog timestamps
    port = log_.ports["flight.tlog"]
    assert (port.frames, port.crc_errors, port.skipped_bytes, port.truncated) == (81, 0, 0, 0)
    assert port.protocol == "mavlink-tlog" and port.bytes == len(data)
    assert port.messages["HEARTBEAT"] == 1 and sum(port.messages.values()) == 81


def test_parameters_firmware_and_vehicle_facts(tmp_path: Path) -> None:
    frames = [
        _heartbeat(),
        _frame(_encoder().statustext_encode(6, b"ArduCopter V4.3.6 (0c5e999c)")),
        _param("AHRS_EKF_TYPE", 3),
        _param("GPS1_POS_X", 0.1),
        _param("GPS1_POS_Y", -0.05),
        _param("GPS1_POS_Z", -0.2),
        _param("GPS1_DELAY_MS", 120),
        _param("INS_POS2_X", 0.01),
        _param("INS_POS2_Y", 0.0),
        _param("INS_POS2_Z", 0.02),
        _param("EK3_MAG_M_NSE", 0.05),
        _param("EK3_VELNE_M_NSE", 0.3),
        *_records(10),
        _param("EK3_VELNE_M_NSE", 0.4),  # changed in flight
        _param("EK3_VELNE_M_NSE", 0.4),  # re-sent unchanged
    ]
    data, stamps = _tlog(frames)
    log_ = _read(_write(tmp_path, data))
    params = log_.metadata["parameters"]
    assert params["GPS1_POS_X"] == 0.1 and params["EK3_VELNE_M_NSE"] == 0.3
    assert log_.metadata["parameter_changes"] == {
        "EK3_VELNE_M_NSE": [[round(stamps[-2] * 1e-6, 6), 0.4]]
    }
    v = log_.vehicle
    assert v[vf.GPS_ANTENNA_POSITION_M] == [0.1, -0.05, -0.2]
    assert v[vf.GPS_DELAY_S] == pytest.approx(0.12)
    assert v["imu.1_position_m"] == [0.01, 0.0, 0.02]
    assert v[vf.FILTER_NOISE] == {"mag_noise_t": pytest.approx(5e-6), "gps_velocity_noise_mps": 0.3}
    assert v[vf.AUTOPILOT] == {
        "type": "ArduPilot",
        "firmware": "ArduCopter V4.3.6 (0c5e999c)",
        "filter": "EKF3",
    }


def test_px4_integer_parameters_are_bytewise(tmp_path: Path) -> None:
    as_float = struct.unpack("<f", struct.pack("<i", 3))[0]  # PX4's bytewise INT32
    frames = [
        _heartbeat(dialect.MAV_AUTOPILOT_PX4),
        _param("EKF2_AID_MASK", as_float, dialect.MAV_PARAM_TYPE_INT32),
        _param("EKF2_GPS_DELAY", 110.0),
    ]
    log_ = _read(_write(tmp_path, _tlog(frames)[0]))
    assert log_.metadata["parameters"] == {"EKF2_AID_MASK": 3.0, "EKF2_GPS_DELAY": 110.0}
    assert log_.vehicle == {vf.AUTOPILOT: {"type": "PX4"}}  # no ArduPilot mapping


def _gps(height: float, ellipsoid: float) -> bytes:
    """GPS_RAW_INT with a 3-D fix, MSL ``height`` and ellipsoidal height (m)."""
    msg = _encoder().gps_raw_int_encode(
        time_usec=1_000_000,
        fix_type=3,
        lat=528_070_000,
        lon=-41_222_000,
        alt=round(height * 1000),
        eph=65535,
        epv=65535,
        vel=65535,
        cog=65535,
        satellites_visible=12,
        alt_ellipsoid=round(ellipsoid * 1000),
        h_acc=500,
        v_acc=800,
    )
    return _frame(msg)


def test_ekf_origin_from_gps_global_origin(tmp_path: Path) -> None:
    local = mavlink.encode(
        NavState(0, pn_m=3.0, pe_m=-4.0, pd_m=-1.0, vn_mps=0, ve_mps=0, vd_mps=0)
    )
    origin = _frame(_encoder().gps_global_origin_encode(528_070_002, -41_222_271, 17_530))
    frames = [_heartbeat(), origin, _gps(14.66, 65.17), local]
    log_ = _read(_write(tmp_path, _tlog(frames)[0]))
    assert log_.origin is not None
    # MSL origin height raised by the undulation GPS_RAW_INT shows (alt_ellipsoid − alt)
    assert (log_.origin.lat_deg, log_.origin.lon_deg) == (52.8070002, -4.1222271)
    assert log_.origin.height_m == pytest.approx(17.53 + 50.51)
    est = log_["onboard_estimate"]
    assert est.meta["onboard_estimate_ned_origin"] == tlog.ORIGIN_NOTE
    assert (est["pn_m"][0], est["pe_m"][0]) == (3.0, -4.0)
    gps = log_["gps_position"]
    assert gps["pd_m"][0] == pytest.approx(-(65.17 - 68.04), abs=0.01)


def test_without_an_ekf_origin_the_first_fix_is_the_origin(tmp_path: Path) -> None:
    fix = GpsPosition(0, 52.8, -4.1, 60.0, fix_type=3, sensor_time_ns=1_000_000)
    log_ = _read(_write(tmp_path, _tlog([_heartbeat(), mavlink.encode(fix)])[0]))
    assert log_.origin is not None and log_.origin.height_m == pytest.approx(60.0)
    assert log_.vehicle[vf.AUTOPILOT]["type"] == "ArduPilot"


def test_corrupted_frames_and_timestamps(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    frames = _records(30)
    data, stamps = _tlog(frames)
    clean = _read(_write(tmp_path, data, "clean.tlog"))
    bad = bytearray(data)
    starts = np.cumsum([0] + [8 + len(f) for f in frames])
    bad[starts[7] + 8 + 12] ^= 0x55  # inside frame 7: CRC fails
    bad[starts[19] : starts[19] + 8] = struct.pack(">Q", 5)  # frame 19: time 1970
    bad[starts[25] + 8] = 0x00  # frame 25: magic byte lost
    with caplog.at_level(logging.WARNING):
        log_ = _read(_write(tmp_path, bytes(bad), "bad.tlog"))
    assert "damaged tlog" in caplog.text
    port = log_.ports["bad.tlog"]
    assert (port.frames, port.crc_errors, port.implausible) == (27, 1, 1)
    lost = [len(frames[k]) + 8 for k in (7, 19, 25)]
    assert port.skipped_bytes == sum(lost)
    kept = [k for k in range(30) if k not in (7, 19, 25)]
    ref = _decoder_log([frames[k] for k in kept], [stamps[k] for k in kept], "bad.tlog")
    for s in ref:
        np.testing.assert_array_equal(log_[s.name].t_ns, s.t_ns)
    assert sum(len(s) for s in clean) > sum(len(s) for s in log_)


def test_garbage_between_records_is_skipped(tmp_path: Path) -> None:
    frames = _records(12)
    data, _ = _tlog(frames)
    cut = 8 + len(frames[0]) + 8 + len(frames[1])
    junk = bytes([0xFD, 0x09, 0x00]) + bytes(range(40))
    log_ = _read(_write(tmp_path, data[:cut] + junk + data[cut:]))
    port = log_.ports["flight.tlog"]
    assert (port.frames, port.skipped_bytes) == (12, len(junk))
    assert port.crc_errors <= 1


@pytest.mark.parametrize("frac", [0.13, 0.5, 0.77, 0.999])
def test_truncated_tlog_keeps_every_record_before_the_cut(
    tmp_path: Path, frac: float, caplog: pytest.LogCaptureFixture
) -> None:
    frames = [_heartbeat(), *_records(40)]
    data, stamps = _tlog(frames)
    cut = int(len(data) * frac)
    ends = np.cumsum([8 + len(f) for f in frames])
    whole = int(np.searchsorted(ends, cut, side="right"))  # records wholly before the cut
    with caplog.at_level(logging.WARNING):
        log_ = _read(_write(tmp_path, data[:cut]))
    port = log_.ports["flight.tlog"]
    assert port.frames == whole
    partial = cut != (ends[whole - 1] if whole else 0)
    assert port.truncated == int(partial) and ("1 truncated frame(s)" in caplog.text) == partial
    ref = _decoder_log(frames[:whole], stamps[:whole], "flight.tlog")
    assert list(log_.streams) == list(ref.streams)
    for s in ref:
        np.testing.assert_array_equal(log_[s.name].t_ns, s.t_ns)


def test_sniff_and_detection(tmp_path: Path) -> None:
    data, _ = _tlog([_heartbeat(), *_records(5)])
    path = _write(tmp_path, data)
    assert tlog.sniff_tlog(data[:65536], path)
    assert tlog.sniff_tlog(data[: 8 + len(_heartbeat()) + 20], path)  # one record, then cut
    assert logformats.detect_log_format(data, path).name == "mavlink-tlog"  # type: ignore[union-attr]
    assert detect(path) is InputFormat.AUTOPILOT_LOG
    raw = b"".join(_records(5))  # a serial capture: frames without timestamps
    assert not tlog.sniff_tlog(raw, path)
    assert not tlog.sniff_tlog(struct.pack(">Q", 5) + raw, path)  # not a Unix time in µs
    assert not tlog.sniff_tlog(b"\xa3\x95\x80" + bytes(100), path)
    assert not tlog.sniff_tlog(b"", path)


def test_a_file_without_records_is_a_format_error(tmp_path: Path) -> None:
    for data in (b"", bytes(100), b"".join(_records(3))):
        with pytest.raises(FormatError):
            _read(_write(tmp_path, data))


@settings(max_examples=40)
@given(
    edits=st.lists(
        st.tuples(st.integers(0, 10**6), st.sampled_from(("flip", "insert", "delete"))),
        min_size=1,
        max_size=8,
    ),
    cut=st.none() | st.floats(0.0, 1.0),
)
def test_property_damage_never_raises(
    tmp_path_factory: pytest.TempPathFactory, edits: list[tuple[int, str]], cut: float | None
) -> None:
    """Damage anywhere (bit flips, inserted or deleted bytes, a cut): a Log or a
    FormatError, never another exception."""
    frames = [_heartbeat(), *_records(30, seed=9)]
    data = bytearray(_tlog(frames)[0])
    for where, what in edits:
        i = where % len(data)
        if what == "flip":
            data[i] ^= 1 << (where % 8)
        elif what == "insert":
            data[i:i] = bytes((where * 13 + k) % 256 for k in range(where % 30 + 1))
        else:
            del data[i : i + where % 120 + 1]
    if cut is not None:
        data = data[: int(len(data) * cut)]
    path = tmp_path_factory.mktemp("prop") / "damaged.tlog"
    path.write_bytes(bytes(data))
    logging.disable(logging.WARNING)
    try:
        log_ = _read(path)
    except FormatError:
        return
    finally:
        logging.disable(logging.NOTSET)
    port = log_.ports["damaged.tlog"]
    assert port.frames <= len(frames) + 2 and 0 <= port.skipped_bytes <= len(data)
