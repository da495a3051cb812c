"""Compass calibration: how often its 95 % intervals cover the injected iron, over seeds.

For ``--seeds`` seeds (from ``--first-seed``), the "aggressive" scenario (``--duration``
s, default 120: pirouettes at ±90 °/s, so the heading covers the circle) is simulated with
a hard iron, a symmetric soft iron and a declination drawn from the seed (hard iron each
axis uniform in ±10 µT, soft iron diagonal 1 ± 0.05 and off-diagonal ± 0.02, declination
uniform in ±10°), the earth field's intensity and inclination the World Magnetic Model's at
the site (what the calibration holds, as tests/test_tuning_compass.py sets them), and only
the known errors (``KNOWN_ERRORS_ONLY``: no IMU vibration, GPS wander or outliers, so that
the noise the tune finds has one true value). The calibration
(:func:`nav_tune.tuning.compass.calibrate_log`, what ``tune --compass`` runs) starts from
what a user has: no iron, S = I, the declination 3° off the truth (and, against a
GPS-heading reference, the GPS latencies and noise the tune finds), and is fitted against
``--reference`` (default ``truth``: the intervals are then the fit's own; against
``smoother`` they also hold the smoother's attitude error, through its marginal σ).

Printed per parameter: the truth's spread over seeds, the fit's bias and RMS error, the
mean half-width of the 95 % interval, on how many seeds it was excited, and the coverage
(the fraction of excited seeds whose interval holds the truth: 90–99 % for honest
intervals over ≥ 20 seeds); then the wall time per seed (simulation and decoding apart
from the calibration) and the machine. The baseline a ratio is measured against: one
replay of the same log with the starting configuration (best of 3), so that "a calibration
costs N replays" is comparable across machines.

Usage: ``python bench/bench_compass.py [--seeds 20] [--first-seed 200] [--duration 120]
[--reference truth|ekf|smoother] [--json PATH]``. Logs are simulated and decoded once and
kept in build/bench/.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from _missions import simulated_log
from bench_replay import _machine

from nav_tune.atomic import atomic_output
from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.config import ResolvedConfig
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning.compass import REFERENCES, CompassFit, calibrate_log, site_field
from nav_tune.tuning.recovery import IMU_RATE_HZ, KNOWN_ERRORS_ONLY, tuning_truths

SCENARIO: Final = "aggressive"
IMU_LATENCY_S: Final = 0.008  # the simulator's, the clock the GPS latencies are against
DECLINATION_START_ERROR_DEG: Final = 3.0
# (name, parameter, element): the rows of the table, in the fit's order.
ROWS: Final = (
    *((f"hard_iron_{a} [µT]", "hard_iron_t", i, 1e6) for i, a in enumerate("xyz")),
    *(
        (f"soft_iron_{n}", "soft_iron", i, 1.0)
        for i, n in enumerate(("xx", "yy", "zz", "xy", "xz", "yz"))
    ),
    ("declination [deg]", "declination_rad", 0, math.degrees(1.0)),
)


@dataclass(frozen=True)
class Injected:
    """What one seed's simulator is given: hard iron (T), soft iron S, declination (deg)."""

    hard_iron_t: list[float]
    soft_iron: list[list[float]]
    declination_deg: float

    @classmethod
    def draw(cls, seed: int) -> Injected:
        rng = np.random.default_rng(seed)
        diag = 1.0 + rng.uniform(-0.05, 0.05, 3)
        off = rng.uniform(-0.02, 0.02, 3)
        s = [[diag[0], off[0], off[1]], [off[0], diag[1], off[2]], [off[1], off[2], diag[2]]]
        return cls(
            [float(x) for x in rng.uniform(-10e-6, 10e-6, 3)],
            [[float(x) for x in row] for row in s],
            float(rng.uniform(-10.0, 10.0)),
        )

    def truth(self, parameter: str, element: int) -> float:
        s = self.soft_iron
        soft = [s[0][0], s[1][1], s[2][2], s[0][1], s[0][2], s[1][2]]
        values = {
            "hard_iron_t": self.hard_iron_t,
            "soft_iron": soft,
            "declination_rad": [math.radians(self.declination_deg)],
        }
        return float(values[parameter][element])


def _log(seed: int, duration_s: float, injected: Injected) -> Log:
    probe = simulated_log(f"compass_probe_{seed}", SCENARIO, 5.0, seed, {})
    site = site_field(probe)
    settings = {
        **KNOWN_ERRORS_ONLY,
        "mag.hard_iron_t": injected.hard_iron_t,
        "mag.soft_iron": injected.soft_iron,
        "mag.declination_deg": injected.declination_deg,
        "mag.intensity_t": site.intensity_t,
        "mag.inclination_deg": math.degrees(site.inclination_rad),
    }
    return simulated_log(f"compass_{SCENARIO}_{duration_s:g}s_known_{seed}", SCENARIO,
                         duration_s, seed, settings)  # fmt: skip


def _start(log: Log, injected: Injected, reference: str) -> ResolvedConfig:
    """No iron, the declination off; against a GPS-heading reference (smoother, ekf) the GPS
    latencies and the GPS and IMU noise the tune would find (the simulator's,
    nav_tune.tuning.recovery): that heading, and the σ the reference states for it, are only
    as good as the GPS timing and noise, and ``tune --compass`` calibrates at its tuned
    configuration (with Table 2's GPS σ, 5 cm against the simulator's 1 cm, the smoother's
    tilt σ came out 5× its error)."""
    resolved = resolve_for_log(log, None)
    values: dict[str, Any] = {
        "mag.hard_iron_t": [0.0, 0.0, 0.0],
        "mag.soft_iron": np.eye(3).tolist(),
        "mag.declination_rad": math.radians(injected.declination_deg + DECLINATION_START_ERROR_DEG),
        "filter.imu_latency_s": IMU_LATENCY_S,
    }
    if reference != "truth":
        truth = tuning_truths(log, IMU_LATENCY_S)
        values["gps.position_latency_s"] = truth["gps_pos_lat"]
        values["gps.velocity_latency_s"] = truth["gps_vel_lat"]
        values["gps.position_var_m2"] = [truth[f"pos_sigma{i}"] ** 2 for i in range(3)]
        values["gps.velocity_var_m2ps2"] = [truth[f"vel_sigma{i}"] ** 2 for i in range(3)]
        # Per-sample σ to the filter's continuous-time densities (replay/config.py's doc).
        values["process.accel_var_m2ps3"] = [truth["accel_sigma"] ** 2 / IMU_RATE_HZ] * 3
        values["process.quat_var_ps"] = 0.25 * truth["gyro_sigma"] ** 2 / IMU_RATE_HZ
    return ResolvedConfig(resolved.config.with_values(values), resolved.sources, resolved.path)


def _replay_s(log: Log, resolved: ResolvedConfig) -> float:
    """One plain replay with ``resolved`` (best of 3, s): the baseline."""
    config = resolved.config
    inputs = driver.replay_inputs(log, config)
    init = driver.initial_state(log, inputs, config)
    best = math.inf
    for _ in range(3):
        t = time.perf_counter()
        driver.replay(inputs, config, init)
        best = min(best, time.perf_counter() - t)
    return best


@dataclass
class Tally:
    """One row's errors, half-widths and coverage over the excited seeds."""

    truths: list[float] = field(default_factory=list)
    errors: list[float] = field(default_factory=list)
    half_widths: list[float] = field(default_factory=list)
    covered: list[bool] = field(default_factory=list)
    seeds: int = 0

    def add(self, fit: CompassFit, parameter: str, element: int, truth: float) -> None:
        p = fit.parameters[parameter]
        self.seeds += 1
        self.truths.append(truth)
        if not p.excited[element]:
            return
        lo, hi = p.ci95[element]
        self.errors.append(p.value[element] - truth)
        self.half_widths.append(0.5 * (hi - lo))
        self.covered.append(lo <= truth <= hi)

    def row(self, scale: float) -> dict[str, Any]:
        e = np.asarray(self.errors) * scale
        n = len(e)
        return {
            "truth_sd": float(np.std(np.asarray(self.truths) * scale)),
            "bias": float(np.mean(e)) if n else math.nan,
            "rms": float(np.sqrt(np.mean(e**2))) if n else math.nan,
            "half_width": float(np.mean(self.half_widths) * scale) if n else math.nan,
            "excited": f"{n}/{self.seeds}",
            "coverage": float(np.mean(self.covered)) if n else math.nan,
        }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=200)
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--reference", choices=REFERENCES, default="truth")
    parser.add_argument("--json", type=Path, metavar="PATH")
    args = parser.parse_args(argv)
    tallies = {name: Tally() for name, *_ in ROWS}
    simulate_s, calibrate_s, replay_s = [], [], []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        injected = Injected.draw(seed)
        t = time.perf_counter()
        log = _log(seed, args.duration, injected)
        simulate_s.append(time.perf_counter() - t)
        start = _start(log, injected, args.reference)
        t = time.perf_counter()
        fit = calibrate_log(log, start, args.reference)
        calibrate_s.append(time.perf_counter() - t)
        replay_s.append(_replay_s(log, start))
        for name, parameter, element, _ in ROWS:
            tallies[name].add(fit, parameter, element, injected.truth(parameter, element))
        print(f"seed {seed}: {calibrate_s[-1]:.2f} s, heading RMS "
              f"{fit.heading_rms_deg['before']:.2f}° → {fit.heading_rms_deg['after']:.3f}°",
              file=sys.stderr, flush=True)  # fmt: skip
    table = {name: tallies[name].row(scale) for name, _, _, scale in ROWS}
    calibrate = float(np.median(calibrate_s))
    replay = float(np.median(replay_s))
    print(f"compass calibration ({args.reference} reference), {SCENARIO} {args.duration:g} s, "
          f"seeds {args.first_seed}–{args.first_seed + args.seeds - 1}")  # fmt: skip
    print(f"{'parameter':<20}{'truth sd':>10}{'bias':>10}{'rms':>10}{'95% ±':>10}"
          f"{'excited':>9}{'coverage':>10}")  # fmt: skip
    for name, r in table.items():
        print(f"{name:<20}{r['truth_sd']:>10.4g}{r['bias']:>10.3g}{r['rms']:>10.3g}"
              f"{r['half_width']:>10.3g}{r['excited']:>9}{r['coverage']:>10.0%}")  # fmt: skip
    print(f"wall time per seed (median): calibration {calibrate:.2f} s = "
          f"{calibrate / replay:.1f} replays of {replay:.3f} s; simulation and decoding "
          f"{float(np.median(simulate_s)):.1f} s (cached after the first run)")  # fmt: skip
    print(f"machine: {_machine()}")
    if args.json is not None:
        out = {"table": table, "calibrate_s": calibrate_s, "replay_s": replay_s,
               "machine": _machine(), "reference": args.reference}  # fmt: skip
        with atomic_output(args.json) as f:
            f.write(json.dumps(out, indent=1).encode("utf-8"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
