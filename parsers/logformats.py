"""Autopilot log formats (ArduPilot DataFlash and tlog, PX4 ULog, ROS 2 MCAP).

Unlike serial protocols these are files with their own time base and
structure, so a reader turns a whole file into a :class:`~nav_tune.log.Log`
at once (columns decoded with the format's maintained library). Each format
is one module registering a :class:`LogFormatSpec`; detection asks every
registered format's ``sniff`` about the file's first bytes.

Reader contract: ``read(path, advance)`` returns a Log whose streams follow
nav_tune/log.py (SI, NED about the log origin, FRD), with the onboard
estimate as ``onboard_estimate[.N]``, its innovations as
``onboard_innovation[.N]``, vehicle facts named as in :mod:`nav_tune.vehicle`
and every parameter in ``metadata["parameters"]``. It calls ``advance(n)``
with bytes (or another unit of ``progress_total``) as it goes. A truncated or
corrupted file gives every record before the damage and a logged warning,
never an exception; a file it cannot read at all raises
:class:`nav_tune.errors.FormatError`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from nav_tune.log import Log
from nav_tune.parsers.plugins import Registry
from nav_tune.progress import Advance

BUILTIN_MODULES: tuple[str, ...] = (
    "nav_tune.parsers.ardupilot",
    "nav_tune.parsers.tlog",
    "nav_tune.parsers.ulog",
    "nav_tune.parsers.ros2",
)


@dataclass(frozen=True)
class LogFormatSpec:
    """One autopilot log format: ``sniff(head, path)`` says whether a file is in it.

    ``label`` is the short name the command line's help lists it by (e.g. ``PX4 ULog
    .ulg``); empty: the ``description``.
    """

    name: str
    description: str
    sniff: Callable[[bytes, Path], bool]
    read: Callable[[Path, Advance], Log]
    label: str = ""


_FORMATS: Registry[LogFormatSpec] = Registry("log format", BUILTIN_MODULES)


def register(spec: LogFormatSpec) -> LogFormatSpec:
    """Add a log format; its name must be new."""
    return _FORMATS.register(spec)


def formats() -> dict[str, LogFormatSpec]:
    """Every registered log format (built-ins imported on first call)."""
    return _FORMATS.all()


def detect_log_format(head: bytes, path: Path) -> LogFormatSpec | None:
    """The format whose sniffer recognises the file, or None."""
    for spec in formats().values():
        if spec.sniff(head, path):
            return spec
    return None
