"""``nav-tune ingest``: decode inputs into a normalized-log MCAP."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console

from nav_tune.commands._inputs import add_log_arguments, load_inputs
from nav_tune.commands._text import say
from nav_tune.commands.info import render as render_info
from nav_tune.commands.info import summarize
from nav_tune.logfile import save_log

INPUTS = ("inputs",)
OUTPUTS = ("output",)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, many=True)
    parser.add_argument(
        "-o", "--output", required=True, type=Path, help="normalized-log MCAP to write"
    )


def run(args: argparse.Namespace) -> dict[str, Any]:
    log = load_inputs(args)
    save_log(log, args.output)
    return {"output": str(args.output), **summarize(log)}


def render(result: dict[str, Any], console: Console) -> None:
    render_info(result, console)
    say(console, f"wrote {result['output']}")
