"""`spf2 evaluate tracking`: CLEAR-MOT and sAMOTA / AMOTA / AMOTP of KITTI tracking result files, and with
``--protocol kitti`` the KITTI benchmark's HOTA / DetA / AssA and CLEAR-MOT (TrackEval, 2D, ignore rules)."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer

from stages.core.errors import InputError
from stages.evaluate.tracking_metrics import MIN_IOU, NUM_RECALLS, TrackedBoxes, evaluate_tracking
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


def category_boxes(tracks: kitti.KittiTracks, category: str) -> TrackedBoxes:
    """The boxes of one category of a tracking file, in the Velodyne axes."""
    keep = tracks.types == category
    boxes = kitti.camera_to_velo(tracks.camera_boxes[keep], CAMERA_AXES)
    return TrackedBoxes.of(tracks.frames[keep], tracks.track_ids[keep], boxes, tracks.scores[keep])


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


class Protocol(str, Enum):
    """What `spf2 evaluate tracking` scores: the project's 3D rows only, or the KITTI benchmark's rows too."""

    default = "default"
    kitti = "kitti"


def kitti_protocol_rows(gt_dir: Path, results_dir: Path, report: dict, categories: tuple[str, ...]) -> dict:
    """The KITTI benchmark rows (stages.evaluate.kitti_tracking) of the sequences of `report`."""
    from stages.evaluate.kitti_tracking import kitti_tracking_metrics  # imports TrackEval: not at start-up

    names = report["sequences"]
    rows = kitti_tracking_metrics({Path(n).stem: gt_dir / n for n in names},
                                  {Path(n).stem: results_dir / n for n in names}, categories)
    return {"protocol": "KITTI tracking (TrackEval Kitti2DBox): 2D IoU 0.5, HOTA over IoU 0.05..0.95, "
                        "DontCare, Van / Person, occluded, truncated and low boxes ignored",
            "methods": {"results": rows}}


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
        protocol: Annotated[Protocol, typer.Option(help="kitti: also the KITTI benchmark's HOTA / CLEAR rows")] = (
            Protocol.default),
    ) -> None:
        """CLEAR-MOT (MOTA, MOTP, IDSW, FP, FN) and AB3DMOT's sAMOTA / AMOTA / AMOTP at 3D IoU >= min_iou; with
        --protocol kitti also HOTA, DetA, AssA, LocA, MOTA, MOTP, IDSW, IDF1 by the KITTI benchmark's rules."""
        from stages.evaluate.tracking_report import TrackingEvalParams  # imports Dask: not at start-up

        params = TrackingEvalParams(categories=tuple(category or ["Car"]), min_iou=min_iou, num_recalls=num_recalls)
        check_report_path(out)
        if protocol is Protocol.kitti:
            from stages.evaluate.kitti_tracking import check_classes

            check_classes(params.categories)
        report = evaluate_kitti_folders(gt, results, params)
        if protocol is Protocol.kitti:
            report["kitti"] = kitti_protocol_rows(gt, results, report, params.categories)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(report, indent=2) + "\n")
        for cat, r in report["methods"]["results"].items():
            m = r["clear_mot"]
            typer.echo(
                f"{cat}: sAMOTA {r['samota']:.4f} AMOTA {r['amota']:.4f} AMOTP {r['amotp']:.4f} "
                f"MOTA {m['mota']:.4f} MOTP {m['motp']:.4f} IDSW {m['idsw']} FP {m['fp']} FN {m['fn']}"
            )
        for cat, k in report.get("kitti", {}).get("methods", {}).get("results", {}).items():
            typer.echo(
                f"{cat} (KITTI, 2D): HOTA {k['hota']:.4f} DetA {k['deta']:.4f} AssA {k['assa']:.4f} "
                f"LocA {k['loca']:.4f} MOTA {k['mota']:.4f} MOTP {k['motp']:.4f} IDSW {k['idsw']} FP {k['fp']} "
                f"FN {k['fn']} IDF1 {k['idf1']:.4f} MT {k['mt']} ML {k['ml']}"
            )
        typer.echo(str(out))
