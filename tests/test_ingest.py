"""Ingest of raw captures and plain files into a normalized log."""

from __future__ import annotations

import dataclasses
import importlib.util
import logging
import random
from pathlib import Path

import numpy as np
import pymap3d
import pytest

from nav_tune.errors import NavTuneError
from nav_tune.log import Stream
from nav_tune.logfile import load_log, save_log
from nav_tune.parsers import registry
from nav_tune.parsers.capture import CaptureWriter
from nav_tune.parsers.ingest import PLAIN_CHUNK, ingest
from nav_tune.parsers.records import GpsPosition, SonarRange

REPO = Path(__file__).resolve().parents[1]


def _frames(protocol: str, n: int, seed: int = 5) -> list[bytes]:
    spec = registry.protocols()[protocol]
    return [spec.encode(r) for r in spec.example_records(random.Random(seed), n)]


def test_capture_with_corruption_keeps_every_intact_frame(tmp_path: Path) -> None:
    gps = _frames("novatel-oem", 10)
    imu = _frames("mavlink", 10)
    bad = bytearray(gps[3])
    bad[len(bad) // 2] ^= 0x40  # frame 3 fails its CRC
    path = tmp_path / "cap.mcap"
    with CaptureWriter(path, vehicle={"gps_antenna_position_m": [0.1, 0.2, -0.3]}) as cap:
        cap.add_port("gps", protocol="novatel-oem", sensor="gps")
        cap.add_port("fc", protocol="mavlink", sensor="imu")
        stream = b"".join([*gps[:3], bytes(bad), b"\x00garbage\xaa\x44", *gps[4:]])
        # Reads of 50 bytes at 1 ms intervals: frames span reads.
        for i in range(0, len(stream), 50):
            cap.write("gps", 10**9 + i * 10**6, stream[i : i + 50])
        cap.write("fc", 2 * 10**9, b"".join(imu))
    log = ingest([path])
    stats = log.ports["/raw/gps"]
    assert stats.crc_errors >= 1 and stats.skipped_bytes >= len(bad)
    assert log.ports["/raw/fc"].crc_errors == 0
    assert log.vehicle == {"gps_antenna_position_m": [0.1, 0.2, -0.3]}
    # Every intact GPS frame is there, timed by the read holding its last byte.
    ends = np.cumsum([len(f) for f in [*gps[:3], bytes(bad), b"\x00garbage\xaa\x44", *gps[4:]]])
    good_ends = [e for i, e in enumerate(ends) if i not in (3, 4)]
    gps_streams = [s for s in log if s.meta.get("port") == "/raw/gps"]
    times = sorted({int(t) for s in gps_streams for t in s.t_ns})
    want = sorted({10**9 + ((int(e) - 1) // 50) * 50 * 10**6 for e in good_ends})
    assert times == want


def test_gps_positions_become_ned_about_the_first_fix(tmp_path: Path) -> None:
    spec = registry.protocols()["novatel-oem"]
    fixes = [
        GpsPosition(
            0,
            35.0 + k * 1e-5,
            138.0 + k * 2e-5,
            100.0 + k,
            0.1,
            0.1,
            0.2,
            3,
            9,
            sensor_time_ns=(2000 * 604800 + k) * 10**9,
        )
        for k in range(5)
    ]
    plain = tmp_path / "gps.bin"
    plain.write_bytes(b"".join(spec.encode(f) for f in fixes))
    log = ingest([plain], protocol="novatel-oem")
    pos = log["gps_position"]
    assert log.origin is not None and log.origin.lat_deg == pytest.approx(35.0)
    n, _e, d = pymap3d.geodetic2ned(
        pos["lat_deg"], pos["lon_deg"], pos["height_m"], 35.0, 138.0, 100.0
    )
    np.testing.assert_allclose(pos["pn_m"], n, atol=1e-9)
    np.testing.assert_allclose(pos["pd_m"], d, atol=1e-9)
    assert pos["pn_m"][1] == pytest.approx(1.109, abs=0.01)  # 1e-5° of latitude ≈ 1.109 m at 35° N
    assert pos["pd_m"][4] == pytest.approx(-4.0, abs=1e-3)
    # A plain file has no host time: the receiver's own GPS time stamps the fixes.
    assert "sensor time" in pos.meta["time_reference"]
    np.testing.assert_array_equal(pos.t_ns, pos["sensor_time_ns"])


def test_plain_file_without_sensor_time_uses_the_byte_clock(tmp_path: Path) -> None:
    frames = _frames("maxbotix", 4)
    path = tmp_path / "sonar.txt"
    path.write_bytes(b"".join(frames))
    sonar = ingest([path], protocol="maxbotix", baud=9600)["sonar"]
    assert "byte clock at 9600 baud" in sonar.meta["time_reference"]
    # Each reading timed by the read (PLAIN_CHUNK bytes) that held its last byte, 10 bits a byte.
    end = sum(len(f) for f in frames)
    assert sonar.t_ns[-1] == round(min(end, PLAIN_CHUNK) * 10 / 9600 * 1e9)


def test_plain_file_protocol_is_sniffed(tmp_path: Path) -> None:
    for protocol in ("novatel-oem", "mavlink", "hmr2300-binary", "maxbotix"):
        path = tmp_path / f"{protocol}.bin"
        path.write_bytes(b"".join(_frames(protocol, 40)))
        log = ingest([path])
        assert log.ports[path.name].protocol in (protocol,), protocol


def test_radar_port_makes_radar_streams(tmp_path: Path) -> None:
    spec = registry.protocols()["maxbotix"]
    path = tmp_path / "cap.mcap"
    with CaptureWriter(path) as cap:
        cap.add_port("alt", protocol="maxbotix", sensor="radar", range_unit="cm")
        cap.write("alt", 1000, b"".join(spec.encode(SonarRange(0, 1.5)) for _ in range(3)))
    log = ingest([path])
    assert list(log.streams) == ["radar"]


def test_truth_and_simulation_records_are_kept(tmp_path: Path) -> None:
    n = 4
    cols = {
        c: np.zeros(n)
        for c in ("pn_m", "pe_m", "pd_m", "vn_mps", "ve_mps", "vd_mps", "qx", "qy", "qz")
    }
    truth = Stream("truth", {"t_ns": np.arange(n) * 10**7, "qw": np.ones(n), **cols})
    path = tmp_path / "sim.mcap"
    with CaptureWriter(path) as cap:
        cap.add_port("imu", protocol="mavlink", sensor="imu")
        cap.write("imu", 5, b"".join(_frames("mavlink", 3)))
        cap.set_truth(truth)
        cap.add_record("simulation", {"seed": 3, "imu.noise": 0.02})
    log = ingest([path])
    assert log["truth"].equals(dataclasses.replace(truth))
    assert log.metadata["simulation"] == {"seed": 3, "imu.noise": 0.02}
    save_log(log, tmp_path / "n.mcap")
    assert load_log(tmp_path / "n.mcap").equals(log)


def test_several_inputs_merge_with_instances(tmp_path: Path) -> None:
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    a.write_bytes(b"".join(_frames("maxbotix", 5, seed=1)))
    b.write_bytes(b"".join(_frames("maxbotix", 5, seed=2)))
    log = ingest([a, b], protocol="maxbotix")
    assert list(log.streams) == ["sonar", "sonar.1"]
    assert set(log.ports) == {"a.bin:a.bin", "b.bin:b.bin"}


def test_errors() -> None:
    with pytest.raises(NavTuneError, match="no input"):
        ingest([])
    with pytest.raises(NavTuneError, match="baud"):
        ingest([REPO / "README.md"], baud=0)


def test_bundled_sample_capture_is_up_to_date(tmp_path: Path) -> None:
    """examples/sample_capture.mcap is what tools/make_sample_capture.py writes (`make sample-capture`)."""
    spec = importlib.util.spec_from_file_location(
        "make_sample_capture", REPO / "tools" / "make_sample_capture.py"
    )
    assert spec is not None and spec.loader is not None
    make_sample_capture = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_sample_capture)
    out = tmp_path / "sample.mcap"
    make_sample_capture.write_sample(out)
    assert out.read_bytes() == (REPO / "examples" / "sample_capture.mcap").read_bytes()


@pytest.mark.parametrize("protocol", ["novatel-oem", "mavlink", "ubx"])
def test_skipped_bytes_alone_are_warned_about_with_the_tables_numbers(
    protocol: str, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """One rule for every input: bytes outside any frame are damage, even with no CRC error."""
    frames = _frames(protocol, 12)
    garbage = b"\x00\x01not a frame\x02" * 3
    path = tmp_path / "port.bin"
    path.write_bytes(garbage + b"".join(frames[:6]) + garbage + b"".join(frames[6:]))
    with caplog.at_level(logging.WARNING):
        stats = ingest([path], protocol=protocol).ports[path.name]
    assert (stats.crc_errors, stats.truncated, stats.frames) == (0, 0, 12)
    assert stats.skipped_bytes == 2 * len(garbage)
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert warnings == [
        f"{path.name}: 0 checksum failures, 0 implausible records, 0 truncated frame(s), "
        f"{2 * len(garbage)} bytes skipped"
    ]
    clean = tmp_path / "clean.bin"
    clean.write_bytes(b"".join(frames))
    caplog.clear()
    with caplog.at_level(logging.WARNING):
        assert ingest([clean], protocol=protocol).ports[clean.name].skipped_bytes == 0
    assert not [r for r in caplog.records if r.levelno == logging.WARNING]


@pytest.mark.shared_data
@pytest.mark.parametrize(
    "capture",
    ["novatel-pcap/corrimudata.pcap", "ardupilot-copter43/2023-07-06_10-12-18.bin"],
)
def test_real_inputs_warn_with_the_same_skipped_bytes_as_their_ports(
    capture: str, caplog: pytest.LogCaptureFixture
) -> None:
    path = REPO.parent / "shared" / "data" / capture
    if not path.exists():
        pytest.skip(f"{path} absent (../shared/data is not part of this checkout)")
    with caplog.at_level(logging.WARNING):
        log = ingest([path])
    damaged = {k: s for k, s in log.ports.items() if s.damage() is not None}
    assert damaged, "these recordings have skipped bytes"
    for stats in damaged.values():
        told = [
            r.getMessage()
            for r in caplog.records
            if f"{stats.skipped_bytes:,} bytes skipped" in r.getMessage()
        ]
        assert len(told) == 1, (stats, caplog.text)
