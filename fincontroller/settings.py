"""Configuration plumbing shared by every YAML file of the project.

A configuration is a tree of plain mappings read from YAML, changed by dotted-key overrides
(``--set can.channel=vcan0``) and then turned into frozen dataclasses by :func:`from_mapping`,
which refuses unknown keys, wrong types and values outside the range a field declares. Every
error is a :class:`ConfigError` whose message names the offending dotted key.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e9`` and ``7.0e8`` as floats (YAML 1.1 wants ``1.0e+9``)
    and refuses a key given twice in one mapping (PyYAML keeps the last one silently: a
    second ``modes:`` section at the end of a file replaced the whole first one)."""

    def construct_document(self, node: yaml.Node) -> Any:
        _refuse_duplicate_keys(node, self)  # on the composed tree, before '<<' merges edit it
        return super().construct_document(node)


def _refuse_duplicate_keys(root: yaml.Node, loader: yaml.SafeLoader) -> None:
    """A scalar key written twice in one mapping (merged ``<<`` keys aside, which explicit
    ones override as YAML says) is a ``ConstructorError`` naming both lines. A string key is
    compared by its text, any other by its value (``1`` and ``0x1``, ``on`` and ``yes``)."""
    done: set[int] = set()
    todo = [root]
    while todo:
        node = todo.pop()
        if id(node) in done:  # an alias: the anchored node once
            continue
        done.add(id(node))
        if isinstance(node, yaml.SequenceNode):
            todo.extend(node.value)
        elif isinstance(node, yaml.MappingNode):
            first: dict[Any, int] = {}
            for key, value in node.value:
                todo.append(value)
                if key.tag == "tag:yaml.org,2002:merge" or not isinstance(key, yaml.ScalarNode):
                    continue
                line = key.start_mark.line + 1
                if key.tag == "tag:yaml.org,2002:str":
                    name: Any = ("str", key.value)
                else:
                    name = ("value", loader.construct_object(key))
                try:
                    seen = name in first
                except TypeError:
                    continue  # an unhashable key: the constructor reports it
                if seen:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"line {line}: key {key.value!r} is given twice in one mapping (first "
                        f"on line {first[name]}); only one may stay",
                        None,
                    )
                first[name] = line


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def yaml_load(text: str) -> Any:
    """Parse YAML text with the project's loader (safe; exponent floats without a dot).

    Errors are ``yaml.YAMLError``: a value the loader's own conversion refuses (an integer
    of more than 4 300 digits: Python's int-from-text limit) is reported as one too.
    """
    try:
        return yaml.load(text, Loader=_Loader)
    except ValueError as exc:  # e.g. int() on a number beyond sys.get_int_max_str_digits()
        raise yaml.YAMLError(str(exc)) from exc


class ConfigError(ValueError):
    """A configuration value or key that the program refuses to start with."""


def merge_trees(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """``top`` laid over ``base``: mappings merge key by key, anything else (lists too)
    replaces; neither input is changed."""
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge_trees(out[key], value)
        else:
            out[key] = value
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML mapping from ``path``; a missing file or non-mapping top level is an error."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read configuration: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        line = text_line_of(p.read_bytes(), exc.start)
        raise ConfigError(
            f"{p}: line {line}: not UTF-8 (byte 0x{exc.object[exc.start]:02X}); save the file "
            "as UTF-8"
        ) from exc
    try:
        data = yaml_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: top level must be a mapping, got {type(data).__name__}")
    return data


def text_line_of(data: bytes, offset: int) -> int:
    """The 1-based line number of byte ``offset`` in ``data``."""
    return data.count(b"\n", 0, offset) + 1


def parse_override(text: str) -> tuple[str, Any]:
    """Split ``KEY=VALUE``; VALUE is parsed as a YAML scalar (``1e9``, ``true``, ``vcan0``)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {text!r}: expected KEY=VALUE")
    try:
        value = yaml_load(raw) if raw.strip() else ""
    except yaml.YAMLError as exc:
        shown = raw if len(raw) <= 60 else raw[:40] + f"… ({len(raw)} characters)"
        raise ConfigError(f"{key}: cannot parse value {shown!r}: {exc}") from exc
    return key, value


def set_dotted(tree: dict[str, Any], key: str, value: Any, *, leaf: str | None = None) -> None:
    """Set ``tree[a][b][c] = value`` for ``key = "a.b.c"``; the path must already exist.

    With ``leaf`` given (as in the plant file, whose leaves are ``{value, unit, source}``
    records), the value is written into ``tree[a][b][c][leaf]``.
    """
    parts = key.split(".")
    node: Any = tree
    for i, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            known = ", ".join(sorted(map(str, node))) if isinstance(node, dict) else "(none)"
            where = ".".join(parts[:i]) or "top level"
            raise ConfigError(f"{key}: unknown key {part!r} under {where} (known: {known})")
        if i == len(parts) - 1:
            if leaf is not None:
                if not isinstance(node[part], dict) or leaf not in node[part]:
                    raise ConfigError(f"{key}: not a parameter (it is a group)")
                node[part][leaf] = value
            else:
                if isinstance(node[part], dict) and not isinstance(value, dict):
                    raise ConfigError(f"{key}: is a group of settings, not a single value")
                node[part] = value
        node = node[part]


def apply_overrides(
    tree: dict[str, Any], overrides: Iterable[str], *, leaf: str | None = None
) -> dict[str, Any]:
    """Apply ``KEY=VALUE`` strings to a deep copy of ``tree`` and return the copy."""
    out = _deepcopy(tree)
    for text in overrides:
        key, value = parse_override(text)
        set_dotted(out, key, value, leaf=leaf)
    return out


def _deepcopy(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _deepcopy(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_deepcopy(v) for v in node]
    return node


def bounded(
    default: Any = dataclasses.MISSING,
    *,
    min: float | None = None,
    max: float | None = None,
    min_exclusive: bool = False,
    choices: Iterable[Any] | None = None,
    doc: str = "",
) -> Any:
    """A dataclass field with a declared range or set of choices, checked by from_mapping."""
    meta = {
        "min": min,
        "max": max,
        "min_exclusive": min_exclusive,
        "choices": tuple(choices) if choices is not None else None,
        "doc": doc,
    }
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: _deepcopy(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def from_mapping(cls: type[T], data: Mapping[str, Any] | None, path: str = "") -> T:
    """Build dataclass ``cls`` from ``data``, checking keys, types and declared ranges."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'top level'}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields), key=str)  # YAML keys need not be strings
    if unknown:
        key = _join(path, str(unknown[0]))
        raise ConfigError(
            f"{key}: unknown key (known under {path or 'top level'}: {', '.join(sorted(fields))})"
        )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = _join(path, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key}: required key is missing")
            continue
        kwargs[name] = _coerce(hints[name], data[name], key)
        _check_range(f, kwargs[name], key)
    return cls(**kwargs)


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _coerce(tp: Any, value: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, key)  # type: ignore[arg-type]
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, key)
    if origin is typing.Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(
                f"{key}: expected one of {', '.join(map(str, allowed))}, got {value!r}"
            )
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {type(value).__name__}")
        (elem,) = typing.get_args(tp)[:1] or (Any,)
        items = [_coerce(elem, v, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{key}: expected a mapping, got {type(value).__name__}")
        args = typing.get_args(tp)
        if len(args) == 2 and dataclasses.is_dataclass(args[1]):
            return {k: from_mapping(args[1], v, f"{key}.{k}") for k, v in value.items()}
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        try:
            number = float(value)
        except OverflowError:  # an int beyond the float range
            number = math.inf
        if not math.isfinite(number):
            shown = (
                f"{value!r}"
                if isinstance(value, float) or abs(value) < 1e40
                else "a number beyond the float range"
            )
            raise ConfigError(f"{key}: expected a finite number, got {shown}")
        return number
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    return value


def _check_range(f: dataclasses.Field[Any], value: Any, key: str) -> None:
    meta = f.metadata
    if not meta or value is None:
        return
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{key}: expected one of {', '.join(map(str, choices))}, got {value!r}")
    lo, hi = meta.get("min"), meta.get("max")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        below = (
            value <= lo
            if (lo is not None and meta.get("min_exclusive"))
            else (lo is not None and value < lo)
        )
        if below or (hi is not None and value > hi):
            lo_txt = "-inf" if lo is None else f"{lo:g}"
            hi_txt = "inf" if hi is None else f"{hi:g}"
            bracket = "(" if meta.get("min_exclusive") else "["
            raise ConfigError(f"{key}: {value!r} is outside the range {bracket}{lo_txt}, {hi_txt}]")
