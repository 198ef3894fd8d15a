"""Typed configuration: YAML files loaded into dataclasses, with command-line overrides.

Every stage describes its options as a (nested) dataclass. :func:`parse_cli` builds an
``argparse`` parser from it (one ``--dotted.key`` flag per leaf, each with its default in
``--help``), reads ``--config FILE`` and applies the flags on top, in that order of precedence:
dataclass defaults < YAML file < command line.

Checks are strict, because a typo in a config should never silently fall back to a default:
an unknown key, a wrong type, a missing file or a value outside a ``Literal`` raises
:class:`~torchcatch.exceptions.ConfigError` naming the key and the valid choices.
"""

from __future__ import annotations

import argparse
import dataclasses
import enum
import re
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from torchcatch.exceptions import ConfigError

# A number in exponent notation without a dot (1e-5, 3E+2): a string to YAML 1.1, a float to Python and to YAML 1.2.
_EXPONENT_FLOAT = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)[eE][+-]?\d+")

T = TypeVar("T")

__all__ = ["from_dict", "to_dict", "load", "parse_cli", "dump", "flat_keys", "settings_diff", "describe_diff"]


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against the annotation ``tp`` and convert it; ``key`` names it in errors."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)

    if tp is Any:
        return value
    if origin is typing.Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, key)
            except ConfigError as err:
                errors.append(str(err))
        if len(errors) == 1:  # X | None: X's own error names the key inside it that was wrong
            raise ConfigError(errors[0])
        raise ConfigError(f"key '{key}': expected {_type_name(tp)}, got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            choices = ", ".join(repr(a) for a in args)
            raise ConfigError(f"key '{key}': unknown choice {value!r}; valid choices: {choices}")
        return value
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            choices = ", ".join(repr(m.value) for m in tp)
            raise ConfigError(f"key '{key}': unknown choice {value!r}; valid choices: {choices}") from None
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"key '{key}': expected a mapping for {tp.__name__}, got {value!r}")
        return from_dict(tp, value, prefix=f"{key}.")
    if origin in (list, Sequence) or tp is list:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"key '{key}': expected a list, got {value!r}")
        item = args[0] if args else Any
        return [_convert(v, item, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is tuple or tp is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"key '{key}': expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ConfigError(f"key '{key}': expected {len(args)} values, got {len(value)}: {value!r}")
        items = args or (Any,) * len(value)
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, items, strict=True)))
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"key '{key}': expected a mapping, got {value!r}")
        kt, vt = args if args else (Any, Any)
        return {_convert(k, kt, key): _convert(v, vt, f"{key}.{k}") for k, v in value.items()}
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"key '{key}': expected bool (true/false), got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"key '{key}': expected int, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str) and _EXPONENT_FLOAT.fullmatch(value.strip()):
            return float(value)  # YAML 1.1 (PyYAML) reads 1e-5, without a dot, as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"key '{key}': expected float, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"key '{key}': expected str, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, (str, Path)):
            raise ConfigError(f"key '{key}': expected a path, got {value!r}")
        return Path(value)
    raise ConfigError(f"key '{key}': unsupported annotation {_type_name(tp)}")


def _fields(cls: type) -> dict[str, tuple[dataclasses.Field, Any]]:
    hints = typing.get_type_hints(cls)
    return {f.name: (f, hints[f.name]) for f in dataclasses.fields(cls) if f.init}


def from_dict(cls: type[T], data: Mapping[str, Any] | None, prefix: str = "") -> T:
    """Build the dataclass ``cls`` from a mapping, checking every key and type.

    Args:
        cls: a dataclass type; fields may be nested dataclasses.
        data: mapping of field name to value; missing fields take their defaults.
        prefix: dotted prefix used in error messages for nested configs.

    Raises:
        ConfigError: on an unknown key, a wrong type, an unknown choice or a missing required key.
    """
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'}: expected a mapping, got {data!r}")
    fields = _fields(cls)
    for key in data:
        if key not in fields:
            valid = ", ".join(sorted(fields))
            raise ConfigError(f"unknown key '{prefix}{key}'; valid keys: {valid}")
    kwargs = {}
    for name, (f, tp) in fields.items():
        if name in data:
            kwargs[name] = _convert(data[name], tp, prefix + name)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"missing required key '{prefix}{name}'")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: {err}") from err


def to_dict(obj: Any) -> Any:
    """Turn a config dataclass into plain YAML/JSON-friendly values (paths as strings, enums as values)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        return {str(k): to_dict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj


def flat_keys(d: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping's leaves by dotted key: ``{"a": {"b": 1}}`` -> ``{"a.b": 1}``."""
    if not isinstance(d, dict):
        return {prefix[:-1]: d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(flat_keys(v, f"{prefix}{k}."))
    return out


def settings_diff(
    a: Mapping[str, Any], b: Mapping[str, Any], ignore: Sequence[str] = ()
) -> dict[str, list[Any]]:
    """``{dotted key: [value in a, value in b]}`` of the settings that differ between two flattened configs
    (:func:`flat_keys`), leaving out the keys in ``ignore``; a key one of them lacks counts as None there."""
    keys = sorted(set(a) | set(b))
    return {k: [a.get(k), b.get(k)] for k in keys if k not in ignore and a.get(k) != b.get(k)}


def describe_diff(diff: Mapping[str, Sequence[Any]]) -> list[str]:
    """Each entry of a :func:`settings_diff` of stored settings against this run's as ``"key: A there, B now"``."""
    return [f"{k}: {a!r} there, {b!r} now" for k, (a, b) in diff.items()]


def _read_yaml(path: str | Path) -> dict[str, Any]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"config file {path} is not valid YAML: {err}") from err
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(
            f"config file {path}: expected a mapping at the top level, got {type(data).__name__}"
        )
    return data


def _set_dotted(data: dict[str, Any], dotted: str, value: Any) -> None:
    node = data
    *parents, leaf = dotted.split(".")
    for part in parents:
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            raise ConfigError(f"key '{dotted}': '{part}' is not a section")
        node = child
    node[leaf] = value


def load(cls: type[T], path: str | Path | None = None, overrides: Mapping[str, Any] | None = None) -> T:
    """Load ``cls`` from an optional YAML file, then apply ``overrides`` (dotted keys to values)."""
    data = _read_yaml(path) if path is not None else {}
    for key, value in (overrides or {}).items():
        _set_dotted(data, key, value)
    return from_dict(cls, data)


def dump(cfg: Any) -> str:
    """The config as YAML text (round-trips through :func:`load`)."""
    return yaml.safe_dump(to_dict(cfg), sort_keys=False)


def _leaves(cls: type, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """(dotted key, annotation, default) for every leaf field of a config dataclass."""
    out = []
    for name, (f, tp) in _fields(cls).items():
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = dataclasses.MISSING
        if dataclasses.is_dataclass(tp):
            out.extend(_leaves(tp, f"{prefix}{name}."))
            continue
        out.append((prefix + name, tp, default))
        section = _optional_section(tp)
        if section is not None:  # X | None: the section itself (null switches it off) and X's keys
            out.extend(_leaves(section, f"{prefix}{name}."))
    return out


def _optional_of(tp: Any) -> Any | None:
    """X of an annotation ``X | None``, else None."""
    if typing.get_origin(tp) not in (typing.Union, types.UnionType):
        return None
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return args[0] if len(args) == 1 and len(typing.get_args(tp)) == 2 else None


def _optional_section(tp: Any) -> type | None:
    """The dataclass X of an annotation ``X | None``, else None."""
    section = _optional_of(tp)
    return section if section is not None and dataclasses.is_dataclass(section) else None


def _text_option(tp: Any) -> str | None:
    """``"text"`` for a str or path option, ``"optional"`` for one that may also be None, else None."""
    if tp in (str, Path):
        return "text"
    return "optional" if _optional_of(tp) in (str, Path) else None


def _cli_value(text: str) -> Any:
    # YAML gives ints, floats, bools, lists ("[1, 2]") and null the way they read in a config file.
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def parse_cli(
    cls: type[T], argv: Sequence[str] | None = None, prog: str | None = None, description: str | None = None
) -> T:
    """Parse ``--config FILE`` and ``--dotted.key VALUE`` overrides into ``cls``.

    ``--help`` lists every option with its default. Values are read as YAML scalars, so
    ``--trainer.max_steps 10``, ``--enabled false`` and ``--ranges "[0.1, 0.2]"`` all work.
    """
    parser = argparse.ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--config", type=str, default=None, help="YAML config file")
    dest_to_key = {}
    # str and path options keep the text as typed ("--name 007" stays "007", "--baseline 8343216" a revision);
    # those that may be None read YAML's null ("null", "~") as None
    raw_text: dict[str, str] = {}
    for key, tp, default in _leaves(cls):
        dest = key.replace(".", "__")
        dest_to_key[dest] = key
        kind = _text_option(tp)
        if kind is not None:
            raw_text[dest] = kind
        shown = "required" if default is dataclasses.MISSING else to_dict(default)
        choices = typing.get_args(tp) if typing.get_origin(tp) is typing.Literal else None
        help_text = f"{_type_name(tp)} (default: {shown})"
        if choices:
            help_text += f"; choices: {', '.join(map(str, choices))}"
        parser.add_argument(f"--{key}", dest=dest, default=argparse.SUPPRESS, metavar="VALUE", help=help_text)
    ns = vars(parser.parse_args(argv))
    path = ns.pop("config")
    overrides = {}
    for d, v in ns.items():
        kind = raw_text.get(d)
        if kind is None:
            v = _cli_value(v)
        elif kind == "optional" and _cli_value(v) is None:
            v = None
        overrides[dest_to_key[d]] = v
    return load(cls, path, overrides)
