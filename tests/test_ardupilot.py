"""ArduPilot DataFlash reader (nav_tune.parsers.ardupilot).

Synthetic logs are written here byte by byte (FMT/FMTU/UNIT/MULT and messages packed
with struct from DFReader's own layout table) in today's layout and in the 2016 one;
the real logs in ../shared/data are checked against pymavlink's DFReader asked
directly and against values read by hand (SOURCE.txt, *.summary.txt).
"""

from __future__ import annotations

import collections
import logging
import math
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink import DFReader

from nav_tune import vehicle as vf
from nav_tune.errors import FormatError
from nav_tune.log import Log, Stream
from nav_tune.parsers import ardupilot, logformats
from nav_tune.parsers.detect import InputFormat, detect
from nav_tune.parsers.mavlink import euler_to_quaternion

from .conftest import shared_data

COPTER43 = ("ardupilot-copter43", "2023-07-06_10-12-18.bin")
FORUM_344 = ("ardupilot-forum", "log_0036_mechanical_failure.bin")
FORUM_364 = ("ardupilot-forum", "sample.bin")


def read(path: Path) -> Log:
    return ardupilot.read_dataflash(path, lambda n: None)


# ----------------------------------------------------------------------- writer


class DataFlashWriter:
    """Packs DataFlash messages: values in the units the log shows (as DFReader gives
    them), turned into the stored integers by the format characters' multipliers."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.layouts: dict[str, tuple[int, str, list[str]]] = {}
        self.next_type = 1

    def fmt(self, name: str, format_: str, columns: str, kind: int | None = None) -> None:
        code = "<" + "".join(DFReader.FORMAT_TO_STRUCT[c][0] for c in format_)
        if kind is None:
            kind = self.next_type
            self.next_type += 1
        self.layouts[name] = (kind, format_, columns.split(","))
        body = struct.pack(
            "<BB4s16s64s",
            kind,
            3 + struct.calcsize(code),
            name.encode(),
            format_.encode(),
            columns.encode(),
        )
        self.buf += b"\xa3\x95\x80" + body

    def msg(self, name: str, **values: Any) -> None:
        kind, format_, columns = self.layouts[name]
        packed = []
        for char, col in zip(format_, columns, strict=True):
            code, mult, _ = DFReader.FORMAT_TO_STRUCT[char]
            v = values.get(col, 0)
            if char == "a":
                v = struct.pack("<32h", *v)
            elif code.endswith("s"):
                v = v.encode() if isinstance(v, str) else v
            elif mult is not None:
                v = round(v / mult)
            elif code in "fde":
                v = float(v)
            else:
                v = int(v)
            packed.append(v)
        code = "<" + "".join(DFReader.FORMAT_TO_STRUCT[c][0] for c in format_)
        self.buf += b"\xa3\x95" + bytes([kind]) + struct.pack(code, *packed)

    def units(self, units: dict[str, str], mults: dict[str, float]) -> None:
        self.fmt("UNIT", "QbZ", "TimeUS,Id,Label")
        self.fmt("MULT", "Qbd", "TimeUS,Id,Mult")
        self.fmt("FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds")
        for k, label in units.items():
            self.msg("UNIT", TimeUS=1000, Id=ord(k), Label=label)
        for k, m in mults.items():
            self.msg("MULT", TimeUS=1000, Id=ord(k), Mult=m)

    def fmtu(self, name: str, unit_ids: str, mult_ids: str) -> None:
        kind = self.layouts[name][0]
        self.msg("FMTU", TimeUS=1000, FmtType=kind, UnitIds=unit_ids, MultIds=mult_ids)

    def save(self, path: Path) -> Path:
        path.write_bytes(bytes(self.buf))
        return path


UNITS = {
    "-": "", "#": "instance", "s": "s", "m": "m", "n": "m/s", "o": "m/s/s", "E": "rad/s",
    "d": "deg", "h": "degheading", "k": "deg/s", "D": "deglatitude", "U": "deglongitude",
    "G": "Gauss", "P": "Pa", "O": "degC", "S": "satellites", "z": "Hz", "?": "UNKNOWN",
}  # fmt: skip
MULTS = {"-": 0.0, "?": 1.0, "0": 1.0, "B": 0.01, "C": 0.001, "F": 1e-6, "G": 1e-7}

# Layouts (format, columns, FMTU unit ids, FMTU mult ids) of ArduCopter 4.3 …
MODERN = {
    "PARM": ("QNff", "TimeUS,Name,Value,Default", None),
    "MSG": ("QZ", "TimeUS,Message", None),
    "IMU": ("QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz", ("s#EEEooo--O--zz", "F-000000-----00")),
    "MAG": ("QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S", ("s#GGGGGGGGG-s", "F-CCCCCCCCC-F")),
    "BARO": ("QBffcfIffB", "TimeUS,I,Alt,Press,Temp,CRt,SMS,Offset,GndTemp,Health", ("s#mPOnsmO-", "F-00B0C?0-")),
    "GPS": ("QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U", ("s#---SmDUmnhnh-", "F----0BGGB000--")),
    "GPA": ("QBCCCCfBIHf", "TimeUS,I,VDop,HAcc,VAcc,SAcc,YAcc,VV,SMS,Delta,Und", ("s#mmmnd-ssm", "F-BBBB0-CC0")),
    "ORGN": ("QBLLe", "TimeUS,Type,Lat,Lng,Alt", ("s#DUm", "F-GGB")),
    "XKF1": ("QBccCfffffffccce", "TimeUS,C,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ,OH", ("s#ddhnnnnmmmkkkm", "F-BBB0000000BBBB")),
    "XKF2": ("QBccccchhhhhhfff", "TimeUS,C,AX,AY,AZ,VWN,VWE,MN,ME,MD,MX,MY,MZ,IDX,IDY,IS", ("s#---nnGGGGGGoor", "F----BBCCCCCC000")),
    "XKF3": ("QBcccccchhhccff", "TimeUS,C,IVN,IVE,IVD,IPN,IPE,IPD,IMX,IMY,IMZ,IYAW,IVT,RErr,ErSc", ("s#nnnmmmGGGd?--", "F-BBBBBBCCCBB00")),
    # today's XKF4 keeps the √ratios in uint16 scaled by its MULT ('B'), not by 'c'
    "XKF4": ("QBHHHHHfffHBIHb", "TimeUS,C,SV,SP,SH,SM,SVT,errRP,OFN,OFE,FS,TS,SS,GPS,PI", ("s#------mm-----", "F-BBBBB-??-----")),
    "XKQ": ("QBffff", "TimeUS,C,Q1,Q2,Q3,Q4", ("s#????", "F-????")),
    "RFND": ("QBCBB", "TimeUS,Instance,Dist,Stat,Orient", ("s#m--", "F-B--")),
    "ISBH": ("QHBBHHQf", "TimeUS,N,type,instance,mul,smp_cnt,SampleUS,smp_rate", ("s-----sz", "F-----F-")),
    "ISBD": ("QHHaaa", "TimeUS,N,seqno,x,y,z", ("s--ooo", "F--???")),
}  # fmt: skip
# … and of ArduCopter 3.4 (no FMTU, one message type per instance and per EKF core).
OLD = {
    "PARM": ("QNf", "TimeUS,Name,Value"),
    "MSG": ("QZ", "TimeUS,Message"),
    "IMU": ("QffffffIIfBB", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp,GyHlt,AcHlt"),
    "IMU2": ("QffffffIIfBB", "TimeUS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,ErrG,ErrA,Temp,GyHlt,AcHlt"),
    "MAG": ("QhhhhhhhhhBI", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ,Health,S"),
    "MAG2": ("QhhhhhhhhhBI", "TimeUS,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOfsX,MOfsY,MOfsZ,Health,S"),
    "BARO": ("QffcfIf", "TimeUS,Alt,Press,Temp,CRt,SMS,Offset"),
    "GPS": ("QBIHBcLLefffB", "TimeUS,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,U"),
    "GPA": ("QCCCCBI", "TimeUS,VDop,HAcc,VAcc,SAcc,VV,SMS"),
    "NKF1": ("QccCfffffffccc", "TimeUS,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ"),
    "NKF2": ("QbccccchhhhhhB", "TimeUS,AZbias,GSX,GSY,GSZ,VWN,VWE,MN,ME,MD,MX,MY,MZ,MI"),
    "NKF3": ("Qcccccchhhcc", "TimeUS,IVN,IVE,IVD,IPN,IPE,IPD,IMX,IMY,IMZ,IYAW,IVT"),
    "NKF4": ("QcccccfbbHBHHb", "TimeUS,SV,SP,SH,SM,SVT,errRP,OFN,OFE,FS,TS,SS,GPS,PI"),
    "NKF6": ("QccCfffffffccc", "TimeUS,Roll,Pitch,Yaw,VN,VE,VD,dPD,PN,PE,PD,GX,GY,GZ"),
    "NKF7": ("QbccccchhhhhhB", "TimeUS,AZbias,GSX,GSY,GSZ,VWN,VWE,MN,ME,MD,MX,MY,MZ,MI"),
    "RFND": ("QCC", "TimeUS,Dist1,Dist2"),
}

T0_US = 100_000_000  # boot time of the first sample
ORIGIN = (52.807, -4.122, 17.5)  # EKF origin, MSL
UND = -50.5  # MSL − ellipsoid height
GPS_WEEK, GPS_MS = 2269, 378_756_400
PARAMS = {
    "AHRS_EKF_TYPE": 3.0, "EK3_IMU_MASK": 3.0, "EK3_SRC1_POSZ": 1.0, "GPS1_POS_X": 0.1,
    "GPS1_POS_Y": -0.05, "GPS1_POS_Z": -0.2, "GPS1_DELAY_MS": 120.0, "INS_POS1_X": 0.02,
    "INS_POS1_Y": 0.0, "INS_POS1_Z": 0.01, "RNGFND1_TYPE": 41.0, "RNGFND1_POS_X": 0.0,
    "RNGFND1_POS_Y": 0.1, "RNGFND1_POS_Z": 0.3, "EK3_ACC_P_NSE": 0.35, "EK3_GYRO_P_NSE": 0.015,
    "EK3_MAG_M_NSE": 0.05, "EK3_HGT_DELAY": 60.0, "EK3_VELD_M_NSE": 0.5, "AHRS_TRIM_X": -0.01,
    "AHRS_TRIM_Y": 0.03,
}  # fmt: skip
ACC = (0.1, -0.2, -9.8)
GYR = (0.01, 0.02, -0.03)
MAG_MGAUSS = (210, -30, 420)
EULER_DEG = (2.5, -1.25, 300.0)
NED = (3.0, -4.0, -1.5)
VEL = (1.0, -2.0, 0.5)
BATCH_MUL = {0: 128, 1: 938}  # accel, gyro multipliers as ArduPilot's drivers set them


def _gps_point(k: int) -> tuple[float, float, float]:
    """Geodetic position (MSL height) of GPS fix k: NED (k, 2k, -k) m about the origin."""
    lat, lon, h = pymap3d.ned2geodetic(k, 2 * k, -k, ORIGIN[0], ORIGIN[1], ORIGIN[2])
    return float(lat), float(lon), float(h)


def _attitude() -> tuple[float, float, float, float]:
    """The quaternion of the IMU axes: the EKF's Euler angles are logged minus AHRS_TRIM."""
    roll, pitch, yaw = (math.radians(a) for a in EULER_DEG)
    return euler_to_quaternion(roll + PARAMS["AHRS_TRIM_X"], pitch + PARAMS["AHRS_TRIM_Y"], yaw)


def _old_name(name: str) -> str:
    """The 3.4 name of a parameter (and EKF2 for EKF3)."""
    for new, old in (
        ("GPS1_POS_", "GPS_POS1_"),
        ("GPS1_DELAY", "GPS_DELAY"),
        ("RNGFND1_", "RNGFND_"),
        ("EK3_", "EK2_"),
    ):
        name = name.replace(new, old)
    return name


def _write_common(w: DataFlashWriter, modern: bool) -> None:
    """Messages whose content is the same in both layouts (10 s of flight)."""
    params = dict(PARAMS) if modern else {_old_name(k): v for k, v in PARAMS.items()}
    if not modern:
        params["AHRS_EKF_TYPE"] = 2.0
        params["EK2_ALT_SOURCE"] = 0.0
    for name, value in params.items():
        w.msg("PARM", TimeUS=T0_US, Name=name, Value=value)
    w.msg(
        "PARM",
        TimeUS=T0_US + 5_000_000,
        Name="EK3_ACC_P_NSE" if modern else "EK2_ACC_P_NSE",
        Value=0.4,
    )
    w.msg(
        "MSG",
        TimeUS=T0_US,
        Message="ArduCopter V4.3.6 (0c5e999c)" if modern else "APM:Copter V3.4.4 (65ffe9d7)",
    )
    for i in range(500):  # 50 Hz IMU, 10 Hz the rest, 5 Hz GPS
        t = T0_US + i * 20_000
        for inst in (0, 1):
            imu = dict(
                TimeUS=t,
                AccX=ACC[0],
                AccY=ACC[1],
                AccZ=ACC[2],
                GyrX=GYR[0],
                GyrY=GYR[1],
                GyrZ=GYR[2],
            )
            if modern:
                w.msg("IMU", I=inst, GHz=8000, AHz=4000, **imu)
            else:
                w.msg("IMU" if inst == 0 else "IMU2", **imu)
        if i % 5 == 0:
            _write_10hz(w, modern, t, i // 5)
        if i % 10 == 0:
            _write_gps(w, modern, t + 1000, i // 10)


def _write_10hz(w: DataFlashWriter, modern: bool, t: int, k: int) -> None:
    mag = dict(MagX=MAG_MGAUSS[0], MagY=MAG_MGAUSS[1], MagZ=MAG_MGAUSS[2], Health=1)
    baro = dict(TimeUS=t, Press=101_000.0 + k, Temp=25.5, SMS=t // 1000)
    roll, pitch, yaw = EULER_DEG
    state = dict(
        Roll=roll,
        Pitch=pitch,
        Yaw=yaw,
        VN=VEL[0],
        VE=VEL[1],
        VD=VEL[2],
        PN=NED[0],
        PE=NED[1],
        PD=NED[2],
        GX=0.5,
        GY=-0.25,
        GZ=0.1,
    )
    innov = dict(
        IVN=0.1,
        IVE=-0.2,
        IVD=0.05,
        IPN=0.3,
        IPE=0.0,
        IPD=-0.4,
        IMX=5,
        IMY=-3,
        IMZ=2,
        IYAW=1.5,
        IVT=0.0,
    )
    ratios = dict(SV=0.5, SP=0.2, SH=1.2, SM=0.1, SVT=0.0)
    q = _attitude()
    if modern:
        for inst in (0, 1):
            w.msg("MAG", TimeUS=t, I=inst, **mag)
        w.msg("BARO", I=0, **baro)
        for c in (0, 1):
            w.msg("XKF1", TimeUS=t, C=c, **state)
            w.msg("XKF2", TimeUS=t, C=c, AX=0.05, AY=-0.03, AZ=0.2)
            w.msg("XKF3", TimeUS=t, C=c, **innov)
            w.msg("XKF4", TimeUS=t, C=c, **{k: round(v * 100) for k, v in ratios.items()})
            w.msg("XKQ", TimeUS=t, C=c, Q1=q[0], Q2=q[1], Q3=q[2], Q4=q[3])
        w.msg("RFND", TimeUS=t, Instance=0, Dist=12.34, Stat=4 if k % 4 else 1, Orient=25)
    else:
        w.msg("MAG", TimeUS=t, **mag)
        w.msg("MAG2", TimeUS=t, **mag)
        w.msg("BARO", **baro)
        for first in (1, 6):
            w.msg(f"NKF{first}", TimeUS=t, **state)
        w.msg("NKF2", TimeUS=t, AZbias=20)
        w.msg("NKF7", TimeUS=t, AZbias=20)
        w.msg("NKF3", TimeUS=t, **innov)
        w.msg("NKF4", TimeUS=t, **ratios)
        w.msg("RFND", TimeUS=t, Dist1=12.34, Dist2=0)


def _write_gps(w: DataFlashWriter, modern: bool, t: int, k: int) -> None:
    lat, lon, alt = _gps_point(k)
    gps = dict(
        TimeUS=t,
        Status=3 if k else 1,
        GMS=GPS_MS + 200 * k,
        GWk=GPS_WEEK,
        NSats=17,
        HDop=0.6,
        Lat=lat,
        Lng=lon,
        Alt=alt,
        Spd=2.0,
        GCrs=30.0,
        VZ=-0.5,
        U=1,
    )
    gpa = dict(TimeUS=t, VDop=0.9, HAcc=0.5, VAcc=0.8, SAcc=0.2, VV=1, SMS=t // 1000)
    if modern:
        w.msg("GPS", I=0, **gps)
        w.msg("GPA", I=0, Und=UND, **gpa)
    else:
        w.msg("GPS", **gps)
        w.msg("GPA", **gpa)


def modern_writer(formats: dict[str, tuple[str, str, tuple[str, str] | None]]) -> DataFlashWriter:
    """A writer with the units table and ``formats`` (name → format, columns, and the
    FMTU unit and multiplier ids or None) defined, as a modern log defines them."""
    w = DataFlashWriter()
    w.units(UNITS, MULTS)
    for name, (fmt, cols, ids) in formats.items():
        w.fmt(name, fmt, cols)
        if ids is not None:
            w.fmtu(name, *ids)
    return w


def modern_log(path: Path) -> Path:
    w = modern_writer(MODERN)
    w.msg("ORGN", TimeUS=T0_US, Type=0, Lat=ORIGIN[0], Lng=ORIGIN[1], Alt=ORIGIN[2])
    _write_common(w, modern=True)
    _write_batches(w)
    return w.save(path)


def old_log(path: Path) -> Path:
    w = DataFlashWriter()
    for name, (fmt, cols) in OLD.items():
        w.fmt(name, fmt, cols)
    _write_common(w, modern=False)
    return w.save(path)


def _write_batches(w: DataFlashWriter) -> None:
    """Two batches of 64 samples at 2000 Hz: accel then gyro (as ArduPilot alternates)."""
    for n, kind in enumerate((0, 1)):
        start = T0_US + 1_000_000 + n * 100_000
        w.msg(
            "ISBH",
            TimeUS=start + 40_000,
            N=n,
            type=kind,
            instance=0,
            mul=BATCH_MUL[kind],
            smp_cnt=64,
            SampleUS=start,
            smp_rate=2000.0,
        )
        value = ACC if kind == 0 else GYR
        for seq in range(2):
            raw = [[round((v + 0.001 * j) * BATCH_MUL[kind]) for j in range(32)] for v in value]
            w.msg("ISBD", TimeUS=start + 41_000 + seq, N=n, seqno=seq, x=raw[0], y=raw[1], z=raw[2])


@pytest.fixture(scope="module")
def modern(tmp_path_factory: pytest.TempPathFactory) -> Log:
    return read(modern_log(tmp_path_factory.mktemp("df") / "modern.bin"))


@pytest.fixture(scope="module")
def old(tmp_path_factory: pytest.TempPathFactory) -> Log:
    return read(old_log(tmp_path_factory.mktemp("df") / "old.bin"))


# ----------------------------------------------------------------------- synthetic logs


def _close(a: Any, b: Any, tol: float = 1e-6) -> None:
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=tol, rtol=0)


def test_modern_imu_mag_baro_in_si(modern: Log) -> None:
    for name in ("imu", "imu.1"):
        imu = modern[name]
        assert len(imu) == 500 and imu.rate_hz == pytest.approx(50.0)
        _close(
            [imu[f"accel_{a}_mps2"] for a in "xyz"],
            np.array(ACC, np.float32)[:, None] * np.ones(500),
        )
        _close(
            [imu[f"gyro_{a}_radps"] for a in "xyz"],
            np.array(GYR, np.float32)[:, None] * np.ones(500),
        )
        assert imu.t_ns[0] == T0_US * 1000 and imu.meta["gyro_sensor_rate_hz"] == "8000"
    mag = modern["mag.1"]
    _close(
        [mag[f"mag_{a}_t"][0] for a in "xyz"], [v * 1e-7 for v in MAG_MGAUSS], 1e-12
    )  # mGauss → T
    baro = modern["baro"]
    _close(baro["pressure_pa"][:3], [101_000.0, 101_001.0, 101_002.0])
    _close(baro["temperature_c"][0], 25.5)
    assert baro["sensor_time_ns"][0] == T0_US * 1000 // 1_000_000 * 1_000_000


def test_modern_gps_with_accuracy_and_undulation(modern: Log) -> None:
    pos, vel = modern["gps_position"], modern["gps_velocity"]
    assert len(pos) == len(vel) == 49  # the first fix had Status 1 (no fix)
    lat, lon, alt = _gps_point(7)
    i = 6
    assert pos["lat_deg"][i] == pytest.approx(lat, abs=1e-7)
    assert pos["lon_deg"][i] == pytest.approx(lon, abs=1e-7)
    assert pos["height_m"][i] == pytest.approx(round(alt, 2) - UND, abs=1e-6)  # MSL − Und
    assert modern.origin is not None and modern.origin.height_m == pytest.approx(ORIGIN[2] - UND)
    _close([pos["pn_m"][i], pos["pe_m"][i], pos["pd_m"][i]], [7.0, 14.0, -7.0], 0.02)
    _close(
        [pos["sigma_n_m"][i], pos["sigma_e_m"][i], pos["sigma_d_m"][i]],
        [0.5 / math.sqrt(2), 0.5 / math.sqrt(2), 0.8],
    )
    assert pos["fix_type"][i] == 3 and pos["satellites"][i] == 17
    assert pos["sensor_time_ns"][i] == GPS_WEEK * 604_800 * 10**9 + (GPS_MS + 1400) * 10**6
    _close(
        [vel["vn_mps"][i], vel["ve_mps"][i], vel["vd_mps"][i]],
        [2 * math.cos(math.radians(30)), 1.0, -0.5],
    )
    _close(vel["sigma_vd_mps"][i], 0.2)
    assert pos.meta["height_reference"].startswith("WGS-84 ellipsoid")


def test_modern_onboard_estimate_per_core(modern: Log) -> None:
    q = _attitude()
    for core in (0, 1):
        est = modern["onboard_estimate" if core == 0 else "onboard_estimate.1"]
        assert len(est) == 100 and est.meta["core"] == str(core) and est.meta["filter"] == "EKF3"
        assert est.meta["attitude"] == "XKQ quaternion" and est.meta["imu_instance"] == str(core)
        assert "which is the log origin" in est.meta["ned_origin"]
        _close([est["pn_m"][0], est["pe_m"][0], est["pd_m"][0]], NED)
        _close([est["vn_mps"][0], est["ve_mps"][0], est["vd_mps"][0]], VEL)
        _close([est[k][0] for k in ("qw", "qx", "qy", "qz")], q, 1e-6)
        _close(est["gyro_bias_x_radps"][0], math.radians(0.5))  # cdeg/s → rad/s
        _close([est[f"accel_bias_{a}_mps2"][0] for a in "xyz"], [0.05, -0.03, 0.2])


def test_modern_innovations_and_test_ratios(modern: Log) -> None:
    streams = modern.of_kind("onboard_innovation")
    assert len(streams) == 20  # 10 components × 2 cores; airspeed never fused
    by = {(s.meta["core"], s.meta["sensor"], s.meta["component"]): s for s in streams}
    mag = by[("0", "mag", "x")]
    _close(mag["innovation"][0], 5e-7, 1e-12)  # mGauss → T
    _close(mag["test_ratio"][0], 0.1**2)  # XKF4 SM = √ratio, ×0.01 from its FMTU multiplier
    assert mag.meta["unit"] == "T" and np.isnan(mag["innovation_variance"]).all()
    _close(by[("1", "heading", "yaw")]["innovation"][0], math.radians(1.5))
    height = by[("0", "baro", "d")]  # EK3_SRC1_POSZ = 1: baro
    _close([height["innovation"][0], height["test_ratio"][0]], [-0.4, 1.2**2])
    _close(by[("0", "gps_velocity", "e")]["test_ratio"][0], 0.25)
    _close(by[("0", "gps_position", "e")]["innovation"][0], 0.0)


def test_modern_rangefinder_batches_parameters(modern: Log) -> None:
    radar = modern["radar"]  # RNGFND1_TYPE 41: a radar altimeter
    _close(radar["range_m"][:4], [12.34] * 4)
    assert radar["valid"][:4].tolist() == [False, True, True, True]  # Stat 1 = no data
    batch = modern["imu.2"]  # after imu, imu.1
    assert batch.meta["segment"] == "batch" and batch.meta["imu_instance"] == "0"
    assert len(batch) == 128 and batch.meta["sample_rate_hz"] == "2000"
    assert np.all(np.diff(batch.t_ns[:64]) == 500_000)
    accel, gyro = np.isfinite(batch["accel_z_mps2"]), np.isfinite(batch["gyro_z_radps"])
    assert accel.sum() == gyro.sum() == 64 and not (accel & gyro).any()
    _close(batch["accel_z_mps2"][:64], ACC[2] + 0.001 * (np.arange(64) % 32), 0.5 / 128)
    _close(batch["gyro_x_radps"][64:], GYR[0] + 0.001 * (np.arange(64) % 32), 0.5 / 938)
    params = modern.metadata["parameters"]
    assert params["EK3_ACC_P_NSE"] == 0.35 and params["GPS1_DELAY_MS"] == 120.0
    assert modern.metadata["parameter_changes"] == {"EK3_ACC_P_NSE": [[105.0, 0.4]]}


def test_modern_vehicle_facts(modern: Log) -> None:
    v = modern.vehicle
    assert v[vf.GPS_ANTENNA_POSITION_M] == [0.1, -0.05, -0.2]
    assert v[vf.GPS_DELAY_S] == pytest.approx(0.12)
    assert v[vf.IMU_POSITION_M] == [0.02, 0.0, 0.01]
    assert v[vf.RADAR_POSITION_M] == [0.0, 0.1, 0.3]
    noise = v[vf.FILTER_NOISE]
    assert noise["accel_noise_mps2"] == 0.35 and noise["gyro_noise_radps"] == 0.015
    assert noise["mag_noise_t"] == pytest.approx(5e-6) and noise["baro_delay_s"] == pytest.approx(
        0.06
    )
    assert noise["gps_vertical_velocity_noise_mps"] == 0.5
    assert v[vf.AUTOPILOT] == {
        "type": "ArduPilot",
        "firmware": "ArduCopter V4.3.6 (0c5e999c)",
        "filter": "EKF3",
    }
    port = modern.ports["modern.bin"]
    assert (port.skipped_bytes, port.truncated, port.implausible, port.crc_errors) == (0, 0, 0, 0)
    assert port.messages["IMU"] == 1000 and port.frames == sum(port.messages.values())


def test_2016_layout_reads_like_todays(old: Log, modern: Log) -> None:
    """ArduCopter 3.4: no FMTU, IMU/IMU2, MAG/MAG2, NKF1/NKF6 for the two cores."""
    for name in ("imu", "imu.1", "mag", "mag.1", "baro"):
        for col, values in old[name].columns.items():
            if col != "sensor_time_ns":
                np.testing.assert_array_equal(values, modern[name][col], err_msg=f"{name}.{col}")
    pos = old["gps_position"]
    _close(pos["lat_deg"], modern["gps_position"]["lat_deg"])
    _close(pos["height_m"], modern["gps_position"]["height_m"] + UND)  # MSL: no undulation
    assert pos.meta["height_reference"].startswith("MSL")
    assert old.origin is not None and old.origin.lat_deg == pytest.approx(_gps_point(1)[0])
    for name in ("onboard_estimate", "onboard_estimate.1"):
        est, ref = old[name], modern[name]
        assert est.meta["source"] in ("NKF1", "NKF6") and est.meta["filter"] == "EKF2"
        assert (
            "Euler angles + AHRS_TRIM" in est.meta["attitude"]
            and "not the log origin" in est.meta["ned_origin"]
        )
        for col in (
            "pn_m",
            "vd_mps",
            "qw",
            "qx",
            "qy",
            "qz",
            "gyro_bias_z_radps",
            "accel_bias_z_mps2",
        ):
            _close(est[col], ref[col], 1e-6)
        assert np.isnan(est["accel_bias_x_mps2"]).all()  # EKF2 estimates only the Z bias
    old_innov = {
        (s.meta["sensor"], s.meta["component"]): s for s in old.of_kind("onboard_innovation")
    }
    for s in modern.of_kind("onboard_innovation")[:10]:
        o = old_innov[(s.meta["sensor"], s.meta["component"])]
        _close(o["innovation"], s["innovation"], 1e-9)
        _close(o["test_ratio"], s["test_ratio"], 1e-9)
    _close(old["radar"]["range_m"], modern["radar"]["range_m"])
    assert old["radar"]["valid"].all()  # no Stat field: valid when the distance is positive
    facts = dict(old.vehicle)
    assert facts.pop(vf.AUTOPILOT) == {
        "type": "ArduPilot",
        "firmware": "APM:Copter V3.4.4 (65ffe9d7)",
        "filter": "EKF2",
    }
    assert facts == {k: v for k, v in modern.vehicle.items() if k != vf.AUTOPILOT}


def test_sniff_and_detection(tmp_path: Path) -> None:
    path = modern_log(tmp_path / "x.bin")
    head = path.read_bytes()[:65536]
    assert ardupilot.sniff_dataflash(head, path)
    assert logformats.detect_log_format(head, path).name == "ardupilot-dataflash"  # type: ignore[union-attr]
    assert detect(path) is InputFormat.AUTOPILOT_LOG
    for other in (
        b"\xa3\x95\x81" + head[3:],
        b"\x00" * 200,
        head[:50],
        b"$GPGGA,1,2,3*00\r\n" * 10,
    ):
        assert not ardupilot.sniff_dataflash(other, path)


def test_not_a_dataflash_log(tmp_path: Path) -> None:
    for data in (b"", b"\xa3\x95", bytes(range(256)) * 20):
        path = tmp_path / "bad.bin"
        path.write_bytes(data)
        with pytest.raises(FormatError):
            read(path)


def _dfreader_count(path: Path, name: str) -> int:
    reader = DFReader.DFReader_binary(str(path))
    n = 0
    while reader.recv_match(type=name) is not None:
        n += 1
    reader.close()
    return n


def _assert_prefix(part: Stream, full: Stream) -> None:
    """``part`` holds the first rows of ``full``; its last row may lack what a message cut
    off would have given it (XKQ attitude → from Euler, XKF4 ratio → NaN)."""
    for col, values in part.columns.items():
        got, ref = values.astype(float), full[col][: len(part)].astype(float)
        np.testing.assert_allclose(got[:-1], ref[:-1], atol=1e-6, err_msg=f"{part.name}.{col}")
        assert np.isnan(got[-1]) or abs(got[-1] - ref[-1]) < 1e-6, f"{part.name}.{col}"


def _counterpart(s: Stream, full: Log) -> Stream:
    """The stream of ``full`` that ``s`` is part of (innovation streams are numbered in the
    order their components turn out to be fused, so they are matched by their meta)."""
    if s.kind != "onboard_innovation":
        return full[s.name]
    key = ("core", "sensor", "component")
    return next(f for f in full.of_kind(s.kind) if all(f.meta[k] == s.meta[k] for k in key))


def test_truncated_copies_keep_every_message_before_the_cut(
    tmp_path: Path, modern: Log, caplog: pytest.LogCaptureFixture
) -> None:
    data = modern_log(tmp_path / "full.bin").read_bytes()
    for cut in (len(data) // 5 + 7, len(data) // 2 + 3, len(data) - 11):
        path = tmp_path / f"cut{cut}.bin"
        path.write_bytes(data[:cut])
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            part = read(path)
        assert "1 truncated frame(s)" in caplog.text
        assert part.ports[path.name].truncated == 1
        assert len(part["imu"]) + len(part["imu.1"]) == _dfreader_count(path, "IMU")
        for s in part:
            _assert_prefix(s, _counterpart(s, modern))


def test_garbage_in_the_middle_is_skipped_with_a_warning(
    tmp_path: Path, modern: Log, caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    data = bytearray(modern_log(tmp_path / "full.bin").read_bytes())
    rng = np.random.default_rng(3)
    middle = len(data) // 2
    data[middle : middle + 3000] = rng.integers(0, 0xA3, 3000, dtype=np.uint8).tobytes()
    path = tmp_path / "garbage.bin"
    path.write_bytes(bytes(data))
    with caplog.at_level(logging.WARNING):
        part = read(path)
    assert "damaged DataFlash log" in caplog.text
    assert "bad header" not in capfd.readouterr().err  # pymavlink's per-byte chatter is silenced
    port = part.ports[path.name]
    assert 3000 <= port.skipped_bytes < 3000 + 2 * 255
    for s in part:
        full = _counterpart(s, modern)
        assert len(full) - 60 <= len(s) <= len(full) and s.t_ns[-1] == full.t_ns[-1]
        assert np.isin(s.t_ns, full.t_ns).all()


def test_message_with_impossible_time_is_dropped(tmp_path: Path, modern: Log) -> None:
    data = bytearray(modern_log(tmp_path / "full.bin").read_bytes())
    imu_type = 4 + list(MODERN).index("IMU")  # types 1-3: UNIT, MULT, FMTU
    at = data.find(b"\xa3\x95" + bytes([imu_type]), len(data) // 3)
    assert at > 0
    data[at + 3 : at + 11] = struct.pack("<Q", 10**15)  # TimeUS 31 years into the flight
    path = tmp_path / "time.bin"
    path.write_bytes(bytes(data))
    part = read(path)
    assert part.ports[path.name].implausible == 1
    assert len(part["imu"]) + len(part["imu.1"]) == 999


def test_corrupt_layout_ends_the_readable_part(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    w = DataFlashWriter()
    w.fmt("IMU", *OLD["IMU"])
    for i in range(10):
        w.msg("IMU", TimeUS=T0_US + i * 20_000, AccZ=-9.8)
    good, layout = len(w.buf), w.layouts["IMU"]
    w.fmt("IMU", "Qff", "TimeUS,AccX,AccZ", kind=layout[0])  # type 1 again, another layout
    w.layouts["IMU"] = layout
    for i in range(10, 20):
        w.msg("IMU", TimeUS=T0_US + i * 20_000, AccZ=-9.8)
    redefined = w.save(tmp_path / "redefined.bin")
    with caplog.at_level(logging.WARNING):
        part = read(redefined)
    assert "redefines a message layout" in caplog.text and len(part["imu"]) == 10
    bad = bytearray(w.buf)
    bad[good + 3 + 6] = ord("!")  # a format character DFReader does not know
    (tmp_path / "badfmt.bin").write_bytes(bytes(bad))
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        part = read(tmp_path / "badfmt.bin")
    assert "layout unreadable" in caplog.text and len(part["imu"]) == 10


EKF2_ERA_PARAMS = {
    "AHRS_EKF_TYPE": 2, "EK2_GPS_DELAY": 220, "GPS_POS1_X": 0.3, "GPS_POS1_Y": 0.0,
    "GPS_POS1_Z": -0.1, "GPS_POS2_X": -0.3, "GPS_POS2_Y": 0.0, "GPS_POS2_Z": -0.1,
    "GPS_DELAY_MS2": 80, "INS_POS3_X": 0.0, "INS_POS3_Y": 0.01, "INS_POS3_Z": 0.0,
    "RNGFND_TYPE": 2, "RNGFND_POS_X": 0.1, "RNGFND_POS_Y": 0, "RNGFND_POS_Z": 0.2,
    "RNGFND2_TYPE": 11, "RNGFND2_POS_X": 0, "RNGFND2_POS_Y": 0, "RNGFND2_POS_Z": 0.25,
    "EK2_YAW_M_NSE": 0.5, "EK3_YAW_M_NSE": 0.2,
}  # fmt: skip


def test_vehicle_facts_mapping() -> None:
    facts = ardupilot.vehicle_facts(EKF2_ERA_PARAMS)
    assert facts["gps_antenna_position_m"] == [0.3, 0.0, -0.1]
    assert facts["gps.1_antenna_position_m"] == [-0.3, 0.0, -0.1]
    assert facts["gps_delay_s"] == pytest.approx(0.22)  # EKF2's own delay before GPS_DELAY_MS
    assert facts["gps.1_delay_s"] == pytest.approx(0.08)
    assert facts["imu.2_position_m"] == [0.0, 0.01, 0.0]
    assert facts["sonar_position_m"] == [0.1, 0.0, 0.2]  # type 2: MaxBotix I2C sonar
    assert facts["radar_position_m"] == [0.0, 0.0, 0.25]  # type 11: uLanding radar
    assert facts["filter_noise"] == {"heading_noise_rad": 0.5}  # the EKF flown: EKF2
    assert facts["autopilot"] == {"type": "ArduPilot", "filter": "EKF2"}
    assert "gps_delay_s" not in ardupilot.vehicle_facts({"GPS_DELAY_MS": 0})  # 0: driver default


def test_registered_through_logformats() -> None:
    assert "ardupilot-dataflash" in logformats.formats()


# ----------------------------------------------------------------------- real logs


def _dfreader_messages(path: Path, types: list[str]) -> dict[str, list[Any]]:
    """Every message of ``types``, as pymavlink's DFReader parses them one by one."""
    reader = DFReader.DFReader_binary(str(path))
    out: dict[str, list[Any]] = collections.defaultdict(list)
    while (m := reader.recv_match(type=types)) is not None:
        out[m.get_type()].append(m)
    reader.close()
    return out


def _by_instance(messages: list[Any], field: str) -> collections.Counter[int]:
    return collections.Counter(int(getattr(m, field)) for m in messages)


@pytest.fixture(scope="module")
def copter43() -> tuple[Path, Log, dict[str, list[Any]]]:
    path = shared_data(*COPTER43)
    types = ["IMU", "MAG", "BARO", "GPS", "XKF1", "XKF3", "ISBD", "ISBH", "PARM", "ORGN"]
    return path, read(path), _dfreader_messages(path, types)


def test_copter43_counts_match_dfreader(copter43: tuple[Path, Log, dict[str, list[Any]]]) -> None:
    _, log_, msgs = copter43
    expect = {
        ("imu", "IMU", "I", 3),
        ("mag", "MAG", "I", 2),
        ("baro", "BARO", "I", 2),
        ("onboard_estimate", "XKF1", "C", 3),
    }
    for kind, msg, field, instances in expect:
        counts = _by_instance(msgs[msg], field)
        assert sorted(counts) == list(range(instances)), msg
        for i in range(instances):
            assert len(log_[kind if i == 0 else f"{kind}.{i}"]) == counts[i], (msg, i)
    fixes = sum(1 for m in msgs["GPS"] if m.Status >= 2)
    assert len(log_["gps_position"]) == len(log_["gps_velocity"]) == fixes == 490
    assert len(log_["imu.3"]) == 32 * len(msgs["ISBD"])  # the batches, after the 3 IMUs
    assert sum(len(s) for s in log_.of_kind("onboard_innovation")) <= 11 * len(msgs["XKF3"])
    assert len(log_.metadata["parameters"]) == len({m.Name for m in msgs["PARM"]})
    for name, rate in (
        ("imu", 25),
        ("imu.2", 25),
        ("mag.1", 10),
        ("baro.1", 10),
        ("gps_position", 5),
    ):
        assert log_[name].rate_hz == pytest.approx(rate, rel=0.01), name
    for core in ("onboard_estimate", "onboard_estimate.1", "onboard_estimate.2"):
        assert log_[core].rate_hz == pytest.approx(10, rel=0.01)
    span = log_.time_span_ns
    assert span is not None and (span[1] - span[0]) * 1e-9 == pytest.approx(98.0, abs=0.5)


def test_copter43_values_against_dfreader(copter43: tuple[Path, Log, dict[str, list[Any]]]) -> None:
    """The numpy column decoding gives DFReader's values, in SI units."""
    _, log_, msgs = copter43
    imu = [m for m in msgs["IMU"] if m.I == 1][:100]
    np.testing.assert_array_equal(log_["imu.1"]["accel_z_mps2"][:100], [m.AccZ for m in imu])
    np.testing.assert_array_equal(log_["imu.1"]["gyro_x_radps"][:100], [m.GyrX for m in imu])
    mag = [m for m in msgs["MAG"] if m.I == 0][:100]
    _close(log_["mag"]["mag_x_t"][:100], [m.MagX * 1e-7 for m in mag], 1e-15)  # mGauss
    gps = msgs["GPS"][:50]
    np.testing.assert_array_equal(log_["gps_position"]["lat_deg"][:50], [m.Lat for m in gps])
    xkf1 = [m for m in msgs["XKF1"] if m.C == 2][:50]
    _close(log_["onboard_estimate.2"]["pd_m"][:50], [m.PD for m in xkf1], 0)
    _close(
        log_["onboard_estimate.2"]["gyro_bias_z_radps"][:50],
        [math.radians(m.GZ) for m in xkf1],
        1e-12,
    )
    orgn = next(m for m in msgs["ORGN"] if m.Type == 0)
    assert log_.origin is not None
    assert (log_.origin.lat_deg, log_.origin.lon_deg) == (orgn.Lat, orgn.Lng)
    und = log_["gps_position"]["height_m"][0] - msgs["GPS"][0].Alt  # ellipsoid − MSL
    assert und == pytest.approx(50.507, abs=0.01)  # GPA Und −50.507 m near 52.8 N 4.1 W
    assert log_.origin.height_m == pytest.approx(orgn.Alt + und, abs=1e-6)


def test_copter43_hand_checks(copter43: tuple[Path, Log, dict[str, list[Any]]]) -> None:
    _, log_, msgs = copter43
    pos = log_["gps_position"]
    assert np.median(pos["lat_deg"]) == pytest.approx(52.807, abs=0.005)  # SOURCE.txt
    assert np.median(pos["lon_deg"]) == pytest.approx(-4.122, abs=0.005)
    assert pos.meta["height_reference"].startswith("WGS-84")
    for name in ("imu", "imu.1", "imu.2"):  # on the ground at the start: |f| = g
        imu = log_[name]
        first = imu.t_ns < imu.t_ns[0] + 2_000_000_000
        f = np.stack([imu[f"accel_{a}_mps2"][first] for a in "xyz"])
        assert np.linalg.norm(f.mean(axis=1)) == pytest.approx(9.8, abs=0.15), name
        assert f.mean(axis=1)[2] < -9.5  # FRD: specific force points up, −z
    est = log_["onboard_estimate"]
    for axis in "ne":  # EKF position about the EKF origin = GPS about the log origin
        gps = np.interp(est.t_ns, pos.t_ns, pos[f"p{axis}_m"])
        err = np.abs(est[f"p{axis}_m"] - gps)[est.t_ns > pos.t_ns[0]]
        assert np.median(err) < 0.5 and err.max() < 3.0
    # The XKQ attitude is the XKF1 Euler attitude of the same core plus the AHRS trim,
    # which the EKF subtracts from its Euler angles only (1.8° of pitch in this log).
    params = log_.metadata["parameters"]
    euler = [m for m in msgs["XKF1"] if m.C == 0]
    q = np.stack([est[k] for k in ("qw", "qx", "qy", "qz")], axis=1)
    for i in range(0, len(est), 97):
        e = euler[i]
        rpy = (
            math.radians(e.Roll) + params["AHRS_TRIM_X"],
            math.radians(e.Pitch) + params["AHRS_TRIM_Y"],
            math.radians(e.Yaw),
        )
        assert abs(abs(float(np.dot(q[i], euler_to_quaternion(*rpy)))) - 1) < 1e-6
    batch = log_["imu.3"]
    assert batch.meta["segment"] == "batch" and batch.meta["imu_instance"] == "0"
    assert 1e9 / np.median(np.diff(batch.t_ns)) == pytest.approx(1975, abs=2)
    accel = np.isfinite(batch["accel_z_mps2"])
    assert np.mean(batch["accel_z_mps2"][accel][:1024]) == pytest.approx(-9.71, abs=0.05)
    assert np.abs(np.nanmean(batch["gyro_x_radps"][:1024])) < 0.01
    mag = np.linalg.norm(np.stack([log_["mag"][f"mag_{a}_t"] for a in "xyz"]), axis=0)
    assert np.median(mag) == pytest.approx(48.7e-6, abs=3e-6)  # Wales: ~49 µT
    assert log_["baro"]["pressure_pa"][0] == pytest.approx(101_218, abs=1)


def _batches(stream: Stream, column: str) -> list[np.ndarray]:
    """Row indices of each batch of one sensor (its finite ``column``; > 10 ms apart)."""
    rows = np.flatnonzero(np.isfinite(stream[column]))
    return np.split(rows, np.flatnonzero(np.diff(stream.t_ns[rows]) > 10_000_000) + 1)


def test_copter43_batches_alternate_and_are_in_si(
    copter43: tuple[Path, Log, dict[str, list[Any]]],
) -> None:
    """INS_LOG_BAT_OPT 2 (post-filter): 1024-sample batches at 1975 Hz, accelerometer and
    gyro in turn (ArduPilot's BatchSampler fills one sensor's batch at a time), so no
    stretch has both; the values are m/s² and rad/s: each batch agrees with the 25 Hz IMU
    of the same IMU over the same time."""
    _, log_, _ = copter43
    batch, imu = log_["imu.3"], log_["imu"]
    meta = batch.meta
    assert (meta["batches"], meta["batch_length_s"]) == ("153", "0.518")  # 1023 / 1975 Hz
    assert float(meta["batch_gap_s"]) == pytest.approx(0.763, abs=0.002)
    assert meta["continuous_stretches"] == "0" and "imu.4" not in log_
    assert meta["samples"].startswith("post-filter") and meta["samples"].endswith(
        "(INS_LOG_BAT_OPT 2)"
    )
    accel, gyro = _batches(batch, "accel_z_mps2"), _batches(batch, "gyro_z_radps")
    assert (len(accel), len(gyro)) == (76, 77)
    spans = np.array([batch.t_ns[b[[0, -1]]] for b in accel])  # no gyro sample inside one
    at = np.searchsorted(spans[:, 0], batch.t_ns[np.concatenate(gyro)], side="right") - 1
    assert np.all((at < 0) | (batch.t_ns[np.concatenate(gyro)] > spans[np.clip(at, 0, None), 1]))
    # Mean specific force over each accelerometer batch = the IMU's over that time.
    diff = np.array([_mean_over(batch, b, imu, "accel_{}_mps2") for b in accel])
    assert np.all(np.abs(diff.mean(axis=0)) < 0.1) and np.all(np.sqrt((diff**2).mean(0)) < 0.5)
    # The angle turned over each gyro batch (rad) = the 25 Hz IMU's over that time.
    angle = np.array([_angles(batch, b, imu) for b in gyro]).reshape(-1, 2)
    slope = np.dot(angle[:, 0], angle[:, 1]) / np.dot(angle[:, 1], angle[:, 1])
    assert slope == pytest.approx(1.0, abs=0.04)  # in deg/s it would be 57
    assert np.sqrt(np.mean((angle[:, 0] - angle[:, 1]) ** 2)) < 0.012


def _mean_over(batch: Stream, rows: np.ndarray, imu: Stream, column: str) -> list[float]:
    """Batch mean minus IMU mean of ``column`` (x, y, z) over the batch's time."""
    inside = (imu.t_ns >= batch.t_ns[rows[0]]) & (imu.t_ns <= batch.t_ns[rows[-1]])
    return [
        float(np.mean(batch[column.format(a)][rows]) - np.mean(imu[column.format(a)][inside]))
        for a in "xyz"
    ]


def _angles(batch: Stream, rows: np.ndarray, imu: Stream) -> list[tuple[float, float]]:
    """Gyro integrated over the batch's time (rad, x y z): batch samples, IMU samples."""
    t = batch.t_ns[rows] * 1e-9
    grid = np.linspace(t[0], t[-1], 2000)
    return [
        (
            float(np.trapezoid(batch[f"gyro_{a}_radps"][rows], t)),
            float(np.trapezoid(np.interp(grid, imu.t_ns * 1e-9, imu[f"gyro_{a}_radps"]), grid)),
        )
        for a in "xyz"
    ]


def test_copter43_estimate_innovations_parameters(
    copter43: tuple[Path, Log, dict[str, list[Any]]],
) -> None:
    _, log_, _ = copter43
    innov = log_.of_kind("onboard_innovation")
    height = [s for s in innov if s.meta["component"] == "d" and s.meta["sensor"] != "gps_velocity"]
    assert {s.meta["sensor"] for s in height} == {"gps_position"}  # EK3_SRC1_POSZ = 3: GPS
    assert {s.meta["core"] for s in innov} == {"0", "1", "2"}
    vel = next(s for s in innov if s.meta["sensor"] == "gps_velocity")
    assert np.nanmedian(vel["test_ratio"]) < 0.3 and np.abs(vel["innovation"]).max() < 2
    params = log_.metadata["parameters"]
    assert (params["AHRS_EKF_TYPE"], params["EK3_IMU_MASK"], params["INS_FAST_SAMPLE"]) == (3, 7, 7)
    v = log_.vehicle
    assert v["autopilot"] == {
        "type": "ArduPilot",
        "firmware": "ArduCopter V4.3.6 (0c5e999c)",
        "filter": "EKF3",
    }
    assert v["gps_antenna_position_m"] == [params[f"GPS_POS1_{a}"] for a in "XYZ"]
    assert "gps_delay_s" not in v  # GPS_DELAY_MS = 0: the driver's default lag
    assert v["filter_noise"]["accel_noise_mps2"] == params["EK3_ACC_P_NSE"]
    assert [log_[f"onboard_estimate{s}"].meta["imu_instance"] for s in ("", ".1", ".2")] == [
        "0",
        "1",
        "2",
    ]


@pytest.mark.parametrize("parts", [COPTER43, FORUM_364])
def test_documented_units_agree_with_fmtu(parts: tuple[str, str]) -> None:
    """The fallback unit table (for logs without FMTU) says what FMTU says, for every
    field the reader converts (ArduCopter 3.6's longitude label 'us' is overridden)."""
    dfl = ardupilot._DataFlash(shared_data(*parts), lambda n: None)
    ardupilot._log_of(dfl)
    converted = dfl.converted
    assert len(converted) > 40
    for name, column, spec in sorted(converted, key=str):
        table = dfl.table(name)
        assert table is not None and table.fmt.type in dfl.fmtu, name
        assert table.scale(column, spec) == table.scale(column, spec, fmtu=False), (name, column)


def test_forum_copter_344(caplog: pytest.LogCaptureFixture) -> None:
    """ArduCopter 3.4.4-rc1 (2016 layout, no FMTU; summary.txt lists the counts)."""
    log_ = read(shared_data(*FORUM_344))
    counts = {"imu": 3755, "imu.1": 3755, "mag": 1502, "mag.1": 1502, "baro": 1501}
    counts |= {"gps_position": 753, "onboard_estimate": 1502, "onboard_estimate.1": 1502}
    assert {k: len(log_[k]) for k in counts} == counts
    pos = log_["gps_position"]
    assert (pos["fix_type"] == 4).all()  # Status 4 (DGPS) in every fix
    assert pos["lat_deg"].min() >= 38.8311565 - 1e-9 and pos["lat_deg"].max() <= 38.8313072 + 1e-9
    heights = pos["height_m"]
    assert (heights.min(), heights.max()) == pytest.approx((211.08, 224.53))
    vel = log_["gps_velocity"]
    assert np.hypot(vel["vn_mps"], vel["ve_mps"]).max() == pytest.approx(5.602, abs=0.001)
    est = log_["onboard_estimate"]
    assert est.meta["source"] == "NKF1" and log_["onboard_estimate.1"].meta["source"] == "NKF6"
    yaw = math.atan2(
        2 * (est["qw"][0] * est["qz"][0] + est["qx"][0] * est["qy"][0]),
        1 - 2 * (est["qy"][0] ** 2 + est["qz"][0] ** 2),
    )
    assert math.degrees(yaw) % 360 == pytest.approx(269.29, abs=0.01)  # NKF1 Yaw at the start
    v = log_.vehicle
    assert v["autopilot"] == {
        "type": "ArduPilot",
        "firmware": "APM:Copter V3.4.4-rc1 (65ffe9d7)",
        "filter": "EKF2",
    }
    assert v["gps_delay_s"] == pytest.approx(0.22)  # EK2_GPS_DELAY 220 ms
    noise = v["filter_noise"]
    assert (noise["accel_noise_mps2"], noise["gyro_noise_radps"]) == (0.6, 0.03)
    assert len(log_.metadata["parameters"]) == 593  # 594 PARM: one changed in flight
    assert "not the log origin" in est.meta["ned_origin"]  # no ORGN in this log


def test_forum_copter_364() -> None:
    """ArduCopter 3.6.4: FMTU present (labelling longitude 'us'), NKQ1/NKQ2, ORGN."""
    log_ = read(shared_data(*FORUM_364))
    counts = {"imu": 1820, "imu.1": 1820, "mag.1": 728, "baro": 728, "gps_position": 365}
    counts |= {"onboard_estimate": 728, "onboard_estimate.1": 728}
    assert {k: len(log_[k]) for k in counts} == counts
    pos = log_["gps_position"]
    for col, low, high in (
        ("lat_deg", 42.2923656, 42.2923858),
        ("lon_deg", -71.3657263, -71.3656943),
    ):
        assert (pos[col].min(), pos[col].max()) == pytest.approx((low, high), abs=1e-9), col
    assert (pos["height_m"].min(), pos["height_m"].max()) == pytest.approx((45.12, 51.38))
    assert log_.origin is not None
    assert (log_.origin.lat_deg, log_.origin.lon_deg, log_.origin.height_m) == pytest.approx(
        (42.2923888, -71.3657293, 44.63)
    )
    est = log_["onboard_estimate"]
    assert est.meta["attitude"] == "NKQ1 quaternion"
    assert "is the log origin" in est.meta["ned_origin"]
    assert (est["qw"][0], est["qz"][0]) == pytest.approx((0.9960146, -0.0888060), abs=1e-6)
    assert np.abs(np.hypot(pos["pn_m"], pos["pe_m"])).max() < 5  # nearly stationary
    assert log_.vehicle["autopilot"]["firmware"] == "ArduCopter V3.6.4 (6c4da9e3)"


def test_damaged_copies_of_a_real_log(
    tmp_path: Path,
    copter43: tuple[Path, Log, dict[str, list[Any]]],
    caplog: pytest.LogCaptureFixture,
) -> None:
    path, full, _ = copter43
    data = path.read_bytes()
    for cut in (1500, 40_000, 1_234_567, 2_500_001):
        copy = tmp_path / "cut.bin"
        copy.write_bytes(data[:cut])
        part = read(copy)
        for s in part:
            _assert_prefix(s, _counterpart(s, full))
        n_imu = sum(len(part[k]) for k in ("imu", "imu.1", "imu.2") if k in part)
        assert n_imu == _dfreader_count(copy, "IMU")
    bad = bytearray(data)
    bad[1_700_000:1_704_096] = bytes(4096)
    copy = tmp_path / "zeros.bin"
    copy.write_bytes(bytes(bad))
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        part = read(copy)
    assert "damaged DataFlash log" in caplog.text
    for s in part:
        ref = _counterpart(s, full)
        # (a batch whose ISBH header was overwritten loses all its ISBD samples)
        lost = 2 * 1024 if s.meta.get("segment") == "batch" else 100
        assert len(ref) - lost < len(s) <= len(ref) and s.t_ns[-1] == ref.t_ns[-1], s.name
        assert np.isin(s.t_ns, ref.t_ns).all()


# ----------------------------------------------------------------------- property


@pytest.fixture(scope="module")
def modern_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return modern_log(tmp_path_factory.mktemp("df") / "base.bin").read_bytes()


DAMAGE_EDITS = st.lists(
    st.tuples(st.integers(0, 10**6), st.sampled_from(("flip", "insert", "delete", "header"))),
    min_size=1,
    max_size=12,
)
DAMAGE_CUT = st.none() | st.floats(0.0, 1.0)


@settings(max_examples=40)
@given(edits=DAMAGE_EDITS, cut=DAMAGE_CUT)
def test_property_damage_never_raises(
    tmp_path_factory: pytest.TempPathFactory,
    modern_bytes: bytes,
    edits: list[tuple[int, str]],
    cut: float | None,
) -> None:
    """Bit flips, inserted and deleted bytes, false message headers, truncation: a Log or a
    FormatError, never another exception; the statistics stay consistent."""
    read_damaged(tmp_path_factory, modern_bytes, edits, cut)


def read_damaged(
    tmp_path_factory: pytest.TempPathFactory,
    original: bytes,
    edits: list[tuple[int, str]],
    cut: float | None,
) -> Log | None:
    """``original`` damaged by ``edits`` and cut at fraction ``cut``, read: the Log (its
    statistics and time order checked), or None when the reader raised FormatError."""
    data = bytearray(original)
    for where, what in edits:
        i = where % len(data)
        if what == "flip":
            data[i] ^= 1 << (where % 8)
        elif what == "insert":
            data[i:i] = bytes((where * 7 + k) % 256 for k in range(where % 40 + 1))
        elif what == "delete":
            del data[i : i + where % 300 + 1]
        else:
            data[i : i + 3] = b"\xa3\x95" + bytes([where % 256])
    if cut is not None:
        data = data[: int(len(data) * cut)]
    path = tmp_path_factory.mktemp("prop") / "damaged.bin"
    path.write_bytes(bytes(data))
    logging.disable(logging.WARNING)
    try:
        log_ = read(path)
    except FormatError:
        return None
    finally:
        logging.disable(logging.NOTSET)
    port = log_.ports["damaged.bin"]
    assert port.frames == sum(port.messages.values()) and 0 <= port.skipped_bytes <= len(data)
    for s in log_:
        assert np.all(np.diff(s.t_ns) >= 0)
    return log_
