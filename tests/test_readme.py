"""The README's console examples are real: each `$ nav-tune …` line is run and its output
compared with the lines the README shows.

Rules of the comparison (so that an excerpt can be shown honestly):
- a line that is only ``…`` stands for any number of lines (an elided part);
- ``…`` inside a line stands for any text on that line;
- every other line must match the output exactly, in order (trailing blanks aside);
- figures that depend on the machine's speed or CPU are masked on both sides: the wall
  time and real-time factor of a replay or smoothing, and the replay kernel's name.
Commands run in README order in one scratch folder that sees `examples/` and
`../shared/` as the repository does, so later examples use files earlier ones wrote.
The warnings a command prints (stderr) come before its output (stdout).
"""

from __future__ import annotations

import functools
import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
ELLIPSIS = "…"
_MASKS = (
    (re.compile(r"in [\d.,]+ s \([\d,]+× real time"), "in # s (#× real time"),
    (re.compile(r"\b(native|oracle) (baseline|x86-64-v3)\b"), r"\1 KERNEL"),
)


@dataclass(frozen=True)
class Example:
    """One `$ command` of a console block and the output lines the README shows for it."""

    line: int  # README line number of the command
    command: str
    expected: tuple[str, ...]


def readme_examples(text: str) -> list[Example]:
    """Every `$ …` command of every ```console block, in order."""
    examples: list[Example] = []
    in_block = False
    command: tuple[int, str] | None = None
    expected: list[str] = []

    def close() -> None:
        if command is not None:
            examples.append(Example(command[0], command[1], tuple(expected)))

    for number, line in enumerate(text.splitlines(), 1):
        if line.startswith("```"):
            if in_block:
                close()
                command = None
            in_block = line.strip() == "```console"
            continue
        if not in_block:
            continue
        if line.startswith("$ "):
            close()
            command, expected = (number, line[2:]), []
        else:
            expected.append(line)
    return examples


def _normalise(line: str) -> str:
    for pattern, replacement in _MASKS:
        line = pattern.sub(replacement, line)
    return line.rstrip()


def _line_matches(expected: str, actual: str) -> bool:
    parts = [re.escape(p) for p in expected.split(ELLIPSIS)]
    return re.fullmatch(".*?".join(parts), actual) is not None


def output_matches(expected: list[str], actual: list[str]) -> bool:
    """Whether ``actual`` is what ``expected`` shows, ``…`` lines skipping any lines."""
    want = [_normalise(x) for x in expected]
    got = [_normalise(x) for x in actual]

    @functools.cache
    def match(i: int, j: int) -> bool:
        if i == len(want):
            return j == len(got)
        if want[i].strip() == ELLIPSIS:
            return any(match(i + 1, k) for k in range(j, len(got) + 1))
        return j < len(got) and _line_matches(want[i], got[j]) and match(i + 1, j + 1)

    return match(0, 0)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("readme")
    work = root / "repo"
    work.mkdir()
    (work / "examples").symlink_to(REPO / "examples")
    if SHARED.exists():
        (root / "shared").symlink_to(SHARED)
    return work


EXAMPLES = readme_examples((REPO / "README.md").read_text(encoding="utf-8"))


def test_the_readme_has_console_examples_of_every_command() -> None:
    commands = {shlex.split(e.command)[1] for e in EXAMPLES}
    assert {"info", "ingest", "simulate", "replay", "smooth"} <= commands


def test_the_comparison_can_fail() -> None:
    assert output_matches(["a", "…", "c…"], ["a", "b", "b", "c d"])
    assert not output_matches(["a", "c"], ["a", "b", "c"])  # an unmarked omission
    assert not output_matches(["a"], ["a", "b"])
    assert output_matches(
        ["x: 1 IMU samples in 0.002 s (17,278× real time, native x86-64-v3)"],
        ["x: 1 IMU samples in 0.9 s (3× real time, native baseline)"],
    )
    assert not output_matches(["2,999 IMU samples"], ["3,000 IMU samples"])


@pytest.mark.parametrize("example", EXAMPLES, ids=[f"README:{e.line}" for e in EXAMPLES])
def test_readme_console_example(example: Example, workdir: Path) -> None:
    argv = shlex.split(example.command)
    assert argv[0] == "nav-tune", f"README:{example.line}: only nav-tune commands are run"
    if any(a.startswith("../shared/") for a in argv) and not SHARED.exists():
        pytest.skip(f"{SHARED} absent: the README example reads ../shared/data")
    env = {**os.environ, "NAV_TUNE_KERNEL": os.environ.get("NAV_TUNE_KERNEL", "auto")}
    done = subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", *argv[1:]],
        cwd=workdir,
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    actual = done.stderr.splitlines() + done.stdout.splitlines()
    if not output_matches(list(example.expected), actual):
        shown = "\n".join(example.expected)
        pytest.fail(
            f"README.md line {example.line}: `{example.command}` printed\n"
            + "\n".join(actual)
            + f"\n--- where the README shows ---\n{shown}",
            pytrace=False,
        )


def readme_python_blocks(text: str) -> list[tuple[int, str]]:
    """(line, code) of every ```python block."""
    blocks = re.finditer(r"^```python\n(.*?)^```", text, flags=re.MULTILINE | re.DOTALL)
    return [(text[: m.start()].count("\n") + 1, m.group(1)) for m in blocks]


PYTHON_BLOCKS = readme_python_blocks((REPO / "README.md").read_text(encoding="utf-8"))


@pytest.mark.parametrize(
    "block", PYTHON_BLOCKS, ids=[f"README:{line}" for line, _ in PYTHON_BLOCKS]
)
def test_readme_python_example_runs(block: tuple[int, str], workdir: Path) -> None:
    line, code = block
    done = subprocess.run(
        [sys.executable, "-c", code],
        cwd=workdir,
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, f"README.md line {line}: the example failed\n{done.stderr}"
