"""Frozen, range-checked configuration dataclasses and their loading from TOML mappings; named array layouts.

Every field of a configuration class is declared with `param(default, lo, hi, unit, doc)`; `build(cls, mapping,
source)` makes an instance from a (possibly nested) mapping, and rejects unknown keys, wrong types and values out
of range with an error that names the key and the file, so that nothing starts on a bad configuration.

A `Layout` declares the fields of a flat float64 array (a kernel's state, a telemetry sample): names, sizes, units
and docs, from which the offsets, the size, the packing of values, the field names and a documentation table come.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def param(default: Any, lo: float | None = None, hi: float | None = None, unit: str = "", doc: str = ""):
    """A dataclass field with a default, an inclusive valid range [lo, hi], a unit and a description."""
    return dataclasses.field(default=default, metadata={"lo": lo, "hi": hi, "unit": unit, "doc": doc})


def check_ranges(obj: Any, where: str = "") -> None:
    """Raise ConfigError if a numeric field of dataclass `obj` is NaN or outside its declared range."""
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        lo, hi = f.metadata.get("lo"), f.metadata.get("hi")
        values = value if isinstance(value, tuple) else (value,)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            key = f"{where}{f.name}"
            if math.isnan(v):
                raise ConfigError(f"{key} is NaN; give a number")
            if lo is not None and v < lo or hi is not None and v > hi:
                unit = f" {f.metadata.get('unit')}" if f.metadata.get("unit") else ""
                raise ConfigError(f"{key} = {v}{unit} is outside its valid range [{lo}, {hi}]")


def _coerce_bool(f: dataclasses.Field, value: Any, key: str, source: str) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(f"{source}: {key} must be true or false, got {value!r}")
    return value


def _coerce_number(f: dataclasses.Field, value: Any, key: str, source: str):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
    return float(value) if isinstance(f.default, float) else int(value) if float(value).is_integer() else value


def _coerce_tuple(f: dataclasses.Field, value: Any, key: str, source: str) -> tuple:
    default = f.default
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{source}: {key} must be a list, got {value!r}")
    if default and len(value) != len(default):
        raise ConfigError(f"{source}: {key} must have {len(default)} elements, got {len(value)}")
    out = []
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float, list, tuple)):
            raise ConfigError(f"{source}: {key} must hold numbers, got {v!r}")
        out.append(tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else float(v))
    return tuple(out)


def _coerce_str(f: dataclasses.Field, value: Any, key: str, source: str) -> str:
    for old, new in f.metadata.get("legacy", ()):  # an older file's spelling of a choice (e.g. true / false)
        if type(value) is type(old) and value == old:
            value = new
    if not isinstance(value, str):
        raise ConfigError(f"{source}: {key} must be a string, got {value!r}")
    choices = f.metadata.get("choices")
    if choices and value not in choices:
        raise ConfigError(f"{source}: {key} = {value!r} is not one of {', '.join(choices)}")
    return value


# the field's default's type -> its coercion; the first match wins (bool before int: a bool is an int)
_COERCIONS = ((bool, _coerce_bool), ((int, float), _coerce_number), (tuple, _coerce_tuple), (str, _coerce_str))


def _coerce(f: dataclasses.Field, value: Any, key: str, source: str) -> Any:
    default = f.default
    if dataclasses.is_dataclass(default) or (f.default_factory is not dataclasses.MISSING):  # type: ignore[misc]
        proto = default if dataclasses.is_dataclass(default) else f.default_factory()  # type: ignore[misc]
        if dataclasses.is_dataclass(proto):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{source}: {key} must be a table of keys, got {value!r}")
            return build(type(proto), value, source, prefix=key + ".", base=proto)
    for types, coerce in _COERCIONS:
        if isinstance(default, types):
            return coerce(f, value, key, source)
    return value


def build(cls: type, mapping: Mapping[str, Any], source: str = "<config>", prefix: str = "", base: Any = None):
    """Make a `cls` instance from `mapping`, starting from `base` (or the defaults); strict about keys and ranges."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        raise ConfigError(
            f"{source}: unknown key {prefix}{unknown[0]}; valid keys here: {', '.join(sorted(fields))}")
    changes = {name: _coerce(fields[name], value, prefix + name, source) for name, value in mapping.items()}
    obj = dataclasses.replace(base, **changes) if base is not None else cls(**changes)
    try:
        check_ranges(obj, prefix)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    post = getattr(obj, "validate", None)
    if post is not None:
        try:
            post()
        except ConfigError as exc:  # validate() messages start with the field's name: prefix it to the full key
            raise ConfigError(f"{source}: {prefix}{exc}") from None
    return obj


def load_toml(path: str) -> dict:
    """Read a TOML file; a syntax error names the file and the line."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def to_dict(obj: Any) -> dict:
    """A JSON-friendly dict of a (nested) configuration dataclass."""
    return dataclasses.asdict(obj)


def vector_names(name: str, n: int, suffixes=("x", "y", "z")) -> tuple:
    """Field names name_x, name_y, name_z (or name_1..name_n when n != len(suffixes)); just name when n is 1."""
    if n == 1:
        return (name,)
    return tuple(f"{name}_{suffixes[i] if len(suffixes) == n else i + 1}" for i in range(n))


@dataclasses.dataclass(frozen=True)
class Field:
    """One named run of a `Layout`: `size` floats, or a block laid out by another Layout (`block`)."""
    name: str
    size: int = 1
    unit: str = ""
    doc: str = ""
    block: "Layout | None" = None


def block(name: str, layout: "Layout", doc: str = "") -> Field:
    """A field holding one `layout` (its size; packed from a value with the layout's field names)."""
    return Field(name, layout.size, "", doc or layout.doc, layout)


class Layout:
    """The fields of a flat float64 array, in order: offsets (plain ints, which numba folds as constants), size,
    packing, field names and a Markdown table."""

    def __init__(self, name: str, fields, doc: str = ""):
        self.name, self.doc, self.fields = name, doc, tuple(fields)
        self._offset, self._field, at = {}, {}, 0
        for f in self.fields:
            if f.name in self._offset or f.size < 1:
                raise ValueError(f"layout {name}: field {f.name!r} is repeated or empty")
            self._offset[f.name], self._field[f.name] = at, f
            at += f.size
        self.size = at

    def offset(self, name: str) -> int:
        """The index of field `name`'s first element; "blockname.field" reaches into a block."""
        head, _, rest = name.partition(".")
        f = self._field.get(head)
        if f is None or (rest and f.block is None):
            raise KeyError(f"layout {self.name} has no field {name!r}; it has {', '.join(self._offset)}")
        return self._offset[head] + (f.block.offset(rest) if rest else 0)

    def offsets(self, *names: str) -> tuple:
        """The offsets of `names`, in that order (to unpack into module constants)."""
        return tuple(self.offset(n) for n in names)

    def field(self, name: str) -> Field:
        """The field called `name`."""
        head, _, rest = name.partition(".")
        self.offset(head)  # the error that names the fields
        return self._field[head].block.field(rest) if rest else self._field[head]

    def pack(self, out, values, base: int = 0) -> None:
        """Write `values` (a mapping, or an object with attributes, named as the fields; a block's value is packed
        by its layout) into out[base:base + size]."""
        for f in self.fields:
            v = values[f.name] if isinstance(values, Mapping) else getattr(values, f.name)
            at = base + self._offset[f.name]
            if f.block is not None:
                f.block.pack(out, v, at)
            elif f.size == 1:
                out[at] = v
            else:
                out[at:at + f.size] = v

    def names(self) -> tuple:
        """One name per element (`vector_names`; a block's elements prefixed with the block's name)."""
        out: tuple = ()
        for f in self.fields:
            out += (tuple(f"{f.name}.{n}" for n in f.block.names()) if f.block is not None
                    else vector_names(f.name, f.size))
        return out

    def table(self) -> str:
        """The layout as a Markdown table: offset, field, size, unit, what."""
        rows = ["| offset | field | size | unit | what |", "|---|---|---|---|---|"]
        for f in self.fields:
            what = f"{f.doc} (table {f.block.name})" if f.block is not None else f.doc
            what = what.replace("|", "\\|")  # a Markdown cell
            rows.append(f"| {self._offset[f.name]} | `{f.name}` | {f.size} | {f.unit} | {what} |")
        return "\n".join(rows)
