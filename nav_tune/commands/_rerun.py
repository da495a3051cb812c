"""``--rerun RRD``, shared by the commands that write a Rerun recording (replay, smooth)."""

from __future__ import annotations

import argparse
from pathlib import Path

from nav_tune.estimation import ReplayResult
from nav_tune.log import Log

HELP = (
    "also write a Rerun recording (.rrd, open with `rerun FILE`): the flight in 3-D (truth or "
    "reference and the estimate, body frames, 3σ position ellipsoids, GPS fixes) and every "
    "sensor stream and innovation against the log's time"
)


def add_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rerun", type=Path, metavar="RRD", help=HELP)


def write(
    args: argparse.Namespace,
    log: Log,
    *,
    estimate: ReplayResult | None = None,
    reference: ReplayResult | None = None,
) -> None:
    """The recording of ``log`` with the command's result (see :mod:`nav_tune.reports.rerun`)
    to ``args.rerun``, named in the viewer by the log file and the command ("fig18.mcap
    replay")."""
    # rerun-sdk and pyarrow take a while to import, and only this option needs them.
    from nav_tune.reports.rerun import write_recording  # noqa: PLC0415

    name = f"{Path(args.log).name} {args.command}"
    write_recording(
        args.rerun, log=log, estimate=estimate, reference=reference, recording_name=name
    )
