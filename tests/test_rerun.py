"""The Rerun recording (issue 17, "Rerun"): read back with rerun-sdk's own reader.

Every check reads the ``.rrd`` with ``rerun.chunk.RrdReader`` (rerun-sdk 0.47's reader; the
former ``rerun.dataframe.load_recording`` is gone) and compares values with what the log and
the replay hold: transforms, GPS fixes, scalars, ellipsoids.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from scipy.spatial.transform import Rotation

from nav_tune.cli import main
from nav_tune.errors import NavTuneError
from nav_tune.estimation import ReplayResult
from nav_tune.log import Log, Stream
from nav_tune.logfile import save_log
from nav_tune.replay.run import run_replay
from nav_tune.reports.rerun import (
    TIMELINE,
    covariance_ellipsoids,
    decimate,
    write_recording,
)

SimLog = Callable[..., Log]
DURATION_S = 20.0


class Entity:
    """One entity of a recording: its static components and its rows on :data:`TIMELINE`
    (sorted by time), each component as a list of per-row values."""

    def __init__(self) -> None:
        self.static: dict[str, Any] = {}
        self.t_ns = np.zeros(0, dtype=np.int64)
        self.rows: dict[str, list[Any]] = {}

    def add(self, batch: pa.RecordBatch, static: bool) -> None:
        data = {n: batch.column(n).to_pylist() for n in batch.schema.names if ":" in n}
        if static:
            self.static.update({k: v[-1] for k, v in data.items()})
            return
        t = batch.column(TIMELINE).cast(pa.int64()).to_numpy()
        order = np.argsort(np.r_[self.t_ns, t], kind="stable")
        self.t_ns = np.r_[self.t_ns, t][order]
        for name, values in data.items():
            merged = self.rows.get(name, [None] * (len(self.t_ns) - len(t))) + values
            self.rows[name] = [merged[i] for i in order]

    def column(self, name: str) -> np.ndarray:
        """A component's per-row values as an array (a one-instance batch unwrapped)."""
        values = np.array(self.rows[name], dtype=np.float64)
        return values[:, 0] if values.ndim == 3 and values.shape[1] == 1 else values


def read_recording(path: Path) -> dict[str, Entity]:
    """Every entity of the one recording in ``path``, by entity path without the leading /."""
    reader = rr.chunk.RrdReader(path)
    assert len(reader.recordings()) == 1
    entities: dict[str, Entity] = {}
    for chunk in reader.stream():
        entity = entities.setdefault(chunk.entity_path.lstrip("/"), Entity())
        entity.add(chunk.to_record_batch(), chunk.is_static)
    return entities


@pytest.fixture(scope="module")
def replayed(simulated_log: SimLog) -> tuple[Log, ReplayResult]:
    log = simulated_log("fig16", DURATION_S)
    return log, run_replay(log).result


@pytest.fixture(scope="module")
def recording(
    replayed: tuple[Log, ReplayResult], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Entity]:
    log, result = replayed
    path = tmp_path_factory.mktemp("rerun") / "flight.rrd"
    write_recording(path, log=log, estimate=result)
    return read_recording(path)


def _t_ns(result: ReplayResult, t_s: np.ndarray) -> np.ndarray:
    """The log-clock time of replay times ``t_s`` (the estimate file's conversion)."""
    return result.t0_ns + np.rint(t_s * 1e9).astype(np.int64)


def test_recording_declares_ned_and_frd(recording: dict[str, Entity]) -> None:
    frd = rr.ViewCoordinates.FRD.as_arrow_array().to_pylist()[0]
    assert recording["world"].static["ViewCoordinates:xyz"] == [frd]
    assert recording["world/estimate/body"].static["ViewCoordinates:xyz"] == [frd]
    assert recording["world/truth/body"].static["TransformAxes3D:axis_length"] == [2.0]


def test_estimate_and_truth_bodies_follow_their_streams(
    replayed: tuple[Log, ReplayResult], recording: dict[str, Entity]
) -> None:
    log, result = replayed
    body = recording["world/estimate/body"]
    initialised = np.isfinite(result.x[:, 0])
    np.testing.assert_array_equal(body.t_ns, _t_ns(result, result.t_s[initialised]))
    row = len(body.t_ns) // 2  # some time mid-flight
    x = result.x[initialised][row]
    # float32 in Rerun: a few tenths of a millimetre at these distances
    np.testing.assert_allclose(body.column("Transform3D:translation")[row], x[:3], atol=1e-3)
    q = x[6:10] / np.linalg.norm(x[6:10])
    np.testing.assert_allclose(
        body.column("Transform3D:quaternion")[row], q[[1, 2, 3, 0]], atol=1e-6
    )
    truth, drawn = log["truth"], recording["world/truth/body"]
    np.testing.assert_array_equal(drawn.t_ns, truth.t_ns)
    np.testing.assert_allclose(
        drawn.column("Transform3D:translation"),
        np.stack([truth[c] for c in ("pn_m", "pe_m", "pd_m")], axis=1),
        atol=1e-3,
    )
    path = recording["world/truth/path"].static["LineStrips3D:strips"][0]
    assert len(path) == len(truth)


def test_gps_fixes_are_the_logs_samples(
    replayed: tuple[Log, ReplayResult], recording: dict[str, Entity]
) -> None:
    gps = replayed[0]["gps_position"]
    fixes = recording["world/gps_position"]
    assert len(fixes.t_ns) == len(gps) > 90
    np.testing.assert_array_equal(fixes.t_ns, gps.t_ns)
    np.testing.assert_allclose(
        fixes.column("Points3D:positions"),
        np.stack([gps[c] for c in ("pn_m", "pe_m", "pd_m")], axis=1),
        atol=1e-3,
    )


def test_every_sensor_column_is_a_scalar_series(
    replayed: tuple[Log, ReplayResult], recording: dict[str, Entity]
) -> None:
    log = replayed[0]
    for stream in ("imu", "gps_position", "gps_velocity", "mag", "sonar", "radar"):
        for column in log[stream].columns:
            values = log[stream][column].astype(np.float64)
            if column in ("t_ns", "sensor_time_ns") or np.isnan(values).all():
                assert f"sensors/{stream}/{column}" not in recording  # times, or no value
                continue
            series = recording[f"sensors/{stream}/{column}"]
            np.testing.assert_array_equal(series.t_ns, log[stream].t_ns)
            # float64 scalars: bit for bit
            np.testing.assert_array_equal(series.column("Scalars:scalars")[:, 0], values)
    names = recording["sensors/imu/accel_z_mps2"].static["SeriesLines:names"]
    assert names == ["accel_z_mps2 [m/s²]"]
    assert "sensors/gps_velocity/sigma_vn_mps" not in recording  # not reported: all NaN
    assert not any(name.startswith("sensors/truth") for name in recording)


def test_innovation_scalars_are_the_estimates_records(
    replayed: tuple[Log, ReplayResult], recording: dict[str, Entity]
) -> None:
    result = replayed[1]
    assert {"gps_position", "gps_velocity", "mag", "sonar"} <= set(result.innovations)
    for sensor, innov in result.innovations.items():
        n = len(innov)
        if n == 0:  # a sensor the log lacks (the barometer) has no series
            assert f"innovation/estimate/{sensor}/accepted" not in recording
            continue
        y = innov.innovation.reshape(n, -1)
        dim = y.shape[1]
        s = innov.s.reshape(n, dim, dim)
        for i in range(dim):
            series = recording[f"innovation/estimate/{sensor}/{i}"]
            np.testing.assert_array_equal(series.t_ns, _t_ns(result, innov.t_s))
            values = series.column("Scalars:scalars")
            sqrt_s = np.sqrt(s[:, i, i])
            np.testing.assert_array_equal(values[:, 0], y[:, i])
            np.testing.assert_allclose(values[:, 1], sqrt_s, rtol=1e-15)
            np.testing.assert_allclose(values[:, 2], -sqrt_s, rtol=1e-15)
        accepted = recording[f"innovation/estimate/{sensor}/accepted"].column("Scalars:scalars")
        np.testing.assert_array_equal(accepted[:, 0], innov.accepted.astype(float))
        nis = recording[f"innovation/estimate/{sensor}/nis"].column("Scalars:scalars")
        np.testing.assert_array_equal(nis[:, 0], innov.nis)
    # a flight with some rejections would show them; this one accepts most GPS fixes
    gps = recording["innovation/estimate/gps_position/accepted"].column("Scalars:scalars")
    assert 0.5 < gps.mean() <= 1.0


def test_ellipsoids_are_3_sigma_of_the_position_covariance_at_1_hz(
    replayed: tuple[Log, ReplayResult], recording: dict[str, Entity]
) -> None:
    result = replayed[1]
    ellipsoids = recording["world/estimate/position_3sigma"]
    t = ellipsoids.t_ns
    assert np.all(np.diff(t) >= 1e9 - 20e6)  # ≥ 1 s apart, to an IMU step
    initialised = np.isfinite(result.x[:, 0])
    span_s = result.t_s[initialised][-1] - result.t_s[initialised][0]
    assert len(t) == np.floor(span_s) + 1
    rows = np.searchsorted(_t_ns(result, result.t_s), t)
    np.testing.assert_array_equal(_t_ns(result, result.t_s[rows]), t)
    for k in (0, len(t) // 2, len(t) - 1):
        cov = np.diag(result.p_diag[rows[k], :3])
        expected = 3.0 * np.sqrt(np.linalg.eigvalsh(cov))
        half_sizes = ellipsoids.column("Ellipsoids3D:half_sizes")[k]
        np.testing.assert_allclose(np.sort(half_sizes), np.sort(expected), rtol=1e-6)
        np.testing.assert_allclose(
            ellipsoids.column("Ellipsoids3D:centers")[k], result.x[rows[k], :3], atol=1e-3
        )
    # the covariance shrinks once GPS fixes come in: the first is the largest
    volume = np.prod(ellipsoids.column("Ellipsoids3D:half_sizes"), axis=1)
    assert volume[0] > volume[-1]


def test_covariance_ellipsoids_orient_a_full_covariance() -> None:
    """A covariance rotated 30° about D and 10° about E: the half-sizes are 3√λ and the
    ellipsoid's rotation maps its axes back onto the eigenvectors (R diag(σ²) Rᵀ = P)."""
    rot = Rotation.from_euler("ZY", [30, 10], degrees=True).as_matrix()
    sigmas = np.array([4.0, 1.0, 0.5])
    cov = rot @ np.diag(sigmas**2) @ rot.T
    half_sizes, quats = covariance_ellipsoids(cov[None], sigma=3.0)
    np.testing.assert_allclose(np.sort(half_sizes[0]), np.sort(3 * sigmas), rtol=1e-12)
    r = Rotation.from_quat(quats[0]).as_matrix()
    np.testing.assert_allclose(r @ np.diag((half_sizes[0] / 3) ** 2) @ r.T, cov, atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0)


def test_decimate_keeps_the_first_row_of_each_period() -> None:
    t = np.arange(350, dtype=np.int64) * 10_000_000 + 123  # 100 Hz for 3.5 s
    np.testing.assert_array_equal(decimate(t, 1.0), [0, 100, 200, 300])
    np.testing.assert_array_equal(decimate(t, 2.0), [0, 50, 100, 150, 200, 250, 300])
    assert len(decimate(t[:0], 1.0)) == 0


def _content(entities: dict[str, Entity]) -> dict[str, Any]:
    return {name: (e.static, e.t_ns.tolist(), e.rows) for name, e in entities.items()}


def test_same_inputs_give_the_same_recording(
    replayed: tuple[Log, ReplayResult], recording: dict[str, Entity], tmp_path: Path
) -> None:
    log, result = replayed
    path = tmp_path / "again.rrd"  # another name: the content does not depend on it
    write_recording(path, log=log, estimate=result)
    assert "__properties" not in recording  # no wall-clock start time, no name
    # as JSON: NaN (a GPS σ the receiver does not report) equal to NaN
    again = json.dumps(_content(read_recording(path)), sort_keys=True)
    assert again == json.dumps(_content(recording), sort_keys=True)


def test_onboard_estimate_and_reference_are_drawn(
    replayed: tuple[Log, ReplayResult], tmp_path: Path
) -> None:
    """A log with an onboard estimate (here the truth's columns under that name) and a
    reference: each gets its body, the reference its ellipsoids and innovations."""
    log, result = replayed
    truth = log["truth"]
    with_onboard = Log(origin=log.origin, vehicle=log.vehicle)
    for stream in log:
        with_onboard.add(stream)
    with_onboard.add(Stream("onboard_estimate", dict(truth.columns), {}))
    path = tmp_path / "both.rrd"
    write_recording(path, log=with_onboard, estimate=result, reference=result)
    entities = read_recording(path)
    np.testing.assert_array_equal(entities["world/onboard/body"].t_ns, truth.t_ns)
    assert "world/onboard/position_3sigma" not in entities
    np.testing.assert_array_equal(
        entities["world/reference/position_3sigma"].t_ns,
        entities["world/estimate/position_3sigma"].t_ns,
    )
    assert "innovation/reference/gps_position/0" in entities


def test_a_failed_write_leaves_the_old_file_and_no_temporary(
    replayed: tuple[Log, ReplayResult], tmp_path: Path
) -> None:
    log, result = replayed
    path = tmp_path / "flight.rrd"
    path.write_bytes(b"old")
    broken = ReplayResult(
        result.t0_ns, result.t_s, result.x[:-1], result.p_diag, result.att_var, {}, 0.0, 0
    )
    with pytest.raises(ValueError, match="shapes disagree"):
        write_recording(path, log=log, estimate=broken)
    assert path.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["flight.rrd"]
    with pytest.raises(NavTuneError, match="does not exist"):
        write_recording(tmp_path / "missing" / "x.rrd", log=log, estimate=result)


@pytest.mark.parametrize(
    ("command", "drawn"),
    [
        ("replay", "world/estimate/body"),
        ("smooth", "world/reference/body"),
        ("report", "world/reference/body"),  # the report's replay and its smoothing, both
    ],
)
def test_the_rerun_option_writes_a_recording(
    command: str,
    drawn: str,
    simulated_log: SimLog,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    source = tmp_path / "log.mcap"
    save_log(simulated_log("fig16", DURATION_S), source)
    out = tmp_path / "flight.rrd"
    extra = ["-o", str(tmp_path / "report.html")] if command == "report" else []
    assert main([command, str(source), "--rerun", str(out), *extra, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rerun"] == str(out)
    entities = read_recording(out)
    assert entities["__properties"].static["RecordingInfo:name"] == [f"log.mcap {command}"]
    assert len(entities[drawn].t_ns) > 1000
    assert {"world/truth/body", "world/gps_position", "sensors/imu/gyro_z_radps"} <= set(entities)
    if command == "report":
        assert len(entities["world/estimate/body"].t_ns) > 1000
    assert not list(tmp_path.glob(".*.tmp"))


def test_an_unwritable_rerun_path_is_one_clear_error(
    simulated_log: SimLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    source = tmp_path / "log.mcap"
    save_log(simulated_log("fig16", DURATION_S), source)
    out = tmp_path / "no_such_dir" / "flight.rrd"
    assert main(["replay", str(source), "--rerun", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert f"cannot write {out}: folder {out.parent} does not exist" in err


def test_rerun_switched_off_by_the_environment_is_a_clear_error(
    replayed: tuple[Log, ReplayResult], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """RERUN=off makes rerun-sdk drop everything: refused rather than an empty file."""
    monkeypatch.setenv("RERUN", "off")
    with pytest.raises(NavTuneError, match="RERUN switches rerun-sdk off"):
        write_recording(tmp_path / "flight.rrd", log=replayed[0], estimate=replayed[1])
    assert list(tmp_path.iterdir()) == []
