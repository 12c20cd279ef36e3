"""The KITTI tracking benchmark protocol through TrackEval: HOTA / DetA / AssA / LocA, CLEAR-MOT and IDF1.

TrackEval (Luiten et al., the benchmark's own evaluation code since 2021) scores KITTI tracking files
in the image plane, at 2D IoU 0.5 for CLEAR-MOT and IDF1 and over IoU thresholds 0.05 .. 0.95 for HOTA
(each reported as the mean over the thresholds, as the benchmark does). Its ``Kitti2DBox`` dataset
applies the KITTI ignore rules before any metric:

- a tracker box matched (Hungarian, 2D IoU >= 0.5) to a box of the neighbouring class (Van for Car,
  Person for Pedestrian) or to a true box occluded more than level 2 or truncated is removed, and so is
  that true box (neither a miss nor a false positive);
- an unmatched tracker box at most 25 px high, or more than half inside a DontCare region, is removed.

Only Car and Pedestrian are scored (the benchmark's classes). The files are read by TrackEval from a
temporary folder in its KITTI layout that links to the user's files, which the caller has checked.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.core.textfile import read_text

CLASSES = {"Car": "car", "Pedestrian": "pedestrian"}
"""Scored classes -> TrackEval's names."""
KNOWN_TYPES = ("car", "van", "truck", "pedestrian", "person", "cyclist", "tram", "misc", "dontcare")
"""The object types of KITTI tracking files (lower case), the ones TrackEval's reader converts."""
TRACKER = "results"
HOTA_FIELDS = ("HOTA", "DetA", "AssA", "LocA", "DetRe", "DetPr", "AssRe", "AssPr")
CLEAR_FIELDS = {"MOTA": "mota", "MOTP": "motp", "MODA": "moda", "IDSW": "idsw", "CLR_FP": "fp", "CLR_FN": "fn",
                "CLR_TP": "tp", "MT": "mt", "PT": "pt", "ML": "ml", "Frag": "frag"}


def frame_count(path: Path) -> int:
    """1 + the largest frame of a KITTI tracking file (0 when empty); InputError naming file and line at a
    type TrackEval's KITTI reader does not know. The rest of each line is checked by the caller."""
    last = -1
    for num, raw in enumerate(read_text(path).splitlines(), start=1):
        parts = raw.split()
        if not parts:
            continue
        if len(parts) < 3 or parts[2].lower() not in KNOWN_TYPES:
            found = parts[2] if len(parts) >= 3 else "none"
            raise InputError(f"{path}:{num}: unknown KITTI tracking type {found} "
                             f"(known: {', '.join(KNOWN_TYPES)}; any case)")
        last = max(last, int(float(parts[0])))
    return last + 1


def _layout(root: Path, gt_files: dict[str, Path], result_files: dict[str, Path]) -> tuple[Path, Path]:
    """TrackEval's KITTI folders under `root` (label_02 and a seqmap; TRACKER/data), linking the files."""
    gt_dir, tracker_dir = root / "gt", root / "trackers"
    (gt_dir / "label_02").mkdir(parents=True)
    (tracker_dir / TRACKER / "data").mkdir(parents=True)
    seqmap = []
    for name, gt in gt_files.items():
        length = max(frame_count(gt), frame_count(result_files[name]), 1)
        (gt_dir / "label_02" / f"{name}.txt").symlink_to(gt.absolute())
        (tracker_dir / TRACKER / "data" / f"{name}.txt").symlink_to(result_files[name].absolute())
        seqmap.append(f"{name} empty 000000 {length:06d}")
    (gt_dir / "evaluate_tracking.seqmap.training").write_text("\n".join(seqmap) + "\n")
    return gt_dir, tracker_dir


def _summary(hota: dict, clear: dict, identity: dict) -> dict[str, float | int]:
    """One class's combined TrackEval results -> {hota, deta, assa, loca, ..., mota, motp, idsw, fp, fn, idf1}."""
    out: dict[str, float | int] = {f.lower(): float(np.mean(hota[f])) for f in HOTA_FIELDS}
    for field, key in CLEAR_FIELDS.items():
        out[key] = float(clear[field]) if isinstance(clear[field], float) else int(clear[field])
    out["idf1"] = float(identity["IDF1"])
    out["num_gt"] = int(clear["CLR_TP"] + clear["CLR_FN"])
    return out


def check_classes(categories: tuple[str, ...]) -> None:
    """InputError unless every class is one the KITTI tracking benchmark scores (Car, Pedestrian)."""
    unknown = [c for c in categories if c not in CLASSES]
    if unknown:
        raise InputError(f"--protocol kitti scores {' and '.join(CLASSES)} only "
                         f"(got --category {', '.join(unknown)})")


def kitti_tracking_metrics(gt_files: dict[str, Path], result_files: dict[str, Path],
                           categories: tuple[str, ...]) -> dict[str, dict[str, float | int]]:
    """{class: HOTA, DetA, AssA, LocA, DetRe, DetPr, AssRe, AssPr, MOTA, MOTP, MODA, IDSW, FP, FN, TP,
    MT, PT, ML, Frag, IDF1, num_gt} pooled over sequences (name -> label file, name -> result file)."""
    check_classes(categories)
    from trackeval.datasets import Kitti2DBox  # with scipy.optimize (0.8 s): only when scoring
    from trackeval.metrics import CLEAR, HOTA, Identity

    names = [CLASSES[c] for c in categories]
    metrics = {"HOTA": HOTA({"PRINT_CONFIG": False}), "CLEAR": CLEAR({"THRESHOLD": 0.5, "PRINT_CONFIG": False}),
               "Identity": Identity({"THRESHOLD": 0.5, "PRINT_CONFIG": False})}
    with tempfile.TemporaryDirectory(prefix="spf2-trackeval-") as tmp:
        gt_dir, tracker_dir = _layout(Path(tmp), gt_files, result_files)
        dataset = Kitti2DBox({"GT_FOLDER": str(gt_dir), "TRACKERS_FOLDER": str(tracker_dir),
                              "OUTPUT_FOLDER": str(Path(tmp) / "out"), "TRACKERS_TO_EVAL": [TRACKER],
                              "CLASSES_TO_EVAL": names, "SPLIT_TO_EVAL": "training", "PRINT_CONFIG": False})
        per_seq: dict[str, dict[str, dict[str, dict]]] = {}
        for seq in gt_files:
            raw = dataset.get_raw_seq_data(TRACKER, seq)
            per_seq[seq] = {}
            for cls in names:
                data = dataset.get_preprocessed_seq_data(raw, cls)
                per_seq[seq][cls] = {m: metric.eval_sequence(data) for m, metric in metrics.items()}
    out = {}
    for category, cls in zip(categories, names, strict=True):
        combined = {m: metric.combine_sequences({s: per_seq[s][cls][m] for s in per_seq})
                    for m, metric in metrics.items()}
        out[category] = _summary(combined["HOTA"], combined["CLEAR"], combined["Identity"])
    return out
