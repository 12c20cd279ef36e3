"""`spf2 evaluate tracking`: CLEAR-MOT and sAMOTA / AMOTA / AMOTP of KITTI tracking result files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer

from stages.core.errors import InputError
from stages.evaluate.tracking_metrics import MIN_IOU, NUM_RECALLS, FrameBoxes, evaluate_tracking
from stages.track import kitti

if TYPE_CHECKING:
    from stages.evaluate.tracking_report import TrackingEvalParams

# KITTI camera axes (x right, y down, z forward) -> x forward, y left, z up: a rotation, so 3D IoU
# about the vertical axis is the same as in the Velodyne frame and no calib file is needed
CAMERA_AXES = kitti.KittiCalib(
    velo_to_cam=np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
)


def read_kitti_tracks(path: Path) -> kitti.KittiTracks:
    """A KITTI tracking label or result file, every line checked (missing file: InputError)."""
    if not path.is_file():
        raise InputError(f"{path}: KITTI tracking file not found")
    return kitti.read_tracks(path)


def category_boxes(tracks: kitti.KittiTracks, category: str) -> FrameBoxes:
    """The boxes of one category of a tracking file, in the Velodyne axes."""
    keep = tracks.types == category
    boxes = kitti.camera_to_velo(tracks.camera_boxes[keep], CAMERA_AXES)
    return FrameBoxes.of(tracks.frames[keep], tracks.track_ids[keep], boxes, tracks.scores[keep])


def check_categories(gt_dir: Path, ground_truth: dict[str, kitti.KittiTracks], categories: tuple[str, ...]) -> None:
    """InputError naming `gt_dir` when a category to score has no ground-truth box (a typo such as
    `car` for `Car` would otherwise score NaN)."""
    present = sorted({str(t) for tracks in ground_truth.values() for t in tracks.types})
    absent = [c for c in categories if c not in present]
    if absent:
        raise InputError(f"{gt_dir}: no ground-truth boxes of --category {', '.join(absent)} "
                         f"(the label files have: {', '.join(present) or 'none'})")


def evaluate_kitti_folders(gt_dir: Path, results_dir: Path, params: TrackingEvalParams) -> dict:
    """Score every `<seq>.txt` of `gt_dir` against `results_dir/<seq>.txt`, per category -> report dict."""
    names = sorted(p.name for p in gt_dir.glob("*.txt")) if gt_dir.is_dir() else []
    if not names:
        raise InputError(f"{gt_dir}: no KITTI tracking label files (*.txt)")
    ground_truth = {n: read_kitti_tracks(gt_dir / n) for n in names}
    results = {n: read_kitti_tracks(results_dir / n) for n in names}
    check_categories(gt_dir, ground_truth, params.categories)
    methods = {
        cat: evaluate_tracking(
            {n: (category_boxes(ground_truth[n], cat), category_boxes(results[n], cat)) for n in names},
            params.min_iou,
            params.num_recalls,
        )
        for cat in params.categories
    }
    return {"min_iou": params.min_iou, "num_recalls": params.num_recalls, "sequences": names,
            "methods": {"results": methods}}


def check_report_path(out: Path) -> None:
    """InputError naming `out` when the report cannot be written there (checked before any scoring)."""
    if out.is_dir():
        raise InputError(f"{out}: --out is a folder; give the path of the JSON report")
    existing = next(p for p in out.absolute().parents if p.exists())
    if not existing.is_dir():
        raise InputError(f"{out}: --out cannot be created: {existing} is a file")


def register(app: typer.Typer) -> None:
    """Add the `tracking` command to the `evaluate` sub-app."""

    @app.command("tracking")
    def tracking(
        gt: Annotated[Path, typer.Option(help="folder of KITTI tracking label files <seq>.txt")],
        results: Annotated[Path, typer.Option(help="folder of KITTI tracking result files <seq>.txt")],
        out: Annotated[Path, typer.Option(help="output JSON report")],
        category: Annotated[list[str] | None, typer.Option(help="classes to score (default Car)")] = None,
        min_iou: Annotated[float, typer.Option(help="smallest 3D IoU of a match, in (0, 1]")] = MIN_IOU,
        num_recalls: Annotated[int, typer.Option(help="recall levels of sAMOTA/AMOTA/AMOTP (>= 1)")] = NUM_RECALLS,
    ) -> None:
        """CLEAR-MOT (MOTA, MOTP, IDSW, FP, FN) and AB3DMOT's sAMOTA / AMOTA / AMOTP at 3D IoU >= min_iou."""
        from stages.evaluate.tracking_report import TrackingEvalParams  # imports Dask: not at start-up

        params = TrackingEvalParams(categories=tuple(category or ["Car"]), min_iou=min_iou, num_recalls=num_recalls)
        check_report_path(out)
        report = evaluate_kitti_folders(gt, results, params)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2) + "\n")
        for cat, r in report["methods"]["results"].items():
            m = r["clear_mot"]
            typer.echo(
                f"{cat}: sAMOTA {r['samota']:.4f} AMOTA {r['amota']:.4f} AMOTP {r['amotp']:.4f} "
                f"MOTA {m['mota']:.4f} MOTP {m['motp']:.4f} IDSW {m['idsw']} FP {m['fp']} FN {m['fn']}"
            )
        typer.echo(str(out))
