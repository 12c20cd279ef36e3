"""``spf2 ingest``: raw drives to versioned frames/points/boxes tables."""

from __future__ import annotations

from typing import Annotated

import typer

from flows.commands import stage_option
from flows.config_options import ConfigFile, Overrides, user_layers
from stages.core.config import DEFAULT_STORE

SOURCES = ("kitti-raw", "kitti-odometry", "nuscenes", "folder")
"""The raw formats ``--source`` accepts (stages.ingest.stage.Source, checked by a test)."""


def register(app: typer.Typer) -> None:
    @app.command("ingest")
    def ingest(
        source: str = typer.Option(..., help=f"Raw format: {', '.join(SOURCES)}."),
        path: str = typer.Option(..., help="Root folder of the raw data."),
        preset: Annotated[str | None, stage_option("Range-map preset.")] = None,
        store: str = typer.Option(DEFAULT_STORE, help="Artifact store root (any fsspec URI)."),
        dask_address: str = typer.Option(None, help="Dask scheduler address; default: a LocalCluster."),
        strict: Annotated[bool | None, stage_option("Fail on a bad sequence instead of quarantining it.")] = None,
        max_range: Annotated[
            float | None, stage_option("Refuse scans with a point farther than this (metres).")
        ] = None,
        config: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Ingest every sequence under PATH; the last line printed is the dataset artifact version."""
        from stages.core.errors import InputError

        if source not in SOURCES:
            raise InputError(f"--source: unknown source {source!r}; known sources: {', '.join(SOURCES)}")
        from schemas.meta import DatasetMeta
        from stages.core.config_files import layered
        from stages.core.store import ArtifactStore
        from stages.ingest.stage import IngestParams, run_ingest

        flags = {"--source": ("source", source), "--path": ("path", path), "--preset": ("preset", preset),
                 "--strict": ("strict", strict), "--max-range": ("max_range_m", max_range),
                 "--dask-address": ("dask_address", dask_address)}
        params = layered(IngestParams, {}, user_layers(config, overrides, flags))
        dataset = run_ingest(ArtifactStore(store), params)
        meta = dataset.read_meta(DatasetMeta)
        for record in meta.quarantined:
            typer.echo(f"quarantined {record.sequence}: {record.reason}", err=True)
        typer.echo(f"{len(meta.sequences)} sequences ingested")
        typer.echo(dataset.version)
