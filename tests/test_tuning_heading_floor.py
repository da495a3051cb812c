"""The heading floor's statistic (tuning/heading_floor.py) on innovation records whose
correlation is known: an AR(1) heading error of a given ρ, white noise, and gaps.

The floor on real logs and its effect on the attitude are in tests/test_tuning_real_logs.py;
that a white compass is left alone, in tests/test_tuning.py and tests/test_demo.py (their
simulated flights' recovery is unchanged by it).
"""

from __future__ import annotations

import math

import numpy as np

from nav_tune.estimation import ACCEPTED, REJECTED_GATE, InnovationColumns
from nav_tune.tuning.heading_floor import HeadingFloor, floored_heading, lag1_autocorrelation
from nav_tune.tuning.parameter import Parameter

RATE_HZ = 10.0  # an ArduPilot compass's log rate
S_RAD2 = 1e-4  # the innovation variance the records carry


def _records(
    nu: np.ndarray, t_s: np.ndarray | None = None, status: np.ndarray | None = None
) -> InnovationColumns:
    n = len(nu)
    t = np.arange(n) / RATE_HZ if t_s is None else t_s
    st = np.full(n, ACCEPTED, dtype=np.uint8) if status is None else status
    s = np.full((n, 1, 1), S_RAD2)
    return InnovationColumns(
        sensor="mag", t_s=t, valid_t_s=t, status=st, nis=nu**2 / S_RAD2,
        gate_ratio=nu**2 / S_RAD2 / 9.0, innovation=nu.reshape(n, 1), s=s, r=s,
    )  # fmt: skip


def _ar1(rho: float, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = np.empty(n)
    e[0] = rng.normal()
    w = rng.normal(size=n) * math.sqrt(1.0 - rho**2)
    for k in range(1, n):
        e[k] = rho * e[k - 1] + w[k]
    return e * math.sqrt(S_RAD2)


def test_an_ar1_heading_error_gives_its_rho() -> None:
    """ρ = 0.8 over 5,000 readings comes back within 0.03 (its standard error ≈ 0.01);
    the standardisation by S does not change it (a scale of the records)."""
    rho, pairs = lag1_autocorrelation(_records(_ar1(0.8, 5000, seed=3)))
    assert pairs == 4999
    assert abs(rho - 0.8) < 0.03, rho


def test_a_white_heading_error_is_not_called_correlated() -> None:
    """White innovations over 2,000 readings: |ρ| below 0.07 (3σ), far under the floor's ⅓."""
    rho, _ = lag1_autocorrelation(_records(_ar1(0.0, 2000, seed=4)))
    assert abs(rho) < 0.07, rho


def test_a_constant_offset_counts_as_correlated() -> None:
    """ρ is about zero, not the mean: a constant heading offset of 2σ on white noise is a
    slow error (ρ = 4/5 for an offset² of 4 against a white variance of 1)."""
    nu = _ar1(0.0, 5000, seed=5) + 2.0 * math.sqrt(S_RAD2)
    rho, _ = lag1_autocorrelation(_records(nu))
    assert abs(rho - 0.8) < 0.03, rho


def test_readings_across_a_gap_or_a_rejection_are_no_pair() -> None:
    """A 10 s gap splits the sequence and rejected readings drop out: the pairs counted
    are the consecutive fused readings at most 3 intervals apart."""
    nu = _ar1(0.5, 200, seed=6)
    t = np.arange(200) / RATE_HZ
    t[100:] += 10.0
    status = np.full(200, ACCEPTED, dtype=np.uint8)
    status[50] = REJECTED_GATE
    _, pairs = lag1_autocorrelation(_records(nu, t, status))
    # 199 fused readings: 198 neighbours in the fused sequence, less the one across the gap.
    assert pairs == 197


def test_too_few_readings_give_no_rho() -> None:
    rho, pairs = lag1_autocorrelation(_records(_ar1(0.5, 30, seed=7)))
    assert math.isnan(rho) and pairs == 29


def test_the_floored_heading_keeps_the_likelihood_value_and_multiplies_the_factors() -> None:
    """A variance the gate floor raised ×10 first, floored ×4 more: value and interval ×4,
    the likelihood's own value kept, the factors multiplied (×40), the reason in the note."""
    p = Parameter(
        name="heading_var_rad2", key="mag.heading_var_rad2", unit="rad²", value=(1e-4,),
        ci95=((8e-5, 1.2e-4),), excited=(True,), method="likelihood", prior=(0.25,),
        note="floored ×10 for the gate", extra={"likelihood_value": [1e-5], "floor_factor": 10.0},
    )  # fmt: skip
    out = floored_heading(p, HeadingFloor(rho=0.6, pairs=900, factor=4.0))
    assert out.value == (4e-4,)
    assert out.ci95 == ((3.2e-4, 4.8e-4),)
    assert out.extra == {"likelihood_value": [1e-5], "floor_factor": 40.0}
    assert out.note.startswith("floored ×10 for the gate; floored ×4: ") and "ρ = 0.60" in out.note
