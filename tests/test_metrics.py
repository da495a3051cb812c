"""Accuracy metrics: errors against a reference, RMS, NIS statistics, covariance consistency."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nav_tune.estimatefile import estimate_stream
from nav_tune.estimation import NUM_STATES, InnovationColumns, ReplayResult
from nav_tune.log import KINDS, Stream
from nav_tune.metrics import consistency, errors_against, rms_summary, sensor_summary

T0_NS = 1_718_000_000_000_000_000


def _quat(axis: tuple[float, float, float], angle_deg: float) -> tuple[float, ...]:
    """Scalar-first quaternion of a rotation by ``angle_deg`` about unit ``axis``, by hand."""
    h = math.radians(angle_deg) / 2
    return (math.cos(h), *(math.sin(h) * a for a in axis))


def _qmul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, ...]:
    """Hamilton product a ⊗ b, scalar first."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    )


def _states(
    t_ns: np.ndarray, p: np.ndarray | None = None, q: tuple[float, ...] | np.ndarray = (1, 0, 0, 0)
) -> dict[str, np.ndarray]:
    n = len(t_ns)
    p = np.zeros((n, 3)) if p is None else p
    qa = np.broadcast_to(np.asarray(q, dtype=float), (n, 4))
    cols: dict[str, np.ndarray] = {"t_ns": np.asarray(t_ns, dtype=np.int64)}
    for i, a in enumerate("ned"):
        cols[f"p{a}_m"] = p[:, i].copy()
        cols[f"v{a}_mps"] = np.zeros(n)
    for i, c in enumerate(("qw", "qx", "qy", "qz")):
        cols[c] = qa[:, i].copy()
    return cols


def _truth(cols: dict[str, np.ndarray]) -> Stream:
    full = {c.name: np.zeros(len(cols["t_ns"])) for c in KINDS["truth"] if c.dtype == "float64"}
    return Stream("truth", {**full, **cols})


def test_constant_north_offset() -> None:
    t = T0_NS + np.arange(100) * 10_000_000
    p = np.column_stack([np.arange(100) * 0.1, np.zeros(100), -np.full(100, 50.0)])
    est = _states(t, p + np.array([1.0, 0.0, 0.0]))
    err = errors_against(est, _truth(_states(t, p)))
    assert len(err) == 100 and np.array_equal(err.index, np.arange(100))
    summary = rms_summary(err)
    assert summary["position_rms_m"] == pytest.approx(1.0, abs=1e-12)
    assert summary["horizontal_rms_m"] == pytest.approx(1.0, abs=1e-12)
    assert summary["vertical_rms_m"] == pytest.approx(0.0, abs=1e-12)
    assert summary["position_max_m"] == pytest.approx(1.0, abs=1e-12)
    assert summary["velocity_rms_mps"] == 0.0
    assert summary["attitude_rms_deg"] == pytest.approx(0.0, abs=1e-9)
    assert summary["samples"] == 100


def test_yaw_offset_is_a_rotation_about_down() -> None:
    t = T0_NS + np.arange(50) * 10_000_000
    q_ref = _qmul(_quat((0, 0, 1), 30), _qmul(_quat((0, 1, 0), 5), _quat((1, 0, 0), 10)))
    q_est = _qmul(_quat((0, 0, 1), 2.0), q_ref)  # q_est = exp(δθ) ⊗ q_ref, δθ = 2° about D
    err = errors_against(_states(t, q=q_est), _truth(_states(t, q=q_ref)))
    assert rms_summary(err)["attitude_rms_deg"] == pytest.approx(2.0, abs=1e-9)
    assert err.attitude == pytest.approx(np.tile([0, 0, math.radians(2)], (50, 1)), abs=1e-12)
    # Same quaternion with the opposite sign: the same attitude, no error.
    flipped = errors_against(_states(t, q=tuple(-c for c in q_ref)), _truth(_states(t, q=q_ref)))
    assert flipped.angle_rad.max() == pytest.approx(0.0, abs=1e-7)


def test_slerp_midpoint() -> None:
    """Reference yaws 0° → 90° over 1 s: at 0.5 s it is 45°, at 0.25 s 22.5°."""
    ref = _states(
        np.array([T0_NS, T0_NS + 10**9]), q=np.array([[1, 0, 0, 0], _quat((0, 0, 1), 90)])
    )
    mid = (math.cos(math.radians(22.5)), 0.0, 0.0, math.sin(math.radians(22.5)))
    est = _states(np.array([T0_NS + 500_000_000, T0_NS + 250_000_000]), q=np.array([mid, mid]))
    err = errors_against(est, _truth(ref))
    assert err.attitude[0] == pytest.approx([0, 0, 0], abs=1e-12)
    assert err.attitude[1] == pytest.approx([0, 0, math.radians(22.5)], abs=1e-12)


def test_time_offsets_interpolation_and_overlap() -> None:
    """A reference at 50 Hz from +13 ms, the estimate at 100 Hz: only the overlap counts,
    and the linear interpolation of a 10 m/s northward track is exact."""
    t_ref = T0_NS + 13_000_000 + np.arange(100) * 20_000_000  # 13 ms … 1.993 s
    t_est = T0_NS + np.arange(300) * 10_000_000  # 0 … 2.99 s

    def track(t: np.ndarray) -> np.ndarray:
        return np.column_stack([10.0 * (t - T0_NS) * 1e-9, np.zeros(len(t)), np.zeros(len(t))])

    err = errors_against(_states(t_est, track(t_est)), _truth(_states(t_ref, track(t_ref))))
    assert err.index[0] == 2 and err.index[-1] == 199  # 20 ms … 1.99 s
    assert np.array_equal(err.t_ns, t_est[2:200])
    assert np.abs(err.position).max() < 1e-12
    # ns resolution at epoch-scale times: 1 ns after a 1 m step over 1 s is 1 nm.
    ref = _states(np.array([T0_NS, T0_NS + 10**9]), np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    one = errors_against(_states(np.array([T0_NS + 1])), _truth(ref))
    assert one.position[0, 0] == pytest.approx(-1e-9, rel=1e-6)


def test_reference_rows_without_a_state_and_duplicates() -> None:
    t = T0_NS + np.arange(10) * 10_000_000
    ref = _states(t, np.ones((10, 3)))
    ref["qw"][9] = np.nan  # the last row has no attitude: the span ends at row 8
    ref["t_ns"][4] = ref["t_ns"][3]  # a duplicate stamp: the first of the two is used
    err = errors_against(_states(t, np.ones((10, 3))), _truth(ref))
    assert np.array_equal(err.index, np.arange(9))
    assert np.abs(err.position).max() == 0.0
    assert rms_summary(errors_against(_states(t[:0]), _truth(ref)))["position_rms_m"] is None
    bad_ref = Stream("imu", {c.name: np.zeros(1, c.dtype) for c in KINDS["imu"]})
    with pytest.raises(ValueError, match="truth or onboard_estimate"):
        errors_against(_states(t), bad_ref)


def test_estimate_stream_against_truth() -> None:
    n = 20
    x = np.zeros((n, NUM_STATES))
    x[:, 0], x[:, 6] = 3.0, 1.0
    result = ReplayResult(
        T0_NS, np.arange(n) * 0.01, x, np.ones((n, NUM_STATES)), np.ones((n, 3)), {}, 0.0, n
    )
    est = estimate_stream(result)
    summary = rms_summary(errors_against(est, _truth(_states(est.t_ns))))
    assert summary["position_rms_m"] == pytest.approx(3.0)


def _innov(status: list[int], nis: list[float], sensor: str = "gps_position") -> InnovationColumns:
    n, dim = len(status), 3 if sensor.startswith("gps") else 1
    return InnovationColumns(
        sensor=sensor,
        t_s=np.arange(n, dtype=float),
        valid_t_s=np.arange(n, dtype=float),
        status=np.array(status, dtype=np.uint8),
        nis=np.array(nis, dtype=float),
        gate_ratio=np.array(nis, dtype=float) / 11.34,
        innovation=np.zeros((n, dim)),
        s=np.zeros((n, dim, dim)),
        r=np.zeros((n, dim, dim)),
    )


def test_sensor_summary_of_constructed_records() -> None:
    # A split gate's rejected height (8) and a reset (10) count as rejected, with the
    # whole rejection (1), each named in rejected_by.
    status = [0, 0, 0, 1, 2, 2, 5, 8, 10]
    summary = sensor_summary(_innov(status, [1, 2, 9, 20, 0, 0, math.nan, 30, 40]))
    assert summary == {
        "updates": 9,
        "accepted": 3,
        "rejected": 3,
        "rejected_by": {"rejected_gate": 1, "rejected_vertical": 1, "reset": 1},
        "other": {"out_of_range": 2, "degenerate": 1},
        "mean_nis": 4.0,
        "nis_dof": 3,
        "nis_95_fraction": pytest.approx(2 / 3),  # 9 > χ²₃(0.95) = 7.815
    }
    empty = sensor_summary(_innov([4, 4], [0, 0], "sonar"))
    assert empty["mean_nis"] is None and empty["nis_95_fraction"] is None
    assert empty["other"] == {"not_initialised": 2} and empty["nis_dof"] == 1


@pytest.mark.parametrize(("sensor", "dof"), [("gps_velocity", 3), ("mag", 1)])
def test_chi_square_fraction_on_simulated_draws(sensor: str, dof: int) -> None:
    nis = np.random.default_rng(7).chisquare(dof, 40_000)
    summary = sensor_summary(_innov([0] * len(nis), list(nis), sensor))
    assert summary["nis_dof"] == dof
    assert summary["nis_95_fraction"] == pytest.approx(0.95, abs=0.004)  # ~3.5σ binomial
    assert summary["mean_nis"] == pytest.approx(dof, rel=0.02)


def test_consistency_of_known_errors() -> None:
    """Rows 0 and 1 of the estimate lie before the reference, so err.index starts at 2."""
    t = T0_NS + np.arange(6) * 10_000_000
    p = np.array([[0, 0, 0], [0, 0, 0], [1, 1, 1], [7, 0, 0], [0, -5, 0], [1, 2, 3]], float)
    err = errors_against(_states(t, p), _truth(_states(t[2:])))
    p_diag = np.full((6, NUM_STATES), 4.0)  # σ = 2: 3σ = 6
    p_diag[:2] = 1e-9  # would fail every test if the rows were misaligned
    att_var = np.ones((6, 3))
    out = consistency(err, p_diag, att_var)
    assert out["position_within_3sigma"] == pytest.approx(3 / 4)  # the 7 m row is out
    assert out["nees_position_mean"] == pytest.approx((3 + 49 + 25 + 14) / 4 / 4)
    assert out["velocity_within_3sigma"] == 1.0 and out["nees_velocity_mean"] == 0.0
    assert out["attitude_within_3sigma"] == 1.0


def test_nees_of_gaussian_errors_is_three() -> None:
    rng = np.random.default_rng(11)
    n = 20_000
    sigma = rng.uniform(0.5, 5.0, (n, 3))
    t = T0_NS + np.arange(n) * 10_000_000
    err = errors_against(_states(t, rng.normal(size=(n, 3)) * sigma), _truth(_states(t)))
    p_diag = np.ones((n, NUM_STATES))
    p_diag[:, :3] = sigma**2
    out = consistency(err, p_diag, np.ones((n, 3)))
    assert out["nees_position_mean"] == pytest.approx(3.0, abs=0.06)
    assert out["position_within_3sigma"] == pytest.approx(0.9973**3, abs=0.002)
