"""What the parameter-file formats share: number formatting and the comment blocks."""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import numpy as np

from nav_tune.tuning.export.mappings import Autopilot, LeftOut, Value, describe_elements


def number(value: float, integer: bool = False) -> str:
    """``value`` as the file writes it: an integer as digits, a float in its shortest
    positional form that reads back to the same float64 (no exponent, which some ground
    stations' parsers do not take)."""
    if integer:
        return str(round(value))
    return str(np.format_float_positional(value, unique=True, trim="-"))


def header(autopilot: Autopilot, version: str, source: str) -> Iterator[str]:
    """The file's opening comment lines (without the comment marker)."""
    yield f"nav_tune export for {autopilot.name} {version} from {source}"
    yield f"Parameter names, units and ranges: {autopilot.source}."
    yield (
        "Each value's comment: the conversion from nav_tune's configuration key, and where the "
        "value came from (method, 95 % interval in the key's unit, excited)."
    )


def value_comment(value: Value) -> Iterator[str]:
    """The comment lines above one parameter."""
    row = value.row
    yield f"{value.name} [{row.unit}] = {value.how}"
    yield f"  from {describe_elements(value)}"
    if value.unexcited:
        idle = [e.ref for e in value.elements if e.provenance.unexcited]
        if len(idle) == len(value.elements):
            yield "  not excited by the flight: exported at its prior, not a fitted value"
        elif row.informed_only:
            yield (
                f"  {', '.join(idle)}: not excited by the flight, left out of this value "
                "(the excited elements give it)"
            )
        else:
            yield f"  {', '.join(idle)}: not excited by the flight, at its prior in this value"
    if value.clamped_from is not None:
        yield (
            f"  CLAMPED from {value.clamped_from:.6g} to the documented range "
            f"[{row.lo:g}, {row.hi:g}]"
        )


def footer(left: Sequence[LeftOut], warnings: Sequence[str], autopilot: Autopilot) -> Iterator[str]:
    """The closing comment lines: what was left out and why, and the warnings."""
    if left:
        yield "Left out:"
        for item in left:
            yield f"  {item.name}: {item.reason}"
    for what in autopilot.not_exported:
        yield f"Not exported: {what}"
    for warning in warnings:
        yield f"warning: {warning}"
