"""``nav-tune simulate``: a simulated flight as a raw-capture MCAP (the thesis §3.3).

``nav-tune simulate --scenario NAME [--duration S] [--seed N] [--set section.key=value
...] -o capture.mcap`` flies a built-in scenario (:data:`nav_tune.sim.scenarios.SCENARIOS`),
emulates every sensor with its error model (:mod:`nav_tune.sim.sensors`) and records the
sensors' own byte streams with ``/truth`` and the ``simulation`` record
(:mod:`nav_tune.sim.recorder`). Settings apply in order: defaults, the scenario's own
settings, then ``--set`` (repeatable; values as JSON: numbers, true/false, null, lists).
``nav-tune simulate --list`` describes the scenarios and every settable parameter. The
same arguments and seed give a byte-identical file.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from nav_tune.commands._text import say
from nav_tune.errors import NavTuneError
from nav_tune.progress import progress_bar
from nav_tune.sim import config
from nav_tune.sim.recorder import simulate_reads, write_capture
from nav_tune.sim.scenarios import SCENARIOS, Scenario

INPUTS: tuple[str, ...] = ()
OUTPUTS = ("output",)
MAX_DURATION_S = 86_400.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", metavar="NAME", help="built-in scenario (see --list)")
    parser.add_argument(
        "--duration", type=float, metavar="S", help="flight duration, s (default: the scenario's)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    parser.add_argument(
        "--set",
        dest="assignments",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a setting (repeatable; see --list)",
    )
    parser.add_argument("-o", "--output", type=Path, help="raw-capture MCAP to write")
    parser.add_argument(
        "--list", action="store_true", help="describe the scenarios and the settable parameters"
    )


def _scenarios() -> Mapping[str, Scenario]:
    """The built-in scenarios (a function, so that tests can substitute their own)."""
    return SCENARIOS


def _listing() -> dict[str, Any]:
    scenarios = [
        {
            "name": s.name,
            "description": s.description,
            "default_duration_s": s.default_duration_s,
            "settings": dict(s.settings),
        }
        for s in _scenarios().values()
    ]
    return {"scenarios": scenarios, "settings": config.describe()}


def _scenario(name: str | None) -> Scenario:
    scenarios = _scenarios()
    if name is None:
        raise NavTuneError("give --scenario NAME (or --list to see them)")
    if name not in scenarios:
        raise NavTuneError(f"unknown scenario {name!r} (known: {', '.join(scenarios)})")
    return scenarios[name]


def simulate_capture(
    scenario_name: str | None,
    output: Path,
    *,
    duration_s: float | None = None,
    seed: int = 0,
    settings: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Fly ``scenario_name`` for ``duration_s`` (default: the scenario's) with ``seed`` and
    the ``settings`` overrides (dotted keys, values as ``--set`` parses them) and write the
    raw capture to ``output``; the summary ``nav-tune simulate --json`` prints."""
    scenario = _scenario(scenario_name)
    duration = scenario.default_duration_s if duration_s is None else duration_s
    if not (math.isfinite(duration) and 0 < duration <= MAX_DURATION_S):
        raise NavTuneError(f"--duration must be in (0, {MAX_DURATION_S:g}] s, got {duration}")
    overrides = dict(settings or {})
    try:
        scenario_layer = {k: config.validate(k, v) for k, v in scenario.settings.items()}
    except NavTuneError as exc:
        raise NavTuneError(f"scenario {scenario.name}: {exc}") from None
    cfg = config.build_config([scenario_layer, overrides])
    trajectory = scenario.build(duration)
    plan = simulate_reads(trajectory, cfg, seed, scenario.name)
    with progress_bar("writing capture", plan.total_bytes, progress) as advance:
        summary = write_capture(plan, output, advance)
    return {
        "scenario": scenario.name,
        "duration_s": trajectory.duration_s,
        "seed": seed,
        "settings": overrides,
        **summary,
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    if args.list:
        return _listing()
    _scenario(args.scenario)  # the scenario error comes before the missing -o
    if args.output is None:
        raise NavTuneError("give -o capture.mcap, the file to write")
    return simulate_capture(
        args.scenario,
        args.output,
        duration_s=args.duration,
        seed=args.seed,
        settings=config.apply_assignments(args.assignments),
        progress=args.progress,
    )


def render(result: dict[str, Any], console: Console) -> None:
    if "scenarios" in result:
        _render_listing(result, console)
        return
    table = Table(
        title=f"{result['scenario']}, {result['duration_s']:g} s, seed {result['seed']}",
        title_justify="left",
    )
    for col in ("port", "protocol", "frames", "reads", "bytes"):
        table.add_column(col, justify="left" if col in ("port", "protocol") else "right")
    for name, p in result["ports"].items():
        table.add_row(name, p["protocol"], str(p["frames"]), str(p["reads"]), str(p["bytes"]))
    console.print(table)
    for key, value in result["settings"].items():
        say(console, f"set {key} = {value}")
    say(console, f"wrote {result['output']} (truth: {result['truth_samples']} samples)")


def _render_listing(result: dict[str, Any], console: Console) -> None:
    scenarios = Table(title="scenarios", title_justify="left")
    for col in ("name", "default s", "description", "settings"):
        scenarios.add_column(col)
    for s in result["scenarios"]:
        sets = ", ".join(f"{k}={v}" for k, v in s["settings"].items())
        scenarios.add_row(s["name"], f"{s['default_duration_s']:g}", s["description"], sets)
    console.print(scenarios)
    settings = Table(title="settings (--set section.key=value)", title_justify="left")
    for col in ("key", "default", "unit", "description"):
        settings.add_column(col)
    for s in result["settings"]:
        allowed = f" (one of {', '.join(s['choices'])})" if "choices" in s else ""
        settings.add_row(s["key"], _json(s["default"]), s["unit"], s["description"] + allowed)
    console.print(settings)


def _json(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)
