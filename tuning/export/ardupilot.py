"""ArduPilot: a Mission Planner / MAVProxy parameter file (``NAME,VALUE`` lines).

Mission Planner and MAVProxy (pymavlink's ``MAVParmDict.load``) read one ``NAME,VALUE`` per
line and skip lines starting with ``#``; a comment after a value would break MAVProxy's
two-field split, so each value's conversion and provenance go on the comment lines above it.
Names follow ``--autopilot-version``: ArduPilot 4.6 renamed the GPS parameters
(``GPS_DELAY_MS`` → ``GPS1_DELAY_MS``, ``GPS_POS1_X`` → ``GPS1_POS_X``).
"""

from __future__ import annotations

from collections.abc import Sequence

from nav_tune.errors import FormatError
from nav_tune.tuning.export.common import footer, header, number, value_comment
from nav_tune.tuning.export.mappings import ARDUPILOT, LeftOut, Value


def write(
    values: Sequence[Value], left: Sequence[LeftOut], warnings: Sequence[str], *,
    version: str, source: str,
) -> str:  # fmt: skip
    """The ``.param`` file of ``values``."""
    lines = [f"# {line}" for line in header(ARDUPILOT, version, source)]
    for value in values:
        lines += [f"# {line}" for line in value_comment(value)]
        lines.append(f"{value.name},{number(value.value, value.integer)}")
    lines += [f"# {line}" for line in footer(left, warnings, ARDUPILOT)]
    return "\n".join(lines) + "\n"


def read(text: str) -> dict[str, float]:
    """The parameters of a ``.param`` file, name → value (``NAME,VALUE`` or ``NAME VALUE``
    lines; ``#`` lines skipped), as Mission Planner and MAVProxy read it."""
    out: dict[str, float] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 2:
            raise FormatError(f"line {n}: expected NAME,VALUE, got {line!r}")
        out[fields[0]] = float(fields[1])
    return out
