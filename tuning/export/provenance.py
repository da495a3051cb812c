"""Where each value of a tuned configuration came from, read back from the tuned TOML.

``nav-tune tune`` writes every key of the configuration schema with a trailing comment
``# <unit>; source: <note>`` (:meth:`nav_tune.schema.Schema.toml_lines`); the note of a fitted
key is :meth:`nav_tune.tuning.parameter.Parameter.source_note`'s ``tuned: <method>, 95 % [lo, hi]`` or
``tuned: kept (not excited), <method>``, per element ``[i] …; [j] …`` when the elements of a
vector differ, and the other notes are the resolution's layer names (``file``, ``vehicle``,
``default``, ``wmm``). :func:`read_tuned` reads a TOML file into the configuration and one
:class:`Provenance` per element of every key; :func:`from_resolved` does the same from the
sources of a :class:`~nav_tune.replay.config.ResolvedConfig` in memory (what ``tune
--export`` has), so both paths read one note format.

A key the file does not give is a ``default``; a key given without a ``source:`` comment (a
hand-written file) is the user's, ``file``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from nav_tune.replay.config import FIELDS, SCHEMA, ResolvedConfig, resolve_config
from nav_tune.tuning.parameter import METHODS

_SECTION: Final = re.compile(r"^\s*\[([A-Za-z0-9_.]+)\]\s*(#.*)?$")
_KEY: Final = re.compile(r"^\s*([A-Za-z0-9_]+)\s*=")
_SOURCE: Final = re.compile(r"#.*?\bsource: (.*?)\s*$")
_ELEMENT: Final = re.compile(r"\[(\d+)\] (.*?)(?=; \[\d+\] |$)")
_INTERVAL: Final = re.compile(r"95 % \[([^,\]]+), ([^\]]+)\]")
_KEPT: Final = re.compile(r"^tuned: kept \(not excited\), (\w+)")
_TUNED: Final = re.compile(r"^tuned: (\w+)")


@dataclass(frozen=True)
class Provenance:
    """How one element of a configuration value was got.

    ``source``: ``tuned`` (a fit wrote it), ``file`` (the user gave it), ``vehicle`` (the log's
    vehicle facts), ``wmm`` (the World Magnetic Model) or ``default`` (nav_tune's built-in
    Table 2 value). For a tuned value: ``method`` (one of
    :data:`nav_tune.tuning.parameter.METHODS`), ``ci95`` (in the configuration key's unit;
    None when the note gives none) and ``excited`` (False: the flight did not inform it and
    the value is the fit's prior). ``note``: the note as written.
    """

    source: str
    note: str
    method: str | None = None
    ci95: tuple[float, float] | None = None
    excited: bool | None = None

    @property
    def unexcited(self) -> bool:
        return self.source == "tuned" and self.excited is False

    def describe(self) -> str:
        """The note for an export's comment: method, interval, excitation."""
        if self.source != "tuned":
            return {
                "default": "nav_tune's default (thesis Table 2), not fitted",
                "file": "as given in the configuration file, not fitted",
                "vehicle": "the log's vehicle facts, not fitted",
                "wmm": "World Magnetic Model at the log origin, not fitted",
            }.get(self.source, self.note)
        if self.unexcited:
            return f"NOT EXCITED by the flight: the prior, kept ({self.method})"
        detail = self.note.removeprefix("tuned: ")
        if self.method is None:  # a note in words (the GPS noise model's choice)
            return f"tuned: {detail}"
        ci = f", 95 % [{self.ci95[0]:.6g}, {self.ci95[1]:.6g}]" if self.ci95 else ""
        extra = f" ({detail})" if not ci and detail != self.method else ""
        return f"{self.method}{ci}, excited{extra}"


def parse_note(note: str) -> Provenance:
    """One element's note (see the module doc) as a :class:`Provenance`."""
    note = note.strip()
    if not note.startswith("tuned"):
        return Provenance(source=note or "file", note=note)
    kept = _KEPT.match(note)
    if kept:
        return Provenance("tuned", note, method=kept.group(1), excited=False)
    tuned = _TUNED.match(note)
    method = tuned.group(1) if tuned and tuned.group(1) in METHODS else None
    ci = None
    interval = _INTERVAL.search(note)
    if interval:
        lo, hi = (float(x) for x in interval.groups())
        ci = (lo, hi) if math.isfinite(lo) and math.isfinite(hi) else None
    return Provenance("tuned", note, method=method, ci95=ci, excited=True)


def parse_source(note: str, n: int) -> tuple[Provenance, ...]:
    """The ``n`` elements' provenance of a key whose source note is ``note``."""
    elements = dict((int(i), text) for i, text in _ELEMENT.findall(note))
    if elements and note.startswith("["):
        return tuple(parse_note(elements.get(i, "")) for i in range(n))
    return (parse_note(note),) * n


def _size(dotted: str) -> int:
    kind = SCHEMA[dotted].kind
    return {"vec3": 3, "mat3": 9}.get(kind, 1)


@dataclass(frozen=True)
class TunedConfig:
    """A configuration and each element's provenance (``provenance[dotted][i]``)."""

    resolved: ResolvedConfig
    provenance: dict[str, tuple[Provenance, ...]]
    path: Path | None = None

    def of(self, dotted: str, index: int | None = None) -> Provenance:
        p = self.provenance[dotted]
        return p[0 if index is None else index]


def from_resolved(resolved: ResolvedConfig) -> TunedConfig:
    """Provenance from a resolution's sources (``tune``'s notes, or the layer names)."""
    provenance = {
        spec.dotted: parse_source(resolved.sources.get(spec.dotted, "default"), _size(spec.dotted))
        for spec in FIELDS
    }
    return TunedConfig(resolved, provenance, resolved.path)


def file_notes(text: str) -> dict[str, str]:
    """The ``source:`` note of every key of a TOML text, by dotted key (aliases mapped to
    their canonical key); a key with no such comment gets ``"file"``."""
    notes: dict[str, str] = {}
    section = ""
    for line in text.splitlines():
        header = _SECTION.match(line)
        if header:
            section = header.group(1)
            continue
        key = _KEY.match(line)
        if key is None or line.lstrip().startswith("#"):
            continue
        found = SCHEMA.lookup(f"{section}.{key.group(1)}")
        if found is None:
            continue  # another stage's section ([smoother]): not exported
        source = _SOURCE.search(line)
        notes[found[0].dotted] = source.group(1) if source else "file"
    return notes


def read_tuned(path: Path) -> TunedConfig:
    """The configuration in the TOML file at ``path`` (checked as a replay reads it; keys it
    does not give take the defaults) and each element's provenance from its comments.

    Raises :class:`~nav_tune.errors.ConfigError` for a missing, unreadable or invalid file."""
    resolved = resolve_config(path, {})
    # resolve_config read and checked the file: it is UTF-8 TOML.
    notes = file_notes(path.read_text(encoding="utf-8"))
    sources = {spec.dotted: notes.get(spec.dotted, "default") for spec in FIELDS}
    tuned = from_resolved(ResolvedConfig(resolved.config, sources, path))
    return TunedConfig(tuned.resolved, tuned.provenance, path)
