"""Layered configuration: a preset, then a YAML file, then key=value overrides, validated once.

As kiss-icp's ``config/parser.py`` layers defaults, a YAML file and command-line overrides::

    base (a preset's params)  <-  config file (YAML mapping)  <-  options  <-  overrides (dotted keys)

Layers merge as nested mappings: a mapping merges key by key, anything else (a scalar, a list, null)
replaces what was there. The merged mapping is validated by the params model once (unknown keys are
refused: every params model forbids extra fields), and each error names the key and the layer that set
it: the file and its line, or the option.
"""

from __future__ import annotations

import difflib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from stages.core.errors import InputError
from stages.core.textfile import read_text

M = TypeVar("M", bound=BaseModel)
Key = tuple[str, ...]

PRESET_KEY = "preset"
"""The key of a config file that names the preset it starts from."""


@dataclass(frozen=True)
class Layer:
    """One layer of values: nested mappings, and for every key path where it was given."""

    values: dict[str, Any]
    where: dict[Key, str] = field(default_factory=dict)
    """Key path -> where it was given (``file.yaml:3``, ``--set a.b=1``, ``--epochs``)."""

    def origin(self, loc: Sequence[str | int]) -> str | None:
        """Where this layer gave the longest prefix of the error location ``loc``, or None."""
        path = tuple(str(part) for part in loc)
        for end in range(len(path), 0, -1):
            if path[:end] in self.where:
                return self.where[path[:end]]
        return None


def read_config_file(path: str | Path) -> Layer:
    """The mapping of a YAML config file, with the line of every key; InputError naming file and line."""
    text = read_text(path)
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
        values = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise InputError(f"{path}{line}: not valid YAML: {problem}") from None
    if node is None:
        return Layer({})
    if not isinstance(node, yaml.MappingNode) or not isinstance(values, dict):
        raise InputError(f"{path}:{node.start_mark.line + 1}: a config file is a mapping of keys to values")
    where: dict[Key, str] = {}
    _key_lines(node, (), str(path), where)
    return Layer(values, where)


def _key_lines(node: yaml.MappingNode, prefix: Key, path: str, where: dict[Key, str]) -> None:
    """Record ``path:line`` of every key under ``node``; InputError on a duplicate or non-text key."""
    for key_node, value_node in node.value:
        line = key_node.start_mark.line + 1
        if not isinstance(key_node, yaml.ScalarNode) or key_node.tag != "tag:yaml.org,2002:str":
            raise InputError(f"{path}:{line}: keys are names, got {key_node.value!r}")
        key = (*prefix, key_node.value)
        if key in where:
            first = where[key].rsplit(":", 1)[1]
            raise InputError(f"{path}:{line}: {'.'.join(key)}: duplicate key (first on line {first})")
        where[key] = f"{path}:{line}"
        if isinstance(value_node, yaml.MappingNode):
            _key_lines(value_node, key, path, where)


def parse_overrides(items: Sequence[str], option: str = "--set") -> Layer:
    """``a.b=value`` items as nested mappings (values parsed as YAML: ``2``, ``1e-3``, ``[2, 2]``, ``null``)."""
    layer = Layer({})
    for item in items:
        name, sep, text = item.partition("=")
        key = tuple(part.strip() for part in name.split("."))
        if not sep or not all(key):
            raise InputError(f"{option} {item!r}: expected KEY=VALUE with a dotted KEY such as optim.epochs=2")
        try:
            value = yaml.safe_load(text) if text.strip() else None
        except yaml.YAMLError as exc:
            raise InputError(f"{option} {item}: {'.'.join(key)}: the value is not a YAML scalar or list "
                             f"({getattr(exc, 'problem', None) or exc})") from None
        set_key(layer, key, value, f"{option} {item}")
    return layer


def option_layer(flags: Mapping[str, tuple[str, Any]]) -> Layer:
    """A command's own options as a layer: ``{"--epochs": ("optim.epochs", 2)}``; None values are left out."""
    layer = Layer({})
    for flag, (name, value) in flags.items():
        if value is not None:
            set_key(layer, tuple(name.split(".")), value, flag)
    return layer


def set_key(layer: Layer, key: Key, value: Any, where: str) -> None:
    """Set the nested ``key`` of ``layer`` to ``value``, given at ``where``."""
    target = layer.values
    for part in key[:-1]:
        if not isinstance(target.get(part), dict):
            target[part] = {}
        target = target[part]
    target[key[-1]] = value
    layer.where[key] = where


def merge(base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``update`` on top: mappings merge key by key, anything else replaces."""
    merged = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(merged.get(key), Mapping):
            merged[key] = merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def layered(model: type[M], base: Mapping[str, Any], layers: Sequence[Layer]) -> M:
    """``model`` validated from ``base`` with ``layers`` merged on top in order; InputError naming, for
    each bad key, the key and the layer that set it (unknown keys with the nearest known names)."""
    values = dict(base)
    for layer in layers:
        values = merge(values, layer.values)
    try:
        return model.model_validate(values)
    except ValidationError as exc:
        problems = [_problem(model, error, layers) for error in exc.errors()]
        raise InputError(f"invalid {model.__name__}: " + "; ".join(problems)) from None


def _problem(model: type[BaseModel], error: Any, layers: Sequence[Layer]) -> str:
    """``where: key: what is wrong`` for one pydantic error."""
    loc = error["loc"]
    key = ".".join(str(part) for part in loc) or "(whole config)"
    origin = next((found for layer in reversed(layers) if (found := layer.origin(loc)) is not None), None)
    prefix = f"{origin}: " if origin else ""
    if error["type"] == "extra_forbidden":
        return f"{prefix}{key}: unknown key{_known_keys(model, loc)}"
    if error["type"] == "missing":
        return f"{prefix}{key}: missing"
    got = repr(error.get("input"))
    return f"{prefix}{key}: {error['msg']} (got {got[:60]})"


def _known_keys(model: type[BaseModel], loc: Sequence[str | int]) -> str:
    """`` (did you mean x?)`` or `` (known: a, b, c)`` for the unknown key at ``loc``."""
    owner: type[BaseModel] | None = model
    for part in loc[:-1]:
        info = owner.model_fields.get(str(part)) if owner is not None else None
        owner = _model_in(info.annotation) if info is not None else None
    if owner is None:
        return ""
    names = list(owner.model_fields)
    close = difflib.get_close_matches(str(loc[-1]), names, n=3)
    return f" (did you mean {' or '.join(close)}?)" if close else f" (known: {', '.join(names)})"


def _model_in(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model class in a field's annotation (``Model``, ``Model | None``), else None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return next((m for arg in typing.get_args(annotation) if (m := _model_in(arg)) is not None), None)
    return None


def config_yaml(params: BaseModel, preset: str | None = None) -> str:
    """``params`` as the YAML a config file holds (``read_config_file`` reads it back to equal params);
    ``preset`` is written first as the ``preset:`` key when the model has no field of that name."""
    values = params.model_dump(mode="json")
    if preset is not None and PRESET_KEY not in type(params).model_fields:
        values = {PRESET_KEY: preset, **values}
    return yaml.dump(values, Dumper=_ConfigDumper, sort_keys=False, allow_unicode=True, width=110)


class _ConfigDumper(yaml.SafeDumper):
    """Block mappings (one key a line) with lists on one line (``strides: [[2, 2], [1, 2]]``)."""

    def represent_list(self, data: list[Any]) -> yaml.SequenceNode:
        return self.represent_sequence("tag:yaml.org,2002:seq", data, flow_style=True)


_ConfigDumper.add_representer(list, _ConfigDumper.represent_list)
