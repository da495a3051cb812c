"""``nav-tune demo``: the whole product on a built-in simulated flight, in one command.

``nav-tune demo [-o DIR] [--seed N]`` simulates the "aggressive" scenario (120 s of
pirouettes, dashes and a slalom) with errors whose values it knows — GPS position and
velocity latencies, a GPS antenna and an IMU off the centre of gravity, the simulator's
hard and soft iron on a compass the user has not calibrated, a site declination 3° off the
World Magnetic Model's — decodes the capture through the real parsers, replays it with the
configuration a user starts from who has measured none of them
(:func:`~nav_tune.tuning.recovery.unmeasured_start_toml`), tunes it (the compass
calibrated against the smoother with the compass off), smooths it into a reference at the
tuned configuration (its GPS time offsets calibrated: the smoother's latency estimate beside
the likelihood's and the cross-correlation's), replays the tuned configuration, writes the
HTML report of it all (:func:`nav_tune.reports.write_report`), and prints what tuning found
against what the simulation injected and the errors against the simulated truth before and
after. Every file it wrote is in DIR; every long stage draws a progress bar on a terminal.

The simulation leaves out the errors whose "true" value is not one number (the IMU's
vibration, the GPS's Gauss–Markov wander and outliers), so that every σ the tune fits has a
truth to be judged against (as bench/bench_tune.py's accuracy table does).
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
from pathlib import Path
from typing import Any, Final

from rich.console import Console
from rich.table import Table

from nav_tune.atomic import atomic_output
from nav_tune.commands._text import say
from nav_tune.commands.replay import replayed
from nav_tune.commands.simulate import simulate_capture
from nav_tune.commands.smooth import smoothed
from nav_tune.commands.tune import write_sidecar
from nav_tune.errors import NavTuneError
from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.parsers.ingest import ingest
from nav_tune.progress import progress_bar
from nav_tune.replay.config import decimal_year, wmm_field
from nav_tune.replay.run import ReplayOutcome
from nav_tune.reports import write_report
from nav_tune.sim import config as sim_config
from nav_tune.tuning.export import read_tuned
from nav_tune.tuning.recovery import (
    KNOWN_ERRORS_ONLY,
    ROWS,
    SIM_IMU_LATENCY_S,
    Row,
    row_entry,
    tuning_truths,
    unmeasured_start_toml,
    within_tolerance,
)
from nav_tune.tuning.run import run_tune, tune_summary

INPUTS: tuple[str, ...] = ()
OUTPUTS: tuple[str, ...] = ()  # -o is a folder, checked by run

SCENARIO: Final = "aggressive"
DURATION_S: Final = 120.0
DECLINATION_ERROR_DEG: Final = 3.0  # the site's declination against the magnetic model's
# The rows of the findings table (tuning.recovery.ROWS): those with the tuning issue's
# accuracy target, the compass calibration's and the compass's latency (judged by their
# 95 % intervals).
SHOWN: Final = tuple(
    r for r in ROWS if r.tolerance is not None or r.group == "compass" or r.label == "mag latency"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        default=Path("nav_tune_demo"),
        metavar="DIR",
        help="folder to write the capture, log, estimates, reference and tuned configuration "
        "into (made if missing; default ./nav_tune_demo)",
    )
    parser.add_argument("--seed", type=int, default=1, help="seed of the simulation (default 1)")


def _site_field(settings: dict[str, float]) -> tuple[float, float, float]:
    """The magnetic model's declination, inclination (rad) and intensity (T) at the
    simulator's origin on its date."""
    when = dt.datetime.fromtimestamp(settings["time.host_epoch_s"], tz=dt.timezone.utc)
    field = wmm_field(
        settings["origin.lat_deg"], settings["origin.lon_deg"], settings["origin.height_m"],
        decimal_year(when),
    )  # fmt: skip
    return field.declination_rad, field.inclination_rad, field.intensity_t


def simulation_settings() -> tuple[dict[str, Any], float]:
    """The demo's simulator settings (the ``--set`` overrides) and the magnetic model's
    declination (rad) the start configuration assumes."""
    defaults = {s["key"]: s["default"] for s in sim_config.describe()}
    declination, inclination, intensity = _site_field(defaults)
    settings = {
        **KNOWN_ERRORS_ONLY,
        # The model's field, but for the declination: the calibration holds the intensity
        # and fits the inclination; the declination is the site's error to find.
        "mag.intensity_t": intensity,
        "mag.inclination_deg": math.degrees(inclination),
        "mag.declination_deg": math.degrees(declination) + DECLINATION_ERROR_DEG,
    }
    return settings, declination


def _replay(log: Log, config: Path, output: Path, progress: bool) -> tuple[ReplayOutcome, Log]:
    """The replay's outcome and its estimate file, written to ``output``."""
    outcome = replayed(log, config, progress)
    estimate = outcome.estimate_log(log)
    save_log(estimate, output)
    return outcome, estimate


def _write_text(path: Path, text: str) -> None:
    with atomic_output(path) as f:
        f.write(text.encode("utf-8"))


def run_demo(out: Path, seed: int = 1, progress: bool = False) -> dict[str, Any]:
    """Simulate, decode, replay, smooth, tune and replay again into folder ``out``; the
    result ``nav-tune demo --json`` prints."""
    paths = {name: out / f"{name}{ext}" for name, ext in (
        ("capture", ".mcap"), ("log", ".mcap"), ("start", ".toml"),
        ("default_estimate", ".mcap"), ("reference", ".mcap"), ("tuned", ".toml"),
        ("tuned_estimate", ".mcap"), ("report", ".html"),
    )}  # fmt: skip
    settings, declination = simulation_settings()
    simulated = simulate_capture(
        SCENARIO, paths["capture"], duration_s=DURATION_S, seed=seed, settings=settings,
        progress=progress,
    )  # fmt: skip
    log = ingest([paths["capture"]], progress=progress)
    save_log(log, paths["log"])
    start = unmeasured_start_toml("nav-tune demo: what a user starts from who measured nothing.",
                                  declination)  # fmt: skip
    _write_text(paths["start"], start)
    default, default_estimate = _replay(log, paths["start"], paths["default_estimate"], progress)
    with progress_bar("tune (replays)", None, progress) as bar:
        outcome = run_tune(log, paths["start"], progress=bar, compass="smoother")
        _write_text(paths["tuned"], outcome.toml())
        summary = tune_summary(outcome)
        # What nav-tune tune -o writes beside the TOML, so that nav-tune report --tuned reads
        # it; inside the bar: the curves' replays (the latency profiles) advance it.
        sidecar, tune_result = write_sidecar(
            outcome, {"log": str(paths["log"]), **summary}, paths["tuned"]
        )
    # The reference trajectory at the tuned configuration: smoothed at the start one (GPS
    # timing and antenna unknown), its heading was 15.7° RMS off the truth. Its GPS time
    # offsets, calibrated from the tuned latencies, are the smoother's latency estimate.
    reference = smoothed(log, paths["tuned"], progress, time_offsets=True).estimate_log(log)
    save_log(reference, paths["reference"])
    tuned, tuned_estimate = _replay(log, paths["tuned"], paths["tuned_estimate"], progress)
    write_report(
        paths["report"], log, default_estimate, log_name=paths["log"].name,
        reference=reference, tuned_estimate=tuned_estimate, tune=tune_result,
        tuned_config=read_tuned(paths["tuned"]), tuned_name=paths["tuned"].name,
    )  # fmt: skip
    paths["tune_result"] = sidecar
    return {
        "output": str(out),
        "files": {name: str(p) for name, p in paths.items()},
        "simulation": {"scenario": SCENARIO, "duration_s": simulated["duration_s"], "seed": seed},
        "found": findings(log, summary),
        "compass": _compass_summary(summary.get("compass")),
        "errors": {"default": default.summary.get("truth"), "tuned": tuned.summary.get("truth")},
        "tune_wall_s": summary["fit"]["wall_s"],
        "warnings": summary["warnings"],
    }


def findings(log: Log, summary: dict[str, Any]) -> list[dict[str, Any]]:
    """Each :data:`SHOWN` row the tune fitted: the simulation's value, the tune's with its
    95 % interval and excitation, and whether it meets the tuning issue's target (SI)."""
    truths = tuning_truths(log, SIM_IMU_LATENCY_S)
    rows = []
    for row in SHOWN:
        entry = row_entry(summary, row)
        if entry is None:
            continue
        truth = truths[row.truth]
        rows.append({
            "parameter": row.label, "unit": row.unit, "scale": row.scale, "injected": truth,
            **entry, "covered": bool(entry["lo"] <= truth <= entry["hi"]),
            "met": _met(row, entry, truth),
            "tolerance": _tolerance_text(row),
        })  # fmt: skip
    return rows


def _met(row: Row, entry: dict[str, Any], truth: float) -> bool | None:
    """The tuning issue's accuracy target where it sets one, else the 95 % interval; None
    for a value the flight did not excite (the prior was kept: nothing was found)."""
    if not entry["excited"]:
        return None
    met = within_tolerance(row, entry["value"], truth)
    return bool(entry["lo"] <= truth <= entry["hi"]) if met is None else met


def _tolerance_text(row: Row) -> str:
    if row.tolerance is None:
        return "in the 95 % interval"
    if row.relative:
        return f"±{100 * row.tolerance:.0f} %"
    return f"±{row.tolerance * row.scale:g} {row.unit}"


def _compass_summary(compass: dict[str, Any] | None) -> dict[str, Any] | None:
    """The compass calibration's heading and field residuals, before and after (deg, µT)."""
    if compass is None:
        return None
    return {
        "heading_rms_deg": compass["heading_rms_deg"],
        "field_rms_ut": compass["field_rms_ut"],
        "reference": compass["reference"],
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    out: Path = args.output
    if out.exists() and not out.is_dir():
        raise NavTuneError(f"-o {out}: not a folder")
    out.mkdir(parents=True, exist_ok=True)
    return run_demo(out, args.seed, args.progress)


def _num(x: float, scale: float) -> str:
    return "–" if not math.isfinite(x) else f"{x * scale:.3g}"


def render(result: dict[str, Any], console: Console) -> None:
    sim = result["simulation"]
    table = Table(
        title=f"what tuning found against what the simulation injected "
        f"({sim['scenario']}, {sim['duration_s']:g} s, seed {sim['seed']})",
        title_justify="left",
    )
    for col in ("parameter", "unit", "injected", "tuned", "95 % interval", "target", "met"):
        table.add_column(col, justify="left" if col in ("parameter", "unit", "target") else "right")
    for r in result["found"]:
        s = r["scale"]
        met = {True: "yes", False: "NO", None: "prior kept"}[r["met"]]
        table.add_row(
            r["parameter"], r["unit"], _num(r["injected"], s), _num(r["value"], s),
            f"{_num(r['lo'], s)} – {_num(r['hi'], s)}" if r["excited"] else "not excited",
            r["tolerance"], met,
        )  # fmt: skip
    console.print(table)
    compass = result["compass"]
    if compass is not None:
        h = compass["heading_rms_deg"]
        say(
            console,
            f"compass: heading error {h['before']:.2f}° → {h['after']:.2f}° RMS against the "
            f"{compass['reference']} (hard and soft iron and a {DECLINATION_ERROR_DEG:g}° "
            "declination error injected)",
        )
    errors = Table(title="errors against the simulated truth (RMS)", title_justify="left")
    for col in ("configuration", "position m", "velocity m/s", "attitude °"):
        errors.add_column(col, justify="left" if col == "configuration" else "right")
    for name, e in result["errors"].items():
        if e:
            errors.add_row(
                name, f"{e['position_rms_m']:.3f}", f"{e['velocity_rms_mps']:.3f}",
                f"{e['attitude_rms_deg']:.3f}",
            )  # fmt: skip
    console.print(errors)
    say(console, f"wrote {', '.join(Path(p).name for p in result['files'].values())} "
                 f"to {result['output']}")  # fmt: skip
    say(console, f"the report: {result['files']['report']} (open it in a browser)")
