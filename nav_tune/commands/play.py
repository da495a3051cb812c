"""``nav-tune play``: a raw capture's ports written back to live ports with their timing.

``nav-tune play CAPTURE --port imu=/dev/pts/7 --port gps=tcp://127.0.0.1:3001 [--speed 1.0]
[--loop]`` writes each named port's recorded reads, unmodified, to a serial port or pty,
a UDP destination, the client of a TCP server it opens or a pseudo-terminal pair it makes
(``--port imu=pty``: the slave's path is printed on stderr), at ``--speed`` × the recorded
timing, so that flight code or a ground station can be fed a recorded or simulated
flight (hardware in the loop). It ends when the capture does (with ``--loop``, at
SIGINT/SIGTERM) and reports how late the writes were: p50, p99 and max
(:mod:`nav_tune.parsers.playback`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from nav_tune.commands._signals import stop_on_signals
from nav_tune.commands._text import say
from nav_tune.parsers.playback import play
from nav_tune.parsers.ports import Endpoint, check_unique, parse_play_port

INPUTS = ("capture",)
OUTPUTS: tuple[str, ...] = ()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("capture", type=Path, metavar="CAPTURE", help="raw-capture MCAP to play")
    parser.add_argument(
        "--port",
        dest="ports",
        action="append",
        required=True,
        metavar="NAME=WHERE",
        help="where to write the capture's port NAME, repeatable: NAME=DEVICE[:BAUD] (a serial "
        "port or pty; the baud defaults to the recorded one), NAME=udp://HOST:PORT (one "
        "datagram per recorded read), NAME=tcp://HOST:PORT (listen there; play starts when "
        "every TCP port has its client) or NAME=pty (a new pseudo-terminal pair: its slave "
        "path is printed; play starts when a program has it open)",
    )
    parser.add_argument(
        "--speed", type=float, default=1.0, help="times the recorded rate (default 1.0)"
    )
    parser.add_argument("--loop", action="store_true", help="start again at the end, until stopped")


def _waiting(name: str, endpoint: Endpoint) -> None:
    if endpoint.kind == "pty":
        where = f"pty {endpoint}: waiting for a program to open it"
    else:
        where = f"waiting for a client on {endpoint}"
    print(f"nav-tune play: port {name}: {where}", file=sys.stderr)
    sys.stderr.flush()


def run(args: argparse.Namespace) -> dict[str, Any]:
    targets = [parse_play_port(spec) for spec in args.ports]
    check_unique([name for name, _ in targets])
    with stop_on_signals() as stop:
        return play(
            args.capture,
            dict(targets),
            speed=args.speed,
            loop=args.loop,
            stop=stop,
            waiting=_waiting,
        )


def _ms(value: float | None) -> str:
    return "" if value is None else f"{value:.3f}"


def render(result: dict[str, Any], console: Console) -> None:
    table = Table(
        title=f"played {result['capture']} at ×{result['speed']:g} in {result['duration_s']:.1f} s",
        title_justify="left",
    )
    columns = ("port", "target", "written", "bytes", "late p50 ms", "late p99 ms", "late max ms")
    for col in columns:
        table.add_column(col, justify="left" if col in columns[:2] else "right")
    for name, p in result["ports"].items():
        late = p["lateness_ms"]
        table.add_row(
            name,
            p["target"],
            f"{p['written']}/{p['reads']}",
            str(p["bytes"]),
            _ms(late["p50"]),
            _ms(late["p99"]),
            _ms(late["max"]),
        )
    console.print(table)
    for name, p in result["ports"].items():
        if p["lost"]:
            say(console, f"port {name} was lost: {p['lost']}")
    late = result["lateness_ms"]
    say(
        console,
        f"lateness over all ports: p50 {_ms(late['p50'])} ms, p99 {_ms(late['p99'])} ms, "
        f"max {_ms(late['max'])} ms" + ("" if result["complete"] else " (stopped before the end)"),
    )
