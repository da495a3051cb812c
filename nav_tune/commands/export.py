"""``nav-tune export``: a tuned configuration as TOML, a C++ header, or PX4/ArduPilot parameters."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.text import Text

from nav_tune.atomic import atomic_output
from nav_tune.commands._text import say
from nav_tune.errors import NavTuneError
from nav_tune.log import Log
from nav_tune.tuning.export import FORMATS, SUFFIXES, Export, TunedConfig, export, read_tuned

INPUTS = ("tuned", "log")
OUTPUTS = ("output",)

logger = logging.getLogger(__name__)

VERSION_HELP = (
    "autopilot firmware the parameter names are for (px4, ardupilot; e.g. 4.5.7: ArduPilot "
    "before 4.6 names GPS_DELAY_MS, GPS_POS1_X, from 4.6 GPS1_DELAY_MS, GPS1_POS_X; PX4 from "
    "1.18 SENS_GPS0_DELAY, SENS_GPS0_OFFX for EKF2_GPS_DELAY, EKF2_GPS_POS_X); default "
    "ArduPilot 4.6, PX4 1.17"
)
FIELD_HELP = (
    "the site's horizontal magnetic field, gauss: exports the 3-axis field noise "
    "(EKF2_MAG_NOISE, EK3_MAG_M_NSE) as heading σ × field (left out without it)"
)


def add_export_options(parser: argparse.ArgumentParser) -> None:
    """The options ``export`` and ``tune --export`` share."""
    parser.add_argument("--autopilot-version", metavar="V", help=VERSION_HELP)
    parser.add_argument(
        "--include-defaults",
        action="store_true",
        help="also export parameters that hold only nav_tune's defaults (left out otherwise: "
        "a default says nothing about this vehicle)",
    )
    parser.add_argument(
        "--include-unexcited",
        action="store_true",
        help="also export parameters only values the flight did not excite inform, at the "
        "fit's prior (left out otherwise, and listed in the file)",
    )
    parser.add_argument(
        "--mag-horizontal-gauss", type=float, metavar="H", help=FIELD_HELP, default=None
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "tuned", type=Path, metavar="TUNED", help="tuned configuration (TOML, as tune -o writes)"
    )
    parser.add_argument("--format", choices=FORMATS, required=True, help="what to write")
    parser.add_argument(
        "-o", "--output", type=Path, metavar="FILE", help="file to write (default: stdout)"
    )
    parser.add_argument(
        "--log",
        type=Path,
        metavar="LOG",
        help="the flight the tuning came from (an autopilot log or normalized-log MCAP): the "
        "compass parameters are the fit composed with the calibration its field already had "
        "(COMPASS_OFS/DIA/ODI, CAL_MAG0_*); without it the fit is exported as is, said in the file",
    )
    add_export_options(parser)


def check_field(value: float | None) -> float | None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise NavTuneError(f"--mag-horizontal-gauss: expected a positive number, got {value}")
    return value


def export_from(
    tuned: TunedConfig,
    fmt: str,
    args: argparse.Namespace,
    version: str | None = None,
    log: Log | None = None,
) -> Export:
    """``tuned`` exported as ``fmt`` with the shared options of ``args`` (``version``: the
    autopilot version when ``--autopilot-version`` gives none; ``log``: the flight, whose
    compass calibration the compass parameters are composed with)."""
    return export(
        tuned,
        fmt,
        autopilot_version=args.autopilot_version or version,
        include_defaults=args.include_defaults,
        include_unexcited=args.include_unexcited,
        mag_horizontal_gauss=check_field(args.mag_horizontal_gauss),
        log=log,
    )


def _flight(path: Path) -> Log:
    """The --log: decoded as ``tune`` decodes its LOG (format recognised by content)."""
    from nav_tune.parsers.ingest import ingest  # noqa: PLC0415 - the parsers: not for --help

    return ingest([path])


def write_export(result: Export, path: Path) -> None:
    """Write an export atomically (temp file + rename)."""
    with atomic_output(path) as f:
        f.write(result.text.encode("utf-8"))


def export_path(tuned_toml: Path, fmt: str) -> Path:
    """Where ``tune -o tuned.toml --export FMT`` writes: next to it, ``tuned.px4.params``,
    ``tuned.ardupilot.param``, ``tuned.hpp``."""
    return tuned_toml.with_name(tuned_toml.stem + SUFFIXES[fmt])


def run(args: argparse.Namespace) -> dict[str, Any]:
    tuned = read_tuned(args.tuned)
    log = _flight(args.log) if args.log is not None else None
    result = export_from(tuned, args.format, args, log=log)
    for warning in result.warnings:
        logger.warning("%s", warning)
    out: dict[str, Any] = {"tuned": str(args.tuned), **result.summary()}
    if args.output is not None:
        write_export(result, args.output)
        out["output"] = str(args.output)
    elif not args.json:
        sys.stdout.write(result.text)
    else:
        out["text"] = result.text
    return out


def render(result: dict[str, Any], console: Console) -> None:
    if "output" not in result:
        return  # the file went to stdout
    n = len(result["parameters"])
    what = f"{n} parameters" if result["format"] in ("px4", "ardupilot") else result["format"]
    left = len(result["left_out"])
    extra = f", {left} left out (listed in the file)" if left else ""
    say(console, Text(f"wrote {result['output']} ({what}{extra})"))
