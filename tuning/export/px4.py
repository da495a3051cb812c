"""PX4: a QGroundControl parameter file (``# Onboard parameters for Vehicle 1``).

QGroundControl's format: one tab-separated line per parameter, ``vehicle id, component id,
name, value, MAV_PARAM_TYPE`` (9 = float32, 6 = int32); lines starting with ``#`` are
comments, which carry each value's conversion and provenance here. The EKF2 parameters are
floats; from PX4 v1.18 the GPS delay is ``SENS_GPS0_DELAY``, an int32 (PX4's parameter
metadata types them so).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from nav_tune.errors import FormatError
from nav_tune.tuning.export.common import footer, header, number, value_comment
from nav_tune.tuning.export.mappings import PX4, LeftOut, Value

MAV_PARAM_TYPE_REAL32: Final = 9
MAV_PARAM_TYPE_INT32: Final = 6
VEHICLE_ID: Final = 1
COMPONENT_ID: Final = 1


def write(
    values: Sequence[Value], left: Sequence[LeftOut], warnings: Sequence[str], *,
    version: str, source: str,
) -> str:  # fmt: skip
    """The QGroundControl file of ``values`` (the comments as :mod:`.common` words them)."""
    lines = [f"# Onboard parameters for Vehicle {VEHICLE_ID}", "#"]
    lines += [f"# {line}" for line in header(PX4, version, source)]
    lines += ["#", "# Vehicle-Id Component-Id Name Value Type"]
    for value in values:
        lines += [f"# {line}" for line in value_comment(value)]
        kind = MAV_PARAM_TYPE_INT32 if value.integer else MAV_PARAM_TYPE_REAL32
        text = number(value.value, value.integer)
        lines.append(f"{VEHICLE_ID}\t{COMPONENT_ID}\t{value.name}\t{text}\t{kind}")
    lines += [f"# {line}" for line in footer(left, warnings, PX4)]
    return "\n".join(lines) + "\n"


def read(text: str) -> dict[str, float]:
    """The parameters of a QGroundControl parameter file, name → value (as QGroundControl
    reads it: comments skipped, five tab-separated fields)."""
    out: dict[str, float] = {}
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        fields = line.split("\t")
        if len(fields) != 5:
            raise FormatError(f"line {n}: expected 5 tab-separated fields, got {len(fields)}")
        _, _, name, value, kind = fields
        out[name] = float(int(value)) if int(kind) == MAV_PARAM_TYPE_INT32 else float(value)
    return out
