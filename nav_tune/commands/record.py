"""``nav-tune record``: record live ports into a raw-capture MCAP (DESIGN.md's profile).

``nav-tune record --port imu=/dev/ttyUSB0:921600:mavlink --port gps=tcp://192.0.2.1:3001:novatel-oem
[--vehicle facts.toml] [--split 10min] [--duration S] -o flight.mcap`` reads every port in
a thread of its own and writes each read as it returned, stamped with the host clock,
until ``--duration`` has passed or SIGINT/SIGTERM stops it (a clean stop: the file is
finished). The file is readable at any moment, losing at most the last second
(:mod:`nav_tune.parsers.recording`). On a terminal a status line per port shows its
bytes, frames, CRC errors and rates, decoded on the fly by the port's own decoder.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from nav_tune.commands._signals import stop_on_signals
from nav_tune.commands._text import say
from nav_tune.errors import NavTuneError
from nav_tune.parsers import registry
from nav_tune.parsers.ports import SENSORS, check_unique, parse_record_port
from nav_tune.parsers.recording import PortStatus, parse_duration, record
from nav_tune.schema import read_toml

INPUTS = ("vehicle",)
OUTPUTS = ("output",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    protocols = ", ".join(sorted(registry.protocols()))
    parser.add_argument(
        "--port",
        dest="ports",
        action="append",
        required=True,
        metavar="NAME=WHERE",
        help="a port to record, repeatable: NAME=DEVICE:BAUD:PROTOCOL (a serial port), "
        "NAME=udp://HOST:PORT:PROTOCOL (receive datagrams there) or "
        "NAME=tcp://HOST:PORT:PROTOCOL (connect there), optionally followed by ,KEY=VALUE "
        "channel metadata (sensor=radar, range_unit=cm, …); the sensor defaults to NAME when "
        f"it is one of {', '.join(SENSORS)}, else to the protocol's first. "
        f"PROTOCOL is one of: {protocols}",
    )
    parser.add_argument(
        "--vehicle",
        type=Path,
        metavar="FACTS.toml",
        help="vehicle facts for the capture's 'vehicle' record: top-level keys as "
        "nav_tune.vehicle names them (gps_antenna_position_m = [x, y, z], origin = {lat_deg = …, "
        "lon_deg = …, height_m = …}, …), SI units",
    )
    parser.add_argument(
        "--split",
        metavar="DURATION",
        help="start a new file every DURATION of host time (600, 90s, 10min, 2h): "
        "OUTPUT-001.mcap, OUTPUT-002.mcap, …; no read is lost between two, and a silent "
        "period makes no empty file (the next read starts the next one)",
    )
    parser.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: at SIGINT)"
    )
    parser.add_argument("-o", "--output", type=Path, required=True, help="raw-capture MCAP")


def _vehicle(path: Path | None) -> dict[str, Any]:
    """The facts of a ``--vehicle`` TOML file (JSON-compatible values, as the record holds)."""
    if path is None:
        return {}
    facts = read_toml(path)
    try:
        json.dumps(facts)
    except (TypeError, ValueError) as exc:
        raise NavTuneError(
            f"{path}: a vehicle fact must be a number, text, list or table ({exc})"
        ) from None
    return facts


class StatusLines:
    """The status lines on stderr: per port bytes, frames, CRC errors and rates."""

    def __init__(self, live: Live) -> None:
        self.live = live
        self._last: tuple[float, dict[str, PortStatus]] | None = None

    def __call__(self, ports: list[PortStatus], elapsed_s: float) -> None:
        last = self._last
        dt = elapsed_s - last[0] if last is not None else 0.0
        lines = [Text(f"recording {elapsed_s:,.0f} s", style="bold")]
        for p in ports:
            before = last[1].get(p.name) if last is not None else None
            rate = ""
            if before is not None and dt > 0:
                rate = (
                    f", {(p.stats.bytes - before.stats.bytes) / dt:,.0f} B/s, "
                    f"{(p.stats.frames - before.stats.frames) / dt:,.1f} frames/s"
                )
            lost = f", LOST: {p.lost}" if p.lost else ""
            dropped = (
                f", {p.dropped_reads:,} reads DROPPED (disk behind)" if p.dropped_reads else ""
            )
            lines.append(
                Text(
                    f"{p.name} ({p.stats.protocol}): {p.stats.bytes:,} B, {p.stats.frames:,} "
                    f"frames, {p.stats.crc_errors:,} CRC errors{rate}{lost}{dropped}"
                )
            )
        self.live.update(Group(*lines), refresh=True)
        self._last = (elapsed_s, {p.name: p for p in ports})


def _started(ports: list[str]) -> Callable[[list[Path]], None]:
    def say_started(files: list[Path]) -> None:
        # On stderr whatever --json says: a script (or a test) waits for it before it
        # feeds the ports, as a pyserial open drops what the port held before.
        print(
            f"nav-tune record: recording {', '.join(ports)} into {files[0]}; "
            "SIGINT or SIGTERM stops",
            file=sys.stderr,
            flush=True,
        )

    return say_started


def run(args: argparse.Namespace) -> dict[str, Any]:
    ports = [parse_record_port(spec) for spec in args.ports]
    check_unique([p.name for p in ports])
    if args.duration is not None and not args.duration > 0:
        raise NavTuneError(f"--duration must be more than 0 s, got {args.duration}")
    split_s = None if args.split is None else parse_duration(args.split, "--split")
    vehicle = _vehicle(args.vehicle)
    live = (
        Live(console=Console(stderr=True), transient=True, auto_refresh=False)
        if args.progress
        else contextlib.nullcontext()
    )
    with stop_on_signals() as stop, live:
        status = StatusLines(live) if isinstance(live, Live) else None
        return record(
            ports,
            args.output,
            vehicle=vehicle,
            duration_s=args.duration,
            split_s=split_s,
            stop=stop,
            status=status,
            started=_started([p.name for p in ports]),
        )


def render(result: dict[str, Any], console: Console) -> None:
    table = Table(title=f"recorded {result['duration_s']:.1f} s", title_justify="left")
    columns = ("port", "protocol", "device", "reads", "bytes", "frames", "crc errors", "skipped")
    for col in columns:
        table.add_column(col, justify="left" if col in columns[:3] else "right")
    for name, p in result["ports"].items():
        table.add_row(
            name,
            p["protocol"],
            p["device"],
            str(p["reads"]),
            str(p["bytes"]),
            str(p["frames"]),
            str(p["crc_errors"]),
            str(p["skipped_bytes"]),
        )
    console.print(table)
    for name, p in result["ports"].items():
        for o in p["outages"]:
            back = "not back" if o["back_s"] is None else f"back at t = {o['back_s']:.1f} s"
            say(console, f"port {name} gone at t = {o['at_s']:.1f} s ({o['reason']}), {back}")
    say(console, f"stopped by {result['stopped_by']}; wrote {', '.join(result['files'])}")
