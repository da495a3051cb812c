"""TOML: the configuration schema's own file, normalised.

Every key of every section in the schema's order, its unit and the note of where its value
came from as the trailing comment (:func:`nav_tune.replay.config.config_to_toml`); aliases
(``declination_deg``) are written in their canonical unit. It reads back to the identical
configuration, and keeps the tuned notes, so a normalised tuned file exports again the same.
"""

from __future__ import annotations

from nav_tune.replay.config import ResolvedConfig, config_to_toml
from nav_tune.tuning.export.provenance import TunedConfig


def write(tuned: TunedConfig) -> str:
    """The normalised TOML of ``tuned`` (each key's note as written in its input)."""
    notes = {key: _note(tuned, key) for key in tuned.provenance}
    return config_to_toml(ResolvedConfig(tuned.resolved.config, notes, tuned.path))


def _note(tuned: TunedConfig, key: str) -> str:
    elements = tuned.provenance[key]
    notes = [p.note or p.source for p in elements]
    if len(set(notes)) == 1:
        return notes[0]
    return "; ".join(f"[{i}] {n}" for i, n in enumerate(notes))
