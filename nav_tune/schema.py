"""The configuration schema engine every stage declares its settings with.

A stage (the replay's filter sections, the smoother's ``[smoother]``, the simulator's
``--set`` settings) declares its values as :class:`Field` s — dotted key ``section.key``
with the unit in the key's name, kind, unit, bounds or choices, default, meaning — and
this module does the rest the same way for all of them:

* parsing and checking a value (:meth:`Field.parse`): one message naming the key (and the
  file), ``"f.toml: [gps] position_var_m2: expected 3 numbers, got 2"``; every error is a
  :class:`~nav_tune.errors.ConfigError` (a user error, exit code 2);
* unknown keys (:meth:`Schema.hint`): the closest known key (:mod:`difflib`), else the
  section that has a key of that name;
* other spellings (:class:`Alias`): a value in the unit people think in, or an old key
  name kept readable with a deprecation warning;
* reading a TOML document (:func:`read_toml`, :meth:`Schema.read_document`) and writing
  one back with each key's unit and source as comments (:meth:`Schema.toml_lines`);
* provenance (:func:`layered`): each value with the name of the layer it came from.

A stage whose configuration is a frozen dataclass declares the fields on the dataclass
itself (:func:`leaf`) and collects them with :func:`dataclass_fields`.

Kinds: ``float``, ``int``, ``bool``, ``str``, ``choice`` (a string of ``choices``),
``vec3`` (3 numbers, a tuple), ``mat3`` (3 rows of 3, a tuple of tuples); a stage may add
its own kind by giving the field a ``convert`` function. ``bounds`` apply to every number
of a value; ``nullable`` admits ``None`` (TOML has no null: a ``None`` is written as a
commented-out key, which reads back as the default, so a nullable field defaults to None).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import logging
import math
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from nav_tune.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

logger = logging.getLogger(__name__)


class InvalidValueError(ValueError):
    """Why a value does not fit its field; :meth:`Field.parse` adds the key to the message.

    Raised by the converters and checks (a stage's own ``convert`` and ``check`` too)."""


@dataclass(frozen=True)
class Bounds:
    """An interval a number (or each element of a vector) must lie in."""

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def contains(self, x: float) -> bool:
        above = x > self.lo if self.lo_open else x >= self.lo
        below = x < self.hi if self.hi_open else x <= self.hi
        return above and below

    def describe(self) -> str:
        if self.hi == math.inf:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.lo == -math.inf:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
        return f"in {left}{self.lo:g}, {self.hi:g}{right}"

    @property
    def bounded(self) -> bool:
        return math.isfinite(self.lo) or math.isfinite(self.hi)


ANY: Final = Bounds()
NONNEG: Final = Bounds(lo=0.0)
POSITIVE: Final = Bounds(lo=0.0, lo_open=True)

_NUMERIC_KINDS: Final = ("float", "int", "vec3", "mat3")


# --- converting raw values ---------------------------------------------------------------------


def show(raw: Any) -> str:
    """``raw`` for a message, cut to 40 characters."""
    text = repr(raw)
    return text if len(text) <= 40 else text[:37] + "..."


def _describe(raw: Any) -> str:
    if isinstance(raw, (list, tuple, np.ndarray)):
        return f"{len(raw)}"
    return f"{type(raw).__name__} {show(raw)}"


def number(raw: Any) -> float:
    """A finite number (int or float, numpy scalars too; not a bool) as a float."""
    if isinstance(raw, (bool, np.bool_)) or not isinstance(
        raw, (int, float, np.integer, np.floating)
    ):
        raise InvalidValueError(f"expected a number, got {_describe(raw)}")
    try:
        value = float(raw)
    except OverflowError:
        value = math.inf
    if not math.isfinite(value):
        raise InvalidValueError(f"expected a finite number, got {show(raw)}")
    return value


def vector(raw: Any, n: int = 3) -> tuple[float, ...]:
    """``n`` finite numbers (a list, tuple or array) as a tuple of floats."""
    if not isinstance(raw, (list, tuple, np.ndarray)) or len(raw) != n:
        raise InvalidValueError(f"expected {n} numbers, got {_describe(raw)}")
    return tuple(number(v) for v in raw)


def matrix(raw: Any) -> tuple[tuple[float, ...], ...]:
    """3 rows of 3 finite numbers as a tuple of tuples."""
    if not isinstance(raw, (list, tuple, np.ndarray)) or len(raw) != 3:
        raise InvalidValueError(f"expected 3 rows of 3 numbers, got {_describe(raw)}")
    rows = []
    for i, row in enumerate(raw):
        try:
            rows.append(vector(row))
        except InvalidValueError as exc:
            raise InvalidValueError(f"row {i}: {exc}") from None
    return tuple(rows)


def parse_number(raw: Any, label: str, bounds: Bounds = ANY) -> float:
    """A finite number within ``bounds`` outside any field (a vehicle fact, a date);
    ConfigError ``"<label>: <why>"`` when it is not."""
    try:
        value = number(raw)
        check_bounds(bounds, value)
    except InvalidValueError as exc:
        raise ConfigError(f"{label}: {exc}") from None
    return value


def _integer(raw: Any) -> int:
    if isinstance(raw, (bool, np.bool_)) or not isinstance(raw, (int, np.integer)):
        raise InvalidValueError(f"expected an integer, got {_describe(raw)}")
    return int(raw)


def _flag(raw: Any) -> bool:
    if not isinstance(raw, (bool, np.bool_)):
        raise InvalidValueError(f"expected true or false, got {_describe(raw)}")
    return bool(raw)


def _string(raw: Any) -> str:
    if not isinstance(raw, str):
        raise InvalidValueError(f"expected a string, got {_describe(raw)}")
    return raw


_CONVERTERS: Final[dict[str, Callable[[Any], Any]]] = {
    "float": number,
    "int": _integer,
    "bool": _flag,
    "str": _string,
    "choice": _string,
    "vec3": vector,
    "mat3": matrix,
}


def _numbers(value: Any) -> list[float]:
    """Every number of a (nested) value, in order."""
    if isinstance(value, (tuple, list)):
        return [x for v in value for x in _numbers(v)]
    return [value]


def check_bounds(bounds: Bounds, value: Any) -> None:
    """Every number of ``value`` (a number or a nested tuple/list of them) in ``bounds``."""
    elements = _numbers(value)
    for i, x in enumerate(elements):
        if not bounds.contains(x):
            where = f"element {i} " if len(elements) > 1 else ""
            raise InvalidValueError(f"{where}must be {bounds.describe()}, got {x!r}")


# --- fields ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Field:
    """One configuration value: dotted key, kind, default, unit, meaning and valid values.

    ``convert`` (raw → value) replaces the kind's own converter (a stage's own kind);
    ``check`` (value → None) adds a check the kind cannot express (a rotation is
    orthonormal); both raise :class:`InvalidValueError`. ``native``: the value is a field of the C++
    ``ekf::Config`` (bound by ``cpp/src/native.cpp``, stubbed in ``nav_tune/_native.pyi``).
    """

    section: str
    key: str
    kind: str
    default: Any
    unit: str
    doc: str
    bounds: Bounds = ANY
    choices: tuple[str, ...] = ()
    nullable: bool = False
    native: bool = False
    convert: Callable[[Any], Any] | None = None
    check: Callable[[Any], None] | None = None

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.key}"

    def label(self, where: str = "", key: str | None = None) -> str:
        """How messages name the value in a file: ``"f.toml: [gps] position_var_m2"``
        (``key``: the spelling the file used, an alias)."""
        return f"{where}[{self.section}] {key or self.key}"

    def parse(self, raw: Any, label: str) -> Any:
        """``raw`` converted and checked; ConfigError ``"<label>: <why>"`` when it does not fit."""
        try:
            if raw is None:
                return self.validate(None)
            converter = self.convert or _CONVERTERS[self.kind]
            return self.validate(converter(raw))
        except InvalidValueError as exc:
            raise ConfigError(f"{label}: {exc}") from None

    def validate(self, value: Any) -> Any:
        """A converted value checked against the bounds, choices and ``check`` (raises
        :class:`InvalidValueError`)."""
        if value is None:
            if self.nullable:
                return None
            raise InvalidValueError("null is not allowed here")
        if self.kind in _NUMERIC_KINDS or self.bounds.bounded:
            check_bounds(self.bounds, value)
        if self.choices and value not in self.choices:
            raise InvalidValueError(f"must be one of {', '.join(self.choices)}, got {value!r}")
        if self.check is not None:
            self.check(value)
        return value

    def describe(self) -> dict[str, Any]:
        """JSON-compatible description (key, type, default, unit, description, choices, range)."""
        out: dict[str, Any] = {
            "key": self.dotted,
            "type": self.kind + (" or null" if self.nullable else ""),
            "default": _jsonable(self.default),
            "unit": self.unit,
            "description": self.doc,
        }
        if self.choices:
            out["choices"] = list(self.choices)
        if self.bounds.bounded:
            out["range"] = [_finite_or_none(self.bounds.lo), _finite_or_none(self.bounds.hi)]
        return out


def _finite_or_none(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _jsonable(value: Any) -> Any:
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    return value


@dataclass(frozen=True)
class Alias:
    """Another spelling of a field's value in a file, in the same section.

    ``read`` (raw → the canonical field's value, raising :class:`InvalidValueError`) converts a
    value given in another unit; without it the value is the field's own (a renamed
    key). ``deprecated``: reading it logs a warning that names the key to use instead.
    """

    section: str
    key: str
    canonical: str  # the field's key in the same section
    unit: str
    doc: str
    read: Callable[[Any], Any] | None = None
    deprecated: bool = False


def renamed(section: str, old: str, new: str) -> Alias:
    """A deprecated old name of ``[section] new`` (same value and unit)."""
    return Alias(section, old, new, "", f"old name of {new}", deprecated=True)


def converted(kind: str, bounds: Bounds, convert: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """An alias reader: a value of ``kind`` within ``bounds``, then mapped by ``convert``."""

    def read(raw: Any) -> Any:
        value = _CONVERTERS[kind](raw)
        check_bounds(bounds, value)
        return convert(value)

    return read


# --- dataclass declarations --------------------------------------------------------------------

_META: Final = "nav_tune.schema"


def leaf(
    default: Any,
    kind: str,
    unit: str,
    doc: str,
    bounds: Bounds = ANY,
    *,
    choices: tuple[str, ...] = (),
    nullable: bool = False,
    native: bool = False,
    check: Callable[[Any], None] | None = None,
) -> Any:
    """A dataclass field that is also a schema field (:func:`dataclass_fields` reads it)."""
    spec = Field("", "", kind, default, unit, doc, bounds, choices, nullable, native, None, check)
    return dataclasses.field(default=default, metadata={_META: spec})


def dataclass_fields(section: str, instance: Any) -> tuple[Field, ...]:
    """The :func:`leaf` fields of a dataclass instance, as ``section`` fields whose
    defaults are the instance's values."""
    out = []
    for f in dataclasses.fields(instance):
        if _META in f.metadata:
            spec: Field = f.metadata[_META]
            out.append(
                dataclasses.replace(
                    spec, section=section, key=f.name, default=getattr(instance, f.name)
                )
            )
    return tuple(out)


# --- a stage's schema --------------------------------------------------------------------------


class Schema:
    """A stage's fields and aliases: lookup, suggestions, reading and writing sections."""

    def __init__(self, fields: Sequence[Field], aliases: Sequence[Alias] = ()) -> None:
        self.fields: tuple[Field, ...] = tuple(fields)
        self.aliases: tuple[Alias, ...] = tuple(aliases)
        self.by_key: dict[str, Field] = {f.dotted: f for f in self.fields}
        if len(self.by_key) != len(self.fields):
            raise ValueError("duplicate keys in a schema")
        self.sections: tuple[str, ...] = tuple(dict.fromkeys(f.section for f in self.fields))
        for a in self.aliases:
            if f"{a.section}.{a.canonical}" not in self.by_key:
                raise ValueError(f"alias {a.section}.{a.key} of an unknown key {a.canonical}")

    def __getitem__(self, dotted: str) -> Field:
        return self.by_key[dotted]

    def __contains__(self, dotted: object) -> bool:
        return dotted in self.by_key

    def in_section(self, section: str) -> tuple[Field, ...]:
        return tuple(f for f in self.fields if f.section == section)

    def hint(self, section: str, key: str, candidates: Iterable[str] | None = None) -> str:
        """A message's suggestion for the unknown ``key`` of ``section``: the closest of
        ``candidates`` (default: the section's keys and aliases), else another section
        that has this key; ``""`` when nothing is close."""
        if candidates is None:
            names = [f.key for f in self.in_section(section)]
            names += [a.key for a in self.aliases if a.section == section]
        else:
            names = list(candidates)
        close = difflib.get_close_matches(key, names, n=1, cutoff=0.6)
        if close:
            return f" (did you mean {close[0]!r}?)"
        elsewhere = [f.section for f in self.fields if f.key == key and f.section != section]
        elsewhere += [a.section for a in self.aliases if a.key == key and a.section != section]
        return f" (did you mean [{elsewhere[0]}] {key}?)" if elsewhere else ""

    def closest(self, dotted: str, n: int = 3) -> list[str]:
        """Up to ``n`` known dotted keys close to ``dotted``."""
        return difflib.get_close_matches(dotted, list(self.by_key), n=n, cutoff=0.6)

    def lookup(self, dotted: str) -> tuple[Field, Alias | None] | None:
        """The field a dotted key names, itself or through an alias (None: neither)."""
        if dotted in self.by_key:
            return self.by_key[dotted], None
        section, _, key = dotted.partition(".")
        for a in self.aliases:
            if a.section == section and a.key == key:
                return self.by_key[f"{section}.{a.canonical}"], a
        return None

    def read_value(self, spec: Field, alias: Alias | None, raw: Any, label: str) -> Any:
        """``raw`` given for ``spec`` (under ``alias``: None, its own key) checked, as reading a
        file does: an alias's conversion applied, a deprecated alias warned about."""
        return self._read(spec, alias, raw, label)

    def read_section(self, section: str, table: Mapping[str, Any], where: str) -> dict[str, Any]:
        """Checked values by dotted key from one parsed section (``where``: the ``"path: "``
        prefix of messages); an alias gives its canonical key's value, never both."""
        aliases = {a.key: a for a in self.aliases if a.section == section}
        values: dict[str, Any] = {}
        given: dict[str, str] = {}  # dotted key → the spelling used
        for key, raw in table.items():
            alias = aliases.get(key)
            dotted = f"{section}.{alias.canonical if alias else key}"
            spec = self.by_key.get(dotted)
            label = f"{where}[{section}] {key}"
            if spec is None:
                raise ConfigError(f"{label}: unknown key{self.hint(section, key)}")
            if dotted in given:
                raise ConfigError(
                    f"{label}: the same value as {given[dotted]}; give only one of them"
                )
            given[dotted] = key
            values[dotted] = self._read(spec, alias, raw, label)
        return values

    def _read(self, spec: Field, alias: Alias | None, raw: Any, label: str) -> Any:
        if alias is None or alias.read is None:
            value = spec.parse(raw, label)
        else:
            try:
                value = spec.validate(alias.read(raw))
            except InvalidValueError as exc:
                raise ConfigError(f"{label}: {exc}") from None
        if alias is not None and alias.deprecated:
            # A warning, not an error: files written before the rename keep working.
            logger.warning("%s: deprecated key, use %s instead", label, spec.key)
        return value

    def read_document(
        self, doc: Mapping[str, Any], where: str, others: Sequence[str] = ()
    ) -> dict[str, Any]:
        """Checked values by dotted key from a parsed TOML document whose sections are this
        schema's; sections in ``others`` belong to other stages and are skipped."""
        values: dict[str, Any] = {}
        for section, table in doc.items():
            if section in others:
                continue  # read and checked by its own stage
            if section not in self.sections:
                hint = self.hint("", section, [*self.sections, *others])
                if not isinstance(table, dict):
                    raise ConfigError(f"{where}{section}: a key outside any section{hint}")
                raise ConfigError(f"{where}[{section}]: unknown section{hint}")
            if not isinstance(table, dict):
                raise ConfigError(f"{where}{section}: expected a [{section}] section, got a value")
            values.update(self.read_section(section, table, where))
        return values

    def toml_lines(
        self,
        section: str,
        doc: str,
        values: Mapping[str, Any],
        sources: Mapping[str, str] | None = None,
    ) -> Iterator[str]:
        """``[section]`` as TOML: a comment line ``doc``, then per field its doc as a comment
        and ``key = value  # unit; source: …`` (values by dotted key). Reads back, through
        :meth:`read_section`, to the same values."""
        yield f"# {doc}"
        yield f"[{section}]"
        for spec in self.in_section(section):
            value = values[spec.dotted]
            source = (sources or {}).get(spec.dotted)
            unit = spec.unit if spec.unit not in ("", "1") else ""
            note = "; ".join(p for p in (unit, f"source: {source}" if source else "") if p)
            yield f"# {spec.doc}"
            if value is None:  # TOML has no null: left out, the key reads back as None
                line = f"# {spec.key} = (unset)"
            else:
                line = f"{spec.key} = {toml_value(spec.kind, value)}"
            yield f"{line}  # {note}" if note else line


def toml_value(kind: str, value: Any) -> str:
    """``value`` of ``kind`` as a TOML value that reads back to the same value (floats
    in their shortest repr, which round-trips float64)."""
    if kind == "bool":
        return "true" if value else "false"
    if kind == "int":
        return str(int(value))
    if isinstance(value, str):
        return json.dumps(value)  # a JSON string with ASCII escapes is a TOML basic string
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(toml_value("float", v) for v in value) + "]"
    return repr(float(value))


def layered(
    fields: Iterable[Field], layers: Iterable[tuple[str, Mapping[str, Any]]]
) -> tuple[dict[str, Any], dict[str, str]]:
    """Every field's value and the name of its source: the defaults (source
    ``"default"``), each of ``layers`` ``(name, values by dotted key)`` overriding the ones
    before it."""
    specs = tuple(fields)
    values = {f.dotted: f.default for f in specs}
    sources = dict.fromkeys(values, "default")
    for name, layer in layers:
        for dotted, value in layer.items():
            values[dotted], sources[dotted] = value, name
    return values, sources


def read_toml(path: Path) -> dict[str, Any]:
    """The parsed TOML document at ``path`` (ConfigError with the reason when it is not)."""
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except OSError as exc:
        raise ConfigError(f"cannot read config {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: not UTF-8 ({exc.reason})") from exc


# The unit a key's name ends in (the longest matching suffix counts): the rule every
# configuration key and simulator setting keeps (tests/test_config_schema.py checks it for
# every field of every stage; tuning names parameters by these keys).
UNIT_SUFFIXES: Final = {
    "_s": "s", "_m": "m", "_m2": "m²", "_mps": "m/s", "_mps2": "m/s²", "_m2ps": "m²/s",
    "_m2ps2": "(m/s)²", "_m2ps3": "(m/s)²/s", "_m2ps5": "(m/s²)²/s", "_rad": "rad",
    "_rad2": "rad²", "_radps": "rad/s", "_rad2ps": "rad²/s", "_rad2ps3": "(rad/s)²/s", "_ps": "1/s",
    "_deg": "deg",
    "_t": "T", "_hz": "Hz", "baud": "bit/s", "_per_speed2_s": "s", "_pa": "Pa", "_c": "°C",
    "_a": "A", "_t_per_a": "T/A", "_m_per_sqrt_s": "m/√s", "_mps2_per_sqrt_s": "(m/s²)/√s", "_radps_per_sqrt_s": "(rad/s)/√s",
}  # fmt: skip


def named_unit(key: str) -> str | None:
    """The unit ``key``'s name ends in (:data:`UNIT_SUFFIXES`; None: it names none)."""
    suffixes = [s for s in UNIT_SUFFIXES if key.endswith(s)]
    return UNIT_SUFFIXES[max(suffixes, key=len)] if suffixes else None
