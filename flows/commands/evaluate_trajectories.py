"""`spf2 evaluate trajectories`: end-to-end AADE/AFDE of trajectory tables (parquet files)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flows.commands import given, stage_option


def _parse_preds(values: list[str]) -> dict[str, Path]:
    """`NAME=FILE` options -> {name: path}; BadParameter on a malformed or repeated name."""
    preds: dict[str, Path] = {}
    for value in values:
        name, sep, path = value.partition("=")
        if not sep or not name or not path:
            raise typer.BadParameter(f"expected NAME=FILE, got {value!r}", param_hint="--pred")
        if name in preds:
            raise typer.BadParameter(f"method name {name!r} given twice", param_hint="--pred")
        preds[name] = Path(path)
    return preds


def register(app: typer.Typer) -> None:
    """Add the `trajectories` command to the `evaluate` sub-app."""

    @app.command("trajectories")
    def trajectories(
        gt: Annotated[Path, typer.Option(help="ground-truth trajectory table (parquet)")],
        pred: Annotated[
            list[str], typer.Option(help="NAME=FILE predicted trajectory table; repeat per method")
        ],
        out: Annotated[Path, typer.Option(help="output JSON report (a PNG plot is written next to it)")],
        num_recalls: Annotated[int | None, stage_option("L, number of recall levels")] = None,
        max_ade: Annotated[float | None, stage_option("pairwise minADE threshold of a true positive (m)")] = None,
    ) -> None:
        """Match predictions to ground truth (Hungarian on minADE) and report ADE/FDE over recall, AADE/AFDE."""
        from stages.evaluate.trajectory_report import TrajectoryEvalParams, evaluate_files, write_report

        params = TrajectoryEvalParams(**given(num_recalls=num_recalls, max_ade=max_ade))
        report = evaluate_files(gt, _parse_preds(pred), params)
        write_report(report, out)
        for name, m in report.methods.items():
            typer.echo(f"{name}: AADE {m.aade} AFDE {m.afde} max recall {m.max_recall:.3f}")
        typer.echo(f"common recall {report.common_recall:.3f}")
        typer.echo(str(out))
