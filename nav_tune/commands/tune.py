"""``nav-tune tune``: fit the filter's noise, latencies and mounting to a log; write the tuned TOML."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text

from nav_tune.atomic import atomic_output, check_output_path
from nav_tune.commands._inputs import add_log_arguments, load_inputs
from nav_tune.commands._text import say
from nav_tune.commands.export import (
    add_export_options,
    check_field,
    export_from,
    export_path,
    write_export,
)
from nav_tune.commands.replay import CONFIG_HELP
from nav_tune.errors import NavTuneError
from nav_tune.estimatefile import jsonable as json_safe
from nav_tune.log import Log
from nav_tune.logfile import load_log
from nav_tune.progress import progress_bar
from nav_tune.tuning.compass import AUTO, AUTO_REFERENCE, MIN_YAW_COVERAGE_DEG, NONE, REFERENCES
from nav_tune.tuning.export import FORMATS, TunedConfig, from_resolved
from nav_tune.tuning.export.mappings import firmware_version, parse_version, show_version
from nav_tune.tuning.run import (
    NOT_PARAMETERS,
    TuneOutcome,
    run_tune,
    sidecar_path,
    tune_curves,
    tune_summary,
)

INPUTS = ("log", "config", "validate")
OUTPUTS = ("output",)
EXPORTS = tuple(f for f in FORMATS if f != "toml")  # the TOML is -o itself


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, many=False)
    parser.add_argument("--config", type=Path, help=CONFIG_HELP + "; the fit starts from it")
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        metavar="TOML",
        help="tuned configuration to write (the --config format; each fitted key commented "
        "with its method, 95 %% interval and excitation); beside it TOML.tune.json, the "
        "--json result with the curves nav-tune report plots (latency profiles, Allan "
        "deviation, the compass fit's residuals)",
    )
    parser.add_argument(
        "--validate",
        type=Path,
        nargs="+",
        default=[],
        metavar="LOG",
        help="other logs of the same vehicle (normalized-log MCAP) to replay with the input "
        "and the tuned configuration side by side",
    )
    parser.add_argument(
        "--hold",
        action="append",
        default=[],
        metavar="KEY",
        help="a configuration key not to fit (e.g. gps.antenna_position_m); repeatable",
    )
    parser.add_argument(
        "--export",
        metavar="FORMATS",
        default="",
        help=f"also write the tuned configuration as these (comma-separated: "
        f"{', '.join(EXPORTS)}) next to -o: TUNED.px4.params, TUNED.ardupilot.param, "
        "TUNED.hpp (see nav-tune export)",
    )
    parser.add_argument(
        "--compass",
        choices=(AUTO, *REFERENCES, NONE),
        default=AUTO,
        metavar="REFERENCE",
        help="calibrate the compass (hard and soft iron, declination, latency) against "
        f"a reference attitude whose heading is not the compass's: {', '.join(REFERENCES)} "
        "(the smoother with the magnetometer off; the EKF so; a simulation's truth); "
        f"{NONE}: keep the configuration's; {AUTO} (the default): against the "
        f"{AUTO_REFERENCE} when the filter fuses the compass and the flight's heading "
        f"covered {MIN_YAW_COVERAGE_DEG:.0f}° of the circle (two more tunes' time)",
    )
    add_export_options(parser)


def _exports(args: argparse.Namespace) -> dict[str, Path]:
    """The --export formats and their paths, checked before the tuning starts."""
    formats = [f.strip() for f in args.export.split(",") if f.strip()]
    unknown = [f for f in formats if f not in EXPORTS]
    if unknown:
        raise NavTuneError(f"--export {unknown[0]!r}: expected some of {', '.join(EXPORTS)}")
    if formats and args.output is None:
        raise NavTuneError("--export writes next to the tuned TOML: give -o TUNED.toml")
    if args.autopilot_version is not None:
        parse_version(args.autopilot_version)  # an unparseable one fails now, not after the fit
    check_field(args.mag_horizontal_gauss)
    paths = {f: export_path(args.output, f) for f in dict.fromkeys(formats)}
    for path in paths.values():
        check_output_path(path, [args.log, *([args.config] if args.config else [])])
    return paths


def run(args: argparse.Namespace) -> dict[str, Any]:
    exports = _exports(args)
    if args.output is not None:
        check_output_path(sidecar_path(args.output), [args.log])
    log = load_inputs(args)
    others = [(str(path), load_log(path)) for path in args.validate]
    with progress_bar("tune (replays)", None, args.progress) as bar:
        outcome = run_tune(
            log, args.config, validate_logs=others, progress=bar, exclude=args.hold,
            compass=args.compass,
        )  # fmt: skip
        result: dict[str, Any] = {"log": str(args.log), **tune_summary(outcome)}
        if args.output is not None:
            with atomic_output(args.output) as f:
                f.write(outcome.toml().encode("utf-8"))
            result["output"] = str(args.output)
        if exports:
            result["exports"] = _write_exports(args, exports, outcome, log, result["warnings"])
        # Still inside the bar: the curves' replays (the latency profiles) advance it.
        if args.output is not None:
            result["tune_json"] = str(write_sidecar(outcome, result, args.output)[0])
    return result


def _write_exports(
    args: argparse.Namespace, exports: dict[str, Path], outcome: TuneOutcome, log: Log,
    warnings: list[str],
) -> dict[str, Any]:  # fmt: skip
    """Write the tuned configuration in each --export format; their summaries by format
    (their warnings appended to ``warnings``)."""
    resolved = from_resolved(outcome.tuned)
    # The exports name the tuned TOML they sit beside as their source.
    tuned = TunedConfig(resolved.resolved, resolved.provenance, args.output)
    out = {}
    for fmt, path in exports.items():
        # The names follow --autopilot-version, else the firmware the log was flown with.
        from_log = firmware_version(log.vehicle, fmt)
        version = show_version(from_log) if from_log is not None else None
        exported = export_from(tuned, fmt, args, version, log)
        write_export(exported, path)
        out[fmt] = {"output": str(path), **exported.summary()}
        warnings += [f"{fmt} export: {w}" for w in exported.warnings]
    return out


def write_sidecar(
    outcome: TuneOutcome, result: dict[str, Any], toml: Path
) -> tuple[Path, dict[str, Any]]:
    """``TOML.tune.json``: the ``--json`` result and the curves the report plots, with what
    the curves cost (``curves.wall_s``: the latency profiles' replays); returns its path and
    what it holds (what :func:`nav_tune.reports.write_report` takes as ``tune``)."""
    start = time.perf_counter()
    curves = tune_curves(outcome)
    curves["wall_s"] = time.perf_counter() - start
    path = sidecar_path(toml)
    written: dict[str, Any] = json_safe({**result, "curves": curves})
    with atomic_output(path) as f:
        f.write((json.dumps(written, sort_keys=True) + "\n").encode("utf-8"))
    return path, written


def _num(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    return f"{x:.4g}"


def _cell(value: Any) -> str:
    """A value as a table cell: a vector's elements joined by commas, a matrix's rows
    (the soft iron) by semicolons."""
    if isinstance(value, list | tuple):
        rows = any(isinstance(v, list | tuple) for v in value)
        return ("; " if rows else ", ").join(_cell(v) for v in value)
    return _num(value)


def _interval(ci: Any) -> str:
    if ci and isinstance(ci[0], list):
        return "; ".join(_interval(c) for c in ci)
    return f"[{_num(ci[0])}, {_num(ci[1])}]"


def _parameter_table(groups: dict[str, Any], title: str = "tuned parameters") -> Table:
    """One row per parameter of every group given (``{group: {name: parameter JSON}}``)."""
    table = Table(title=title, title_justify="left")
    for col in ("parameter", "unit", "value", "95 % interval", "excited", "prior"):
        table.add_column(col, justify="left" if col in ("parameter", "unit") else "right")
    for group, params in groups.items():
        for name, p in params.items():
            table.add_row(
                f"{group}.{name}", p["unit"], _cell(p["value"]), _interval(p["ci95"]),
                _cell(p["excited"]), _cell(p["prior"]),
            )  # fmt: skip
    return table


def _validation_table(name: str, v: dict[str, Any]) -> Table:
    table = Table(title=f"validation: {name} (input → tuned)", title_justify="left")
    for col in ("sensor", "mean NIS (expected)", "NIS in χ² 95 %", "rejected", "whiteness p"):
        table.add_column(col, justify="left" if col == "sensor" else "right")
    before, after = v["before"]["sensors"], v["after"]["sensors"]
    for sensor, a in after.items():
        b = before.get(sensor, {})
        table.add_row(
            sensor,
            f"{_num(b.get('mean_nis'))} → {_num(a.get('mean_nis'))} ({a['nis_expected']})",
            f"{_num(b.get('nis_in_95'))} → {_num(a.get('nis_in_95'))}",
            f"{b.get('rejected', '–')} → {a['rejected']}",
            f"{_num(b.get('whiteness_p'))} → {_num(a.get('whiteness_p'))}",
        )
    for against in ("truth", "vs_onboard"):
        if against in v["after"]:
            b, a = v["before"].get(against, {}), v["after"][against]
            table.add_row(
                f"error vs {against.replace('vs_', '')}",
                f"pos {_num(b.get('position_rms_m'))} → {_num(a.get('position_rms_m'))} m",
                f"vel {_num(b.get('velocity_rms_mps'))} → {_num(a.get('velocity_rms_mps'))} m/s",
                f"att {_num(b.get('attitude_rms_deg'))} → {_num(a.get('attitude_rms_deg'))}°",
                "",
            )
    return table


def render(result: dict[str, Any], console: Console) -> None:
    fit = result["fit"]
    say(
        console,
        f"{result['log']}: {fit['knobs']} parameters fitted by the innovation likelihood, "
        f"{fit['replays']:,} replays, {fit['iterations']} scoring iterations "
        f"({'converged' if fit['converged'] else 'not converged'}), {fit['wall_s']:.1f} s",
    )
    predictor = _predictor_line(result.get("predictor") or {})
    if predictor:
        say(console, predictor)
    fitted = {
        group: params
        for group, params in result.items()
        if group not in NOT_PARAMETERS and isinstance(params, dict)
    }
    console.print(_parameter_table(fitted))
    if result.get("compass"):
        _render_compass(result["compass"], console)
    if result.get("compass_choice"):
        say(console, f"compass: {result['compass_choice']}")
    allan = result.get("allan", {})
    if "reason" in allan:
        say(console, f"Allan deviation: {allan['reason']}")
    elif allan:
        title = "IMU noise from the Allan deviation of the longest static stretch"
        console.print(_parameter_table({"allan": allan}, title))
    if result.get("acls"):
        title = "noise by autocovariance least squares at the tuned configuration"
        console.print(_parameter_table({"acls": result["acls"]}, title))
    for name, v in result["validation"].items():
        console.print(_validation_table(name, v))
    for warning in result.get("warnings", []):
        say(console, Text.assemble(("warning:", "yellow"), f" {warning}"))
    if result["changed"]:
        console.print(_diff_table(result["changed"]))
    if "output" in result:
        say(console, f"wrote {result['output']} ({len(result['changed'])} keys changed)")
    if "tune_json" in result:
        say(
            console,
            f"wrote {result['tune_json']} (the result and the curves nav-tune report plots)",
        )
    for fmt, e in result.get("exports", {}).items():
        say(console, f"wrote {e['output']} ({fmt}: {len(e['parameters'])} parameters)")


def _render_compass(compass: dict[str, Any], console: Console) -> None:
    """The compass calibration's table and what it changed."""
    params = {k: v for k, v in compass.items() if isinstance(v, dict) and "value" in v}
    title = f"compass calibration against the {compass['reference']}'s attitude"
    console.print(_parameter_table({"compass": params}, title))
    h, f = compass["heading_rms_deg"], compass["field_rms_ut"]
    say(
        console,
        f"compass heading against the reference: {h['before']:.3g} → {h['after']:.3g}° RMS; "
        f"field magnitude residual {f['before']:.3g} → {f['after']:.3g} µT RMS "
        f"({compass['readings']:,} readings, {compass['outliers']:,} outliers left out; "
        f"heading covered {compass['yaw_coverage_deg']:.0f}°)",
    )


def _predictor_line(predictor: dict[str, Any]) -> str:
    """Which magnetometer gain the likelihood scored with, and why."""
    nll = predictor.get("nll") or {}
    if len(nll) < 2:
        return ""
    gains = {"optimal": "the optimal gain", "heading_only": "the flight filter's heading-only gain"}
    chosen = predictor["chosen"]
    likelier = min(nll, key=lambda k: nll[k])
    other = next(k for k in nll if k != likelier)
    lead = f"−log L lower by {nll[other] - nll[likelier]:.1f} with {gains[likelier]}"
    if chosen != likelier:
        return (
            f"scored with {gains[chosen]} for the magnetometer ({lead}, but {predictor['reason']})"
        )
    return (
        f"scored with {gains[chosen]} for the magnetometer ({lead} on the same measurements; "
        "the tuned configuration keeps the flight filter's gain)"
    )


def _diff_table(changed: list[dict[str, Any]]) -> Table:
    """The keys tuning changed, input → tuned (the diff against the input configuration)."""
    table = Table(title="changed keys (input → tuned)", title_justify="left")
    for col in ("key", "unit", "input", "tuned"):
        table.add_column(col, justify="left" if col in ("key", "unit") else "right")
    for c in changed:
        table.add_row(c["key"], c["unit"], _cell(c["before"]), _cell(c["after"]))
    return table
