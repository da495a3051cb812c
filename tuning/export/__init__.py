"""nav_tune.tuning.export — the tuned configuration back to the flight code.

:func:`export` writes a configuration (with each value's provenance: :mod:`.provenance`) in
one of :data:`FORMATS`:

* ``toml`` — the configuration schema's file, normalised (:mod:`.toml`);
* ``cpp`` — a C++ header of constexpr parameters for ``ekf::Config`` (:mod:`.cpp`);
* ``px4`` — a QGroundControl parameter file of PX4 EKF2 parameters (:mod:`.px4`);
* ``ardupilot`` — a Mission Planner / MAVProxy ``.param`` file of EKF3, GPS, INS and compass
  parameters (:mod:`.ardupilot`).

The compass calibration (ArduPilot ``COMPASS_OFS/DIA/ODI_*``, PX4 ``CAL_MAG0_*``) is the fit
composed with the calibration the log's field already had (:mod:`.compass`).

The two autopilots' parameters come from one table each (:mod:`.mappings`: configuration key
→ name, conversion, unit, documented range, with the sources of those facts); values outside
a documented range are clamped, with a warning.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

from nav_tune.log import Log
from nav_tune.tuning.export import ardupilot, cpp, px4, toml
from nav_tune.tuning.export.compass import onboard_compass
from nav_tune.tuning.export.mappings import (
    AUTOPILOTS,
    LeftOut,
    Value,
    evaluate,
    parse_version,
    show_version,
)
from nav_tune.tuning.export.provenance import TunedConfig, from_resolved, read_tuned

FORMATS: Final = ("toml", "cpp", "px4", "ardupilot")
# The file name an export gets next to a tuned TOML ``tuned.toml`` (tune --export).
SUFFIXES: Final = {
    "toml": ".toml",
    "cpp": ".hpp",
    "px4": ".px4.params",
    "ardupilot": ".ardupilot.param",
}

__all__ = ["FORMATS", "SUFFIXES", "Export", "TunedConfig", "export", "from_resolved", "read_tuned"]


@dataclass(frozen=True)
class Export:
    """One export: the file's text, the parameters written (autopilot formats), those left
    out and why, and the warnings (clamping, reconciled GPS delays)."""

    format: str
    text: str
    version: str | None = None
    values: tuple[Value, ...] = ()
    left_out: tuple[LeftOut, ...] = ()
    warnings: tuple[str, ...] = field(default_factory=tuple)

    def summary(self) -> dict[str, object]:
        """The ``--json`` form (without the text)."""
        return {
            "format": self.format,
            "autopilot_version": self.version,
            "parameters": {
                v.name: {
                    "value": v.value,
                    "unit": v.row.unit,
                    "keys": [e.ref for e in v.elements],
                    "excited": not v.unexcited,
                    "clamped_from": v.clamped_from,
                }
                for v in self.values
            },
            "left_out": {item.name: item.reason for item in self.left_out},
            "warnings": list(self.warnings),
        }


def export(
    tuned: TunedConfig,
    fmt: str,
    *,
    autopilot_version: str | None = None,
    include_defaults: bool = False,
    include_unexcited: bool = False,
    mag_horizontal_gauss: float | None = None,
    log: Log | None = None,
) -> Export:
    """``tuned`` in format ``fmt`` (one of :data:`FORMATS`).

    ``autopilot_version`` (px4, ardupilot): the firmware the names are for (default the
    newest the table knows; :class:`~nav_tune.errors.NavTuneError` when unparseable).
    ``include_defaults``: also write parameters whose every element is nav_tune's default;
    ``include_unexcited``: also those only values the flight did not excite inform (at
    the fit's prior).
    ``mag_horizontal_gauss``: the site's horizontal field, for the 3-axis field noise.
    ``log``: the flight the tuning came from, whose own compass calibration the exported
    compass parameters are composed with (:mod:`.compass`; None: the fit as is, said in the
    file)."""
    source = str(tuned.path) if tuned.path is not None else "a tuning in memory"
    if fmt == "toml":
        return Export(fmt, toml.write(tuned))
    if fmt == "cpp":
        return Export(fmt, cpp.write(tuned, source=source))
    if fmt not in AUTOPILOTS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, not {fmt!r}")
    autopilot = AUTOPILOTS[fmt]
    version = (
        parse_version(autopilot_version) if autopilot_version is not None else autopilot.newest
    )
    values, left, warnings = evaluate(
        autopilot,
        tuned,
        version=version,
        include_defaults=include_defaults,
        include_unexcited=include_unexcited,
        mag_horizontal_gauss=mag_horizontal_gauss,
        onboard=onboard_compass(log, autopilot.name) if log is not None else None,
    )
    writer = px4.write if fmt == "px4" else ardupilot.write
    shown = show_version(version)
    text = writer(values, left, warnings, version=shown, source=source)
    return Export(fmt, text, shown, tuple(values), tuple(left), tuple(warnings))
