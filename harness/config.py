"""Strict typed YAML: dataclasses in, unknown/missing/mistyped keys rejected with
the file and the key path in the message."""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

import yaml


class ConfigError(ValueError):
    """A bad configuration file: ``path`` names the file, ``key`` the dotted key."""

    def __init__(self, path: str | Path | None, key: str, reason: str):
        self.path = str(path) if path is not None else "<memory>"
        self.key = key
        self.reason = reason
        super().__init__(f"{self.path}: {key or '<root>'}: {reason}")


class ParameterError(ValueError):
    """An invalid parameter value; ``name`` is the offending parameter. ``from_dict``
    turns one raised while it builds a dataclass into a ConfigError naming the file and
    the dotted key."""

    def __init__(self, name: str, reason: str):
        self.name = name
        self.reason = reason
        super().__init__(f"{name}: {reason}")


def _convert(value: Any, tp: Any, path, key: str) -> Any:
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin is typing.Union or origin is types.UnionType:
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        mappings = [a for a in args if dataclasses.is_dataclass(a)]
        if isinstance(value, dict) and len(mappings) == 1:
            return from_dict(mappings[0], value, path, key)     # its own error names the inner key
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, path, key)
            except ConfigError as exc:
                errors.append(exc.reason)
        raise ConfigError(path, key, " or ".join(errors))
    if origin is Literal:
        choices = get_args(tp)
        if value not in choices:
            raise ConfigError(path, key, f"must be one of {list(choices)}, got {value!r}")
        return value
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(path, key, f"must be a mapping, got {type(value).__name__}")
        kt, vt = get_args(tp) or (Any, Any)
        return {_convert(k, kt, path, key): _convert(v, vt, path, _join(key, str(k))) for k, v in value.items()}
    if origin in (list, tuple):
        if not isinstance(value, list):
            raise ConfigError(path, key, f"must be a list, got {type(value).__name__}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(path, key, f"must have exactly {len(args)} items, got {len(value)}")
            return tuple(_convert(v, a, path, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        item = args[0] if args else Any
        out = [_convert(v, item, path, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, path, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, key, f"must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, key, f"must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, key, f"must be a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(path, key, f"must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, key, f"must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} at {key}")


@functools.lru_cache(maxsize=None)
def _schema(cls: type) -> tuple[dict, dict]:
    """A dataclass's resolved type hints and init fields (resolving hints is slow)."""
    return typing.get_type_hints(cls), {f.name: f for f in dataclasses.fields(cls) if f.init}


def from_dict(cls: type, data: Any, path=None, key: str = "") -> Any:
    """Build dataclass ``cls`` from ``data``; every error names ``path`` and ``key``."""
    if not isinstance(data, dict):
        raise ConfigError(path, key, f"must be a mapping, got {type(data).__name__}")
    hints, fields = _schema(cls)
    for name in data:
        if name not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(path, _join(key, str(name)), f"unknown key (known keys: {known})")
    kwargs = {}
    for name, f in fields.items():
        sub = _join(key, name)
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], path, sub)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(path, sub, "missing required key")
    try:
        obj = cls(**kwargs)
    except ParameterError as exc:       # the dataclass's own check of a value
        raise ConfigError(path, _join(key, exc.name), exc.reason) from None
    except ConfigError as exc:
        if exc.path == "<memory>":
            raise ConfigError(path, _join(key, exc.key), exc.reason) from None
        raise
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError as exc:
            raise ConfigError(path, _join(key, exc.key), exc.reason) from None
    return obj


def _join(a: str, b: str) -> str:
    if not a:
        return b
    if not b:
        return a
    return f"{a}.{b}"


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key: str, reason: str):
        super().__init__(reason)
        self.key, self.reason = key, reason


class StrictLoader(yaml.SafeLoader):
    """PyYAML's safe loader, stricter where YAML 1.1 surprises: a key given twice in
    one mapping is an error (1.1 lets the last one win), and a number with an
    exponent but no dot or no exponent sign (``5e2``, ``1e-3``) is a float, as in
    YAML 1.2 (1.1 reads it as a string)."""

    # PyYAML's add_implicit_resolver shares the inner lists with SafeLoader's: copy them
    yaml_implicit_resolvers = {k: list(v) for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                try:
                    first = seen.get(key)
                except TypeError:           # an unhashable key: the base class says so
                    break
                seen[key] = line
                if first is not None:
                    raise _DuplicateKey(str(key), f"given twice (lines {first} and {line}); "
                                        "strict YAML: keep one")
        return super().construct_mapping(node, deep)


_EXP_FLOAT = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")
for _c in "-+0123456789.":
    StrictLoader.yaml_implicit_resolvers.setdefault(_c, []).insert(0, ("tag:yaml.org,2002:float", _EXP_FLOAT))


def parse_yaml(text: str, path: str | Path | None = None) -> Any:
    """``text`` by ``StrictLoader``; a YAML error is a ConfigError naming ``path``."""
    try:
        return yaml.load(text, Loader=StrictLoader)
    except _DuplicateKey as exc:
        raise ConfigError(path, exc.key, exc.reason) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        what = "; ".join(x for x in (exc.context, exc.problem) if x)
        raise ConfigError(path, "", f"invalid YAML{where}: {what}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(path, "", f"invalid YAML: {' '.join(str(exc).split())}") from None


def load_yaml(path: str | Path) -> Any:
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(path, "", "is a folder, not a file") from None
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read: {exc.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "", f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})") from None
    return parse_yaml(text, path)


def resolve_shipped(name: str, folder: Path, what: str) -> Path:
    """A path, or the name of a file shipped in ``folder`` (``paper`` → folder/paper.yaml)."""
    p = Path(name)
    if p.suffix in (".yaml", ".yml") or p.is_file():
        return p
    cand = folder / f"{name}.yaml"
    if cand.exists():
        return cand             # a shipped name, even where a folder of that name is here (results of it)
    if p.exists():
        return p                # a folder: its loader says so
    known = ", ".join(sorted(q.stem for q in folder.glob("*.yaml")))
    raise ConfigError(p, "", f"no such {what} file or shipped {what} (shipped: {known})")


def to_dict(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    return obj
