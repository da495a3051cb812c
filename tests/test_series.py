"""nav_tune.series: time_derivative, the derivative of a sampled series whose stamps repeat,
and strided_index, the samples a plot or a stored curve keeps of a long series."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nav_tune.series import strided_index, time_derivative


def test_distinct_stamps_give_numpys_central_differences() -> None:
    t = np.cumsum(np.random.default_rng(0).uniform(0.005, 0.015, 200))
    x = np.column_stack([np.sin(3 * t), t**2, np.exp(-t)])
    np.testing.assert_array_equal(time_derivative(x, t), np.gradient(x, t, axis=0))


@settings(max_examples=200, deadline=None)
@given(
    repeats=st.lists(st.integers(min_value=1, max_value=4), min_size=3, max_size=60),
    slope=st.floats(min_value=-50, max_value=50),
    dt=st.floats(min_value=1e-4, max_value=0.1),
)
def test_repeated_stamps_give_the_slope_of_a_line_everywhere(
    repeats: list[int], slope: float, dt: float
) -> None:
    """A recorder that stamps a read's frames alike: every sample of a line still has the
    line's slope, finite (np.gradient gives inf and NaN there)."""
    t = np.repeat(np.arange(len(repeats)) * dt, repeats)
    x = np.column_stack([slope * t + 1.0, -2.0 * t])
    d = time_derivative(x, t)
    assert np.all(np.isfinite(d))
    np.testing.assert_allclose(d[:, 0], slope, atol=1e-6 * (1 + abs(slope)))
    np.testing.assert_allclose(d[:, 1], -2.0, atol=1e-6)


def test_a_shared_stamp_takes_the_mean_of_its_samples() -> None:
    t = np.array([0.0, 1.0, 1.0, 2.0])
    x = np.array([0.0, 0.5, 1.5, 2.0])  # the two samples at t = 1 average to 1
    np.testing.assert_allclose(time_derivative(x, t), [1.0, 1.0, 1.0, 1.0])


def test_one_distinct_stamp_has_no_derivative() -> None:
    np.testing.assert_array_equal(time_derivative(np.ones((3, 2)), np.zeros(3)), np.zeros((3, 2)))


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(min_value=0, max_value=100_000), points=st.integers(min_value=1, max_value=5_000)
)
def test_a_strided_index_keeps_at_most_points_plus_the_last_evenly(n: int, points: int) -> None:
    """Guards a decimation that drops the last sample (a curve that ends early), keeps more
    than asked (the sidecar's size bound), or strides unevenly; a short series whole."""
    idx = strided_index(n, points)
    if n <= points:
        np.testing.assert_array_equal(idx, np.arange(n))
        return
    assert idx[0] == 0 and idx[-1] == n - 1
    assert len(idx) <= points + 1
    steps = np.diff(idx)
    assert np.all(steps[:-1] == steps[0]) and 0 < steps[-1] <= steps[0]


def test_a_strided_index_of_no_points_is_refused() -> None:
    with pytest.raises(ValueError, match="at least 1"):
        strided_index(10, 0)
