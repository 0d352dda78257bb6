"""Typed configs shared by the curation funnel and the generator: frozen dataclasses from YAML and ``key=value``.

One mechanism for both sides (``curation.config.RunConfig`` and ``pipelines.config.Config``):

- a config is a frozen dataclass whose fields are scalars (``bool``, ``int``, ``float``, ``str``, optional
  ones), tuples of them, or nested config dataclasses (one section per dataclass);
- :func:`build` makes one from plain data (a YAML file's mapping, a checkpoint's dict), coercing each value to
  its field's type; an unknown key is a :class:`ConfigError` that names the valid keys of its section;
- :func:`parse_override` reads a dotted override ``a.b=VALUE`` whose value is a YAML scalar or list
  (``true``, ``512``, ``1e-3``, ``[0.4, 0.2, 0.4]``; a tuple field also takes ``a,b,c``), the syntax of
  ``curate run --set`` and ``python -m pipelines.train --set``;
- :func:`check_limits` enforces ``{dotted key: (lo, hi) | (choice, ...)}`` ranges and finite numbers;
- :func:`to_dict` / :func:`dump_yaml` give the resolved config back as plain data (tuples as lists).

Only the standard library and PyYAML: both ``curation`` and ``pipelines`` import it, and it imports neither.
"""

import dataclasses
import math
import types
import typing
from pathlib import Path

import yaml


class ConfigError(ValueError):
    """A configuration or usage mistake, raised before any work starts, saying how to fix it."""


def read_yaml(path: str | Path) -> dict:
    """The mapping of a YAML config file ({} for an empty one)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file {str(p)!r} does not exist")
    try:
        return yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"config file {str(p)!r} is not valid YAML: {e}") from None


def parse_override(item: str, example: str = "section.key=1") -> tuple[str, object]:
    """``"a.b=VALUE"`` -> ``("a.b", value)``, the value read as YAML (an empty one is "")."""
    if "=" not in item:
        raise ConfigError(f"--set takes key=value (for example {example}), got {item!r}")
    key, raw = item.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as e:
        raise ConfigError(f"--set {key.strip()}: {raw!r} is not a YAML value ({e})") from None
    return key.strip(), value


def set_dotted(data: dict, key: str, value) -> None:
    """Set ``data[a][b] = value`` for the key ``a.b`` (sections created as needed)."""
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
        if not isinstance(node, dict):
            raise ConfigError(f"--set {key}: {p!r} is not a section")
    node[parts[-1]] = value


def apply_overrides(data: dict, overrides, example: str = "section.key=1") -> dict:
    """``data`` with the overrides set in it (in place): ``key=value`` texts (:func:`parse_override`) or a
    mapping of dotted keys to values taken as they are (coerced to the field types by :func:`build`)."""
    if isinstance(overrides, str):
        overrides = [overrides]
    items = overrides.items() if isinstance(overrides, typing.Mapping) else (
        parse_override(item, example) for item in overrides)
    for key, value in items:
        set_dotted(data, key, value)
    return data


def build(cls, data: dict, where: str = ""):
    """An instance of the config dataclass ``cls`` from plain data; missing keys keep their defaults."""
    if not isinstance(data, dict):
        raise ConfigError(f"config section {where or 'root'!r} must be a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ConfigError(f"unknown config key(s) {sorted(f'{where}{k}' for k in unknown)}; "
                          f"valid keys under {where or 'root'!r}: {sorted(fields)}")
    hints = typing.get_type_hints(cls)
    kw = {}
    for name, value in data.items():
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            kw[name] = build(typ, value, f"{where}{name}.")
        else:
            kw[name] = coerce(value, typ, f"{where}{name}")
    return cls(**kw)


def coerce(value, typ, key: str):
    """``value`` as the field type ``typ`` (a tuple from a list or an ``a,b`` text; bools from
    true/false/yes/no/on/off/1/0), or a ConfigError naming ``key``."""
    origin = typing.get_origin(typ)
    if origin is tuple:
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be a list, got {value!r}")
        args = typing.get_args(typ)
        item = args[0] if args else str
        return tuple(coerce(v, item, key) for v in value)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(typ) if a is not type(None)]
        if value is None:
            return None
        return coerce(value, args[0], key)
    try:
        if typ is bool:
            if isinstance(value, str):
                if value.lower() in ("true", "1", "yes", "on"):
                    return True
                if value.lower() in ("false", "0", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if typ in (int, float, str):
            if typ is int and isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return typ(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} must be {typ.__name__}, got {value!r}") from None
    return value


def check_limits(cfg, limits: dict[str, tuple]) -> None:
    """ConfigError for the first value outside ``limits`` -- ``{dotted key: (lo, hi)}`` inclusive for numbers
    (None = unbounded) or ``{key: (choice, ...)}`` for strings -- or for a non-finite number anywhere."""
    def walk(obj, prefix):
        for f in dataclasses.fields(obj):
            key, value = f"{prefix}{f.name}", getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                walk(value, f"{key}.")
                continue
            _check_value(key, value, limits.get(key))
    walk(cfg, "")


def _check_value(key: str, value, limit) -> None:
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if isinstance(v, tuple):
            _check_value(key, v, limit)
            continue
        if isinstance(v, float) and not math.isfinite(v):
            raise ConfigError(f"{key} must be a finite number, got {v!r}")
        if limit is None:
            continue
        if isinstance(limit[0], str):
            if v not in limit:
                raise ConfigError(f"{key} must be one of {', '.join(limit)}; got {v!r}")
            continue
        lo, hi = limit
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            allowed = f"{lo} to {hi}" if hi is not None else f"at least {lo}"
            raise ConfigError(f"{key} must be {allowed}; got {v!r}")


def to_dict(cfg) -> dict:
    """The resolved config as plain data (tuples as lists), for YAML, JSON and hashing."""
    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v
    return conv(cfg)


def dump_yaml(cfg) -> str:
    """The resolved config as YAML, keys in field order."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)
