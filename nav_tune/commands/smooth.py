"""``nav-tune smooth``: smooth a log with the GTSAM factor graph and write the reference."""

from __future__ import annotations

import argparse
import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from nav_tune import aiding
from nav_tune.commands import _rerun
from nav_tune.commands._inputs import add_log_arguments, load_inputs
from nav_tune.commands._text import say
from nav_tune.commands.replay import CONFIG_HELP
from nav_tune.commands.replay import render as render_replay
from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.smoother.config import resolve_smoother_config
from nav_tune.smoother.run import SmootherOutcome, run_smoother
from nav_tune.smoother.solve import Progress as ProgressCallback
from nav_tune.tuning.latency import with_time_offsets

INPUTS = ("log", "config")
OUTPUTS = ("output", "rerun")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, many=False)
    parser.add_argument(
        "--config",
        type=Path,
        help=CONFIG_HELP + "; its optional [smoother] section sets the smoother "
        "(a key it does not set: the smoother's default)",
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        help="reference MCAP to write (the estimate format: states, σ, residuals)",
    )
    _rerun.add_argument(parser)


@contextlib.contextmanager
def smoother_progress(enabled: bool) -> Iterator[ProgressCallback | None]:
    """A ``progress(description, done, total)`` drawing one bar on stderr (None: off)."""
    if not enabled:
        yield None
        return
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TimeElapsedColumn())  # fmt: skip
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("smooth", total=None)

        def update(description: str, done: int, total: int) -> None:
            bar.update(task, description=description, completed=done, total=total)

        yield update


def smoothed(
    log: Log, config: Path | None, progress: bool, *, time_offsets: bool = False
) -> SmootherOutcome:
    """:func:`~nav_tune.smoother.run.run_smoother` of ``log`` at ``config`` (its filter
    sections and ``[smoother]``) with a progress bar; ``time_offsets``: with the GPS
    time-offset variables calibrated, started from ``config``'s latencies (the smoother's
    latency estimate, :func:`~nav_tune.tuning.latency.with_time_offsets`)."""
    smoother = resolve_smoother_config(config)
    if time_offsets:
        smoother = with_time_offsets(smoother)
    with smoother_progress(progress) as bar:
        return run_smoother(log, config, progress=bar, smoother_config=smoother)


def run(args: argparse.Namespace) -> dict[str, Any]:
    log = load_inputs(args)
    outcome = smoothed(log, args.config, args.progress)
    result: dict[str, Any] = {"log": str(args.log), **outcome.summary}
    if args.output is not None:
        save_log(outcome.estimate_log(log), args.output)
        result["output"] = str(args.output)
    if args.rerun is not None:
        _rerun.write(args, log, reference=outcome.result)
        result["rerun"] = str(args.rerun)
    return result


def _calibration_rows(calibration: dict[str, Any]) -> list[tuple[str, str, str]]:
    rows = []
    if "gps_lever_arm_m" in calibration:
        value = ", ".join(f"{v:.3f}" for v in calibration["gps_lever_arm_m"])
        sigma = calibration.get("gps_lever_arm_sigma_m")
        shown = ", ".join(f"{s:.3f}" for s in sigma) if sigma else "–"
        rows.append(("GPS lever arm (m, body FRD)", value, shown))
    for name in aiding.NAMES:  # those with a calibrated time offset have a row
        key = f"{name}_time_offset_s"
        if key in calibration:
            sigma = calibration.get(f"{name}_time_offset_sigma_s")
            rows.append((
                f"{name.replace('_', ' ')} time offset (s; latency "
                f"{calibration[f'{name}_latency_s']:.4f})",
                f"{calibration[key]:.4f}",
                f"{sigma:.4f}" if sigma is not None else "–",
            ))  # fmt: skip
    return rows


def render(result: dict[str, Any], console: Console) -> None:
    say(
        console,
        f"smoother: {result['keyframes']:,} keyframes, {result['factors']:,} factors, "
        f"{result['solver']} solver, {result['iterations']} iterations, error "
        f"{result['initial_error']:.6g} → {result['final_error']:.6g}",
    )
    render_replay({**result, "engine": "smoother"}, console)
    rows = _calibration_rows(result.get("calibration") or {})
    if rows:
        table = Table(title="calibration", title_justify="left")
        for col in ("variable", "value", "1σ"):
            table.add_column(col, justify="left" if col == "variable" else "right")
        for row in rows:
            table.add_row(*row)
        console.print(table)
