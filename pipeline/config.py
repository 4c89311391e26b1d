"""Run configuration: one TOML section per stage -> that stage's frozen config dataclass.

The file form is

    [estimate]
    max_gap_s = 0.2
    [simulate]
    method = "ik"
    marker_weights = { LFHD = 2.0 }

Every section and key is checked against the config dataclass the engine was given for it: an
unknown section or key, or a value of the wrong type, raises `ConfigError` naming the key and
listing the valid keys with their types. TOML arrays become tuples and TOML tables become
mappings. Command-line overrides (`--set simulate.method=ik`) are applied on top of the file.
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from mocap.errors import ConfigError, format_choices

__all__ = [
    "config_to_dict",
    "describe_type",
    "load_config",
    "parse_override",
]

_MISSING = object()


# --- type descriptions and checks -----------------------------------------------------------

def _hints(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # unresolvable annotations: fall back to the raw ones
        return {f.name: f.type for f in dataclasses.fields(cls)}


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def describe_type(hint: Any) -> str:
    """A short human name of a type hint, as shown in error messages ("tuple[float, ...]")."""
    if hint is type(None):
        return "none"
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in hint)
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if _is_union(hint):
        return " or ".join(describe_type(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"tuple[{describe_type(args[0])}, ...]"
        return "tuple[" + ", ".join(describe_type(a) for a in args) + "]"
    if origin in (Mapping, dict, typing.Mapping) or (
            isinstance(origin, type) and issubclass(origin, Mapping)):
        if len(args) == 2:
            return f"Mapping[{describe_type(args[0])}, {describe_type(args[1])}]"
        return "Mapping"
    if hint is Any:
        return "any"
    return getattr(hint, "__name__", str(hint))


class _WrongType(Exception):
    """Raised inside `_coerce`; turned into a ConfigError naming the key by the caller."""


def _coerce(value: Any, hint: Any) -> Any:
    """Check `value` (as parsed from TOML) against `hint` and convert it to the field's form.

    Integers are accepted for floats (and become floats, so `2` and `2.0` give one cache key),
    arrays become tuples, tables become dicts. Bools are not integers here.
    """
    if hint is Any:
        return value
    if hint is type(None):
        if value is None:
            return None
        raise _WrongType
    if _is_union(hint):
        for arg in typing.get_args(hint):
            try:
                return _coerce(value, arg)
            except _WrongType:
                continue
        raise _WrongType
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin is typing.Literal:
        if any(type(value) is type(a) and value == a for a in args):
            return value
        raise _WrongType
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        try:
            return hint(value)
        except ValueError:
            raise _WrongType from None
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise _WrongType
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0]) for v in value)
        if args and len(args) != len(value):
            raise _WrongType
        return tuple(_coerce(v, a) for v, a in zip(value, args, strict=True)) if args else \
            tuple(value)
    if origin is not None and isinstance(origin, type) and issubclass(origin, Mapping):
        if not isinstance(value, Mapping):
            raise _WrongType
        kt, vt = args if len(args) == 2 else (Any, Any)
        return {_coerce(k, kt): _coerce(v, vt) for k, v in value.items()}
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise _WrongType
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _WrongType
    if hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        raise _WrongType
    if hint is str:
        if isinstance(value, str):
            return value
        raise _WrongType
    # A type this loader does not know (e.g. a nested class): pass it on, the class validates.
    return value


def _valid_keys(cls: type) -> str:
    hints = _hints(cls)
    return ", ".join(f"{f.name} ({describe_type(hints.get(f.name, Any))})"
                     for f in dataclasses.fields(cls) if f.init)


# --- building configs -----------------------------------------------------------------------

def _build_section(section: str, cls: type, table: Mapping[str, Any], where: str) -> Any:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: [{section}] must be a table of settings; got {table!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _hints(cls)
    values: dict[str, Any] = {}
    for key, raw in table.items():
        if key not in fields:
            raise ConfigError(
                f"{where}: unknown key {section}.{key}; valid keys of [{section}]: "
                f"{_valid_keys(cls)}")
        hint = hints.get(key, Any)
        try:
            values[key] = _coerce(raw, hint)
        except _WrongType:
            raise ConfigError(
                f"{where}: {section}.{key} must be {describe_type(hint)}; got {raw!r} "
                f"({type(raw).__name__})") from None
    try:
        return cls(**values)
    except ConfigError as exc:
        raise ConfigError(f"{where}: [{section}]: {exc}") from None
    except (TypeError, ValueError) as exc:
        # __post_init__ validation (or a required field without a default).
        raise ConfigError(f"{where}: [{section}]: {exc}; valid keys: {_valid_keys(cls)}") from None


def parse_override(text: str) -> tuple[str, tuple[str, ...], Any]:
    """Split `section.key[.subkey]=value` into (section, key path, value).

    The value is read as a TOML value (`3`, `2.5`, `true`, `"x"`, `[1, 2]`, `{ a = 1.0 }`);
    anything that is not valid TOML is taken as a bare string, so `simulate.method=ik` works.
    """
    name, sep, value_text = text.partition("=")
    parts = tuple(p.strip() for p in name.split("."))
    if not sep or len(parts) < 2 or not all(parts):
        raise ConfigError(
            f"--set {text!r}: expected SECTION.KEY=VALUE, e.g. --set simulate.method=ik")
    value_text = value_text.strip()
    try:
        value = tomllib.loads(f"v = {value_text}")["v"]
    except tomllib.TOMLDecodeError:
        value = value_text
    return parts[0], parts[1:], value


# A run configuration's table of subject measurements, read into `[estimate] subject`.
SUBJECT_SECTION = "subject"


def load_config(source: str | Path | Mapping[str, Any] | None,
                sections: Mapping[str, type],
                overrides: Iterable[str] = (),
                defaults: Mapping[str, Mapping[str, Any]] | None = None) -> Mapping[str, Any]:
    """Read a run configuration into one frozen config object per section.

    Args:
        source: a TOML file path, an already parsed mapping (section -> table), or None for
            all defaults.
        sections: section name -> config dataclass type (from the stage definitions).
        overrides: `section.key=value` strings applied on top of the file (see
            `parse_override`); a dotted key below a field sets one entry of a mapping field.
        defaults: section -> {key: value} used where neither the file nor an override sets
            the key and the section's config type has it (a command's own defaults, e.g.
            `marionette batch` draws no preview unless asked).

    Returns:
        A read-only mapping section -> config instance, with an instance (defaults where
        unset) for every section in `sections`.

    Raises:
        ConfigError: unreadable file, unknown section or key (naming the valid ones), a value
            of the wrong type, or a value the config class rejects.
    """
    where = "configuration"
    doc: dict[str, Any]
    if source is None:
        doc = {}
    elif isinstance(source, Mapping):
        doc = {k: dict(v) if isinstance(v, Mapping) else v for k, v in source.items()}
    else:
        path = Path(source)
        where = str(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"cannot read config file {path}: {exc.strerror}") from None
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    if SUBJECT_SECTION in doc and "estimate" in sections:
        # The subject's measurements are the estimate's: [subject] is [estimate.subject].
        subject = doc.pop(SUBJECT_SECTION)
        estimate = doc.setdefault("estimate", {})
        if not isinstance(subject, Mapping) or not isinstance(estimate, dict):
            raise ConfigError(f"{where}: [{SUBJECT_SECTION}] must be a table of measurements "
                              "(metres, Bodymass in kg), e.g. LKneeWidth = 0.102")
        if "subject" in estimate:
            raise ConfigError(f"{where}: give the subject's measurements once, in "
                              f"[{SUBJECT_SECTION}] or in [estimate] subject, not both")
        estimate["subject"] = dict(subject)
    for name in doc:
        if name not in sections:
            raise ConfigError(
                f"{where}: unknown section [{name}]; valid sections: "
                f"{format_choices([*sections, SUBJECT_SECTION])}")
    for text in overrides:
        section, keys, value = parse_override(text)
        if section not in sections:
            raise ConfigError(
                f"--set {text!r}: unknown section {section!r}; valid sections: "
                f"{format_choices(sections)}")
        table = doc.setdefault(section, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: [{section}] must be a table of settings")
        for k in keys[:-1]:
            sub = table.get(k)
            if not isinstance(sub, dict):
                sub = dict(sub) if isinstance(sub, Mapping) else {}
                table[k] = sub
            table = sub
        table[keys[-1]] = value
    for section, values in (defaults or {}).items():
        if section not in sections:
            continue
        fields = {f.name for f in dataclasses.fields(sections[section])}
        table = doc.setdefault(section, {})
        if isinstance(table, dict):
            for k, v in values.items():
                if k in fields:  # another registry's [export] may not have the key
                    table.setdefault(k, v)
    built = {name: _build_section(name, cls, doc.get(name, {}), where)
             for name, cls in sections.items()}
    return types.MappingProxyType(built)


# --- canonical form -------------------------------------------------------------------------

def _plain(value: Any, hint: Any = Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return config_to_dict(value)
    if isinstance(value, enum.Enum):
        return _plain(value.value)
    if isinstance(value, Mapping):
        args = typing.get_args(hint)
        vt = args[1] if len(args) == 2 else Any
        return {str(k): _plain(v, vt) for k, v in value.items()}
    if isinstance(value, list | tuple):
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return [_plain(v, args[0]) for v in value]
        if args and len(args) == len(value):
            return [_plain(v, a) for v, a in zip(value, args, strict=True)]
        return [_plain(v) for v in value]
    if hasattr(value, "item") and callable(value.item) and getattr(value, "ndim", 1) == 0:
        value = value.item()  # numpy scalar
    if _is_union(hint):
        # int given where the union holds float (e.g. float | None): key it as a float.
        if float in typing.get_args(hint) and isinstance(value, int) and \
                not isinstance(value, bool):
            return float(value)
        return value
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def config_to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass as plain JSON-able data: what enters the stage's cache key.

    This is `dataclasses.asdict` made canonical: mappings (also read-only ones) become dicts,
    tuples become lists, enums their values, and an int in a float field becomes a float, so
    `factor=2` and `factor=2.0` give the same key.
    """
    if not dataclasses.is_dataclass(config) or isinstance(config, type):
        raise ConfigError(f"a stage config must be a dataclass instance; got {config!r}")
    hints = _hints(type(config))
    return {f.name: _plain(getattr(config, f.name), hints.get(f.name, Any))
            for f in dataclasses.fields(config)}
