"""Output paths are checked before a command starts (issue 12, part 3).

Each case replaces the command's ``run`` by one that fails the test, so an exit
code 2 with the message proves the check came before any work. Tests run as
root here, where a folder's mode bits do not stop writes: the read-only case
denies writing through ``os.access``, the call the check makes, and a path
under a regular file stands in for a folder that cannot be written.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest

from nav_tune import cli
from nav_tune.atomic import atomic_output, check_output_path
from nav_tune.errors import NavTuneError

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "examples" / "sample_capture.mcap"

# command → its arguments before the output options, given a log path
COMMAND_ARGS: dict[str, Callable[[Path], list[str]]] = {
    "ingest": lambda log: ["ingest", str(log)],
    "replay": lambda log: ["replay", str(log)],
    "smooth": lambda log: ["smooth", str(log)],
    "simulate": lambda log: ["simulate", "--scenario", "hover"],
    "export": lambda log: ["export", str(log), "--format", "toml"],
    "report": lambda log: ["report", str(log)],
}
# (command, output option) for every option that names a file a command writes
OUTPUT_OPTIONS = [
    ("ingest", "-o"),
    ("replay", "-o"),
    ("replay", "--write-config"),
    ("replay", "--rerun"),
    ("smooth", "-o"),
    ("smooth", "--rerun"),
    ("simulate", "-o"),
    ("export", "-o"),
    ("report", "-o"),
]


@pytest.fixture
def no_work(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every command's ``run`` fails the test: reaching it means the check came too late."""

    def work_started(args: object) -> dict[str, object]:
        raise AssertionError("the command started its work before checking its outputs")

    for name in cli.COMMANDS:
        monkeypatch.setattr(cli.command_module(name), "run", work_started)


@pytest.fixture
def log_copy(tmp_path: Path) -> Path:
    """A copy of the sample capture: a failing check must never be able to replace the original."""
    path = tmp_path / "capture.mcap"
    shutil.copyfile(SAMPLE, path)
    return path


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """The one-line error of ``argv``, asserting exit code 2."""
    assert cli.main(argv) == cli.EXIT_USER
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize(("command", "option"), OUTPUT_OPTIONS)
def test_missing_folder_is_refused_before_work(
    command: str, option: str, log_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "no_such_dir" / "out.mcap"
    err = _refused([*COMMAND_ARGS[command](log_copy), option, str(out)], capsys)
    assert f"cannot write {out}: folder {out.parent} does not exist" in err


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize(("command", "option"), OUTPUT_OPTIONS)
def test_path_under_a_file_is_refused_before_work(
    command: str, option: str, log_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "somefile").write_text("not a folder")
    out = tmp_path / "somefile" / "out.mcap"
    err = _refused([*COMMAND_ARGS[command](log_copy), option, str(out)], capsys)
    assert "is a file, not a folder" in err


@pytest.fixture
def locked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A folder that ``os.access`` says cannot be written into (as on a read-only mount)."""
    folder = tmp_path / "locked"
    folder.mkdir()
    real_access = os.access

    def access(path: str | os.PathLike[str], mode: int, **kwargs: object) -> bool:
        if Path(path) == folder and mode & os.W_OK:
            return False
        return real_access(path, mode)

    monkeypatch.setattr(os, "access", access)
    return folder


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize(("command", "option"), OUTPUT_OPTIONS)
def test_read_only_folder_is_refused_before_work(
    command: str, option: str, log_copy: Path, locked: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _refused([*COMMAND_ARGS[command](log_copy), option, str(locked / "out.mcap")], capsys)
    assert f"folder {locked} is not writable" in err


@pytest.mark.usefixtures("no_work")
@pytest.mark.parametrize(("command", "option"), [c for c in OUTPUT_OPTIONS if c[0] != "simulate"])
def test_output_that_is_the_input_is_refused(
    command: str, option: str, log_copy: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = log_copy.read_bytes()
    err = _refused([*COMMAND_ARGS[command](log_copy), option, str(log_copy)], capsys)
    assert f"it is the input {log_copy}" in err
    assert log_copy.read_bytes() == before


@pytest.mark.usefixtures("no_work")
def test_output_that_is_the_config_or_another_output_is_refused(
    log_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "filter.toml"
    config.write_text("")
    argv = ["replay", str(log_copy), "--config", str(config)]
    assert "it is the input" in _refused([*argv, "--write-config", str(config)], capsys)
    twice = [*argv[:2], "-o", str(tmp_path / "a"), "--write-config", str(tmp_path / "a")]
    assert "it is also the output" in _refused(twice, capsys)


@pytest.mark.usefixtures("no_work")
def test_folder_as_output_is_refused(
    log_copy: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _refused(["ingest", str(log_copy), "-o", str(tmp_path)], capsys)
    assert "it is a folder" in err


def test_a_link_to_the_input_is_the_input(tmp_path: Path) -> None:
    """The same file under another name (symbolic or hard link) is refused too."""
    source = tmp_path / "in.mcap"
    source.write_bytes(b"x")
    (tmp_path / "soft.mcap").symlink_to(source)
    os.link(source, tmp_path / "hard.mcap")
    for alias in ("soft.mcap", "hard.mcap"):
        with pytest.raises(NavTuneError, match="it is the input"):
            check_output_path(tmp_path / alias, [source])
    check_output_path(tmp_path / "new.mcap", [source])  # a new file next to it is fine


def test_atomic_output_runs_the_same_check(tmp_path: Path) -> None:
    (tmp_path / "somefile").write_text("")
    with (
        pytest.raises(NavTuneError, match="is a file, not a folder"),
        atomic_output(tmp_path / "somefile" / "out"),
    ):
        pass
