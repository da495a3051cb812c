"""The ``nav-tune`` command line.

Each subcommand is a module of :mod:`nav_tune.commands`, listed with its
one-line help in :data:`COMMANDS`, with ``INPUTS`` and ``OUTPUTS`` (the names
of the arguments that hold the files it reads and writes),
``add_arguments(parser)``, ``run(args) -> dict`` (the JSON result) and
``render(result, console)`` (the human-readable form). A command's module,
which imports its whole stage (numpy, scipy, gtsam, the parsers, the C++
extension), is imported only when that command is parsed
(:class:`_CommandParser`): ``--help`` and ``--version`` import none of them.

The framework here gives every command ``--json`` (exactly one JSON object on
stdout; text and progress on stderr), checks every output path before the
command starts (:func:`check_paths`), and sets the exit codes: 0 success,
2 user error (one line on stderr, no traceback), 1 internal error.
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
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, Final, NoReturn

from nav_tune import __version__
from nav_tune.atomic import check_output_path
from nav_tune.errors import NavTuneError

# name → one-line help. The help is kept here, not in the command's module, so that
# listing the commands imports none of them.
COMMANDS: Final = {
    "demo": "the whole product on a simulated flight: simulate, replay, smooth, tune, compare",
    "export": "a tuned configuration as TOML, a C++ header, or PX4/ArduPilot parameter files",
    "ingest": "decode raw captures and logs into a normalized-log MCAP",
    "info": "list the streams, rates, ports and vehicle facts of a log or capture",
    "latency": "GPS position and velocity latency three ways (likelihood, smoother, xcorr)",
    "play": "play a raw capture's ports into serial ports, ptys or UDP/TCP with their timing",
    "record": "record live serial ports and UDP/TCP streams into a raw-capture MCAP",
    "replay": "replay a log through the EKF: estimate, innovations, errors against truth/onboard",
    "report": "one self-contained HTML report of a log: trajectory, per-sensor health, tuning",
    "simulate": "simulate a flight and its sensors into a raw-capture MCAP",
    "smooth": "smooth a log with the GTSAM factor graph: reference trajectory, σ, residuals, errors",
    "tune": "fit noise, latencies and lever arms to a log, with intervals; write the tuned TOML",
}

EXIT_OK, EXIT_INTERNAL, EXIT_USER = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (exit code 2, as every user error)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_USER, f"{self.prog}: error: {message}\n")


class _CommandParser(_Parser):
    """A subcommand's parser that imports its command and adds its arguments when first used.

    A command's module imports its stage, which takes seconds (scipy, gtsam, every
    parser for the help texts that list them): only the command that runs, or whose
    ``--help`` is asked for, pays for that.
    """

    command: str | None = None

    def _ensure_populated(self) -> None:
        if self.command is not None:
            name, self.command = self.command, None
            module = command_module(name)
            self.add_argument("--json", action="store_true", help="print one JSON object on stdout")
            self.add_argument(
                "-q", "--quiet", action="store_true", help="no progress bar or warnings"
            )
            module.add_arguments(self)
            self.set_defaults(_module=module)

    def parse_known_args(  # type: ignore[override]  # same signature as argparse's
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        self._ensure_populated()
        return super().parse_known_args(args, namespace)

    def format_help(self) -> str:
        self._ensure_populated()
        return super().format_help()

    def format_usage(self) -> str:
        self._ensure_populated()
        return super().format_usage()


def _json_safe(value: Any) -> Any:
    """NaN/inf become null: the output must be strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def command_module(name: str) -> ModuleType:
    """The module of command ``name`` (imported on first use: it loads the command's stage)."""
    return importlib.import_module(f"nav_tune.commands.{name}")


def build_parser() -> argparse.ArgumentParser:
    """The ``nav-tune`` parser; a command's own arguments are added when it is parsed."""
    parser = _Parser(
        prog="nav-tune", description="UAV flight-log analysis and navigation-filter tuning."
    )
    parser.add_argument("--version", action="version", version=f"nav_tune {__version__}")
    # Not required: a bare ``nav-tune`` prints the usage and the commands (see main).
    sub = parser.add_subparsers(
        dest="command",
        title="commands",
        metavar="COMMAND",
        help="one of these; nav-tune COMMAND --help lists its options",
        parser_class=_CommandParser,
    )
    for name, help_text in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        assert isinstance(p, _CommandParser)
        p.command = name
    return parser


def _paths(args: argparse.Namespace, names: Sequence[str]) -> Iterator[Path]:
    """The paths held by the arguments ``names`` (single values or lists; unset ones skipped)."""
    for name in names:
        value = getattr(args, name, None)
        for item in value if isinstance(value, list) else [value]:
            if item is not None:
                yield Path(item)


def check_paths(args: argparse.Namespace, module: ModuleType) -> None:
    """Refuse, before any work, an output the command could not write at its end (a
    missing or read-only folder, a folder as the file), an output that is one of its
    inputs, and one file given as two outputs."""
    inputs = list(_paths(args, module.INPUTS))
    seen: dict[Path, Path] = {}
    for out in _paths(args, module.OUTPUTS):
        check_output_path(out, inputs)
        first = seen.setdefault(out.resolve(), out)
        if first is not out:
            raise NavTuneError(f"cannot write {out}: it is also the output {first}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``nav-tune`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help(sys.stderr)
        print("nav-tune: error: give a COMMAND (listed above)", file=sys.stderr)
        return EXIT_USER
    logging.basicConfig(
        level=logging.ERROR if args.quiet else logging.WARNING,
        format="nav-tune: warning: %(message)s",
        stream=sys.stderr,
    )
    args.progress = not args.quiet and sys.stderr.isatty()
    module: ModuleType = args._module
    try:
        check_paths(args, module)
        result = module.run(args)
        if args.json:
            sys.stdout.write(json.dumps(_json_safe(result), sort_keys=True) + "\n")
        else:
            _render(module, result)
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


def _render(module: ModuleType, result: dict[str, Any]) -> None:
    """The human-readable result on stdout."""
    from rich.console import Console  # noqa: PLC0415 - 0.1 s to import: not for --help

    # Off a terminal (pipes, CI logs) rich would wrap tables at 80 columns; lines of
    # text are printed unwrapped by the commands (nav_tune.commands._text.say).
    width = None if sys.stdout.isatty() else 160
    module.render(result, Console(highlight=False, width=width))


if __name__ == "__main__":
    sys.exit(main())
