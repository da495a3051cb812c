"""The one result type of every tuning estimator: a fitted value, its interval, how it was got.

A :class:`Parameter` is one configuration value (a scalar, or a vector per axis) as an
estimator found it: the value in the unit of its configuration key, a 95 % interval, whether
the flight excited it (an unexcited parameter keeps its prior value, and says so), the method
that produced it and the prior it started from. The likelihood fit, the Allan variance, the
cross-correlation of GPS and IMU, the smoother's calibration variables — all return these,
so that the command line, the tuned TOML and the report read one shape.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

# The methods a parameter can come from (the "method" of the tuned TOML's comments and --json).
METHODS: Final = (
    "likelihood",
    "profile",
    "xcorr",
    "smoother",
    "allan",
    "residual",
    "acls",
    "compass",
    "prior",
)


def _jsonable(x: float) -> float | None:
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class Parameter:
    """One fitted configuration value.

    * ``name`` — what it is called in ``--json`` and the report (``"position_latency_s"``);
    * ``key`` — the dotted configuration key it is written to (``"gps.position_latency_s"``),
      empty for a value that has no key of its own (a per-sample σ shown beside the key's
      variance density);
    * ``unit`` — the unit of ``value`` (the unit in the key's name);
    * ``value`` — per axis (one element for a scalar), in ``unit``;
    * ``ci95`` — the 95 % interval of each element, ``(lo, hi)``; NaN where none is known;
    * ``excited`` — per element: did the flight carry information about it (the posterior
      spread well inside the prior's)? An unexcited element holds its prior value;
    * ``method`` — one of :data:`METHODS`;
    * ``prior`` — the value the fit started from (the input configuration's), per element;
    * ``note`` — for an unexcited parameter, the manoeuvre that would excite it; otherwise
      anything the estimator wants the user to know.
    """

    name: str
    key: str
    unit: str
    value: tuple[float, ...]
    ci95: tuple[tuple[float, float], ...]
    excited: tuple[bool, ...]
    method: str
    prior: tuple[float, ...]
    note: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.value)
        if n == 0 or len(self.ci95) != n or len(self.excited) != n or len(self.prior) != n:
            raise ValueError(f"{self.name}: value, ci95, excited and prior differ in length")
        if self.method not in METHODS:
            raise ValueError(f"{self.name}: method {self.method!r} is not one of {METHODS}")

    @classmethod
    def scalar(
        cls,
        name: str,
        key: str,
        unit: str,
        value: float,
        ci95: tuple[float, float],
        *,
        excited: bool,
        method: str,
        prior: float,
        note: str = "",
    ) -> Parameter:
        """A one-element parameter."""
        return cls(name, key, unit, (value,), (ci95,), (excited,), method, (prior,), note)

    @property
    def is_scalar(self) -> bool:
        return len(self.value) == 1

    def covers(self, truth: Sequence[float] | float) -> tuple[bool, ...]:
        """Whether each element's interval contains ``truth`` (per element, or one number)."""
        values = [float(truth)] * len(self.value) if isinstance(truth, (int, float)) else truth
        return tuple(lo <= t <= hi for (lo, hi), t in zip(self.ci95, values, strict=True))

    def source_note(self, suffix: str = "") -> str:
        """The tuned TOML's ``source:`` comment of this parameter's key (an interface: the
        export reads it back): ``tuned: <method>, 95 % [lo, hi]`` or ``tuned: kept (not
        excited), <method>``, each followed by ``, <suffix>`` when one is given (what else
        moved the value: a floor), per element ``[i] …; [j] …`` where the elements differ."""
        notes = []
        tail = f", {suffix}" if suffix else ""
        for (lo, hi), excited in zip(self.ci95, self.excited, strict=True):
            notes.append(
                (
                    f"tuned: {self.method}, 95 % [{lo:.6g}, {hi:.6g}]"
                    if excited
                    else f"tuned: kept (not excited), {self.method}"
                )
                + tail
            )
        if len(set(notes)) == 1:
            return notes[0]
        return "; ".join(f"[{i}] {n}" for i, n in enumerate(notes))

    def to_json(self) -> dict[str, Any]:
        """``{"value", "ci95", "excited", "method", "unit", "key", "prior"}``: scalars as
        numbers and ``[lo, hi]``, vectors as lists (``ci95`` a list of ``[lo, hi]``); a
        non-finite bound is ``null``."""
        ci = [[_jsonable(lo), _jsonable(hi)] for lo, hi in self.ci95]
        out: dict[str, Any] = {
            "value": self.value[0] if self.is_scalar else list(self.value),
            "ci95": ci[0] if self.is_scalar else ci,
            "excited": self.excited[0] if self.is_scalar else list(self.excited),
            "method": self.method,
            "unit": self.unit,
            "key": self.key,
            "prior": self.prior[0] if self.is_scalar else list(self.prior),
        }
        if self.note:
            out["note"] = self.note
        out.update(self.extra)
        return out
