"""`spf2 evaluate detections`: the KITTI object benchmark (AP R11 / R40 of bbox, BEV, 3D, AOS) of label folders.

Both folders hold one KITTI object label file per image (``000000.txt``: ``type truncated occluded
alpha x1 y1 x2 y2 h w l x y z ry``, the results with a ``score`` column too), boxes in the
rectified camera frame, where the devkit scores them (no calibration is needed).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from flows.commands.evaluate_tracking import CAMERA_AXES, check_report_path
from stages.core.errors import InputError
from stages.core.textfile import read_text
from stages.evaluate.kitti_detection import (
    MIN_OVERLAPS,
    NO_ALPHA,
    ImageObjects,
    format_kitti_results,
    kitti_object_eval,
)
from stages.track.kitti import camera_to_velo, parse_floats

LABEL_COLUMNS = 15
COLUMN_NAMES = "type truncated occluded alpha x1 y1 x2 y2 h w l x y z ry"


def read_object_labels(path: Path, results: bool) -> ImageObjects:
    """One KITTI object label file (``results``: with the score column, required) -> ImageObjects.

    Refused (InputError naming file and line): a wrong column count, a non-number, an occlusion level
    that is not an integer, a true box (other than DontCare) without a positive 3D size.
    """
    columns = LABEL_COLUMNS + 1 if results else LABEL_COLUMNS
    names, rows = [], []
    for num, raw in enumerate(read_text(path).splitlines(), start=1):
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) != columns:
            want = f"{COLUMN_NAMES} score" if results else COLUMN_NAMES
            raise InputError(f"{path}:{num}: expected {columns} values ({want}), got {len(tokens)}")
        values = parse_floats(tokens[1:], path, num, "label")
        if values[1] != int(values[1]):
            raise InputError(f"{path}:{num}: occluded must be an integer level, got {tokens[2]}")
        if not results and tokens[0] != "DontCare" and (values[7:10] <= 0).any():
            raise InputError(f"{path}:{num}: box size h, w, l must be positive, got {values[7:10].tolist()}")
        names.append(tokens[0])
        rows.append(values if results else np.r_[values, 1.0])
    arr = np.array(rows).reshape(-1, LABEL_COLUMNS)
    return ImageObjects(
        names=np.array(names, dtype=object), truncated=arr[:, 0], occluded=arr[:, 1].astype(np.int64),
        alpha=arr[:, 2], bbox=arr[:, 3:7], boxes=camera_to_velo(arr[:, 7:14], CAMERA_AXES), scores=arr[:, 14],
    )


def frame_names(gt_dir: Path, split: Path | None) -> list[str]:
    """The image ids to score: every ``*.txt`` of `gt_dir`, or the ids listed in `split` (one a line)."""
    if not gt_dir.is_dir():
        raise InputError(f"{gt_dir}: --gt is not a folder of KITTI object label files")
    if split is None:
        names = sorted(p.stem for p in gt_dir.glob("*.txt"))
        if not names:
            raise InputError(f"{gt_dir}: no KITTI object label files (*.txt)")
        return names
    names = []
    for num, raw in enumerate(read_text(split).splitlines(), start=1):
        if raw.strip():
            if not (gt_dir / f"{raw.strip()}.txt").is_file():
                raise InputError(f"{split}:{num}: no label file {gt_dir / raw.strip()}.txt")
            names.append(raw.strip())
    if not names:
        raise InputError(f"{split}: --split lists no image ids")
    return names


def read_results(results_dir: Path, names: list[str]) -> list[ImageObjects]:
    """The result file of every image id (a missing one is an InputError: write empty files for none)."""
    out = []
    for name in names:
        path = results_dir / f"{name}.txt"
        if not path.is_file():
            raise InputError(f"{path}: no result file for image {name} "
                             "(an image without detections needs an empty file)")
        out.append(read_object_labels(path, results=True))
    return out


def scorable(dets: list[ImageObjects]) -> tuple[tuple[str, ...], bool]:
    """(metrics the results can be scored on, whether AOS is): bbox needs every 2D box (x2 > x1, y2 > y1),
    bev and 3d every 3D size positive, AOS bbox and an alpha (the devkit looks at the first result)."""
    bbox = np.concatenate([d.bbox for d in dets]) if dets else np.zeros((0, 4))
    sizes = np.concatenate([d.boxes[:, 3:6] for d in dets]) if dets else np.zeros((0, 3))
    metrics = (("bbox",) if ((bbox[:, 2] > bbox[:, 0]) & (bbox[:, 3] > bbox[:, 1])).all() else ()) + (
        ("bev", "3d") if (sizes > 0).all() else ())
    first = next((d.alpha[0] for d in dets if len(d.alpha)), NO_ALPHA)
    return metrics, bool("bbox" in metrics and first != NO_ALPHA)


def evaluate_kitti_objects(gt_dir: Path, results_dir: Path, split: Path | None,
                           categories: list[str] | None) -> dict:
    """The KITTI object evaluation of two label folders -> report dict (see the command)."""
    names = frame_names(gt_dir, split)
    gts = [read_object_labels(gt_dir / f"{n}.txt", results=False) for n in names]
    dets = read_results(results_dir, names)
    present = {str(t) for g in gts for t in g.names}
    chosen = categories or [c for c in MIN_OVERLAPS if c in present]
    if not chosen:
        raise InputError(f"{gt_dir}: no true boxes of {', '.join(MIN_OVERLAPS)} (give --category)")
    metrics, aos = scorable(dets)
    if not metrics:
        raise InputError(f"{results_dir}: the results have neither 2D boxes nor 3D boxes for every detection")
    return {"protocol": "KITTI object devkit (Python port): AP R11 and R40, 41 score thresholds",
            "gt": str(gt_dir), "results": str(results_dir), "images": len(names), "metrics": list(metrics),
            "aos": aos, "classes": kitti_object_eval(gts, dets, chosen, metrics, aos)}


def register(app: typer.Typer) -> None:
    """Add the `detections` command to the `evaluate` sub-app."""

    @app.command("detections")
    def detections(
        gt: Annotated[Path, typer.Option(help="folder of KITTI object label files <id>.txt")],
        results: Annotated[Path, typer.Option(help="folder of KITTI object result files <id>.txt (with score)")],
        split: Annotated[Path | None, typer.Option(help="file of image ids to score, one a line")] = None,
        category: Annotated[list[str] | None, typer.Option(help="classes (default those of the labels)")] = None,
        out: Annotated[Path | None, typer.Option(help="also write the report as JSON here")] = None,
    ) -> None:
        """AP R11 and R40 of bbox, BEV, 3D and AOS per difficulty, printed as OpenPCDet prints them."""
        if out is not None:
            check_report_path(out)
        report = evaluate_kitti_objects(gt, results, split, category)
        missing = [m for m in ("bbox", "bev", "3d") if m not in report["metrics"]]
        if missing:
            lack = "2D boxes (nor is the minimum height applied to detections)" if "bbox" in missing else "3D boxes"
            typer.echo(f"not scored ({', '.join(missing)}): the results lack {lack}")
        typer.echo(format_kitti_results(report["classes"]))
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(report, indent=2) + "\n")
            typer.echo(str(out))
