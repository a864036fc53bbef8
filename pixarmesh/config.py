"""Strict YAML configs loaded into nested dataclasses.

A config file is YAML with an optional ``base:`` key (a path or a list of paths, relative to the
file). Bases are merged depth-first in list order, then the file itself on top: later wins. Mappings
merge key by key; any other value (lists included) replaces what was there. Command-line overrides
``section.key=value`` (values parsed as YAML) apply last.

The result is checked against the schema in :mod:`pixarmesh.schema`:
- an unknown key is an error naming the key, the file (or override) it came from, and the nearest
  valid key;
- a value of the wrong type is an error naming the field and the expected type;
- a number outside the range its field declares (`param(..., check=">= 1")`, see `param`) is an
  error naming the key, the value and the source; NaN and infinities are outside every range.
Loading collects every unknown key, wrong type and out-of-range value of the whole config and
reports them at once; a section's own `validate()` (checks across fields) runs once its fields pass.

The resolved config is written as YAML (with each field's one-line help as a comment) into every run
directory, and reloads to an equal object.

It stands on `errors`, `io` and `fields` (where `param` is defined) and imports `pixarmesh.schema`
only as `load_config`'s default schema; the schema imports `fields`, not this module.
"""

from __future__ import annotations

import dataclasses
import difflib
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union

import yaml

from pixarmesh.errors import UserError
from pixarmesh.fields import param, range_violation
from pixarmesh.io import atomic_write_text

__all__ = [
    "ConfigError",
    "param",
    "load_config",
    "load_yaml_layers",
    "config_from_dict",
    "config_to_dict",
    "dump_config",
    "save_config",
    "apply_overrides",
]

OVERRIDE_SOURCE = "command-line override"


class ConfigError(UserError, ValueError):
    """A config file, override or value that does not fit the schema."""


# --------------------------------------------------------------------------------------------------
# YAML reading: PyYAML follows YAML 1.1, where `1e-4` is a string. Configs say `lr: 1e-4`, so the
# loader resolves scientific notation without a dot as a float too.


class _ConfigLoader(yaml.SafeLoader):
    pass


_FLOAT_RE = re.compile(
    r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""",
    re.X,
)
_ConfigLoader.yaml_implicit_resolvers = {
    k: [(tag, rx) for tag, rx in v if tag != "tag:yaml.org,2002:float"]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_ConfigLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_RE, list("-+0123456789."))


def parse_yaml_value(text: str) -> Any:
    """Parse one scalar or flow value the way config files are parsed."""
    return yaml.load(text, Loader=_ConfigLoader)


def _read_yaml_file(path: Path) -> dict:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {e.start}: {e.reason}); save it as UTF-8 YAML") from None
    except OSError as e:
        raise ConfigError(f"cannot read config file {path}: {e.strerror or e}") from None
    try:
        data = yaml.load(text, Loader=_ConfigLoader)
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: invalid YAML: {e}") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping, got {type(data).__name__}")
    return data


# --------------------------------------------------------------------------------------------------
# Layer merging with provenance: `sources` maps a key path (tuple) to the file or override that set it.

Sources = dict[tuple, str]


def _merge(dst: dict, src: dict, src_name: str, sources: Sources, prefix: tuple = ()) -> None:
    for key, value in src.items():
        path = (*prefix, key)
        if isinstance(value, dict) and isinstance(dst.get(key), dict):
            sources.setdefault(path, src_name)
            _merge(dst[key], value, src_name, sources, path)
        else:
            dst[key] = _copy_tree(value)
            _mark(value, src_name, sources, path)


def _mark(value: Any, src_name: str, sources: Sources, path: tuple) -> None:
    sources[path] = src_name
    if isinstance(value, dict):
        for k, v in value.items():
            _mark(v, src_name, sources, (*path, k))


def _copy_tree(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _copy_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy_tree(v) for v in value]
    return value


def load_yaml_layers(path: str | Path, _stack: tuple[Path, ...] = ()) -> tuple[dict, Sources]:
    """Read a config file and its bases (depth-first, later wins) into one raw mapping.

    Returns the merged mapping and, for every key path, the file that set it last.
    """
    path = Path(path).resolve()
    if path in _stack:
        chain = " -> ".join(str(p) for p in (*_stack, path))
        raise ConfigError(f"config inheritance cycle: {chain}")
    data = _read_yaml_file(path)
    bases = data.pop("base", None)
    if bases is None:
        bases = []
    elif isinstance(bases, str):
        bases = [bases]
    elif not (isinstance(bases, list) and all(isinstance(b, str) for b in bases)):
        raise ConfigError(f"{path}: 'base' must be a path or a list of paths, got {bases!r}")

    merged: dict = {}
    sources: Sources = {}
    for base in bases:
        base_data, base_sources = load_yaml_layers(path.parent / base, (*_stack, path))
        _merge(merged, base_data, "", {})
        sources.update(base_sources)  # a later base wins, as its values did in the merge
    _merge(merged, data, str(path), sources)
    return merged, sources


def apply_overrides(raw: dict, sources: Sources, overrides: list[str]) -> None:
    """Apply `section.key=value` overrides (values parsed as YAML) to a raw mapping in place."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} must look like section.key=value")
        dotted, text = item.split("=", 1)
        keys = dotted.strip().split(".")
        if not all(keys):
            raise ConfigError(f"override {item!r}: empty key in {dotted!r}")
        src_name = f"{OVERRIDE_SOURCE} {item!r}"
        try:
            value = parse_yaml_value(text)
        except yaml.YAMLError as e:
            raise ConfigError(f"{src_name}: cannot parse value: {e}") from None
        node = raw
        for i, key in enumerate(keys[:-1]):
            child = node.get(key)
            if not isinstance(child, dict):
                if child is not None:
                    where = ".".join(keys[: i + 1])
                    raise ConfigError(f"{src_name}: {where} is a value, not a section")
                child = node[key] = {}
                sources[tuple(keys[: i + 1])] = src_name
            node = child
        node[keys[-1]] = value
        _mark(value, src_name, sources, tuple(keys))


# --------------------------------------------------------------------------------------------------
# Typed construction.


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin in (list, tuple):
        args = typing.get_args(tp)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        if origin is tuple:
            return f"list of {len(args)} ({', '.join(_type_name(a) for a in args)})"
        return f"list of {_type_name(args[0])}" if args else "list"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


class _Mismatch(Exception):
    pass


def _coerce(value: Any, tp: Any) -> Any:
    """Return `value` as type `tp`, or raise _Mismatch. Only lossless conversions (int -> float)."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin is Literal:
        for allowed in typing.get_args(tp):
            if value == allowed and type(value) is type(allowed):
                return value
        raise _Mismatch
    if origin in (Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _coerce(value, arg)
            except _Mismatch:
                continue
        raise _Mismatch
    if tp is type(None):
        if value is None:
            return None
        raise _Mismatch
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise _Mismatch
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0]) for v in value)
        if len(value) != len(args):
            raise _Mismatch
        return tuple(_coerce(v, a) for v, a in zip(value, args, strict=True))
    if origin is list:
        (arg,) = typing.get_args(tp) or (Any,)
        if not isinstance(value, (list, tuple)):
            raise _Mismatch
        return [_coerce(v, arg) for v in value]
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _Mismatch
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _Mismatch
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise _Mismatch
    if tp is str:
        if isinstance(value, str):
            return value
        raise _Mismatch
    raise TypeError(f"unsupported config field type {tp!r}")


def _suggest(key: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.6)
    if close:
        return f"did you mean {close[0]}?"
    return "valid keys: " + ", ".join(sorted(valid))


def config_from_dict(cls: type, data: dict, sources: Sources | None = None, _prefix: tuple = ()) -> Any:
    """Build dataclass `cls` from a raw mapping, strictly; every problem is reported at once (module docstring)."""
    problems: list[str] = []
    obj = _build(cls, data, sources or {}, _prefix, problems)
    if problems:
        raise ConfigError(problems[0] if len(problems) == 1 else f"{len(problems)} config errors: " + "; ".join(problems))
    return obj


def _build(cls: type, data: Any, sources: Sources, prefix: tuple, problems: list[str]) -> Any:
    """`cls` from `data`, or None after appending each problem found in it (and its sub-sections) to `problems`."""
    where = ".".join(prefix) or "top level"
    if not isinstance(data, dict):
        src = sources.get(prefix, "")
        problems.append(f"{src + ': ' if src else ''}{where} must be a mapping, got {data!r}")
        return None
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = typing.get_type_hints(cls)
    kwargs, known = {}, len(problems)
    for key, value in data.items():
        path = (*prefix, key)
        src = sources.get(path) or "config"
        if key not in fields:
            section = f"section '{'.'.join(prefix)}'" if prefix else "the top level"
            problems.append(f"{src}: unknown key '{key}' in {section}; {_suggest(str(key), list(fields))}")
            continue
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            kwargs[key] = _build(tp, value if value is not None else {}, sources, path, problems)
            continue
        try:
            kwargs[key] = _coerce(value, tp)
        except _Mismatch:
            problems.append(f"{src}: {'.'.join(path)} must be {_type_name(tp)}, got {type(value).__name__} {value!r}")
            continue
        why = range_violation(fields[key], kwargs[key])
        if why:
            problems.append(f"{src}: {'.'.join(path)} {why}")
    if len(problems) > known:
        return None
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        try:
            validate()
        except ValueError as e:
            problems.append(f"{where}: {e}")
            return None
    return obj


def load_config(path: str | Path | None, overrides: list[str] | tuple[str, ...] = (), cls: type | None = None) -> Any:
    """Load a config file (with its bases) plus overrides into the schema dataclass.

    With `path` None the schema defaults are the base.
    """
    if cls is None:
        from pixarmesh.schema import Config

        cls = Config
    raw, sources = load_yaml_layers(path) if path is not None else ({}, {})
    apply_overrides(raw, sources, list(overrides))
    return config_from_dict(cls, raw, sources)


# --------------------------------------------------------------------------------------------------
# Writing.


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def config_to_dict(obj: Any) -> dict:
    """Plain mapping of a config dataclass (tuples become lists), ready for YAML."""
    return _plain(obj)


def _scalar_yaml(value: Any) -> str:
    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    if text.endswith("..."):  # PyYAML ends a bare top-level scalar with a document-end marker
        text = text[:-3].strip()
    return text


def dump_config(obj: Any, comments: bool = True) -> str:
    """YAML text of a config dataclass; with `comments`, each field carries its help text."""
    lines: list[str] = []

    def emit(node: Any, indent: int) -> None:
        pad = "  " * indent
        for f in dataclasses.fields(node):
            value = getattr(node, f.name)
            help_text = f.metadata.get("help", "") if comments else ""
            if dataclasses.is_dataclass(value):
                if help_text:
                    lines.append(f"{pad}# {help_text}")
                lines.append(f"{pad}{f.name}:")
                emit(value, indent + 1)
            else:
                comment = f"  # {help_text}" if help_text else ""
                lines.append(f"{pad}{f.name}: {_scalar_yaml(_plain(value))}{comment}")

    emit(obj, 0)
    return "\n".join(lines) + "\n"


def save_config(obj: Any, path: str | Path) -> Path:
    """Write the resolved config as commented YAML, atomically. Reloads to an equal object."""
    path = Path(path)
    atomic_write_text(path, dump_config(obj))
    return path
