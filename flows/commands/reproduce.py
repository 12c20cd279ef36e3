"""``spf2 reproduce``: the whole pipeline of one preset, end to end, under Prefect."""

from __future__ import annotations

import json

import typer


def register(app: typer.Typer) -> None:
    @app.command("reproduce")
    def reproduce(
        preset: str = typer.Option("tiny", help="tiny, kitti-1s or kitti-3s (flows.reproduce.PRESETS)."),
        store: str = typer.Option("data/", help="Artifact store root (any fsspec URI)."),
        raw_dir: str = typer.Option(None, help="Raw drives folder; default <store>/_raw/<simulate preset>."),
        out: str = typer.Option("reports", help="Folder for the human-readable reports."),
        nproc: int = typer.Option(1, help="Training processes (torchrun)."),
        dask_address: str = typer.Option(None, help="Dask scheduler address; default: a LocalCluster."),
    ) -> None:
        """Simulate, ingest, train, forecast, run baselines and evaluate; prints the report folder last."""
        from flows.reproduce import reproduce as reproduce_flow

        summary = reproduce_flow(
            preset=preset, store=store, raw_dir=raw_dir, out_dir=out, nproc=nproc, dask_address=dask_address
        )
        typer.echo(json.dumps(summary, indent=2))
        typer.echo(summary["report_dir"])
