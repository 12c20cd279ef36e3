"""``spf2 simulate``: simulated labelled drives in the KITTI raw layout (the embedded default dataset)."""

from __future__ import annotations

import typer

from flows.config_options import ConfigFile, Overrides, resolve

DEFAULT_PRESET = "tiny"


def register(app: typer.Typer) -> None:
    @app.command("simulate")
    def simulate(
        preset: str | None = typer.Option(
            None, help=f"Dataset preset: tiny, bench-world, kitti-like or nuscenes-like (default {DEFAULT_PRESET})."),
        out: str = typer.Option(..., help="Raw folder to write (KITTI raw layout)."),
        drives: int = typer.Option(None, min=1, help="Add this many drives after the existing ones."),
        seed: int = typer.Option(None, help="Base seed (default: the preset's)."),
        dask_address: str = typer.Option(None, help="Dask scheduler address; default: a LocalCluster."),
        config: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Simulate the preset's drives into OUT (only missing ones); the last line printed is OUT."""
        from stages.simulate.stage import drive_count, run_simulate

        _, params = resolve("simulate", preset, config, overrides, {"--seed": ("seed", seed)}, DEFAULT_PRESET)
        if drives is not None:
            params = params.model_copy(update={"drives": drive_count(out, params.date, add=drives)})
        written = run_simulate(params, out, dask_address=dask_address)
        typer.echo(f"{len(written)} drives written")
        typer.echo(out)
