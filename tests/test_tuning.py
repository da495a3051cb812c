"""Tuning against a simulator whose every injected value is known (fixed seeds).

The aggressive scenario starts tuning from a configuration that knows nothing (latencies 0,
antenna at the CG, Table 2 noise); the truth of each latency is what the filter can see in
this log (nav_tune.tuning.recovery: the configured latency plus the recorder's read delay, on the
replay's clock), of the lever arm and the GPS noise what the simulator injected.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.aiding import AID_SOURCES
from nav_tune.estimation import ReplayInputs
from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.config import FilterConfig
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning import likelihood as lk
from nav_tune.tuning.excitation import flight_excitation, unexcited_knobs
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.recovery import effective_latencies, tuning_truths
from nav_tune.tuning.run import TuneOutcome, _validation_warnings, run_tune, tune_summary
from nav_tune.tuning.space import RANGE_AXIAL_AXIS, parameter_space

from .conftest import WHITE_NOISE

SimLog = Callable[..., Log]

# White sensor noise only, and a receiver that over-reports its σ fivefold (the filter's R
# must come from the fit, not from the receiver).
CLEAN = {
    **WHITE_NOISE,
    "gps__reported_position_sigma_m": [0.05, 0.05, 0.1],
    "gps__reported_velocity_sigma_mps": [0.1, 0.1, 0.15],
}
IMU_LATENCY_S = 0.008  # the simulator's IMU latency, known to the user (its datasheet)
KNOWS_NOTHING = f"""
[filter]
imu_latency_s = {IMU_LATENCY_S}
[gps]
antenna_position_m = [0.0, 0.0, 0.0]
"""


def _start_config(tmp_path: Path) -> Path:
    path = tmp_path / "start.toml"
    path.write_text(KNOWS_NOTHING, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def aggressive(
    simulated_log: SimLog, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Log, TuneOutcome, dict[str, Any]]:
    log = simulated_log("aggressive", 120.0, seed=1, **CLEAN)
    outcome = run_tune(log, _start_config(tmp_path_factory.mktemp("tune")))
    return log, outcome, tune_summary(outcome)


def _sim(log: Log, key: str) -> Any:
    return log.metadata["simulation"][key]


def test_latencies_lever_arm_and_gps_noise_are_recovered_from_a_configured_zero(
    aggressive: tuple[Log, TuneOutcome, dict[str, Any]],
) -> None:
    """The issue's accuracy: GPS latencies within 5 ms, the antenna within 3 cm per axis,
    the GPS position σ within 15 % — found from latencies of 0 and an antenna at the CG."""
    log, _, summary = aggressive
    gps = summary["gps"]
    truth = effective_latencies(log, imu_latency_s=IMU_LATENCY_S)
    assert gps["position_latency_s"]["value"] == pytest.approx(
        truth.gps_position_latency_s, abs=0.005
    )
    assert gps["velocity_latency_s"]["value"] == pytest.approx(
        truth.gps_velocity_latency_s, abs=0.005
    )
    np.testing.assert_allclose(
        gps["lever_arm_m"]["value"], _sim(log, "gps.antenna_position_m"), atol=0.03
    )
    np.testing.assert_allclose(
        gps["position_sigma_m"]["value"], _sim(log, "gps.position_noise_m"), rtol=0.15
    )
    # The velocity σ: north and down within 15 %, east within 40 % (it absorbs part of
    # what the lever-arm term ω × r gets wrong in the pirouettes; see the closing note).
    vel = np.asarray(gps["velocity_sigma_mps"]["value"])
    true_vel = np.asarray(_sim(log, "gps.velocity_noise_mps"))
    assert np.all(np.abs(vel / true_vel - 1.0) < [0.15, 0.4, 0.15])
    for name in ("position_latency_s", "velocity_latency_s", "lever_arm_m"):
        assert np.all(gps[name]["excited"]), name


def test_the_imus_own_noise_is_measured_and_is_the_process_noise_prior(
    aggressive: tuple[Log, TuneOutcome, dict[str, Any]],
) -> None:
    """The IMU's σ per sample within 15 % of what the simulator injected: the Allan
    deviation of the flight's longest static stretch (``--json``'s ``allan``), per body
    axis. It is the likelihood's prior for the process noise; the likelihood's own value,
    the filter's effective process noise, moves from it where the flight's innovations
    say so (on this seed east's accelerometer σ went to 0.27 m/s²: not the IMU's noise,
    and not asserted here)."""
    log, outcome, summary = aggressive
    assert outcome.allan.ok, outcome.allan.reason
    allan = summary["allan"]
    np.testing.assert_allclose(
        allan["accel_sigma_mps2"]["value"], _sim(log, "imu.accel_noise_mps2"), rtol=0.15
    )
    np.testing.assert_allclose(
        allan["gyro_sigma_radps"]["value"], _sim(log, "imu.gyro_noise_radps"), rtol=0.15
    )
    measured = {k.name: k.measured_prior for k in outcome.space.knobs if k.measured_prior}
    assert {"process.quat_var_ps", "process.accel_var_m2ps3[0]"} <= set(measured)
    assert all(p.method == "allan" for p in measured.values())


# The --json entries whose 95 % intervals the coverage test checks: (group, name, axis,
# the truth's name in nav_tune.tuning.recovery.tuning_truths).
COVERED = (
    ("gps", "position_latency_s", None, "gps_pos_lat"),
    ("gps", "velocity_latency_s", None, "gps_vel_lat"),
    *(("gps", "lever_arm_m", i, f"arm{i}") for i in range(3)),
    *(("gps", "position_sigma_m", i, f"pos_sigma{i}") for i in range(3)),
    *(("gps", "velocity_sigma_mps", i, f"vel_sigma{i}") for i in range(3)),
    *(("imu", "accel_sigma_mps2", i, "accel_sigma") for i in range(3)),
    ("imu", "gyro_sigma_radps", None, "gyro_sigma"),
)
COVERAGE_SEEDS = (2, 3)  # and seed 1, the module's flight


def _covered(summary: dict[str, Any], truth: dict[str, float]) -> list[tuple[str, bool]]:
    out = []
    for group, name, axis, truth_name in COVERED:
        p = summary[group][name]
        lo, hi = p["ci95"] if axis is None else p["ci95"][axis]
        label = name if axis is None else f"{name}[{axis}]"
        out.append((label, bool(lo <= truth[truth_name] <= hi)))
    return out


def test_the_intervals_cover_the_truth_over_three_seeds(
    aggressive: tuple[Log, TuneOutcome, dict[str, Any]],
    simulated_log: SimLog,
    tmp_path: Path,
) -> None:
    """The issue's coverage, on the 3 seeds CI affords (bench/bench_tune.py runs 20): of
    the 45 intervals of the GPS latencies, lever arm and noise σ and the IMU's σ, at least
    85 % contain the truth (honest 95 % intervals fall below that on 0.7 % of such runs; the
    intervals before this check covered the latencies on a quarter of the seeds). It held
    once the static alignment's P became the levelling's instead of a diagonal (38 of 45
    before)."""
    log, _, summary = aggressive
    results = _covered(summary, tuning_truths(log, IMU_LATENCY_S))
    for seed in COVERAGE_SEEDS:
        other = simulated_log("aggressive", 120.0, seed=seed, **CLEAN)
        other_summary = tune_summary(run_tune(other, _start_config(tmp_path)))
        results += _covered(other_summary, tuning_truths(other, IMU_LATENCY_S))
    missed = [label for label, inside in results if not inside]
    assert len(results) == 3 * len(COVERED)
    assert len(missed) <= 0.15 * len(results), missed


def test_the_tuned_configuration_beats_the_start_against_truth(
    aggressive: tuple[Log, TuneOutcome, dict[str, Any]],
) -> None:
    """Replayed in the real-time filter, the tuned configuration's errors against the
    simulated truth are far below the untuned one's, and every sensor's NIS moves to its
    expectation (mean NIS/dimension within 0.35 of 1, the χ² 95 % interval holding ≥ 90 %).

    The magnetometer's only nearer its expectation than before (0.16 on this seed), within
    0.6: fitted by the optimal predictor, the noise is the simulator's own (the bias random
    walks within 15 % of it), and the flight filter's heading-only gain is over-confident
    there — NIS 1.5, 0.97 with the optimal gain at the same configuration, 0.78 with the
    bias random walks at Table 2's (tuning.predictor; the closing note of this change)."""
    _, _, summary = aggressive
    before, after = summary["validation"]["log"]["before"], summary["validation"]["log"]["after"]
    assert after["truth"]["position_rms_m"] < 0.1 * before["truth"]["position_rms_m"]
    assert after["truth"]["velocity_rms_mps"] < 0.1 * before["truth"]["velocity_rms_mps"]
    assert after["truth"]["attitude_rms_deg"] < 0.5 * before["truth"]["attitude_rms_deg"]
    for name, s in after["sensors"].items():
        off = abs(s["mean_nis"] / s["nis_expected"] - 1.0)
        was = abs(before["sensors"][name]["mean_nis"] / s["nis_expected"] - 1.0)
        if name == "mag":
            assert off < min(0.6, was), (off, was)
        else:
            assert off < 0.35, name
        assert s["nis_in_95"] > 0.9, name


def test_the_receivers_own_sigma_is_scored_against_fixed_variances(
    aggressive: tuple[Log, TuneOutcome, dict[str, Any]],
) -> None:
    """The simulated receiver reports 5× its real σ: the fitted scale on it is 1/5 (within
    10 %, its interval holding 0.2), and the choice between the models is the lower AIC."""
    _, _, summary = aggressive
    model = summary["gps_noise_model"]
    assert model["scale"]["value"] == pytest.approx(0.2, rel=0.1)
    lo, hi = model["scale"]["ci95"]
    assert lo <= 0.2 <= hi
    assert model["chosen"] == min(model["aic"], key=lambda k: model["aic"][k])


def test_the_likelihood_scores_the_optimal_predictor_where_the_model_holds(
    aggressive: tuple[Log, TuneOutcome, dict[str, Any]],
) -> None:
    """A white-noise magnetometer whose calibration the configuration knows: the optimal
    predictor (mag.heading_only = false) is the likelier on the same measurements, the
    intervals come from its fit, and the tuned configuration keeps the flight filter's
    heading-only gain. Scored with that gain instead, this seed's east accelerometer σ
    went to 0.27 m/s² (the IMU's is 0.1): the optimal predictor's is within 30 %."""
    log, outcome, summary = aggressive
    predictor = summary["predictor"]
    assert predictor["chosen"] == "optimal", predictor
    assert predictor["nll"]["optimal"] < predictor["nll"]["heading_only"]
    assert predictor["reason"] == ""
    assert outcome.problem.base_config.mag.heading_only is False
    assert outcome.tuned.config.mag.heading_only is True
    accel = summary["imu"]["accel_sigma_mps2"]
    true_accel = _sim(log, "imu.accel_noise_mps2")
    for axis in range(3):
        if accel["excited"][axis]:
            assert accel["value"][axis] == pytest.approx(true_accel, rel=0.3), axis


def test_a_compass_the_configuration_miscalibrates_is_scored_with_the_flight_filters_gain(
    simulated_log: SimLog, tmp_path: Path
) -> None:
    """A 9 µT hard iron the configuration says is 0: the optimal predictor is the likelier
    (it corrects the tilt the wrong heading causes) but at its θ the flight filter's gate
    rejects most GPS positions, so the heading-only fit is kept, and a warning says why."""
    log = simulated_log("aggressive", 60.0, seed=1, **CLEAN, mag__hard_iron_t=[8e-6, -5e-6, 0.0])
    path = tmp_path / "miscalibrated.toml"
    path.write_text(KNOWS_NOTHING + "[mag]\nhard_iron_t = [0.0, 0.0, 0.0]\n", encoding="utf-8")
    outcome = run_tune(log, path)
    choice = outcome.predictor
    assert choice.nll["optimal"] < choice.nll["heading_only"]
    assert choice.chosen == "heading_only"
    rejected = choice.rejected
    assert rejected["optimal"]["gps_position"] > 0.3
    assert rejected["heading_only"]["gps_position"] < 0.1
    assert "gps_position" in choice.reason
    assert any(w.startswith("magnetometer: ") for w in outcome.warnings)
    assert outcome.problem.base_config.mag.heading_only is True


def test_the_tuned_toml_reads_back_to_the_tuned_configuration(
    aggressive: tuple[Log, TuneOutcome, dict[str, Any]], tmp_path: Path
) -> None:
    """Tuned TOML in the configuration schema: `replay --config tuned.toml` reads it as is,
    every fitted key says its method and interval, and the diff lists what changed."""
    log, outcome, summary = aggressive
    path = tmp_path / "tuned.toml"
    path.write_text(outcome.toml(), encoding="utf-8")
    assert resolve_for_log(log, path).config == outcome.tuned.config
    text = path.read_text(encoding="utf-8")
    assert "position_latency_s = " in text and "tuned: likelihood, 95 % [" in text
    changed = {c["key"] for c in summary["changed"]}
    assert {"gps.position_latency_s", "gps.velocity_latency_s", "gps.antenna_position_m"} <= changed


def test_a_hover_keeps_the_latencies_and_lever_arm_at_their_priors(simulated_log: SimLog) -> None:
    """fig18 hovers and climbs straight up: no horizontal acceleration, no turns. The GPS
    and magnetometer latencies and the antenna are reported as not excited, keep the
    configured values and name the manoeuvre that would excite them."""
    log = simulated_log("fig18", 45.0, seed=1)
    outcome = run_tune(log)
    p = outcome.parameters
    for key in ("gps.position_latency_s", "gps.velocity_latency_s", "mag.latency_s"):
        assert p[key].excited == (False,), key
        assert p[key].value == p[key].prior, key
        assert "acceleration" in p[key].note or "yaw" in p[key].note, key
    antenna = p["gps.antenna_position_m"]
    assert antenna.excited == (False, False, False)
    assert antenna.value == tuple(outcome.resolved.config.gps.antenna_position_m)
    assert "rotations" in antenna.note
    assert any("gps.antenna_position_m" in w for w in outcome.warnings)


def _inputs(log: Log, config: FilterConfig) -> ReplayInputs:
    return driver.replay_inputs(log, config)


def test_theta_comes_from_the_aid_source_table(simulated_log: SimLog) -> None:
    """θ holds each row's latency, noise and mounting keys exactly when the log has the
    row's data and the configuration enables it; a range sensor's axial offset is not a
    knob; the process keys are always there."""
    log = simulated_log("aggressive", 20.0, seed=3)
    config = resolve_for_log(log, None).config
    inputs = _inputs(log, config)
    space = parameter_space(config, inputs)
    keys = set(space.keys)
    for row in AID_SOURCES:
        present = len(inputs.aid(row.name).t_s) > 0
        for key in (row.latency_key, *row.noise_keys[:1]):
            assert (key in keys) == present, key
    assert not any(
        k.index == RANGE_AXIAL_AXIS and k.key in ("sonar.position_m", "radar.position_m")
        for k in space.knobs
    )
    off = parameter_space(config.with_values({"radar.enabled": False}), inputs)
    assert "radar.latency_s" not in off.keys and "process.quat_var_ps" in off.keys


def test_the_fisher_information_matches_the_curvature_of_the_likelihood(
    simulated_log: SimLog,
) -> None:
    """The expected information the intervals rest on, from one forward-difference
    replay per knob, against the observed curvature of L by central second differences
    (three replays) — for a latency and a noise variance at the truth."""
    log = simulated_log("aggressive", 60.0, seed=4, **CLEAN)
    config = resolve_for_log(log, None).config.with_values(
        {
            "filter.imu_latency_s": IMU_LATENCY_S,
            "gps.position_var_m2": (1e-4, 1e-4, 4e-4),
            "gps.velocity_var_m2ps2": (4e-4, 4e-4, 9e-4),
        }
    )
    truth = effective_latencies(log, imu_latency_s=IMU_LATENCY_S)
    config = config.with_values(
        {
            "gps.position_latency_s": truth.gps_position_latency_s,
            "gps.velocity_latency_s": truth.gps_velocity_latency_s,
        }
    )
    inputs = _inputs(log, config)
    init = driver.initial_state(log, inputs, config)
    space = parameter_space(config, inputs, only=["gps.position_latency_s", "gps.position_var_m2"])
    problem = lk.LikelihoodProblem(inputs, init, config, space, workers=1)
    u = space.prior_u()
    problem.screen(u)
    sens = lk.sensitivity(problem, u, list(range(len(space))))
    for name, h in (("gps.position_latency_s", 0.01), ("gps.position_var_m2[0]", 0.2)):
        i = space.index(name)
        values = []
        for d in (-h, 0.0, h):
            v = u.copy()
            v[i] += d
            values.append(problem.evaluate(v).nll)
        curvature = (values[0] - 2 * values[1] + values[2]) / h**2
        assert sens.information[i, i] == pytest.approx(curvature, rel=0.35), name


def test_excitation_reads_the_flight(simulated_log: SimLog) -> None:
    """The physical half of "excited": the aggressive flight has horizontal acceleration,
    turns and swept attitude; fig18 (vertical moves only) has vertical acceleration and none
    of the others, so its GPS latencies and horizontal-axis mounts are held."""
    agg = _inputs(simulated_log("aggressive", 120.0, seed=1, **CLEAN), FilterConfig())
    hover_log = simulated_log("fig18", 45.0, seed=1)
    hover = _inputs(hover_log, FilterConfig())
    e_agg, e_hover = flight_excitation(agg), flight_excitation(hover)
    assert e_agg.seconds["horizontal_acceleration"] > 20.0
    assert min(e_agg.sweep_rad) > 0.5
    assert e_hover.seconds["horizontal_acceleration"] == 0.0
    assert e_hover.seconds["vertical_acceleration"] > 5.0
    assert max(e_hover.sweep_rad) < 0.1
    config = resolve_for_log(hover_log, None).config
    space = parameter_space(config, hover)
    held = {space.knobs[i].name for i in unexcited_knobs(space, e_hover)}
    assert {"gps.position_latency_s", "gps.velocity_latency_s", "mag.latency_s"} <= held
    assert {f"gps.antenna_position_m[{i}]" for i in range(3)} <= held
    assert "sonar.latency_s" not in held


def test_parameter_json_is_the_interface() -> None:
    """Scalars as numbers and [lo, hi], vectors as lists; a non-finite bound is null."""
    scalar = Parameter.scalar(
        "latency_s", "gps.position_latency_s", "s", 0.05, (0.04, 0.06),
        excited=True, method="likelihood", prior=0.0,
    )  # fmt: skip
    assert scalar.to_json()["ci95"] == [0.04, 0.06] and scalar.to_json()["value"] == 0.05
    vector = Parameter(
        "position_m", "sonar.position_m", "m", (1.0, 2.0, 0.3),
        ((0.9, 1.1), (1.9, 2.1), (math.nan, math.nan)), (True, True, False),
        "likelihood", (0.0, 0.0, 0.3),
    )  # fmt: skip
    j = vector.to_json()
    assert j["ci95"][2] == [None, None] and j["excited"] == [True, True, False]
    assert vector.covers((1.05, 2.5, 0.3)) == (True, False, False)
    with pytest.raises(ValueError, match="method"):
        Parameter.scalar("x", "k", "s", 0.0, (0.0, 0.0), excited=True, method="guess", prior=0.0)


def test_the_validation_says_where_the_tuned_replay_is_farther_from_the_onboard_estimate() -> None:
    """Guards the validation's onboard warnings (tuning.run._validation_warnings): position
    and attitude each said when the tuned replay is more than twice and over the floor
    (0.1 m, 1°) farther from the onboard estimate than the input's, and not otherwise."""

    def validation(pos: tuple[float, float], att: tuple[float, float]) -> dict[str, Any]:
        side = [
            {"sensors": {}, "vs_onboard": {"position_rms_m": p, "attitude_rms_deg": a}}
            for p, a in zip(pos, att, strict=True)
        ]
        return {"log": {"before": side[0], "after": side[1]}}

    assert _validation_warnings(validation((0.0284, 0.161), (0.206, 3.0))) == [
        "this log: the tuned replay's position is 0.161 m RMS from the onboard estimate, "
        "the input configuration's 0.0284 m",
        "this log: the tuned replay's attitude is 3° RMS from the onboard estimate, "
        "the input configuration's 0.206°",
    ]
    assert _validation_warnings(validation((0.2, 0.3), (2.27, 2.08))) == []  # better, or < 2×
    assert _validation_warnings(validation((0.01, 0.05), (0.2, 0.9))) == []  # under the floors
