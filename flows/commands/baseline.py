"""``spf2 baseline NAME --dataset VERSION``: forecast every window of a dataset with an SPF baseline."""

from __future__ import annotations

from typing import Annotated

import typer

from flows.commands import given, stage_option
from stages.core.config import DEFAULT_STORE

BASELINES = ("identity", "gt-ego", "align-icp", "est-ego", "sceneflow", "align-icp-plane", "align-icp-fill",
             "align-icp-plane-fill", "align-icp-plane-ground", "true-ego")
"""The baseline names (stages.baselines.methods.METHODS, true-ego being the oracle; checked by a test; listed here so that
``spf2 --help`` does not import the baselines)."""


def register(app: typer.Typer) -> None:
    """Add the ``baseline`` command to ``app``."""

    @app.command("baseline")
    def baseline(
        name: Annotated[str, typer.Argument(help=f"Baseline: {', '.join(BASELINES)}.")],
        dataset: Annotated[str, typer.Option(help="Dataset artifact version (or alias).")],
        past: Annotated[int | None, stage_option("M, past frames observed.")] = None,
        future: Annotated[int | None, stage_option("N, future frames forecast.")] = None,
        stride: Annotated[int | None, stage_option("Frames between window origins.")] = None,
        shard_windows: Annotated[int | None, stage_option("Windows per Dask task / output shard.")] = None,
        store: Annotated[str, typer.Option(help="Artifact store root (any fsspec URI).")] = DEFAULT_STORE,
        dask_address: Annotated[str | None, typer.Option(help="Dask scheduler; default a LocalCluster.")] = None,
        workers: Annotated[int | None, stage_option("LocalCluster workers.")] = None,
        processes: Annotated[bool | None, stage_option("LocalCluster worker processes (--no-processes: threads).")] = None,
    ) -> None:
        """Forecast with baseline NAME; the last line printed is the forecast artifact version."""
        if name not in BASELINES:
            raise typer.BadParameter(f"unknown baseline {name!r}; known: {', '.join(BASELINES)}")
        from schemas.meta import ForecastsMeta
        from stages.baselines.stage import BaselineParams, run_baseline
        from stages.core.store import ArtifactStore

        params = BaselineParams(method=name, **given(
            past=past, future=future, stride=stride, shard_windows=shard_windows,
            dask_address=dask_address, workers=workers, processes=processes,
        ))
        artifact = run_baseline(ArtifactStore(store), params, dataset)
        meta = artifact.read_meta(ForecastsMeta)
        typer.echo(f"{meta.method}: {meta.rows} forecast frames")
        typer.echo(artifact.version)
