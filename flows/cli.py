"""The ``spf2`` command line: one sub-command per stage, plus artifact inspection and the flow."""

from __future__ import annotations

import logging

import typer

from flows.commands import (
    artifacts,
    baseline,
    evaluate_scans,
    evaluate_trajectories,
    forecast,
    ingest,
    reproduce,
    simulate,
    track,
    train,
)

app = typer.Typer(
    help="SPF2: LiDAR point cloud forecasting and forecast-then-detect trajectories.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)
evaluate_app = typer.Typer(help="Score forecasts: scans (CD, EMD) and trajectories (AADE, AFDE).", no_args_is_help=True)

for module in (artifacts, simulate, ingest, train, forecast, baseline, track, reproduce):
    module.register(app)
for module in (evaluate_scans, evaluate_trajectories):
    module.register(evaluate_app)
app.add_typer(evaluate_app, name="evaluate")


@app.callback()
def main(verbose: bool = typer.Option(False, "--verbose", "-v", help="Log at INFO level.")) -> None:
    """Log warnings (or everything with -v) to stderr."""
    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s"
    )
