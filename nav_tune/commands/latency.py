"""``nav-tune latency``: the GPS position and velocity latencies of a log, three ways."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from nav_tune.commands._inputs import add_log_arguments, load_inputs
from nav_tune.commands._text import say
from nav_tune.commands.replay import CONFIG_HELP
from nav_tune.progress import progress_bar
from nav_tune.tuning.latency import JSON_NAMES
from nav_tune.tuning.run import run_latency

INPUTS = ("log", "config")
OUTPUTS: tuple[str, ...] = ()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, many=False)
    parser.add_argument("--config", type=Path, help=CONFIG_HELP + "; the fit starts from it")
    parser.add_argument(
        "--no-smoother",
        action="store_true",
        help="skip the smoother's time-offset estimate (the slowest of the three)",
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    log = load_inputs(args)
    with progress_bar("latency (replays)", None, args.progress) as bar:
        _, latency = run_latency(log, args.config, progress=bar, smoother=not args.no_smoother)
    return {"log": str(args.log), **latency.to_json()}


def _ms(x: Any) -> str:
    return "–" if x is None else f"{1000.0 * float(x):.1f}"


def render(result: dict[str, Any], console: Console) -> None:
    table = Table(title="GPS latency (ms)", title_justify="left")
    for col in ("method", "position", "95 %", "velocity", "95 %"):
        table.add_column(col, justify="left" if col == "method" else "right")
    names = list(JSON_NAMES.values())
    for method, found in result["methods"].items():
        cells = []
        for name in names:
            p = found.get(name)
            if p is None:
                cells += ["–", ""]
                continue
            excited = "" if p["excited"] else " (not excited)"
            cells += [_ms(p["value"]) + excited, f"[{_ms(p['ci95'][0])}, {_ms(p['ci95'][1])}]"]
        table.add_row(method, *cells)
    console.print(table)
    verdict = "agree" if result["agree"] else "do not agree"
    say(
        console, f"{result['log']}: the methods {verdict}; the likelihood's values are the estimate"
    )
