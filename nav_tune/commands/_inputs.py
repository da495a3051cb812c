"""Arguments shared by every command that takes a log.

The help texts list the input formats and protocol names the parsers
register (never a copy kept by hand).
"""

from __future__ import annotations

import argparse

from nav_tune.log import Log
from nav_tune.parsers import logformats, registry
from nav_tune.parsers.detect import InputFormat
from nav_tune.parsers.ingest import DEFAULT_BAUD, ingest


def input_formats_help() -> str:
    """The kinds of file a log argument may be, with every registered autopilot log format."""
    labels = ", ".join(spec.label or spec.description for spec in logformats.formats().values())
    kinds = [
        f"{fmt.value} ({labels})" if fmt is InputFormat.AUTOPILOT_LOG else fmt.value
        for fmt in InputFormat
    ]
    return ", ".join(kinds[:-1]) + f" or {kinds[-1]}; recognised by content, not by name"


def protocols_help() -> str:
    """The ``--protocol`` help: every registered protocol name."""
    names = ", ".join(sorted(registry.protocols()))
    return (
        f"protocol of plain capture files and packet captures, one of: {names} "
        "(default: detected from the first bytes)"
    )


def add_log_arguments(parser: argparse.ArgumentParser, many: bool) -> None:
    """LOG argument(s) and the options for plain capture files."""
    parser.add_argument(
        "inputs" if many else "log",
        nargs="+" if many else None,
        metavar="INPUT" if many else "LOG",
        help=input_formats_help() + (" (several are merged)" if many else ""),
    )
    parser.add_argument("--protocol", metavar="NAME", help=protocols_help())
    parser.add_argument(
        "--sensor", help="sensor a plain capture carries (imu, gps, mag, sonar, radar)"
    )
    parser.add_argument(
        "--port-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="decoder option for plain captures, as raw-capture channel metadata gives it "
        "(e.g. range_unit=cm, imu_rate_hz=100); repeatable",
    )
    parser.add_argument(
        "--baud",
        type=int,
        default=DEFAULT_BAUD,
        help=f"line rate that times a plain capture's bytes (default {DEFAULT_BAUD})",
    )


def load_inputs(args: argparse.Namespace) -> Log:
    """The log named by the command's arguments, decoded as needed."""
    from nav_tune.parsers import ports  # noqa: PLC0415 - pyserial: not for --help

    inputs = args.inputs if hasattr(args, "inputs") else [args.log]
    return ingest(
        inputs,
        protocol=args.protocol,
        sensor=args.sensor,
        baud=args.baud,
        progress=args.progress,
        port_options=ports.key_values(args.port_option, "--port-option"),
    )
