"""Decoder throughput against widely used reference parsers, measured in one run.

* MAVLink: nav_tune's decoder as ingest runs it (``feed_columns``: C++ frame scan +
  CRC, the mapped messages decoded in bulk with NumPy into columns) against pymavlink's
  own ``MAVLink.parse_buffer`` on the same bytes (frames/s; every frame is a mapped
  message).
* NovAtel OEM4: nav_tune's decoder against pyubx2's ``UBXReader`` on a UBX
  NAV-PVT stream of similar size (no comparably used NovAtel parser exists
  on PyPI, so the reference is the same job for the other common receiver).
* The bare C++ scanners (frame boundaries + checksum only) for scale.
* A four-port raw capture like issue 18's (``nav-tune simulate --scenario mission
  --duration 300 --seed 3 --set radar.enabled=false``: 100 Hz MAVLink HIGHRES_IMU,
  5 Hz NovAtel BESTPOS + BESTVEL, 20 Hz HMR2300 binary, 10 Hz MaxBotix, each frame
  read in one to three reads by the simulated recorder; kept under build/bench/):
  ``ingest`` of it as a ratio to the flight's real time, and the time of each part
  (reading the capture's reads, each port's decoder fed its reads, the rest of
  ingest) from the same run.

Each figure is the best of ``--repeat`` runs. Prints a table and, with
``--json``, one JSON object.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import random
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink2
from pyubx2 import UBXMessage, UBXReader

from nav_tune import _native
from nav_tune.commands.simulate import simulate_capture
from nav_tune.parsers import registry
from nav_tune.parsers.base import Decoder
from nav_tune.parsers.capture import RawCapture
from nav_tune.parsers.ingest import ingest

CHUNK = 4096
CACHE = Path("build/bench")
FOUR_PORT_SEED = 3


def _best(fn: Callable[[], int], repeat: int) -> tuple[float, int]:
    best, frames = float("inf"), 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        frames = fn()
        best = min(best, time.perf_counter() - t0)
    return best, frames


def _nav_tune(protocol: str, data: bytes) -> Callable[[], int]:
    def run() -> int:
        dec: Decoder = registry.get(protocol).decoder()
        for i in range(0, len(data), CHUNK):
            dec.feed_columns(data[i : i + CHUNK], i)
        dec.finish_columns()
        return dec.stats.frames

    return run


def _pymavlink(data: bytes) -> Callable[[], int]:
    def run() -> int:
        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        n = 0
        for i in range(0, len(data), CHUNK):
            n += len(mav.parse_buffer(data[i : i + CHUNK]) or [])
        return n

    return run


def _pyubx2(data: bytes) -> Callable[[], int]:
    def run() -> int:
        reader = UBXReader(io.BytesIO(data), quitonerror=0)
        return sum(1 for _ in reader)

    return run


def _mavlink_stream(n: int) -> bytes:
    spec = registry.get("mavlink")
    records = spec.example_records(random.Random(1), 64)
    return b"".join(spec.encode(records[i % len(records)]) for i in range(n))


def _novatel_stream(n: int) -> bytes:
    spec = registry.get("novatel-oem")
    records = spec.example_records(random.Random(1), 64)
    return b"".join(spec.encode(records[i % len(records)]) for i in range(n))


def _ubx_stream(size: int) -> bytes:
    msg = UBXMessage("NAV", "NAV-PVT", 0, iTOW=1000, lat=35.7, lon=138.39, fixType=3, numSV=12)
    frame = msg.serialize()
    return frame * (size // len(frame))


def four_port_capture(duration_s: float) -> Path:
    """The simulated four-port capture (module docstring), made once and kept in build/bench/."""
    path = CACHE / f"four_port_{duration_s:g}s_capture.mcap"
    if not path.exists():
        CACHE.mkdir(parents=True, exist_ok=True)
        settings = {"radar.enabled": False}
        simulate_capture(
            "mission", path, duration_s=duration_s, seed=FOUR_PORT_SEED, settings=settings
        )
    return path


def _port_reads(path: Path) -> tuple[float, dict[str, tuple[str, dict[str, str], list[Any]]]]:
    """Seconds to read every read of the capture, and each port's (protocol, options, reads)."""
    t0 = time.perf_counter()
    cap = RawCapture(path)
    ports: dict[str, tuple[str, dict[str, str], list[Any]]] = {
        p.name: (p.protocol, p.metadata, []) for p in cap.ports
    }
    for port, t_ns, data in cap.chunks():
        ports[port.name][2].append((t_ns, data))
    return time.perf_counter() - t0, ports


def _decode_port(protocol: str, options: dict[str, str], reads: list[Any]) -> Callable[[], int]:
    def run() -> int:
        dec = registry.get(protocol).decoder(options)
        for t_ns, data in reads:
            dec.feed_columns(data, t_ns)
        dec.finish_columns()
        return dec.stats.frames

    return run


def ingest_speed(duration_s: float, repeat: int) -> dict[str, Any]:
    """``ingest`` of the four-port capture against real time, and where its time goes (s);
    every figure the best of ``repeat`` runs in this one process."""
    path = four_port_capture(duration_s)
    ingest([path])  # warm-up: imports, registry
    whole, _ = _best(lambda: len(ingest([path]).streams), repeat)
    read = min(_port_reads(path)[0] for _ in range(repeat))
    _, ports = _port_reads(path)
    parts: dict[str, Any] = {"read the capture's reads": {"s": read}}
    for name, (protocol, options, reads) in ports.items():
        seconds, frames = _best(_decode_port(protocol, options, reads), repeat)
        parts[f"decode {name} ({protocol})"] = {
            "s": seconds,
            "frames": frames,
            "reads": len(reads),
            "frames_per_s": frames / seconds,
        }
    rest = whole - sum(p["s"] for p in parts.values())
    parts["rest of ingest (/truth, records -> streams)"] = {"s": rest}
    return {
        "capture": str(path),
        "capture_bytes": path.stat().st_size,
        "flight_s": duration_s,
        "ingest_s": whole,
        "x_real_time": duration_s / whole,
        "parts": parts,
    }


def _print_ingest(speed: dict[str, Any]) -> None:
    print(
        f"four-port capture ({speed['flight_s']:g} s flight, {speed['capture_bytes']:,} bytes): "
        f"ingest {speed['ingest_s']:.2f} s = {speed['x_real_time']:.0f}x real time"
    )
    for name, part in speed["parts"].items():
        extra = ""
        if "frames" in part:
            extra = f"  {part['frames']:6d} frames in {part['reads']:6d} reads, {part['frames_per_s']:9.0f} frames/s"
        share = part["s"] / speed["ingest_s"]
        print(f"  {name:44s} {part['s']:7.3f} s {share:6.1%}{extra}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=60_000, help="frames per test stream")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--flight", type=float, default=300.0, help="four-port capture's flight duration, s"
    )
    args = parser.parse_args()

    mav = _mavlink_stream(args.frames)
    nov = _novatel_stream(args.frames)
    ubx = _ubx_stream(len(nov))
    table = _native.MavlinkCrcTable()
    for msgid, cls in mavlink2.mavlink_map.items():
        table.set(msgid, cls.crc_extra)
    cases = {
        "mavlink: nav_tune": (mav, _nav_tune("mavlink", mav)),
        "mavlink: pymavlink parse_buffer": (mav, _pymavlink(mav)),
        "novatel: nav_tune": (nov, _nav_tune("novatel-oem", nov)),
        "ubx: pyubx2 UBXReader (reference)": (ubx, _pyubx2(ubx)),
        "scan only: mavlink (C++)": (mav, lambda: len(_native.scan_mavlink(mav, table, True)[0])),
        "scan only: novatel (C++)": (nov, lambda: len(_native.scan_novatel(nov, True)[0])),
    }
    results = {}
    for name, (data, fn) in cases.items():
        seconds, frames = _best(fn, args.repeat)
        results[name] = {
            "MB_per_s": len(data) / seconds / 1e6,
            "frames_per_s": frames / seconds,
            "frames": frames,
        }
    ratios = {
        "mavlink nav_tune / pymavlink": results["mavlink: nav_tune"]["frames_per_s"]
        / results["mavlink: pymavlink parse_buffer"]["frames_per_s"],
        "novatel nav_tune / pyubx2 (MB/s)": results["novatel: nav_tune"]["MB_per_s"]
        / results["ubx: pyubx2 UBXReader (reference)"]["MB_per_s"],
    }
    speed = ingest_speed(args.flight, args.repeat)
    machine = f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, Python {platform.python_version()}"
    if args.json:
        out = {"machine": machine, "results": results, "ratios": ratios, "ingest": speed}
        print(json.dumps(out, indent=1))
        return
    print(f"machine: {machine}")
    print(f"{'case':40s} {'MB/s':>9s} {'frames/s':>12s} {'frames':>8s}")
    for name, r in results.items():
        print(f"{name:40s} {r['MB_per_s']:9.2f} {r['frames_per_s']:12.0f} {r['frames']:8d}")
    for name, ratio in ratios.items():
        print(f"ratio {name}: {ratio:.2f}x")
    _print_ingest(speed)


if __name__ == "__main__":
    main()
