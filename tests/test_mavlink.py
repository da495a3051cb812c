"""MAVLink decoder/encoder: hand-built frames with known SI values, pymavlink agreement,
v1 and signed frames, round trips and the one-source-per-stream rule."""

from __future__ import annotations

import dataclasses
import math
import random
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as dialect

from nav_tune.parsers import mavlink
from nav_tune.parsers.records import (
    BaroSample,
    GpsPosition,
    GpsVelocity,
    ImuSample,
    MagSample,
    NavState,
    PowerSample,
    RadarRange,
    Record,
    SonarRange,
)

NAN = math.nan


def _crc(body: bytes, crc_extra: int) -> bytes:
    crc = dialect.x25crc(body)  # pymavlink's own CRC, independent of the C++ scanner
    crc.accumulate(bytes([crc_extra]))
    return struct.pack("<H", crc.crc)


def frame_v2(msgid: int, payload: bytes, sysid: int = 1, compid: int = 1, seq: int = 0) -> bytes:
    """A MAVLink 2 frame built by hand (no trailing-zero truncation)."""
    header = struct.pack(
        "<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, sysid, compid, msgid & 0xFFFF, msgid >> 16
    )
    extra = dialect.mavlink_map[msgid].crc_extra
    return header + payload + _crc(header[1:] + payload, extra)


def frame_v1(msgid: int, payload: bytes, sysid: int = 1, compid: int = 1) -> bytes:
    header = struct.pack("<BBBBBB", 0xFE, len(payload), 0, sysid, compid, msgid)
    extra = dialect.mavlink_map[msgid].crc_extra
    return header + payload + _crc(header[1:] + payload, extra)


def decode(data: bytes, chunk: int | None = None) -> tuple[list[Record], mavlink.MavlinkDecoder]:
    dec = mavlink.MavlinkDecoder()
    out: list[Record] = []
    step = chunk or max(1, len(data))
    for i in range(0, len(data), step):
        out.extend(dec.feed(data[i : i + step], 1000 + i))
    out.extend(dec.finish())
    return out, dec


def _same(a: Record, b: Record) -> bool:
    """Equality with NaN equal to NaN, t_ns ignored."""
    fa, fb = dataclasses.asdict(a), dataclasses.asdict(b)
    fa.pop("t_ns")
    fb.pop("t_ns")
    if type(a) is not type(b) or fa.keys() != fb.keys():
        return False
    return all(
        x == y
        or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
        for x, y in ((fa[k], fb[k]) for k in fa)
    )


# ------------------------------------------------------------------ hand-built frames


def scaled_imu_payload(
    t_ms: int, acc: tuple[int, int, int], gyr: tuple[int, int, int], mag: tuple[int, int, int]
) -> bytes:
    return struct.pack("<Ihhhhhhhhhh", t_ms, *acc, *gyr, *mag, 2512)


def test_scaled_imu_units() -> None:
    payload = scaled_imu_payload(1234, (1000, -500, -1000), (100, -2000, 5), (500, -250, 1000))
    records, dec = decode(frame_v2(26, payload))  # SCALED_IMU
    imu, mag = records
    assert isinstance(imu, ImuSample) and isinstance(mag, MagSample)
    assert imu.accel_x_mps2 == pytest.approx(9.80665, rel=1e-15)  # 1000 mG = 1 g
    assert imu.accel_y_mps2 == pytest.approx(-4.903325, rel=1e-15)
    assert imu.accel_z_mps2 == pytest.approx(-9.80665, rel=1e-15)
    assert (imu.gyro_x_radps, imu.gyro_y_radps, imu.gyro_z_radps) == pytest.approx(
        (0.1, -2.0, 0.005)
    )
    # 500 mgauss = 0.5 gauss = 50 µT
    assert (mag.mag_x_t, mag.mag_y_t, mag.mag_z_t) == pytest.approx((50e-6, -25e-6, 100e-6))
    assert imu.sensor_time_ns == mag.sensor_time_ns == 1_234_000_000
    assert imu.instance == mag.instance == 0
    assert imu.t_ns == 1000
    assert dec.stats.messages == {"SCALED_IMU": 1} and dec.stats.frames == 1


@pytest.mark.parametrize(("msgid", "instance"), [(26, 0), (116, 1), (129, 2)])
def test_scaled_imu_instances(msgid: int, instance: int) -> None:
    records, _ = decode(frame_v2(msgid, scaled_imu_payload(1, (0, 0, -1000), (0, 0, 0), (1, 2, 3))))
    assert [r.instance for r in records] == [instance, instance]


def test_zero_magnetometer_means_no_compass() -> None:
    records, _ = decode(frame_v2(26, scaled_imu_payload(1, (0, 0, -1000), (0, 0, 0), (0, 0, 0))))
    assert [type(r) for r in records] == [ImuSample]


def test_raw_imu_is_scaled_like_scaled_imu() -> None:
    # RAW_IMU: time_usec, 9 × int16, id, temperature (ArduPilot: mG, mrad/s, mgauss)
    payload = struct.pack("<QhhhhhhhhhBh", 5_000_001, 2000, 0, -1000, 0, 0, 1000, 200, 0, 0, 1, 0)
    records, _ = decode(frame_v2(27, payload))
    imu, mag = records
    assert isinstance(imu, ImuSample) and isinstance(mag, MagSample)
    assert imu.accel_x_mps2 == pytest.approx(2 * 9.80665)
    assert imu.gyro_z_radps == pytest.approx(1.0)
    assert mag.mag_x_t == pytest.approx(20e-6)
    assert imu.instance == 1 and imu.sensor_time_ns == 5_000_001_000


def highres_payload(bits: int, inst: int = 0) -> bytes:
    values = (0.1, -0.2, -9.81, 0.01, 0.02, -0.03, 0.21, -0.05, 0.43, 1013.25, 0.0, 0.0, 21.5)
    return struct.pack("<QfffffffffffffHB", 7_000_000, *values, bits, inst)


def test_highres_imu_honours_fields_updated() -> None:
    f32 = np.float32
    records, _ = decode(frame_v2(105, highres_payload(0x3F | 0x1C0 | 0x200 | 0x1000, inst=2)))
    imu, mag, baro = records
    assert (
        isinstance(imu, ImuSample) and isinstance(mag, MagSample) and isinstance(baro, BaroSample)
    )
    assert imu.accel_z_mps2 == float(f32(-9.81)) and imu.gyro_z_radps == float(f32(-0.03))
    assert mag.mag_x_t == pytest.approx(0.21e-4) and mag.mag_z_t == pytest.approx(0.43e-4)
    assert baro.pressure_pa == pytest.approx(101325.0) and baro.temperature_c == 21.5
    assert {r.instance for r in records} == {2}
    assert imu.sensor_time_ns == 7_000_000_000
    only_mag, _ = decode(frame_v2(105, highres_payload(0x1C0)))
    assert [type(r) for r in only_mag] == [MagSample]
    # accelerometer bits without the gyro bits: no IMU sample; pressure without temperature
    partial, _ = decode(frame_v2(105, highres_payload(0x07 | 0x200)))
    assert len(partial) == 1 and isinstance(partial[0], BaroSample)
    assert math.isnan(partial[0].temperature_c)


def gps_payload(
    fix: int = 3, vel: int = 1234, cog: int = 9000, sats: int = 11, ellipsoid: int = 123_456
) -> bytes:
    # time_usec, lat, lon, alt, eph, epv, vel, cog, fix_type, sats | alt_ellipsoid, h_acc, v_acc, vel_acc, hdg_acc, yaw
    return struct.pack(
        "<QiiiHHHHBBiIIIIH",
        1_600_000_000_123_456,
        337_765_000,
        -843_980_000,
        290_000,
        120,
        200,
        vel,
        cog,
        fix,
        sats,
        ellipsoid,
        1414,
        2500,
        300,
        0,
        0,
    )


def test_gps_raw_int_units() -> None:
    records, _ = decode(frame_v2(24, gps_payload()))
    pos, vel = records
    assert isinstance(pos, GpsPosition) and isinstance(vel, GpsVelocity)
    assert (pos.lat_deg, pos.lon_deg) == (33.7765, -84.398)
    assert pos.height_m == 123.456  # alt_ellipsoid, not the MSL alt
    assert pos.sigma_n_m == pos.sigma_e_m == pytest.approx(1.414 / math.sqrt(2))
    assert pos.sigma_d_m == 2.5
    assert (pos.fix_type, pos.satellites) == (3, 11)
    assert pos.sensor_time_ns == 1_600_000_000_123_456_000
    # 12.34 m/s on a course of 90° (east)
    assert vel.vn_mps == pytest.approx(0.0, abs=1e-12) and vel.ve_mps == pytest.approx(12.34)
    assert math.isnan(vel.vd_mps) and math.isnan(vel.sigma_vd_mps)
    assert vel.sigma_vn_mps == vel.sigma_ve_mps == 0.3


def test_gps_raw_int_fallbacks() -> None:
    msl, dec = decode(frame_v2(24, gps_payload(ellipsoid=0, sats=255)))
    assert isinstance(msl[0], GpsPosition)
    assert msl[0].height_m == 290.0 and msl[0].satellites == -1
    assert "MSL" in dec.stream_meta["gps_height_reference"]
    no_fix, _ = decode(frame_v2(24, gps_payload(fix=1)))
    unknown_speed, _ = decode(frame_v2(24, gps_payload(vel=0xFFFF)))
    assert [type(r) for r in no_fix] == [type(r) for r in unknown_speed] == [GpsPosition]
    # A MAVLink 1 frame has no extension fields: MSL height, σ "not reported".
    base = gps_payload()[:30]
    v1, _ = decode(frame_v1(24, base))
    assert isinstance(v1[0], GpsPosition)
    assert v1[0].height_m == 290.0 and math.isnan(v1[0].sigma_n_m)
    gps2, _ = decode(
        frame_v2(124, struct.pack("<QiiiIHHHHBBB", 1, 10, 20, 3000, 0, 0, 0, 5, 6, 3, 7, 0))
    )
    assert isinstance(gps2[0], GpsPosition)
    assert gps2[0].instance == 1 and gps2[0].height_m == 3.0


def test_attitude_euler_to_quaternion() -> None:
    yaw90 = struct.pack("<Iffffff", 500, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    (nav,), _ = decode(frame_v2(30, yaw90))
    assert isinstance(nav, NavState)
    c = math.cos(math.pi / 4)
    assert (nav.qw, nav.qx, nav.qy, nav.qz) == pytest.approx((c, 0.0, 0.0, c), abs=1e-7)
    assert nav.sensor_time_ns == 500_000_000 and math.isnan(nav.pn_m)
    # General case against the ZYX rotation matrix: R(q) = Rz(yaw) Ry(pitch) Rx(roll), body→NED.
    roll, pitch, yaw = 0.3, -0.2, 2.5
    w, x, y, z = mavlink.euler_to_quaternion(roll, pitch, yaw)
    rq = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    np.testing.assert_allclose(rq, rz @ ry @ rx, atol=1e-12)


def test_attitude_quaternion_local_and_global_position() -> None:
    q = struct.pack("<Ifffffff4f", 10, 0.5, 0.5, -0.5, 0.5, 0, 0, 0, 0, 0, 0, 0)
    local = struct.pack("<Iffffff", 20, 1.5, -2.5, -10.0, 0.25, 0.5, -1.0)
    glob = struct.pack(
        "<IiiiihhhH", 30, 337_765_000, -843_980_000, 290_500, 5000, 150, -250, 30, 0xFFFF
    )
    records, dec = decode(frame_v2(31, q) + frame_v2(32, local) + frame_v2(33, glob))
    att, pos, geo = records
    assert isinstance(att, NavState) and isinstance(pos, NavState) and isinstance(geo, NavState)
    assert (att.qw, att.qx, att.qy, att.qz) == (0.5, 0.5, -0.5, 0.5)
    assert (pos.pn_m, pos.pe_m, pos.pd_m, pos.vn_mps, pos.ve_mps, pos.vd_mps) == (
        1.5,
        -2.5,
        -10.0,
        0.25,
        0.5,
        -1.0,
    )
    assert math.isnan(pos.lat_deg) and math.isnan(att.pn_m)
    assert (geo.lat_deg, geo.lon_deg, geo.height_m) == (33.7765, -84.398, 290.5)
    assert (geo.vn_mps, geo.ve_mps, geo.vd_mps) == (1.5, -2.5, 0.3)
    assert geo.sensor_time_ns == 30_000_000
    assert "EKF origin" in dec.stream_meta["onboard_estimate_ned_origin"]
    assert "MSL" in dec.stream_meta["onboard_estimate_height_reference"]
    no_position = struct.pack("<IiiiihhhH", 30, 0, 0, 0, 0, 0, 0, 0, 0)
    assert decode(frame_v2(33, no_position))[0] == []


@pytest.mark.parametrize(("msgid", "instance"), [(29, 0), (137, 1), (143, 2)])
def test_scaled_pressure(msgid: int, instance: int) -> None:
    (baro,), _ = decode(frame_v2(msgid, struct.pack("<Iffhh", 99, 1013.25, 0.5, -1234, 0)))
    assert isinstance(baro, BaroSample)
    assert baro.pressure_pa == 101325.0 and baro.temperature_c == -12.34
    assert baro.instance == instance and baro.sensor_time_ns == 99_000_000


def distance_payload(d: int, kind: int, ident: int = 0, quality: int = 0) -> bytes:
    # time_boot_ms, min, max, current, type, id, orientation, covariance | hfov, vfov, quaternion, quality
    return struct.pack(
        "<IHHHBBBBff4fB", 77, 20, 700, d, kind, ident, 25, 255, 0, 0, 0, 0, 0, 0, quality
    )


def test_distance_sensor_types_and_validity() -> None:
    ultrasound, radar, laser = 1, 3, 0
    frames = [
        frame_v2(132, distance_payload(345, ultrasound)),
        frame_v2(132, distance_payload(345, radar, ident=2)),
        frame_v2(132, distance_payload(345, laser, ident=1)),
        frame_v2(132, distance_payload(701, ultrasound)),  # beyond max_distance
        frame_v2(132, distance_payload(19, ultrasound)),  # below min_distance
        frame_v2(132, distance_payload(345, ultrasound, quality=1)),  # "invalid signal"
    ]
    records, dec = decode(b"".join(frames))
    assert [type(r) for r in records] == [
        SonarRange,
        RadarRange,
        SonarRange,
        SonarRange,
        SonarRange,
        SonarRange,
    ]
    ranges = [r for r in records if isinstance(r, SonarRange | RadarRange)]
    assert [r.range_m for r in ranges] == [3.45, 3.45, 3.45, 7.01, 0.19, 3.45]
    assert [r.valid for r in ranges] == [True, True, True, False, False, False]
    assert [r.instance for r in records] == [0, 2, 1, 0, 0, 0]
    assert dec.stats.messages == {"DISTANCE_SENSOR": 6}


def test_unmapped_messages_are_counted() -> None:
    heartbeat = struct.pack("<IBBBBB", 0, 2, 3, 0x51, 4, 3)
    records, dec = decode(frame_v2(0, heartbeat) + frame_v2(0, heartbeat))
    assert records == [] and dec.stats.messages == {"HEARTBEAT": 2} and dec.stats.frames == 2


# ------------------------------------------------------------------ framing variants


def test_v1_frame_decodes_like_v2() -> None:
    payload = scaled_imu_payload(42, (10, 20, 30), (40, 50, 60), (70, 80, 90))
    v1, _ = decode(frame_v1(26, payload))
    v2, _ = decode(frame_v2(26, payload))
    assert v1 == v2 and len(v1) == 2


def test_signed_v2_frame_decodes() -> None:
    mav = dialect.MAVLink(None, 7, 42)
    mav.signing.secret_key = bytes(range(32))
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 3
    mav.signing.timestamp = 123_456
    frame = mav.attitude_encode(1000, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    assert frame[2] & 0x01 and len(frame) == 10 + frame[1] + 2 + 13  # signed
    records, dec = decode(b"\x00garbage" + frame + b"\xfe\x01")
    (nav,) = records
    q = mavlink.euler_to_quaternion(
        float(np.float32(0.1)), float(np.float32(0.2)), float(np.float32(0.3))
    )
    assert isinstance(nav, NavState)
    assert (nav.qw, nav.qx, nav.qy, nav.qz) == pytest.approx(q)
    assert dec.stats.crc_errors == 0 and dec.stats.messages == {"ATTITUDE": 1}


def test_truncated_v2_payload_is_zero_filled() -> None:
    # pymavlink strips trailing zero bytes of a MAVLink 2 payload; fields read as 0.
    frame = mavlink.encode(SonarRange(0, 1.23, True, sensor_time_ns=5_000_000))
    assert frame[1] < dialect.MAVLink_distance_sensor_message.unpacker.size
    (sonar,), _ = decode(frame)
    assert sonar == SonarRange(1000, 1.23, True, sensor_time_ns=5_000_000)


def test_crc_failure_and_resync() -> None:
    good = frame_v2(29, struct.pack("<Iffhh", 1, 1000.0, 0.0, 2000, 0))
    bad = bytearray(good)
    bad[12] ^= 0x10
    records, dec = decode(bytes(bad) + b"\xfd\xff" + good, chunk=3)
    assert len(records) == 1 and dec.stats.crc_errors >= 1
    assert dec.stats.skipped_bytes == len(bad) + 2


def test_implausible_fields_are_counted_not_emitted() -> None:
    zero_q = struct.pack("<Ifffffff4f", 10, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    nan_imu = struct.pack("<QfffffffffffffHB", 1, NAN, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F, 0)
    bad_lat = struct.pack("<QiiiHHHHBB", 1, 950_000_000, 0, 0, 0, 0, 0, 0, 3, 5)
    records, dec = decode(frame_v2(31, zero_q) + frame_v2(105, nan_imu) + frame_v2(24, bad_lat))
    assert records == [] and dec.stats.implausible == 3 and dec.stats.frames == 3


@pytest.mark.parametrize("n", [1, mavlink.BULK_MIN_FRAMES])  # frame by frame; in bulk
def test_pymavlink_rejection_is_implausible(monkeypatch: pytest.MonkeyPatch, n: int) -> None:
    heartbeat = frame_v2(0, bytes(9))
    real = mavlink.decode_frame

    def reject_heartbeats(frame: bytes) -> Any:
        if bytes(frame) == heartbeat:
            raise dialect.MAVError("unable to unpack")
        return real(frame)

    monkeypatch.setattr(mavlink, "decode_frame", reject_heartbeats)
    records, dec = decode(heartbeat + mavlink.encode(BaroSample(0, 90000.0, 10.0)) * n)
    assert len(records) == n and dec.stats.implausible == 1 and dec.stats.frames == n + 1
    assert dec.stats.messages == {"SCALED_PRESSURE": n}


# ------------------------------------------------------------------ pymavlink agreement


def _mixed_stream(n: int) -> bytes:
    """Frames from pymavlink's own encoders (several systems, v1 and v2) and ours."""
    mav = dialect.MAVLink(None, 1, 1)
    rng = random.Random(4)
    out = []
    for k in range(n):
        mav.seq = k % 256
        kind = k % 5
        if kind == 0:
            msg = mav.highres_imu_encode(
                k * 10_000,
                0.1 * k,
                0.2,
                -9.8,
                0.01,
                0.0,
                0.0,
                0.2,
                0.0,
                0.4,
                1000.0,
                0,
                0,
                20.0,
                0x1FFF,
                0,
            )
        elif kind == 1:
            msg = mav.gps_raw_int_encode(
                k,
                3,
                337_765_000 + k,
                -843_980_000,
                290_000,
                100,
                150,
                500,
                4500,
                9,
                300_000,
                1000,
                1500,
                200,
                0,
                0,
            )
        elif kind == 2:
            msg = mav.attitude_encode(k, 0.1, -0.1, rng.uniform(-3, 3), 0, 0, 0)
        elif kind == 3:
            msg = mav.heartbeat_encode(2, 3, 0, 0, 4)
        else:
            msg = mav.scaled_pressure2_encode(k, 950.0 + k, 0.0, 2100)
        out.append(msg.pack(mav, force_mavlink1=(k % 7 == 0 and kind != 1)))
    return b"".join(out)


def test_agrees_with_pymavlink_parse_buffer() -> None:
    data = _mixed_stream(200)
    parser = dialect.MAVLink(None)
    theirs = parser.parse_buffer(data) or []
    records, dec = decode(data, chunk=61)
    counts: dict[str, int] = {}
    for m in theirs:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    assert dec.stats.messages == counts and dec.stats.frames == len(theirs) == 200
    # Field values: positions and pressures agree with pymavlink's decode.
    ours_lat = [r.lat_deg for r in records if isinstance(r, GpsPosition)]
    assert ours_lat == [m.lat / 1e7 for m in theirs if m.get_type() == "GPS_RAW_INT"]
    ours_p = [r.pressure_pa for r in records if isinstance(r, BaroSample) and r.instance == 1]
    assert ours_p == [m.press_abs * 100 for m in theirs if m.get_type() == "SCALED_PRESSURE2"]
    ours_ax = [r.accel_x_mps2 for r in records if isinstance(r, ImuSample)]
    assert ours_ax == [m.xacc for m in theirs if m.get_type() == "HIGHRES_IMU"]
    assert dec.stats.skipped_bytes == dec.stats.crc_errors == 0


def test_iter_mavlink_messages_skips_what_lies_between_frames() -> None:
    frames = [mavlink.encode(r) for r in mavlink.example_records(random.Random(2), 6)]
    stamps = [struct.pack(">Q", 1_700_000_000_000_000 + k) for k in range(6)]  # like a .tlog
    data = b"".join(s + f for s, f in zip(stamps, frames, strict=True))
    found = list(mavlink.iter_mavlink_messages(data))
    assert [f.start for f in found] == [8 * (k + 1) + sum(map(len, frames[:k])) for k in range(6)]
    assert all(f.message is not None for f in found)
    assert [data[f.start - 8 : f.start] for f in found] == stamps


# ------------------------------------------------------------------ one source per stream


def test_second_source_of_a_stream_is_dropped() -> None:
    raw = struct.pack("<QhhhhhhhhhBh", 1, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0, 0)
    scaled = scaled_imu_payload(1, (0, 0, -1000), (0, 0, 0), (0, 0, 0))
    stream = (
        frame_v2(27, raw)  # RAW_IMU, instance 0: owns imu 0
        + frame_v2(26, scaled)  # SCALED_IMU instance 0: same IMU again → dropped
        + frame_v2(27, raw, compid=191)  # a companion computer's RAW_IMU → dropped
        + frame_v2(27, raw)
    )
    records, dec = decode(stream)
    assert len(records) == 2 and all(isinstance(r, ImuSample) for r in records)
    assert dec.state.dropped == {"SCALED_IMU": 1, "RAW_IMU": 1}
    assert dec.stats.messages == {"RAW_IMU": 3, "SCALED_IMU": 1}


def test_a_source_seen_once_yields_its_stream() -> None:
    # A lone frame from system 99 (a corrupted frame passing its CRC by chance) must not
    # keep the real autopilot's attitude out for the rest of the log.
    att = struct.pack("<Iffffff", 1, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)
    bad_q = struct.pack("<Ifffffff4f", 10, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    stream = frame_v2(31, bad_q, sysid=42) + frame_v2(30, att, sysid=99) + frame_v2(30, att) * 3
    records, dec = decode(stream)
    assert len(records) == 4 and dec.state.owners[("attitude", 0)] == (1, 1, "ATTITUDE")
    assert dec.stats.implausible == 1  # the implausible frame claimed nothing


def test_records_from_message_is_the_shared_mapping() -> None:
    msg = mavlink.decode_frame(frame_v2(29, struct.pack("<Iffhh", 5, 1000.0, 0.0, 1500, 0)))
    state = mavlink.MavlinkState()
    assert mavlink.records_from_message(msg, state, 77) == [
        BaroSample(77, 100000.0, 15.0, sensor_time_ns=5_000_000)
    ]
    assert state.owners == {("baro", 0): (1, 1, "SCALED_PRESSURE")}


# ------------------------------------------------------------------ encoder


def test_example_records_round_trip_exactly() -> None:
    examples = mavlink.example_records(random.Random(11), 40)
    kinds = {type(r) for r in examples}
    assert kinds == {
        ImuSample,
        MagSample,
        GpsPosition,
        BaroSample,
        SonarRange,
        RadarRange,
        NavState,
        PowerSample,  # current (BATTERY_STATUS) and throttle (VFR_HUD)
    }
    for r in examples:
        (back,), _ = decode(mavlink.encode(r))
        assert _same(back, r), r
    frames = [mavlink.encode(r) for r in examples]
    together, dec = decode(b"".join(frames), chunk=17)
    assert len(together) == len(examples) and all(
        _same(a, b) for a, b in zip(together, examples, strict=True)
    )
    assert dec.stats.frames == len(examples) and dec.stats.skipped_bytes == 0


def test_encoder_is_deterministic_v2_with_sequence_zero() -> None:
    r = ImuSample(0, 0.1, 0.2, -9.8, 0.0, 0.01, 0.02, sensor_time_ns=3_000_000)
    a, b = mavlink.encode(r), mavlink.encode(r)
    assert a == b and a[0] == 0xFD and a[4] == 0 and (a[5], a[6]) == (1, 1)
    assert struct.unpack_from("<H", a, 7)[0] == 105  # HIGHRES_IMU


def test_mag_only_highres_frame() -> None:
    frame = mavlink.encode(MagSample(0, 2e-5, -1e-6, 4e-5, sensor_time_ns=1000))
    msg = mavlink.decode_frame(frame)
    assert msg.get_type() == "HIGHRES_IMU" and msg.fields_updated == 0x1C0
    (mag,), _ = decode(frame)
    assert isinstance(mag, MagSample) and mag.mag_x_t == pytest.approx(2e-5)


def test_gps_position_encodes_without_velocity() -> None:
    r = GpsPosition(0, 33.7765, -84.398, 290.0, 0.5, 0.5, 0.8, 6, 14, sensor_time_ns=10_000)
    msg = mavlink.decode_frame(mavlink.encode(r))
    assert (msg.vel, msg.cog, msg.alt, msg.alt_ellipsoid) == (0xFFFF, 0xFFFF, 290_000, 290_000)
    assert msg.h_acc == round(0.5 * math.sqrt(2) * 1000)
    (back,), _ = decode(mavlink.encode(r))
    assert isinstance(back, GpsPosition) and back.sigma_n_m == pytest.approx(0.5, abs=1e-3)


@pytest.mark.parametrize(
    "record",
    [
        GpsVelocity(0, 1.0, 2.0, 0.5),
        NavState(0, 33.0, -84.0, 100.0, qw=1.0, qx=0.0, qy=0.0, qz=0.0),  # position + attitude
        NavState(0, qw=1.0, qx=0.0, qy=0.0, qz=0.0, truth=True),
        NavState(0, qw=1.0, qx=0.0, qy=0.0, qz=0.0, accel_bias_x_mps2=0.1),
        NavState(0, 33.0, -84.0, 100.0),  # geodetic position without velocity
        GpsPosition(0, 33.0, -84.0, 100.0, instance=2),
        BaroSample(0, 1e5, instance=3),
        SonarRange(0, -1.0),
        RadarRange(0, 700.0),
        ImuSample(0, 1e39, 0, 0, 0, 0, 0),  # beyond float32
        NavState(0, 33.0, -84.0, 100.0, vn_mps=400.0, ve_mps=0.0, vd_mps=0.0),  # beyond int16 cm/s
    ],
)
def test_encoder_rejects_what_mavlink_cannot_carry(record: Record) -> None:
    with pytest.raises(ValueError):
        mavlink.encode(record)


@given(seed=st.integers(0, 2**32 - 1), cuts=st.lists(st.integers(0, 5000), max_size=12))
def test_property_chunking_and_garbage_between_frames(seed: int, cuts: list[int]) -> None:
    examples = mavlink.example_records(random.Random(seed), 10)
    noise = random.Random(seed ^ 0x5A5A)
    data = b"".join(
        bytes(noise.getrandbits(8) for _ in range(noise.randrange(8))) + mavlink.encode(r)
        for r in examples
    )
    points = sorted({c % (len(data) + 1) for c in cuts})
    dec = mavlink.MavlinkDecoder()
    got: list[Record] = []
    for a, b in zip([0, *points], [*points, len(data)], strict=True):
        got += dec.feed(data[a:b], 1)
    got += dec.finish()
    assert len(got) == len(examples) and all(
        _same(a, b) for a, b in zip(got, examples, strict=True)
    )
