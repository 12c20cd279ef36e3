"""``spf2 presets list`` and ``spf2 presets show KIND [NAME]``: the named params of every preset registry,
printed as the YAML that ``--config`` reads back unchanged."""

from __future__ import annotations

from typing import Annotated

import typer

from flows.config_options import KINDS, ConfigFile, Overrides, resolve
from stages.core.config_files import config_yaml


def register(app: typer.Typer) -> None:
    """Add the ``presets`` command group (``list``, ``show``) to ``app``."""
    presets = typer.Typer(help="The named presets of every command, as YAML for --config.", no_args_is_help=True)

    @presets.command("list")
    def list_presets() -> None:
        """One line per kind: its presets and the commands that take them."""
        for name, kind in KINDS.items():
            typer.echo(f"{name} ({kind.commands}): {', '.join(kind.preset_names())}")

    @presets.command("show")
    def show(
        kind: Annotated[str, typer.Argument(help=f"Preset kind: {', '.join(KINDS)}.")],
        name: Annotated[str | None, typer.Argument(help="Preset name (`spf2 presets list`).")] = None,
        config: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Print the resolved params of preset NAME (with --config and --set layered on top, as the
        commands do) as YAML; save it and pass it to the command with --config."""
        preset, params = resolve(kind, name, config, overrides)
        typer.echo(config_yaml(params, preset), nl=False)

    app.add_typer(presets, name="presets")
