"""``nav-tune simulate``: listing, writing, settings round trip, determinism, user errors."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest

from nav_tune import cli
from nav_tune.commands import simulate as command
from nav_tune.parsers.capture import RawCapture
from nav_tune.parsers.ingest import ingest
from nav_tune.sim import config
from nav_tune.sim.recorder import simulate
from nav_tune.sim.scenarios import SCENARIOS
from nav_tune.sim.truth import TruthSamples

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Hover:
    """Hovering ``height`` m up, turning slowly (yaw rate 0.1 rad/s)."""

    duration_s: float
    height: float = 3.0

    def sample(self, t: FloatArray) -> TruthSamples:
        t = np.asarray(t, dtype=np.float64)
        z = np.zeros((len(t), 3))
        p = z.copy()
        p[:, 2] = -self.height
        q = np.zeros((len(t), 4))
        q[:, 0], q[:, 3] = np.cos(0.05 * t), np.sin(0.05 * t)
        w = z.copy()
        w[:, 2] = 0.1
        return TruthSamples(t, p, z.copy(), z.copy(), q, w, z.copy())


@dataclass(frozen=True)
class FakeScenario:
    """The shape of nav_tune.sim.scenarios.Scenario."""

    name: str
    description: str
    default_duration_s: float
    build: Callable[[float], Any]
    settings: Mapping[str, Any]


HOVER = FakeScenario(
    "hover", "hover at 3 m", 4.0, Hover, {"gps.protocol": "ubx", "mag.rate_hz": 10.0}
)
BROKEN = FakeScenario("broken", "a bad setting", 4.0, Hover, {"imu.rate_hz": "x"})


@pytest.fixture
def main(monkeypatch: pytest.MonkeyPatch) -> Callable[..., int]:
    """``cli.main`` with small test scenarios in place of the built-in ones."""
    monkeypatch.setattr(command, "_scenarios", lambda: {"hover": HOVER, "broken": BROKEN})
    return lambda *args: cli.main(list(args))


def test_list(main: Callable[..., int], capsys: pytest.CaptureFixture[str]) -> None:
    assert main("simulate", "--list", "--json") == 0
    listing = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in listing["scenarios"]] == ["hover", "broken"]
    assert listing["scenarios"][0]["settings"] == {"gps.protocol": "ubx", "mag.rate_hz": 10.0}
    keys = {s["key"]: s for s in listing["settings"]}
    assert list(keys) == [s.dotted for s in config.SETTINGS]
    for key in (  # the keys the scenarios rely on
        "gps.outages_s", "imu.vibration_amplitude_mps2", "imu.vibration_frequency_hz",
        "imu.bias_step_time_s", "sonar.enabled", "radar.enabled", "engine.running",
        "origin.lat_deg", "origin.lon_deg", "origin.height_m", "terrain.height_m",
    ):  # fmt: skip
        assert key in keys
    assert keys["gps.protocol"]["choices"] == ["novatel-oem", "ubx", "nmea"]
    assert keys["imu.accel_noise_mps2"] == {
        "key": "imu.accel_noise_mps2", "type": "float", "default": 0.1, "unit": "m/s²",
        "description": keys["imu.accel_noise_mps2"]["description"], "range": [0.0, 10.0],
    }  # fmt: skip
    assert keys["sonar.max_range_m"]["default"] == pytest.approx(35 * 0.3048, abs=1e-4)
    assert main("simulate", "--list") == 0
    text = capsys.readouterr().out
    assert "imu.gyro_bias_walk_radps_per_sqrt_s" in text and "hover at 3 m" in text


def test_simulate_writes_a_capture(
    main: Callable[..., int], capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "hover.mcap"
    args = ["simulate", "--scenario", "hover", "--seed", "4", "-o", str(out), "--json"]
    assert main(*args, "--set", "mag.rate_hz=5", "--set", "imu.rate_hz=50") == 0
    result = json.loads(capsys.readouterr().out)
    assert result["scenario"] == "hover" and result["duration_s"] == 4.0 and result["seed"] == 4
    assert result["settings"] == {"mag.rate_hz": 5, "imu.rate_hz": 50}
    assert result["ports"]["imu"]["frames"] == 201 and result["ports"]["mag"]["frames"] == 21
    assert result["ports"]["gps"]["protocol"] == "ubx"  # the scenario's setting
    log = ingest([out])
    assert len(log["imu"]) == 201 and len(log["mag"]) == 21 and len(log["truth"]) == 201
    assert log.ports["/raw/gps"].messages == {"NAV-PVT": 21, "ubx": 21}
    sim = log.metadata["simulation"]
    assert (sim["scenario"], sim["seed"], sim["duration_s"]) == ("hover", 4, 4.0)
    assert sim["mag.rate_hz"] == 5.0 and sim["gps.protocol"] == "ubx"  # --set beats the scenario
    assert main("simulate", "--scenario", "hover", "-o", str(tmp_path / "t.mcap")) == 0
    text = capsys.readouterr().out
    assert "hover, 4 s, seed 0" in text and "wrote" in text


def test_progress_bar_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(command, "_scenarios", lambda: {"hover": HOVER})
    args = argparse.Namespace(
        list=False, scenario="hover", duration=2.0, seed=1, assignments=[],
        output=tmp_path / "p.mcap", progress=True,
    )  # fmt: skip
    result = command.run(args)
    assert result["duration_s"] == 2.0 and (tmp_path / "p.mcap").stat().st_size > 0


def _alternative(s: config.Setting) -> Any:
    """A valid value of ``s`` other than its default, chosen so that all of them together
    still make a valid simulation."""
    special: dict[str, Any] = {
        "gps.fix_type": 5, "gps.fix_changes": [[1.0, 4]], "gps.outages_s": [[1.0, 2.0]],
        "terrain.profile_m": [[0.0, 0.0], [10.0, 1.0]], "imu.bias_step_time_s": 1.5,
        "mag.soft_iron": [[1.0, 0.02, 0.0], [0.02, 1.0, 0.0], [0.0, 0.0, 0.99]],
        "mag.motor_t_per_a": [1e-7, 0.0, -2e-7],  # T/A: within ±1e-5
    }  # fmt: skip
    if s.dotted in special:
        return special[s.dotted]
    if s.kind == "bool":
        return not s.default
    if s.kind == "choice":
        return s.choices[(s.choices.index(s.default) + 1) % len(s.choices)]
    if s.kind == "int":
        return int(s.default * 0.9) if s.section == "time" else s.default * 2
    if s.kind == "vec3":
        base = s.default if s.default is not None else [0.01, 0.02, 0.03]
        return [v * 0.9 if v else 0.01 * (i + 1) for i, v in enumerate(base)]
    assert s.kind == "float", s.dotted
    return s.default * 0.9 if s.default else 0.001


def test_every_setting_round_trips_into_the_simulation_record(
    main: Callable[..., int], tmp_path: Path
) -> None:
    values = {s.dotted: _alternative(s) for s in config.SETTINGS}
    assert all(values[s.dotted] != s.default for s in config.SETTINGS)
    sets = [x for k, v in values.items() for x in ("--set", f"{k}={json.dumps(v)}")]
    out = tmp_path / "all.mcap"
    assert main("simulate", "--scenario", "hover", "--duration", "3", "-o", str(out), *sets) == 0
    sim = RawCapture(out).metadata["simulation"]
    for key, value in values.items():
        assert sim[key] == config.validate(key, value) == value, key


def test_same_arguments_give_the_same_bytes(main: Callable[..., int], tmp_path: Path) -> None:
    outs = [tmp_path / f"{k}.mcap" for k in range(3)]
    for out, seed in zip(outs, ("7", "7", "8"), strict=True):
        args = ("--scenario", "hover", "--seed", seed, "--set", "gps.protocol=nmea")
        assert main("simulate", *args, "-o", str(out), "-q") == 0
    assert outs[0].read_bytes() == outs[1].read_bytes() != outs[2].read_bytes()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "imu.nope=1"], "unknown setting 'imu.nope'"),
        (["--set", "imu.rate_hz=fast"], "setting imu.rate_hz: expected a number, got str 'fast'"),
        (["--set", "imu.rate_hz=0"], "setting imu.rate_hz: must be in [1, 1000], got 0.0"),
        (
            ["--set", "gps.protocol=sirf"],
            "setting gps.protocol: must be one of novatel-oem, ubx, nmea",
        ),
        (["--set", "engine.running=2"], "setting engine.running: expected true or false"),
        (["--set", "imu.position_m=[1,2]"], "setting imu.position_m: expected 3 numbers, got 2"),
        (["--set", "noequals"], "--set takes section.key=value"),
        (["--set", "gps.outages_s=[[5,1]]"], "setting gps.outages_s: interval [5, 1]"),
        (["--set", "sonar.range_unit=mm"], "setting sonar.max_range_m: 10.668 m does not fit"),
        (["--set", "gps.fix_type=7"], "gps.protocol ubx cannot carry fix type 7"),
        (["--set", "imu.baud=9600"], "setting imu.baud: 9600 bit/s cannot carry"),
        (["--duration", "-1"], "--duration must be in (0, 86400] s"),
        (["--scenario", "nowhere"], "unknown scenario 'nowhere' (known: hover, broken)"),
        (["--scenario", "broken"], "scenario broken: setting imu.rate_hz: expected a number"),
    ],
)
def test_user_errors_are_one_line(
    main: Callable[..., int],
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    args: list[str],
    message: str,
) -> None:
    out = tmp_path / "x.mcap"
    scenario = [] if "--scenario" in args else ["--scenario", "hover"]
    assert main("simulate", *scenario, "-o", str(out), "--json", *args) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert captured.err.startswith("nav-tune simulate: error: ") and message in captured.err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [([], "give --scenario NAME"), (["--scenario", "hover"], "give -o capture.mcap")],
)
def test_missing_arguments(
    main: Callable[..., int], capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    assert main("simulate", *args) == 2
    assert message in capsys.readouterr().err


# ------------------------------------------------------------------ the built-in scenarios


def test_builtin_scenarios_simulate_and_decode(tmp_path: Path) -> None:
    for name, s in SCENARIOS.items():
        cfg = config.build_config([dict(s.settings)])
        out = tmp_path / f"{name}.mcap"
        simulate(s.build(10.0), cfg, 0, out, scenario=name)
        log = ingest([out])
        assert len(log["truth"]) == 1001, name
        for port, stats in log.ports.items():
            assert stats.crc_errors == stats.skipped_bytes == stats.implausible == 0, (name, port)


def test_builtin_fig17_and_fig18(tmp_path: Path) -> None:
    """Figure 17 loses GPS from 15 s to 30 s; in figure 18 the sonar loses the ground above
    35 ft and finds it again."""
    fig17 = SCENARIOS["fig17"]
    out = tmp_path / "fig17.mcap"
    simulate(fig17.build(45.0), config.build_config([dict(fig17.settings)]), 0, out)
    log = ingest([out])
    gps_t = (log["gps_position"]["sensor_time_ns"] - log.metadata["simulation"]["time"][
        "gps_epoch_ns"
    ]) / 1e9  # fmt: skip
    assert not ((gps_t >= 15.0) & (gps_t < 30.0)).any() and gps_t.max() > 40.0
    fig18 = SCENARIOS["fig18"]
    out = tmp_path / "fig18.mcap"
    simulate(fig18.build(45.0), config.build_config([dict(fig18.settings)]), 0, out)
    log = ingest([out])
    assert "radar" not in log
    sonar = log["sonar"]
    t_truth = log["truth"].t_ns
    height = -log["truth"]["pd_m"][np.searchsorted(t_truth, sonar.t_ns - 20_000_000) - 1]
    assert height.max() > 50 * 0.3048 - 0.1  # it climbs to 50 ft …
    # … loses the ground above 35 ft (+ 0.3 m of sonar mount) and finds it again below.
    assert sonar["valid"][height < 10.0].mean() > 0.95
    assert sonar["valid"][height > 11.5].mean() < 0.05 and (height > 11.5).sum() > 20
    assert sonar["valid"][-50:].mean() > 0.95
