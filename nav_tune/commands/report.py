"""``nav-tune report``: one self-contained HTML file of a log, its estimates and its tuning."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.text import Text

from nav_tune.commands import _rerun
from nav_tune.commands._inputs import add_log_arguments, load_inputs
from nav_tune.commands._text import say
from nav_tune.commands.replay import CONFIG_HELP, replayed
from nav_tune.commands.smooth import smoothed
from nav_tune.errors import NavTuneError
from nav_tune.estimatefile import result_from_log
from nav_tune.log import Log
from nav_tune.logfile import load_log
from nav_tune.reports import write_report
from nav_tune.reports.data import check_estimate_of
from nav_tune.tuning.export import read_tuned
from nav_tune.tuning.run import sidecar_path

INPUTS = ("log", "estimate", "reference", "tuned", "config")
OUTPUTS = ("output", "rerun")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, many=False)
    parser.add_argument(
        "--estimate",
        type=Path,
        metavar="MCAP",
        help="the replay's estimate file (nav-tune replay -o); default: replay the log now",
    )
    parser.add_argument(
        "--reference",
        type=Path,
        metavar="MCAP",
        help="the smoother's reference file (nav-tune smooth -o); default: smooth the log now "
        "(with --tuned: at the tuned configuration, its GPS time offsets calibrated: the "
        "smoother's latency estimate)",
    )
    parser.add_argument(
        "--no-reference",
        action="store_true",
        help="no smoother reference (a report of the replay alone)",
    )
    parser.add_argument(
        "--tuned",
        type=Path,
        metavar="TOML",
        help="a tuned configuration (nav-tune tune -o): replayed beside the input "
        "configuration; its TOML.tune.json beside it gives the tuning curves",
    )
    parser.add_argument("--config", type=Path, help=CONFIG_HELP + " (the replay's and smoother's)")
    parser.add_argument(
        "-o", "--output", type=Path, required=True, metavar="HTML", help="report to write"
    )
    _rerun.add_argument(parser)


def _load(path: Path, what: str, log: Log) -> Log:
    if not path.is_file():
        raise NavTuneError(f"{what} {path} does not exist")
    estimate = load_log(path)
    check_estimate_of(log, estimate, f"{what} {path}")
    return estimate


def _sidecar(tuned: Path) -> dict[str, Any] | None:
    path = sidecar_path(tuned)
    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise NavTuneError(f"cannot read the tune result {path}: {exc}") from exc
    if not isinstance(value, dict):
        raise NavTuneError(f"the tune result {path} is not a JSON object")
    return value


def _replay(log: Log, config: Path | None, label: str, progress: bool) -> Log:
    return replayed(log, config, progress, label=label).estimate_log(log)


def _reference(log: Log, config: Path | None, tuned: Path | None, progress: bool) -> Log:
    """The smoother's reference: at the tuned configuration when one is given, its GPS
    time offsets calibrated from the tuned latencies (the third latency estimate beside the
    likelihood's and the cross-correlation's), else at ``config``."""
    if tuned is None:
        return smoothed(log, config, progress).estimate_log(log)
    return smoothed(log, tuned, progress, time_offsets=True).estimate_log(log)


def run(args: argparse.Namespace) -> dict[str, Any]:
    for what, path in (("--tuned", args.tuned), ("--config", args.config)):
        if path is not None and not path.is_file():
            raise NavTuneError(f"{what} {path} does not exist")
    if args.no_reference and args.reference is not None:
        raise NavTuneError("give --reference or --no-reference, not both")
    log = load_inputs(args)
    if args.estimate is not None:
        estimate = _load(args.estimate, "--estimate", log)
    else:
        estimate = _replay(log, args.config, "replay", args.progress)
    reference = None
    if args.reference is not None:
        reference = _load(args.reference, "--reference", log)
    elif not args.no_reference:
        reference = _reference(log, args.config, args.tuned, args.progress)
    tuned_config = tuned_estimate = tune = None
    if args.tuned is not None:
        tuned_config = read_tuned(args.tuned)
        tuned_estimate = _replay(log, args.tuned, "replay (tuned)", args.progress)
        tune = _sidecar(args.tuned)
    numbers = write_report(
        args.output, log, estimate, log_name=Path(args.log).name, reference=reference,
        tuned_estimate=tuned_estimate, tune=tune, tuned_config=tuned_config,
        tuned_name=args.tuned.name if args.tuned is not None else "",
    )  # fmt: skip
    result = {**numbers, "output": str(args.output)}
    if args.rerun is not None:
        _rerun.write(
            args, log, estimate=result_from_log(estimate),
            reference=result_from_log(reference) if reference is not None else None,
        )  # fmt: skip
        result["rerun"] = str(args.rerun)
    return result


def render(result: dict[str, Any], console: Console) -> None:
    verdict = result["overview"]["verdict"]
    say(console, f"{result['overview']['log']}: {verdict}")
    for warning in result["warnings"]:
        if warning != verdict:  # said already
            say(console, Text.assemble(("warning:", "yellow"), f" {warning}"))
    say(console, f"wrote {result['output']}")
    if "rerun" in result:
        say(console, f"wrote {result['rerun']}")
