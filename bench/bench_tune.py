"""Auto-tuning: the cost of a full tune of a 10-minute flight, and its accuracy over seeds.

**Cost.** ``nav_tune.tuning.run.run_tune`` (what ``nav-tune tune`` runs) on the benchmark
mission of bench/_missions.py (``nav-tune simulate --scenario mission --duration 600 --seed
3``: 100 Hz IMU, GPS 5 Hz, magnetometer 20 Hz, sonar and radar 10 Hz; laps of a 2.1 km
circuit at 10 m/s with a 30 °/s pirouette per lap, every simulator error at its default),
started as a new user would be: GPS and magnetometer latencies 0, the GPS antenna at the
CG (the file :data:`START_TOML`). The wall time is split, by timing the calls the tune makes
(``run_tune`` itself is not changed), into the likelihood's C++ replays (wall time with at
least one replay running: they run two at a time on the thread pool), the cross-correlation
of GPS and IMU (with its own replays), the autocovariance least squares (its numpy oracle
replay of the first 150 s), the validation (the input and the tuned
configuration replayed as ``nav-tune replay`` would), the set-up (inputs, initial state) and
the rest (the likelihood's numpy: innovation likelihoods, sensitivities, information). The
baseline, measured in the same run, is one plain replay of the same log with the input
configuration (best of 3): "a tune costs N replays' worth". The issue's target is a full
tune of a 10-minute flight in under two minutes on 2 cores.

**Accuracy.** For ``--seeds`` seeds (from ``--first-seed``), the "aggressive" scenario
(120 s: pirouettes at ±90 °/s, 4–5 m/s² dashes, a slalom) is simulated with every injected
value known — no vibration, no Gauss–Markov GPS error, no GPS outliers — and tuned from
:data:`START_TOML`; for each fitted parameter with a known truth the table gives the truth,
the bias (mean error), spread (standard deviation of the error), RMS error, the mean
half-width of the 95 % interval, on how many seeds the flight excited it (an unexcited
parameter keeps its prior and a wide interval) and the interval coverage (the fraction of seeds whose 95 %
interval contains the truth: 90–99 % for honest intervals over ≥ 20 seeds). Truths: the
GPS latencies from ``nav_tune.tuning.recovery.effective_latencies`` (what a replay with
``imu_latency_s = 0.008`` should identify: the configured latency plus the recorder's read
delay, less the IMU's), the magnetometer's and range sensors' the same way from their
records' host times (their samples are on whole periods of simulation time), the mounts and
noise σ from the simulator's settings (per-sample σ: the tune's ``imu.accel_sigma_mps2`` and
``gyro_sigma_radps`` against ``imu.accel_noise_mps2`` and ``imu.gyro_noise_radps``).
Seeds run one after another (each tune already keeps both cores busy).

Usage: ``python bench/bench_tune.py [--seeds 20] [--first-seed 100] [--quick] [--minutes
10] [--no-timing] [--json [PATH]]``. ``--quick``: 3 seeds (about 3 minutes with the timing).
Logs are simulated and decoded once and kept in build/bench/.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final
from unittest import mock

import numpy as np
from _missions import CACHE, mission_log, simulated_log
from bench_replay import _machine

from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning import run as tune_run
from nav_tune.tuning import xcorr
from nav_tune.tuning.likelihood import scoring_config
from nav_tune.tuning.recovery import (
    KNOWN_ERRORS_ONLY,
    ROWS,
    SIM_IMU_LATENCY_S,
    row_entry,
    tuning_truths,
    unmeasured_start_toml,
)
from nav_tune.tuning.run import run_tune, tune_summary

IMU_LATENCY_S: Final = SIM_IMU_LATENCY_S
START_TOML: Final = unmeasured_start_toml(
    "bench/bench_tune.py: tuning starts from latencies 0 and the GPS antenna at the CG."
)
KNOWN: Final = KNOWN_ERRORS_ONLY
ACCURACY_SCENARIO: Final = "aggressive"
ACCURACY_DURATION_S: Final = 120.0
TARGET_S: Final = 120.0  # the issue: a full tune of a 10-minute flight in under two minutes


def start_config() -> Path:
    path = CACHE / "bench_tune_start.toml"
    CACHE.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text(encoding="utf-8") != START_TOML:
        path.write_text(START_TOML, encoding="utf-8")
    return path


# --- the cost of one tune ---------------------------------------------------------------------


@dataclass
class _Timeline:
    """The calls a tune made: every C++ replay (phase, start, end, IMU samples) and the
    wall time of each phase that is not the likelihood's."""

    phase: str = "likelihood"
    replays: list[tuple[str, float, float, int]] = field(default_factory=list)
    phases: dict[str, float] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def replay(self, inner: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            phase = self.phase  # set by the main thread; the pool's replays are likelihood's
            t0 = time.perf_counter()
            result = inner(*args, **kwargs)
            t1 = time.perf_counter()
            with self.lock:
                self.replays.append((phase, t0, t1, int(result.imu_samples)))
            return result

        return timed

    def in_phase(self, name: str, inner: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            outer, self.phase = self.phase, name
            t0 = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                self.phases[name] = self.phases.get(name, 0.0) + time.perf_counter() - t0
                self.phase = outer

        return timed


@contextmanager
def _timed_tune() -> Iterator[_Timeline]:
    """Patch the calls ``run_tune`` makes with timed ones (the functions are unchanged)."""
    tl = _Timeline()
    with ExitStack() as stack:
        patch = stack.enter_context
        patch(mock.patch.object(driver, "replay", tl.replay(driver.replay)))
        patch(mock.patch.object(xcorr, "replay", tl.replay(xcorr.replay)))
        for name, target, attribute in (
            ("xcorr", tune_run, "gps_latency_xcorr_replayed"),
            ("validation", tune_run, "validate"),
            ("acls", tune_run, "fit_acls"),
            ("setup", driver, "replay_inputs"),
            ("setup", driver, "initial_state"),
        ):
            patch(
                mock.patch.object(target, attribute, tl.in_phase(name, getattr(target, attribute)))
            )
        yield tl


def _union_s(intervals: list[tuple[float, float]]) -> float:
    """Wall time covered by at least one of ``intervals``."""
    total, end = 0.0, -math.inf
    for a, b in sorted(intervals):
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def _best_replay_s(log: Log, config_path: Path, repeat: int = 3) -> tuple[float, float, int]:
    """The baseline: one plain replay (the input configuration, as ``nav-tune replay`` runs
    it) and one scoring replay (no gates, no estimate rows: what each of the likelihood's
    replays runs), best of ``repeat`` each; and the IMU samples replayed."""
    cfg = resolve_for_log(log, config_path).config
    inputs = driver.replay_inputs(log, cfg)
    init = driver.initial_state(log, inputs, cfg)
    best = []
    for config in (cfg, scoring_config(cfg)):
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            result = driver.replay(inputs, config, init)
            times.append(time.perf_counter() - t0)
        best.append(min(times))
    return best[0], best[1], int(result.imu_samples)


def timing(minutes: int) -> dict[str, Any]:
    """A full tune of the ``minutes``-minute mission, its wall time split by phase."""
    log = mission_log(minutes)
    config_path = start_config()
    plain_s, scoring_s, imu_samples = _best_replay_s(log, config_path)
    with _timed_tune() as tl:
        t0 = time.perf_counter()
        outcome = run_tune(log, config_path)
        wall = time.perf_counter() - t0
    summary = tune_summary(outcome)
    likelihood = [(a, b) for phase, a, b, _ in tl.replays if phase == "likelihood"]
    replay_wall = _union_s(likelihood)
    replay_cpu = sum(b - a for a, b in likelihood)
    xcorr_s = tl.phases.get("xcorr", 0.0)
    validation_s = tl.phases.get("validation", 0.0)
    setup_s = tl.phases.get("setup", 0.0)
    acls_s = tl.phases.get("acls", 0.0)
    shares = {
        "likelihood replays": replay_wall,
        "cross-correlation": xcorr_s,
        "autocovariance LS (oracle)": acls_s,
        "validation": validation_s,
        "set-up (inputs, initial state)": setup_s,
        "rest (likelihood numpy)": wall - replay_wall - xcorr_s - acls_s - validation_s - setup_s,
    }
    return {
        "flight": f"mission, {minutes} min (bench/_missions.py, seed 3, simulator defaults)",
        "flight_s": float(outcome.inputs.imu.t_s[-1] - outcome.inputs.imu.t_s[0]),
        "imu_samples": imu_samples,
        "knobs": summary["fit"]["knobs"],
        "wall_s": wall,
        "phases_s": shares,
        "likelihood_replays": len(likelihood),
        "all_replays": len(tl.replays),
        "replays_by_phase": {
            phase: sum(1 for r in tl.replays if r[0] == phase)
            for phase in {r[0] for r in tl.replays}
        },
        "fit_replays": summary["fit"]["replays"],
        "replays_per_s": len(likelihood) / replay_wall if replay_wall > 0 else math.nan,
        "replay_seconds": replay_cpu,
        "replay_concurrency": replay_cpu / replay_wall if replay_wall > 0 else math.nan,
        "mean_replay_s": replay_cpu / max(len(likelihood), 1),
        "baseline_plain_replay_s": plain_s,
        "baseline_scoring_replay_s": scoring_s,
        "replays_worth": wall / plain_s,
        "target_s": TARGET_S,
        "target_met": wall < TARGET_S,
        "converged": summary["fit"]["converged"],
        "warnings": summary["warnings"],
    }


# --- accuracy over seeds ----------------------------------------------------------------------


def tune_seed(seed: int, config_path: Path) -> dict[str, Any]:
    """Simulate (or load) the seed's flight, tune it, and read each row's fit and truth."""
    name = f"{ACCURACY_SCENARIO}_{ACCURACY_DURATION_S:.0f}s_known_seed{seed}"
    log = simulated_log(name, ACCURACY_SCENARIO, ACCURACY_DURATION_S, seed, KNOWN)
    t0 = time.perf_counter()
    summary = tune_summary(run_tune(log, config_path))
    wall = time.perf_counter() - t0
    truth = tuning_truths(log, IMU_LATENCY_S)
    rows = {}
    for row in ROWS:
        entry = row_entry(summary, row)
        if entry is not None:
            rows[row.label] = {**entry, "truth": truth[row.truth]}
    after = summary["validation"]["log"]
    return {
        "seed": seed,
        "wall_s": wall,
        "replays": summary["fit"]["replays"],
        "converged": summary["fit"]["converged"],
        "predictor": summary["predictor"]["chosen"],
        "rows": rows,
        "truth_position_rms_m": {
            k: after[k].get("truth", {}).get("position_rms_m") for k in ("before", "after")
        },
    }


def accuracy_table(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Bias, spread, RMS, interval half-width and coverage of each row over the seeds."""
    table = []
    for row in ROWS:
        got = [r["rows"][row.label] for r in runs if row.label in r["rows"]]
        if not got:
            continue
        value = np.array([g["value"] for g in got])
        truth = np.array([g["truth"] for g in got])
        lo = np.array([g["lo"] for g in got])
        hi = np.array([g["hi"] for g in got])
        err = value - truth
        covered = (lo <= truth) & (truth <= hi)
        table.append(
            {
                "parameter": row.label,
                "unit": row.unit,
                "scale": row.scale,
                "relative": row.relative,
                "seeds": len(got),
                "truth": float(truth.mean()),
                "bias": float(err.mean()),
                "spread": float(err.std(ddof=1)) if len(err) > 1 else math.nan,
                "rms": float(np.sqrt(np.mean(err**2))),
                "relative_bias": float(np.mean(err / truth)) if row.relative else None,
                "half_width": float(np.nanmean((hi - lo) / 2)),
                "coverage": float(covered.mean()),
                "covered": int(covered.sum()),
                "excited": float(np.mean([g["excited"] for g in got])),
            }
        )
    return table


# --- output -----------------------------------------------------------------------------------


def _print_timing(t: dict[str, Any], machine: str) -> None:
    print(f"Full tune of a {t['flight_s'] / 60:.0f}-minute flight ({t['flight']}) on {machine}")
    print(
        f"  {t['knobs']} knobs, {t['imu_samples']:,} IMU samples; wall {t['wall_s']:.1f} s: "
        f"target < {t['target_s']:.0f} s {'met' if t['target_met'] else 'NOT met'}"
        f"{'' if t['converged'] else ' (fit did not converge)'}"
    )
    for name, s in t["phases_s"].items():
        print(f"  {name:<32} {s:>7.1f} s  {100 * s / t['wall_s']:>5.1f} %")
    print(
        f"  {t['likelihood_replays']} likelihood replays ({t['all_replays']} in all) at "
        f"{t['replays_per_s']:.1f} replays/s of wall, {t['replay_concurrency']:.2f} at a time, "
        f"{1e3 * t['mean_replay_s']:.0f} ms each"
    )
    print(
        f"  baseline, same run: one plain replay {1e3 * t['baseline_plain_replay_s']:.0f} ms, "
        f"one scoring replay {1e3 * t['baseline_scoring_replay_s']:.0f} ms: "
        f"the tune costs {t['replays_worth']:,.0f} plain replays' worth"
    )


def _fmt(x: float | None, scale: float = 1.0, digits: int = 2) -> str:
    if x is None or not math.isfinite(x):
        return "–"
    return f"{x * scale:.{digits}f}"


def markdown_table(table: list[dict[str, Any]], seeds: int) -> str:
    """The accuracy table as markdown (for the README)."""
    lines = [
        f"| parameter ({seeds} seeds) | unit | truth | bias | spread | RMS error "
        "| rel. bias | 95 % half-width | excited | coverage |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in table:
        s = r["scale"]
        digits = 3 if s == 1.0 else 1 if r["unit"] in ("ms", "cm") else 2
        rel = "" if r["relative_bias"] is None else f"{100 * r['relative_bias']:+.0f} %"
        lines.append(
            f"| {r['parameter']} | {r['unit']} | {_fmt(r['truth'], s, digits)} "
            f"| {_fmt(r['bias'], s, digits)} | {_fmt(r['spread'], s, digits)} "
            f"| {_fmt(r['rms'], s, digits)} | {rel} | {_fmt(r['half_width'], s, digits)} "
            f"| {round(r['excited'] * r['seeds'])}/{r['seeds']} | {r['covered']}/{r['seeds']} ({100 * r['coverage']:.0f} %) |"
        )
    return "\n".join(lines)


def _print_accuracy(acc: dict[str, Any]) -> None:
    n = len(acc["runs"])
    walls = [r["wall_s"] for r in acc["runs"]]
    print(
        f"\nAccuracy over {n} seeds ({acc['first_seed']}–{acc['first_seed'] + n - 1}) of the "
        f"'{ACCURACY_SCENARIO}' scenario ({ACCURACY_DURATION_S:.0f} s, every injected value "
        f"known), tuned from latencies 0 and the antenna at the CG: tune {np.mean(walls):.1f} s "
        f"mean ({min(walls):.1f}–{max(walls):.1f}), "
        f"{np.mean([r['replays'] for r in acc['runs']]):.0f} replays; "
        f"{sum(r['converged'] for r in acc['runs'])}/{n} converged; scored with the optimal "
        f"magnetometer gain on {sum(r.get('predictor') == 'optimal' for r in acc['runs'])}/{n} "
        "(tuning.predictor)"
    )
    before = [r["truth_position_rms_m"]["before"] for r in acc["runs"]]
    after = [r["truth_position_rms_m"]["after"] for r in acc["runs"]]
    if all(x is not None for x in before + after):
        print(
            f"position RMS against truth, input → tuned configuration: median "
            f"{np.median(before):.3f} → {np.median(after):.3f} m "
            f"(lower on {sum(a < b for a, b in zip(after, before, strict=True))}/{n} seeds)"
        )
    print()
    print(markdown_table(acc["table"], n))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="seeds of the accuracy table")
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--quick", action="store_true", help="3 seeds")
    parser.add_argument("--minutes", type=int, default=10, help="flight of the timed tune")
    parser.add_argument("--no-timing", action="store_true", help="the accuracy table only")
    parser.add_argument(
        "--json", nargs="?", const="-", metavar="PATH",
        help="write the results as one JSON object (to PATH, default standard output)",
    )  # fmt: skip
    args = parser.parse_args()
    seeds = 3 if args.quick else args.seeds
    machine = _machine()
    result: dict[str, Any] = {"machine": machine, "python": platform.python_version()}
    if not args.no_timing:
        result["timing"] = timing(args.minutes)
        if args.json != "-":
            _print_timing(result["timing"], machine)
    config_path = start_config()
    runs = []
    for seed in range(args.first_seed, args.first_seed + seeds):
        runs.append(tune_seed(seed, config_path))
        r = runs[-1]
        print(f"seed {seed}: {r['wall_s']:.1f} s, {r['replays']} replays", file=sys.stderr)
    table = accuracy_table(runs)
    result["accuracy"] = {
        "scenario": ACCURACY_SCENARIO,
        "duration_s": ACCURACY_DURATION_S,
        "simulator_settings": KNOWN,
        "start_config": START_TOML,
        "first_seed": args.first_seed,
        "runs": runs,
        "table": table,
        "markdown": markdown_table(table, len(runs)),
    }
    if args.json == "-":
        print(json.dumps(result, default=float))
        return
    if runs:  # --seeds 0: the timing alone
        _print_accuracy(result["accuracy"])
    if args.json is not None:
        Path(args.json).write_text(json.dumps(result, default=float, indent=1), encoding="utf-8")
        print(f"\nwritten to {args.json}")


if __name__ == "__main__":
    main()
