"""The command line contract: JSON on stdout, one-line errors, exit codes."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from rich.console import Console

from nav_tune import cli
from nav_tune.commands import info, replay
from nav_tune.log import Log
from nav_tune.parsers import logformats, registry

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "examples" / "sample_capture.mcap"


def nav_tune(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_info_json_on_the_bundled_capture() -> None:
    run = nav_tune("info", str(SAMPLE), "--json")
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)  # exactly one JSON object, nothing else on stdout
    assert run.stdout.count("\n") == 1
    streams = result["streams"]
    assert {k: v["count"] for k, v in streams.items()} == {
        "imu": 2000,
        "gps_position": 100,
        "gps_velocity": 100,
        "mag": 400,
        "sonar": 200,
    }
    assert streams["imu"]["rate_hz"] == pytest.approx(100.0, rel=2e-3)
    assert streams["gps_position"]["rate_hz"] == pytest.approx(5.0, rel=2e-3)
    for port in result["ports"].values():
        assert port["crc_errors"] == 0 and port["skipped_bytes"] == 0 and port["truncated"] == 0
    assert set(result["ports"]) == {"/raw/imu", "/raw/gps", "/raw/mag", "/raw/sonar"}
    assert result["ports"]["/raw/gps"]["messages"] == {"BESTPOS": 100, "BESTVEL": 100}
    assert result["onboard"] == {"estimates": [], "source": "", "filter": "", "innovations": {}}
    assert result["vehicle"]["gps_antenna_position_m"] == [-1.2, 0.0, -0.6]
    # The GPS stream carries GPS time; its clock fit against host time is sane.
    clock = result["clock"]["gps_position"]
    assert abs(clock["drift_ppm"]) < 50 and clock["jitter_ms"] < 5


def test_info_table() -> None:
    run = nav_tune("info", str(SAMPLE))
    assert run.returncode == 0, run.stderr
    for word in ("imu", "gps_position", "novatel-oem", "BESTPOS 100", "origin"):
        assert word in run.stdout


def test_ingest_then_info_of_the_normalized_log(tmp_path: Path) -> None:
    out = tmp_path / "log.mcap"
    run = nav_tune("ingest", str(SAMPLE), "-o", str(out), "--json")
    assert run.returncode == 0, run.stderr
    first = json.loads(run.stdout)
    second = json.loads(nav_tune("info", str(out), "--json").stdout)
    assert first["streams"] == second["streams"]
    assert first["ports"] == second["ports"]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["info", "/no/such/file.mcap"], "no such file"),
        (["info", str(REPO)], "is a folder"),
        (["info", str(SAMPLE), "--protocol", "morse"], "unknown protocol 'morse'"),
        (["info", str(SAMPLE), "--bogus"], "unrecognized arguments"),
        (["ingest", str(SAMPLE), "-o", "/no/such/dir/out.mcap"], "does not exist"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(args: list[str], message: str) -> None:
    run = nav_tune(*args, "--json") if args[0] != "frobnicate" else nav_tune(*args)
    assert run.returncode == 2
    assert run.stdout == ""
    assert message in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "Traceback" not in run.stderr


def test_unrecognized_plain_file(tmp_path: Path) -> None:
    junk = tmp_path / "junk.bin"
    junk.write_bytes(bytes(range(256)) * 10)
    run = nav_tune("info", str(junk))
    assert run.returncode == 2 and "give --protocol" in run.stderr


def test_internal_error_exits_1(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    def boom(args: object) -> dict[str, object]:
        raise RuntimeError("kaboom")

    monkeypatch.setattr(info, "run", boom)
    assert cli.main(["info", str(SAMPLE)]) == 1
    err = capsys.readouterr().err
    assert "internal error" in err and "kaboom" in err and "Traceback" not in err


def _help(capsys: pytest.CaptureFixture[str], *argv: str) -> str:
    """The help text of ``argv``, its whitespace collapsed (argparse wraps at any space)."""
    with pytest.raises(SystemExit) as exit_:
        cli.main([*argv, "--help"])
    assert exit_.value.code == 0
    return " ".join(capsys.readouterr().out.split())


@pytest.mark.parametrize("command", ["ingest", "info", "replay", "smooth"])
def test_log_help_lists_every_registered_format_and_protocol(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _help(capsys, command)
    for word in ("raw-capture MCAP", "normalized-log MCAP", "packet capture", "ArduPilot",
                 "PX4 ULog .ulg", "ROS 2 bag .mcap", ".tlog"):  # fmt: skip
        assert word in text
    for spec in logformats.formats().values():
        assert spec.label and spec.label in text
    protocol_help = text[text.index("--protocol NAME") :]
    for name in registry.protocols():
        assert name in protocol_help


@pytest.mark.parametrize("command", ["replay", "smooth"])
def test_config_help_explains_where_unset_keys_come_from(
    command: str, capsys: pytest.CaptureFixture[str]
) -> None:
    text = _help(capsys, command)
    assert "unset keys" not in text
    assert "a key it does not set comes from the log's vehicle facts" in text
    assert "built-in defaults" in text


def test_bare_command_shows_the_usage_and_every_command() -> None:
    run = nav_tune()
    assert run.returncode == 2 and run.stdout == ""
    text = " ".join(run.stderr.split())
    assert text.startswith("usage: nav-tune")
    for name, help_text in cli.COMMANDS.items():
        assert f"{name} {help_text}" in text
    assert "give a COMMAND" in text


def _replay_result(**init: Any) -> dict[str, Any]:
    """A replay summary as ``run`` returns it, with the ``init`` record given."""
    return {
        "log": "/a/rather/long/folder/name/for/the/flight/logs/fig18.mcap",
        "duration_s": 45.0, "imu_samples": 4000, "wall_s": 0.002, "realtime_factor": 18851.0,
        "engine": "native", "kernel": "x86-64-v3", "sensors": {}, "warnings": [],
        "init": {"mode": "given", "t_s": 0.13, **init},
    }  # fmt: skip


def _rendered(render: Any, result: dict[str, Any]) -> str:
    """What ``render`` prints on an 80-column console that is not a terminal."""
    out = io.StringIO()
    render(result, Console(file=out, width=80, force_terminal=False, highlight=False))
    return out.getvalue()


def test_summary_line_is_not_wrapped_off_a_terminal() -> None:
    result = _replay_result(source="onboard", chosen_by_auto=True)
    line = replay.summary_line(result)
    assert len(line) > 80
    assert line in _rendered(replay.render, result).splitlines()


def test_info_lines_are_not_wrapped_off_a_terminal() -> None:
    autopilot = {"type": "ArduPilot", "filter": "EKF3", "firmware": "ArduCopter V4.5.7 (a1b2c3d4)",
                 "board": "CubeOrange", "frame": "QUAD/X", "imu_rate_hz": 400.0}  # fmt: skip
    result = info.summarize(Log())
    result["vehicle"] = {"autopilot": autopilot}
    line = "autopilot: " + ", ".join(f"{k} {v}" for k, v in autopilot.items())
    assert len(line) > 80
    assert line in _rendered(info.render, result).splitlines()


@pytest.mark.parametrize(
    ("init", "wording"),
    [
        ({"mode": "static", "source": "static"},
         "initialised by static alignment at 0.13 s (init mode static)"),
        ({"source": "onboard", "chosen_by_auto": True},
         "initialised from the onboard estimate at 0.13 s (init mode onboard, chosen by auto)"),
        ({"source": "truth"}, "initialised from the simulated truth at 0.13 s (init mode truth)"),
    ],
)  # fmt: skip
def test_initialisation_names_the_init_mode(init: dict[str, Any], wording: str) -> None:
    assert replay.initialisation(_replay_result(**init)["init"]) == wording
    assert "given" not in replay.summary_line(_replay_result(**init))
