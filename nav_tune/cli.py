"""The ``nav-tune`` command line.

Each subcommand is a module of :mod:`nav_tune.commands` with ``NAME``,
``HELP``, ``add_arguments(parser)``, ``run(args) -> dict`` (the JSON result)
and ``render(result, console)`` (the human-readable form). The framework here
gives every command ``--json`` (exactly one JSON object on stdout; text and
progress on stderr) and the exit codes: 0 success, 2 user error (one line on
stderr, no traceback), 1 internal error.
"""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import math
import os
import sys
import traceback
from collections.abc import Sequence
from types import ModuleType
from typing import Any, NoReturn

from rich.console import Console

from nav_tune import __version__
from nav_tune.errors import NavTuneError

COMMAND_MODULES = (
    "nav_tune.commands.ingest",
    "nav_tune.commands.info",
    "nav_tune.commands.replay",
    "nav_tune.commands.simulate",
    "nav_tune.commands.smooth",
)

EXIT_OK, EXIT_INTERNAL, EXIT_USER = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (exit code 2, as every user error)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER, f"{self.prog}: error: {message}\n")


def _json_safe(value: Any) -> Any:
    """NaN/inf become null: the output must be strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _commands() -> list[ModuleType]:
    return [importlib.import_module(m) for m in COMMAND_MODULES]


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="nav-tune", description="UAV flight-log analysis and navigation-filter tuning."
    )
    parser.add_argument("--version", action="version", version=f"nav_tune {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in _commands():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
        p.add_argument("-q", "--quiet", action="store_true", help="no progress bar or warnings")
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nav-tune`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.ERROR if args.quiet else logging.WARNING,
        format="nav-tune: warning: %(message)s",
        stream=sys.stderr,
    )
    args.progress = not args.quiet and sys.stderr.isatty()
    module: ModuleType = args._module
    try:
        result = module.run(args)
        if args.json:
            sys.stdout.write(json.dumps(_json_safe(result), sort_keys=True) + "\n")
        else:
            # Off a terminal (pipes, CI logs) rich would wrap tables at 80 columns.
            width = None if sys.stdout.isatty() else 160
            module.render(result, Console(highlight=False, width=width))
    except NavTuneError as exc:
        print(f"nav-tune {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USER
    except KeyboardInterrupt:
        print("nav-tune: interrupted", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception as exc:
        if os.environ.get("NAV_TUNE_DEBUG"):
            traceback.print_exc()
        print(
            f"nav-tune {args.command}: internal error: {type(exc).__name__}: {exc} "
            "(set NAV_TUNE_DEBUG=1 for the traceback)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
