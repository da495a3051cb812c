"""Smoother cost against flight length, beside the EKF replay and a bare GTSAM graph.

For simulated missions of 2, 10 and 30 minutes (``nav-tune simulate --scenario mission
--duration …``; 100 Hz IMU, GPS 5 Hz, magnetometer 20 Hz, sonar and radar 10 Hz) this
times, in one run:

* the EKF replay (C++ batch driver) of the log, with the smoother's own configuration,
  inputs and initialisation (the EKF whose states are its initial guess);
* the full smoother (``nav_tune.smoother.run.run_smoother``: EKF initial guess, graph with
  IMU preintegration, GPS position and velocity with lever arm, heading, altimeters,
  terrain, robust kernels; batch Levenberg–Marquardt; marginals; IMU-rate output);
* the baseline: a bare GTSAM graph of the same flight — CombinedImuFactor between the
  same keyframes, GPSFactorArm at each, priors on the first state — built from the same
  samples and initial values and solved with the same batch Levenberg–Marquardt.

Usage: ``python bench/bench_smoother.py [--minutes 2 10 30] [--json]``. Logs are simulated
and decoded once and kept in build/bench/.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import gtsam
import numpy as np
from _missions import mission_log
from gtsam.symbol_shorthand import B, V, X

from nav_tune.replay import driver
from nav_tune.smoother.graph import SmootherGraph, imu_factors, imu_timeline, with_cg_force
from nav_tune.smoother.run import run_smoother


def bare_seconds(
    sg: SmootherGraph, inputs: Any, config: Any, max_iterations: int
) -> tuple[float, int]:
    """Wall time of the baseline, built from scratch: the same IMU timeline preintegrated
    between the same keyframes (CombinedImuFactor), GPSFactorArm at every GPS position,
    priors on the first pose, velocity and bias, the same initial values; solved by GTSAM's
    own batch Levenberg–Marquardt (no Python factors, so GTSAM's optimizer is usable)."""
    start = time.perf_counter()
    kf = sg.keyframe_t_s
    guess = sg.initial_guess
    bias = np.stack([np.interp(kf, guess.t_s, guess.x[:, i]) for i in range(10, 16)], axis=1)
    gyro_bias = np.stack(
        [np.interp(sg.timeline.t_s, guess.t_s, guess.x[:, i]) for i in range(13, 16)], axis=1
    )
    timeline = with_cg_force(
        imu_timeline(inputs, kf), gyro_bias, np.asarray(config.imu_position_m, dtype=np.float64)
    )
    graph = gtsam.NonlinearFactorGraph()
    for factor in imu_factors(timeline, config, kf, bias):
        graph.add(factor)
    arm = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
    noise = gtsam.noiseModel.Diagonal.Variances(np.asarray(config.gps.position_var_m2))
    gps = sg.measurements["gps_position"]
    for i in gps.factor_index:  # the full graph's GPSFactorArm (no calibration variables)
        full = sg.factors[i]
        graph.add(gtsam.GPSFactorArm(full.keys()[0], full.measurementIn(), arm, noise))
    init = sg.initial
    iso = gtsam.noiseModel.Isotropic.Sigma
    graph.add(gtsam.PriorFactorPose3(X(0), init.atPose3(X(0)), iso(6, 0.1)))
    graph.add(gtsam.PriorFactorVector(V(0), init.atVector(V(0)), iso(3, 0.1)))
    graph.add(gtsam.PriorFactorConstantBias(B(0), init.atConstantBias(B(0)), iso(6, 0.1)))
    values = gtsam.Values()
    for k in range(len(kf)):
        values.insert(X(k), init.atPose3(X(k)))
        values.insert(V(k), init.atVector(V(k)))
        values.insert(B(k), init.atConstantBias(B(k)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(1e-4)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    optimizer.optimize()
    return time.perf_counter() - start, int(optimizer.iterations())


def run_one(minutes: int) -> dict[str, Any]:
    log = mission_log(minutes)
    outcome = run_smoother(log)
    # The EKF the smoother ran for its initial guess: its configuration, inputs and
    # initialisation, replayed alone (stage_s["ekf"] also counts the input preparation).
    t0 = time.perf_counter()
    driver.replay(outcome.inputs, outcome.resolved.config, outcome.init)
    ekf_s = time.perf_counter() - t0
    s = outcome.summary
    stages = s["stage_s"]
    bare_s, bare_iterations = bare_seconds(
        outcome.graph, outcome.inputs, outcome.resolved.config, outcome.smoother.max_iterations
    )
    return {
        "minutes": minutes,
        "keyframes": s["keyframes"],
        "factors": s["factors"],
        "ekf_s": ekf_s,
        "smoother_s": s["wall_s"],
        "smoother_stages_s": stages,
        "smoother_iterations": s["iterations"],
        "bare_s": bare_s,
        "bare_iterations": bare_iterations,
        "ratio_to_bare": s["wall_s"] / bare_s,
        "smoother_position_rms_m": s.get("position_rms_m"),
    }


def _print(rows: list[dict[str, Any]]) -> None:
    print(f"{'flight':>7} {'keyframes':>9} {'factors':>8} {'EKF s':>7} {'smoother s':>11} "
          f"{'bare GTSAM s':>13} {'ratio':>6} {'iterations':>10}")  # fmt: skip
    for r in rows:
        print(
            f"{r['minutes']:>5} min {r['keyframes']:>9,} {r['factors']:>8,} {r['ekf_s']:>7.3f} "
            f"{r['smoother_s']:>11.2f} {r['bare_s']:>13.2f} {r['ratio_to_bare']:>5.1f}× "
            f"{r['smoother_iterations']:>4} / {r['bare_iterations']}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=int, nargs="+", default=[2, 10, 30])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    rows = [run_one(m) for m in args.minutes]
    if args.json:
        print(json.dumps({"rows": rows}, default=float))
    else:
        _print(rows)


if __name__ == "__main__":
    main()
