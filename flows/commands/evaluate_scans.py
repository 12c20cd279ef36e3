"""``spf2 evaluate scans --forecasts V1[,V2...] --out DIR``: Chamfer/EMD report in the Table-1 layout."""

from __future__ import annotations

from typing import Annotated

import typer

from flows.commands import given, stage_option
from stages.core.config import DEFAULT_STORE


def register(app: typer.Typer) -> None:
    """Add the ``scans`` command to the ``evaluate`` sub-app ``app``."""

    @app.command("scans")
    def scans(
        forecasts: Annotated[str, typer.Option(help="Comma-separated forecast artifact versions.")],
        out: Annotated[str | None, typer.Option(help="Also write the report files to this folder.")] = None,
        truth: Annotated[str | None, stage_option("points (raw scans) or rangemap (range-map reconstruction).")] = None,
        emd_points: Annotated[int | None, stage_option("Points per cloud subsample for the exact EMD.")] = None,
        origin_stride: Annotated[int | None, stage_option("Score windows whose origin frame is a multiple of this.")] = None,
        seed: Annotated[int | None, stage_option("Seed of the EMD subsamples.")] = None,
        store: Annotated[str, typer.Option(help="Artifact store root (any fsspec URI).")] = DEFAULT_STORE,
        dask_address: Annotated[str | None, typer.Option(help="Dask scheduler; default a LocalCluster.")] = None,
        workers: Annotated[int | None, stage_option("LocalCluster workers.")] = None,
        processes: Annotated[bool | None, stage_option("LocalCluster worker processes (--no-processes: threads).")] = None,
    ) -> None:
        """Score forecasts against their datasets; the last line printed is the report artifact version."""
        if truth not in (None, "points", "rangemap"):
            raise typer.BadParameter(f"--truth must be points or rangemap, got {truth!r}")
        from stages.core.reports import scan_table_markdown
        from stages.core.store import ArtifactStore
        from stages.evaluate.scan_report import ScanEvalParams, run_evaluate_scans

        versions = [v.strip() for v in forecasts.split(",") if v.strip()]
        params = ScanEvalParams(**given(
            truth=truth, emd_points=emd_points, origin_stride=origin_stride, seed=seed,
            dask_address=dask_address, workers=workers, processes=processes, out_dir=out,
        ))
        artifact = run_evaluate_scans(ArtifactStore(store), params, versions)
        typer.echo(scan_table_markdown(artifact))
        if out:
            typer.echo(f"report written to {out}")
        typer.echo(artifact.version)
