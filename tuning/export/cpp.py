"""C++: a header of the tuned configuration for flight code built on nav_tune's EKF headers.

The header (``#include "nav_tune/ekf/config.hpp"``, from :func:`nav_tune.get_include`) holds
one ``inline constexpr`` per field of ``ekf::Config``, in a namespace per struct
(``nav_tune::tuned::gps::position_var_m2``; the top-level fields under ``filter``), each
number a hexadecimal float literal — the exact float64 the Python loader hands the native
filter, so the flight code compiles the same bits the replay ran. ``config()`` builds the
``ekf::Config`` from them: ``Config`` itself is not a literal type (its ``Eigen`` members have
no constexpr constructor), so the constants are constexpr and the struct is filled from them.
Every field of the schema marked ``native`` is written (:data:`~nav_tune.replay.config.
NATIVE_FIELDS`): a field added to ``ekf::Config`` and its schema appears here with no change.

The compass calibration (``mag.hard_iron_t``, ``mag.soft_iron``) is applied by the sensor
layer before the filter, not by ``ekf::Config``: written as constants too, not used by
``config()``. The replay-only settings (``[init] mode``, ``[replay]``, the IMU latency) are
not flight configuration and are left out.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any, Final

from nav_tune.replay.config import FIELDS, NATIVE_FIELDS
from nav_tune.schema import Field
from nav_tune.tuning.export.provenance import TunedConfig

NAMESPACE: Final = "nav_tune::tuned"
SENSOR_LAYER: Final = ("mag.hard_iron_t", "mag.soft_iron")


def hexfloat(x: float) -> str:
    """``x`` as a C++17 hexadecimal floating literal (exact)."""
    return float(x).hex()


def _literal(spec: Field, value: Any) -> tuple[str, str]:
    """(C++ type and declarator suffix, initialiser) of a field's constant."""
    if spec.kind == "bool":
        return "bool", "true" if value else "false"
    if spec.kind == "vec3":
        return "double", "{" + ", ".join(hexfloat(v) for v in value) + "}"
    if spec.kind == "mat3":
        rows = ("{" + ", ".join(hexfloat(v) for v in row) + "}" for row in value)
        return "double", "{" + ", ".join(rows) + "}"
    return "double", hexfloat(value)


def _extent(spec: Field) -> str:
    return {"vec3": "[3]", "mat3": "[3][3]"}.get(spec.kind, "")


def _comment(spec: Field, tuned: TunedConfig) -> str:
    unit = f"{spec.unit}; " if spec.unit not in ("", "1") else ""
    notes = dict.fromkeys(p.describe() for p in tuned.provenance[spec.dotted])
    return f"{unit}{' / '.join(notes)}"


def _namespace(spec: Field) -> str:
    return spec.section  # "filter" holds the top-level fields of ekf::Config


def _assign(spec: Field) -> str:
    target = spec.key if spec.section == "filter" else f"{spec.section}.{spec.key}"
    source = f"{_namespace(spec)}::{spec.key}"
    if spec.kind == "vec3":
        return f"  c.{target} = ::Eigen::Vector3d({source}[0], {source}[1], {source}[2]);"
    if spec.kind == "mat3":
        elements = ", ".join(f"{source}[{i}][{j}]" for i in range(3) for j in range(3))
        return f"  c.{target} << {elements};  // row-major"
    return f"  c.{target} = {source};"


def _constants(tuned: TunedConfig, specs: list[Field]) -> Iterator[str]:
    section = None
    for spec in specs:
        if spec.section != section:
            if section is not None:
                yield f"}}  // namespace {section}"
                yield ""
            section = spec.section
            yield f"namespace {section} {{"
        kind, init = _literal(spec, tuned.resolved.config.get(spec.dotted))
        yield f"/// {spec.doc} ({_comment(spec, tuned)})"
        yield f"inline constexpr {kind} {spec.key}{_extent(spec)} = {init};"
    if section is not None:
        yield f"}}  // namespace {section}"


def write(tuned: TunedConfig, *, source: str) -> str:
    """The C++ header of ``tuned`` (see the module doc)."""
    sensor = [s for s in FIELDS if s.dotted in SENSOR_LAYER]
    lines = [
        f"// Tuned nav_tune EKF configuration, exported by nav-tune export from {source}.",
        "// Generated: edit the TOML and export again. Units SI, positions body FRD about the",
        "// CG; each constant's comment: its unit and where the value came from (method, 95 %",
        "// interval in the key's unit, excited). Numbers are hexadecimal float literals: the",
        "// exact float64 values the replay ran with.",
        "#pragma once",
        "",
        '#include "nav_tune/ekf/config.hpp"',
        "",
        f"namespace {NAMESPACE} {{",
        "",
        *_constants(tuned, list(NATIVE_FIELDS)),
        "",
        "/// The compass calibration the sensor layer applies before the filter sees a reading",
        "/// (field = soft_iron⁻¹ (reading − hard_iron_t)); not part of ekf::Config.",
        "namespace sensor_layer {",
        *(line for line in _constants(tuned, sensor) if not line.startswith(("namespace", "}"))),
        "}  // namespace sensor_layer",
        "",
        "/// The tuned configuration in the filter's own struct.",
        "inline ::nav_tune::ekf::Config config() {",
        "  ::nav_tune::ekf::Config c;",
        *(_assign(spec) for spec in NATIVE_FIELDS),
        "  return c;",
        "}",
        "",
        f"}}  // namespace {NAMESPACE}",
    ]
    return "\n".join(lines) + "\n"
