"""``nav-tune replay``: run a log through the C++ EKF and write the estimate."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text

from nav_tune.atomic import atomic_output
from nav_tune.commands import _rerun
from nav_tune.commands._inputs import add_log_arguments, load_inputs
from nav_tune.commands._text import say
from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.progress import progress_bar
from nav_tune.replay.config import config_to_toml
from nav_tune.replay.run import ENGINES, RENAMED_ENGINES, ReplayOutcome, run_replay

INPUTS = ("log", "config")
OUTPUTS = ("output", "write_config", "rerun")
CONFIG_HELP = (
    "filter configuration (TOML, the format --write-config writes); a key it does not set "
    "comes from the log's vehicle facts (lever arms, delays, noise), else from the "
    "built-in defaults (the R-Max thesis' Table 2)"
)

# How the summary says the filter started, by the [init] mode it started in.
INIT_WORDING = {
    "static": "by static alignment",
    "onboard": "from the onboard estimate",
    "truth": "from the simulated truth",
    "gps_velocity": "from the GPS velocity (heading = course over ground)",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_log_arguments(parser, many=False)
    parser.add_argument("--config", type=Path, help=CONFIG_HELP)
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        help="estimate MCAP to write (states, covariances, innovations)",
    )
    parser.add_argument(
        "--write-config",
        type=Path,
        metavar="TOML",
        help="write the resolved configuration (every key, its unit and source) to TOML",
    )
    parser.add_argument(
        "--engine",
        choices=(*ENGINES, *RENAMED_ENGINES),
        metavar="{" + ",".join(ENGINES) + "}",
        default="native",
        help="native: the C++ filter (default); oracle: the numpy implementation that checks "
        "it (slow; 'reference' still works, the oracle's former name)",
    )
    _rerun.add_argument(parser)


def replayed(
    log: Log, config: Path | None, progress: bool, *, label: str = "replay", engine: str = "native"
) -> ReplayOutcome:
    """:func:`~nav_tune.replay.run.run_replay` with a progress bar named ``label`` (sized
    once the configuration has chosen the IMU stream, ``[replay] imu_stream``)."""
    with progress_bar(label, None, progress) as bar:
        return run_replay(log, config, engine=engine, progress=bar, progress_total=bar.set_total)


def run(args: argparse.Namespace) -> dict[str, Any]:
    log = load_inputs(args)
    outcome = replayed(log, args.config, args.progress, engine=args.engine)
    result: dict[str, Any] = {"log": str(args.log), **outcome.summary}
    if args.output is not None:
        save_log(outcome.estimate_log(log), args.output)
        result["output"] = str(args.output)
    if args.write_config is not None:
        with atomic_output(args.write_config) as f:
            f.write(config_to_toml(outcome.resolved).encode("utf-8"))
        result["config_written"] = str(args.write_config)
    if args.rerun is not None:
        _rerun.write(args, log, estimate=outcome.result)
        result["rerun"] = str(args.rerun)
    return result


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e-3 else f"{value:.{digits}f}"
    return str(value)


def initialisation(init: dict[str, Any]) -> str:
    """How the filter started, in the words of ``[init] mode``: e.g. "initialised from the
    onboard estimate at 0.13 s (init mode onboard, chosen by auto)"."""
    source = init.get("source") or init["mode"]
    how = INIT_WORDING.get(source, source)
    auto = ", chosen by auto" if init.get("chosen_by_auto") else ""
    return f"initialised {how} at {init['t_s']:.2f} s (init mode {source}{auto})"


def summary_line(result: dict[str, Any]) -> str:
    """The first line of the text output: the log, the replay's speed, the filter's start."""
    engine = result["engine"] + (f" {result['kernel']}" if "kernel" in result else "")
    return (
        f"{result['log']}: {result['duration_s']:.1f} s, {result['imu_samples']:,} IMU samples "
        f"in {result['wall_s']:.3f} s ({result['realtime_factor']:,.0f}× real time, {engine}); "
        + initialisation(result["init"])
    )


def render(result: dict[str, Any], console: Console) -> None:
    say(console, summary_line(result))
    imu = result.get("imu_stream") or {}
    if len(imu.get("streams", {})) > 1 or imu.get("source") == "file":  # there was a choice
        say(console, f"IMU stream {imu['name']} at {imu['rate_hz']:.1f} Hz: {imu['why']}")
    table = Table(title="updates", title_justify="left")
    for col in ("sensor", "updates", "accepted", "rejected", "other", "mean NIS", "dof"):
        table.add_column(col, justify="left" if col in ("sensor", "other") else "right")
    for name, s in result["sensors"].items():
        # The rejected records that were not wholly rejected (a split gate's part, a reset).
        parts = {k: v for k, v in s.get("rejected_by", {}).items() if k != "rejected_gate"}
        other = ", ".join(f"{k} {v}" for k, v in {**parts, **s["other"]}.items()) or "–"
        table.add_row(
            name, str(s["updates"]), str(s["accepted"]), str(s["rejected"]), other,
            _fmt(s["mean_nis"]), str(s["nis_dof"]),
        )  # fmt: skip
    console.print(table)
    errors = Table(title="errors (RMS)", title_justify="left")
    for col in ("against", "position m", "horizontal m", "vertical m", "velocity m/s",
                "attitude °", "within 3σ (pos/vel/att)"):  # fmt: skip
        errors.add_column(col, justify="left" if col == "against" else "right")
    truth = result.get("truth") or {}
    # Side by side: nav_tune's filter and the autopilot's against the same truth, then
    # nav_tune's against the autopilot's.
    for label, e in (
        ("truth", result.get("truth")),
        ("onboard vs truth", truth.get("onboard")),
        ("onboard", result.get("vs_onboard")),
    ):
        if e is None:
            continue
        within = "/".join(
            _fmt(e.get(f"{g}_within_3sigma"), 2) for g in ("position", "velocity", "attitude")
        )
        errors.add_row(
            label, _fmt(e["position_rms_m"]), _fmt(e["horizontal_rms_m"]),
            _fmt(e["vertical_rms_m"]), _fmt(e["velocity_rms_mps"]), _fmt(e["attitude_rms_deg"]),
            within,
        )  # fmt: skip
    if errors.row_count:
        console.print(errors)
    for label, e in (("truth", truth), ("onboard vs truth", truth.get("onboard") or {})):
        if "position" in e:  # the positions' frames are not known: no number is given
            say(console, f"{label}: {e['position']}")
    for warning in result.get("warnings", []):
        say(console, Text.assemble(("warning:", "yellow"), f" {warning}"))
    for key in ("output", "config_written", "rerun"):
        if key in result:
            say(console, f"wrote {result[key]}")
