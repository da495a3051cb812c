"""The GPS gates: horizontal position, height and velocity gated apart, and the reset after
persistent rejection ([gps] reset_timeout_s), on a simulated flight with GPS glitches.

The glitch that loses a flight without the reset: the receiver comes back from an outage
with a bad solution (a 50 m offset north for 20 s — the classic reacquisition glitch).
After the outage the filter's position is uncertain enough that the first bad fixes pass
the gate; it follows them, its covariance collapses, and when the fixes turn good again they
are 50 m from an estimate that believes itself to a few decimetres, and the GPS velocity it
keeps fusing holds it there: every later fix is rejected. The reset moves the position to
the good fixes once they have been rejected for the timeout.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest

from nav_tune.estimatefile import estimate_stream
from nav_tune.estimation import (
    REJECTED_GATE,
    REJECTED_HORIZONTAL,
    REJECTED_VERTICAL,
    RESET,
    InitialState,
    ReplayInputs,
    ReplayResult,
    Vector3Columns,
)
from nav_tune.log import Log
from nav_tune.metrics import errors_against
from nav_tune.replay import driver
from nav_tune.replay.config import FilterConfig, resolve_config
from nav_tune.replay.oracle import oracle_replay
from nav_tune.summary import summarize

from .conftest import assert_replays_agree

SimLog = Callable[..., Log]

# No GPS at all (filter seconds): 20 s lets the 50 m pass the gate after it. (After 40 s
# P_pos is 5e4 m², and the first fix's P − P²/(P + R) keeps 1e-9 of P: the two engines'
# rounding differs at that level, beyond what tests/conftest.py's agreement allows.)
OUTAGE_S = (60.0, 80.0)
GLITCH_S = 20.0  # then this long of position fixes offset by GLITCH_M
GLITCH_M = np.array([50.0, 0.0, 0.0])
TIMEOUT_S = 7.0
VERTICAL_GLITCH_S = (35.0, 39.0)  # height fixes 20 m off


def _select(cols: Vector3Columns, keep: np.ndarray) -> Vector3Columns:
    return Vector3Columns(
        cols.t_s[keep],
        tuple(c[keep] for c in cols.value),  # type: ignore[arg-type]
        tuple(c[keep] for c in cols.sigma),  # type: ignore[arg-type]
    )


def _offset(cols: Vector3Columns, t0: float, t1: float, offset: np.ndarray) -> Vector3Columns:
    bad = (cols.t_s >= t0) & (cols.t_s < t1)
    value = tuple(np.where(bad, c + d, c) for c, d in zip(cols.value, offset, strict=True))
    return Vector3Columns(cols.t_s.copy(), value, cols.sigma)  # type: ignore[arg-type]


def reacquisition_glitch(inputs: ReplayInputs) -> ReplayInputs:
    """``inputs`` with the GPS out over OUTAGE_S and its position fixes GLITCH_M off for
    GLITCH_S after it."""
    t0, t1 = OUTAGE_S
    pos, vel = inputs.gps_position, inputs.gps_velocity
    pos = _select(pos, (pos.t_s < t0) | (pos.t_s >= t1))
    vel = _select(vel, (vel.t_s < t0) | (vel.t_s >= t1))
    pos = _offset(pos, t1, t1 + GLITCH_S, GLITCH_M)
    return dataclasses.replace(inputs, gps_position=pos, gps_velocity=vel)


@pytest.fixture(scope="module")
def flight(
    simulated_log: SimLog,
) -> tuple[Log, ReplayInputs, FilterConfig, InitialState]:
    log = simulated_log("aggressive", 120.0, seed=1)
    cfg = resolve_config(None, log.vehicle, origin=log.origin).config
    inputs = driver.replay_inputs(log, cfg)
    return log, inputs, cfg, driver.initial_state(log, inputs, cfg)


def position_error(
    log: Log, result: ReplayResult, inputs: ReplayInputs
) -> tuple[np.ndarray, np.ndarray]:
    """(filter seconds, horizontal and vertical position error against the truth, m)."""
    err = errors_against(estimate_stream(result), log["truth"])
    t = (err.t_ns - inputs.t0_ns) * 1e-9
    return t, err.position


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def test_reacquisition_glitch_is_lost_without_the_reset_and_recovered_with_it(
    flight: tuple[Log, ReplayInputs, FilterConfig, InitialState],
) -> None:
    log, clean_inputs, cfg, init = flight
    assert cfg.gps.reset_timeout_s == TIMEOUT_S  # the default
    inputs = reacquisition_glitch(clean_inputs)
    clean = driver.replay(clean_inputs, cfg, init)
    never = driver.replay(inputs, cfg.with_values({"gps.reset_timeout_s": 0.0}), init)
    reset = driver.replay(inputs, cfg, init)
    glitch_end = OUTAGE_S[1] + GLITCH_S
    t, e_clean = position_error(log, clean, clean_inputs)
    settled = t > glitch_end + TIMEOUT_S + 1.0
    normal = rms(e_clean[settled])
    assert normal < 0.6

    # Without the reset: the filter followed the bad fixes out of the outage, and rejects
    # every good horizontal fix after them, to the end of the flight (its height, gated
    # apart, still fuses), 50 m off.
    rec = never.innovations["gps_position"]
    late = rec.t_s > glitch_end
    assert late.sum() > 90
    assert (rec.status[(rec.t_s > OUTAGE_S[1]) & (rec.t_s < OUTAGE_S[1] + 5.0)] == 0).all()
    assert (rec.status[late] == REJECTED_HORIZONTAL).all()
    _, e_never = position_error(log, never, inputs)
    assert rms(e_never[settled]) > 45.0

    # With it: reset at the first good fix after the timeout, and fused from the next.
    rec = reset.innovations["gps_position"]
    after_end = rec.t_s > glitch_end
    first_reset = rec.t_s[after_end & (rec.status == RESET)][0]
    fix_period = float(np.median(np.diff(clean_inputs.gps_position.t_s)))
    assert glitch_end + TIMEOUT_S < first_reset <= glitch_end + TIMEOUT_S + fix_period + 1e-9
    k = int(np.flatnonzero(rec.t_s == first_reset)[0])
    assert rec.status[k + 1] == 0
    assert abs(rec.innovation[k + 1]).max() < 0.1  # the state is at the fixes again
    t, e_reset = position_error(log, reset, inputs)
    assert np.linalg.norm(e_reset[(t > first_reset) & (t < first_reset + 1.0)], axis=1).max() < 1.0
    assert rms(e_reset[settled]) < 1.2 * normal
    # Counted in the summary and named in a warning.
    summary = summarize(log, reset, inputs, init, 1.0, log_warnings=False)
    assert summary["sensors"]["gps_position"]["rejected_by"]["reset"] == int(
        (rec.status == RESET).sum()
    )
    assert any(f"{first_reset:.2f}" in w and "gps_position" in w for w in summary["warnings"])


def test_a_bad_height_rejects_only_the_height(
    flight: tuple[Log, ReplayInputs, FilterConfig, InitialState],
) -> None:
    """A 20 m height glitch of 4 s: the horizontal position of the same fixes still fuses
    (status rejected_vertical), so the estimate follows the clean flight's; one 3-dof gate,
    as before the split, would have rejected the whole fix (its NIS is far above 14.156)."""
    _, clean_inputs, cfg, init = flight
    t0, t1 = VERTICAL_GLITCH_S
    pos = _offset(clean_inputs.gps_position, t0, t1, np.array([0.0, 0.0, 20.0]))
    inputs = dataclasses.replace(clean_inputs, gps_position=pos)
    clean = driver.replay(clean_inputs, cfg, init)
    dirty = driver.replay(inputs, cfg, init)
    rec = dirty.innovations["gps_position"]
    bad = (rec.t_s >= t0) & (rec.t_s < t1)
    assert bad.sum() == 20
    assert (rec.status[bad] == REJECTED_VERTICAL).all()
    assert (rec.nis[bad] > 14.156).all()
    assert (rec.status[~bad] == clean.innovations["gps_position"].status[~bad]).mean() > 0.99
    during = (clean.t_s >= t0) & (clean.t_s < t1 + 5.0)
    dh = np.linalg.norm(dirty.x[during, 0:2] - clean.x[during, 0:2], axis=1)
    dv = np.abs(dirty.x[during, 2] - clean.x[during, 2])
    # Horizontally the same estimate to a millimetre; the height dead-reckons over the 4 s
    # (centimetres), the 20 m never goes in.
    assert dh.max() < 0.001 and dv.max() < 0.2

    # partial_position_fusion = false (the tune's screening): the whole fix rejected, as
    # the one 3-dof gate did, so the horizontal estimate dead-reckons over the 4 s too.
    whole = driver.replay(inputs, cfg.with_values({"gps.partial_position_fusion": False}), init)
    rec = whole.innovations["gps_position"]
    assert (rec.status[bad] == REJECTED_GATE).all()
    dh_whole = np.linalg.norm(whole.x[during, 0:2] - clean.x[during, 0:2], axis=1)
    assert dh_whole.max() > 10.0 * max(dh.max(), 1e-4)


@pytest.mark.parametrize("partial", [True, False])
def test_cpp_and_oracle_agree_through_the_glitches_and_resets(
    flight: tuple[Log, ReplayInputs, FilterConfig, InitialState], partial: bool
) -> None:
    """Both engines through the reacquisition and height glitches: the same statuses and
    states, with the passing part fused alone or (``partial`` false) the whole fix rejected."""
    _, clean_inputs, cfg, init = flight
    cfg = cfg.with_values({"gps.partial_position_fusion": partial})
    inputs = reacquisition_glitch(clean_inputs)
    t0, t1 = VERTICAL_GLITCH_S
    pos = _offset(inputs.gps_position, t0, t1, np.array([0.0, 0.0, 20.0]))
    inputs = dataclasses.replace(inputs, gps_position=pos)
    native = driver.replay(inputs, cfg, init)
    oracle = oracle_replay(inputs, cfg, init, cfg.replay.output_interval_s)
    status = native.innovations["gps_position"].status
    partial_statuses = {REJECTED_VERTICAL, REJECTED_HORIZONTAL}
    assert RESET in set(status.tolist())
    assert (partial_statuses <= set(status.tolist())) == partial
    assert partial or not partial_statuses & set(status.tolist())
    assert_replays_agree(native, oracle)
