"""``--config FILE`` and ``--set KEY=VALUE``: the options of every command that takes a ``--preset``, and
the preset kinds that ``spf2 presets`` lists and shows.

A command's params are layered (stages.core.config_files merges and validates them)::

    the preset's params  <-  --config FILE  <-  the command's own options (--epochs, --seed)  <-  --set

A config file may name its preset with a ``preset:`` key (given with ``--preset`` too, the two must agree)
or hold a whole config: ``spf2 presets show KIND NAME`` prints one that ``--config`` reads back unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from pydantic import BaseModel

from flows import PRESET_NAMES
from stages.core.config import pick_preset
from stages.core.config_files import (
    PRESET_KEY,
    Layer,
    layered,
    option_layer,
    parse_overrides,
    read_config_file,
)
from stages.core.errors import InputError

ConfigFile = Annotated[Path | None, typer.Option(
    "--config", metavar="FILE", dir_okay=False,
    help="YAML params over the preset's (a `preset:` key names the preset); `spf2 presets show` prints one.")]
Overrides = Annotated[list[str] | None, typer.Option(
    "--set", metavar="KEY=VALUE",
    help="Set one field, after --config and the other options: a dotted key into nested fields and a YAML "
         "value (optim.epochs=2, strides=[[2,2]]); repeatable.")]
TrainingSeed = Annotated[int | None, typer.Option(
    "--seed", help="Seed of weight initialisation, validation split and shuffling (optim.seed; default: the preset's).")]

Flags = Mapping[str, tuple[str, Any]]
"""A command's own options as ``{"--epochs": ("optim.epochs", value)}``; None values are not given."""


@dataclass(frozen=True)
class PresetKind:
    """One registry of named params: the word its errors use, the commands that take it, and how to load it."""

    what: str
    """The word of an unknown-name error (``unknown training preset 'x'``)."""
    commands: str
    """The commands whose ``--preset`` names one of these."""
    load: Callable[[], tuple[Mapping[str, BaseModel], type[BaseModel]]]
    """(name -> params, params model), imported only when asked for."""
    names: Callable[[], Sequence[str]] | None = None
    """The names without loading the registry (where loading is slow), else its keys."""

    def preset_names(self) -> Sequence[str]:
        """The names of this kind's presets, in the registry's order."""
        return self.names() if self.names else list(self.load()[0])


def _reproduce() -> tuple[Mapping[str, BaseModel], type[BaseModel]]:
    from flows.reproduce import PRESETS, ReproduceConfig

    return PRESETS, ReproduceConfig


def _train() -> tuple[Mapping[str, BaseModel], type[BaseModel]]:
    from stages.spfnet.config import TrainParams
    from stages.spfnet.presets import PRESETS

    return PRESETS, TrainParams


def _detector() -> tuple[Mapping[str, BaseModel], type[BaseModel]]:
    from stages.detect.config import TrainDetectorParams
    from stages.detect.presets import PRESETS

    return PRESETS, TrainDetectorParams


def _simulate() -> tuple[Mapping[str, BaseModel], type[BaseModel]]:
    from stages.simulate.config import PRESETS, SimulateParams

    return PRESETS, SimulateParams


def _range_map() -> tuple[Mapping[str, BaseModel], type[BaseModel]]:
    from schemas.rangemap_spec import RangeMapSpec
    from stages.geometry.rangemap import PRESETS

    return PRESETS, RangeMapSpec


KINDS: dict[str, PresetKind] = {
    "reproduce": PresetKind("reproduce", "spf2 reproduce, scaling, retrain", _reproduce, lambda: PRESET_NAMES),
    "train": PresetKind("training", "spf2 train", _train),
    "detector": PresetKind("detector", "spf2 train-detector", _detector),
    "simulate": PresetKind("simulate", "spf2 simulate", _simulate),
    "range-map": PresetKind("range-map", "spf2 ingest --preset, by name", _range_map),
}


def kind_of(name: str) -> PresetKind:
    """The preset kind ``name``; InputError listing the known kinds."""
    if name not in KINDS:
        raise InputError(f"unknown preset kind {name!r}; known kinds: {', '.join(KINDS)}")
    return KINDS[name]


def user_layers(config: Path | None, sets: Sequence[str] | None, flags: Flags | None = None) -> list[Layer]:
    """The layers a user gave, in order: the config file, the command's own options, then ``--set``."""
    file = read_config_file(config) if config is not None else Layer({})
    return [file, option_layer(flags or {}), parse_overrides(sets or [])]


def resolve(
    kind: str,
    preset: str | None,
    config: Path | None,
    sets: Sequence[str] | None,
    flags: Flags | None = None,
    default: str | None = None,
) -> tuple[str | None, Any]:
    """(preset name, params) of a command: the preset (``--preset``, else the file's ``preset:`` key, else
    ``default``) with the file, the command's options and ``--set`` on top. Empty layers leave the preset's
    own params, so its artifact versions. A file without a preset, or naming one that is not in the
    registry (a name of its own), must hold a whole config."""
    entry = kind_of(kind)
    presets, model = entry.load()
    layers = user_layers(config, sets, flags)
    file, overrides = layers[0], layers[-1]
    if (PRESET_KEY,) in overrides.where:
        raise InputError(f"{overrides.where[(PRESET_KEY,)]}: choose the preset with --preset NAME")
    named = file.values.get(PRESET_KEY)
    if named is not None and not isinstance(named, str):
        raise InputError(f"{file.where[(PRESET_KEY,)]}: preset: expected a preset name, got {named!r}")
    if named is not None and preset is not None and named != preset:
        raise InputError(f"{file.where[(PRESET_KEY,)]}: preset {named!r} disagrees with --preset {preset!r}")
    name = preset if preset is not None else named if named is not None else default
    if name is None and config is None:
        raise InputError(f"--preset: give a {entry.what} preset ({', '.join(entry.preset_names())}) "
                         "or a --config file (`spf2 presets show` prints one)")
    if PRESET_KEY not in model.model_fields:
        file.values.pop(PRESET_KEY, None)
    if name is None:
        return None, layered(model, {}, layers)
    if preset is None and named is not None and named not in presets:
        return named, _whole_config(entry, model, layers, f"{file.where[(PRESET_KEY,)]}: ", named)
    return name, layered(model, pick_preset(presets, name, entry.what).model_dump(mode="json"), layers)


def _whole_config(entry: PresetKind, model: type[BaseModel], layers: list[Layer], where: str, name: str) -> Any:
    """The params of a file that names a preset of its own: the file must hold a whole config."""
    try:
        return layered(model, {}, layers)
    except InputError as exc:
        raise InputError(f"{where}unknown {entry.what} preset {name!r}; known presets: "
                         f"{', '.join(entry.preset_names())} (a config of its own must be whole: {exc})") from None
