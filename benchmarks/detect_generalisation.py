"""Does the `tiny` pillar detector generalise to an unseen drive? A handful of training variants at a
stated CPU budget, scored on a validation drive of the end-to-end `tiny` training split; the test drive
is never touched (recipes are chosen on validation drives only).

    simulate (tiny preset, 6 drives x 60 frames, seed 0) -> ingest (tiny-32x512)
    split as flows/reproduce.py does: the first drive by name is the test drive (left out here), of the 5
        training drives the first by name is this study's choice drive, 4 drives train
    per variant: train-detector on the 4 training drives (its own val_fraction holds some of them out
        for its curve), one torch thread, in this process; detect on the choice drive's real scans
    AP|R40 BEV / 3D Car at IoU 0.5 and 0.7 in two areas: the detector's grid (x, y in [-25.6, 25.6] m)
        and the end-to-end report's area (x, y in [-40, 40] m, stages.evaluate.detection_report), true
        boxes with >= 5 scan points; the clustering detector scored alike for reference

Each variant records its optimiser steps, wall and CPU seconds of training (CPU: this process, all
threads, `resource.getrusage`), the 1-minute load average before and after, and the validation curve.
The machine may be shared: the load says how much the wall seconds mean. Results accumulate per
variant in benchmarks/results/detect_generalisation.json (a rerun replaces the variants it runs).

    OMP_NUM_THREADS=1 python benchmarks/detect_generalisation.py [--variants base rot45 ...] [--store DIR]
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import csv
import io
import json
import math
import resource
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch

from schemas.meta import DatasetMeta
from stages.core.store import ArtifactStore
from stages.detect.config import AugmentConfig, DetectorConfig, DetectorData, GridConfig, TrainDetectorParams
from stages.detect.presets import get_preset
from stages.detect.stage import DetectParams, run_detect
from stages.detect.train import run_train_detector
from stages.evaluate.detection_metrics import EvalArea
from stages.evaluate.detections import ap_table
from stages.ingest.stage import IngestParams, run_ingest, run_subset, split_names
from stages.simulate.config import preset_params
from stages.simulate.stage import run_simulate

RESULTS = Path(__file__).resolve().parent / "results" / "detect_generalisation.json"
DRIVES, TEST_DRIVES, CHOICE_DRIVES, SEED = 6, 1, 1, 0
BASE_AUGMENT = AugmentConfig(flip_y=True, rotation=0.0, scale=(0.95, 1.05))
"""The augmentation of the `tiny` preset before this study (mirror and scale only)."""
AREAS = {"grid": EvalArea((-25.6, 25.6), (-25.6, 25.6), 5), "report": EvalArea((-40.0, 40.0), (-40.0, 40.0), 5)}


GRID_40 = GridConfig(x_range=(-40.0, 40.0), y_range=(-40.0, 40.0), z_range=(-3.0, 2.0), pillar_size=0.5)
"""A grid over the whole scored area of the end-to-end report, at 0.5 m pillars (160 x 160)."""


def _variant(epochs: int, val_fraction: float | None, rotation: float = 0.0, lr: float = 3e-3,
             regression_weight: float = 0.25, grid: GridConfig | None = None) -> Callable[[], TrainDetectorParams]:
    """The pre-study `tiny` detector with epochs, validation share, rotation, peak learning rate,
    regression loss weight and grid set; val_fraction None: all training drives learn, every 10th frame
    validates."""
    def make() -> TrainDetectorParams:
        augment = BASE_AUGMENT.model_copy(update={"rotation": rotation})
        params = get_preset("tiny", epochs=epochs, augment=augment, lr=lr)
        target = params.model.target.model_copy(update={"regression_weight": regression_weight})
        model = params.model.model_copy(update={"target": target, "grid": grid or params.model.grid})
        params = params.model_copy(update={"model": DetectorConfig.model_validate(model.model_dump())})
        data = DetectorData(val_every=10) if val_fraction is None else DetectorData(val_fraction=val_fraction)
        return params.model_copy(update={"data": data})
    return make


VARIANTS: dict[str, tuple[str, Callable[[], TrainDetectorParams]]] = {
    "base": ("pre-study tiny: 12 epochs, val 0.3, mirror + scale", _variant(12, 0.3)),
    "base-6ep": ("as base, 6 epochs", _variant(6, 0.3)),
    "val20-5ep": ("val 0.2, 5 epochs, mirror + scale", _variant(5, 0.2)),
    "val20-rot45-5ep": ("val 0.2, rotation +-pi/4, 5 epochs", _variant(5, 0.2, math.pi / 4)),
    "val20-5ep-lr6e-3": ("val 0.2, 5 epochs, peak lr 6e-3", _variant(5, 0.2, lr=6e-3)),
    "val20-5ep-reg1": ("val 0.2, 5 epochs, regression weight 1.0 (was 0.25)", _variant(5, 0.2, regression_weight=1.0)),
    "val20-9ep": ("val 0.2, 9 epochs (the base's 1,080 steps)", _variant(9, 0.2)),
    "all-5ep": ("every training drive learns (every 10th frame validates), 5 epochs", _variant(5, None)),
    "grid40-val20-5ep": ("val 0.2, 5 epochs, grid x, y in [-40, 40] m at 0.5 m pillars (160 x 160)",
                         _variant(5, 0.2, grid=GRID_40)),
}


def dataset(root: str, store: ArtifactStore) -> tuple[str, str, list[str], list[str]]:
    """(train subset, choice subset, train names, choice names) of the 6 simulated tiny drives: the
    end-to-end split's training drives, the first of them held out to choose on (the test drive unused)."""
    raw = f"{root}/raw"
    if not os.path.isdir(raw):
        sim = preset_params("tiny", SEED).model_copy(update={"drives": DRIVES})
        run_simulate(sim, raw, n_workers=1, processes=False)
    full = run_ingest(store, IngestParams(source="kitti-raw", path=raw, preset="tiny-32x512", processes=False))
    split_train, _ = split_names(full.read_meta(DatasetMeta).sequence_names, TEST_DRIVES)
    train_names, choice_names = split_names(split_train, CHOICE_DRIVES)
    train = run_subset(store, full.version, train_names, "train").version
    choice = run_subset(store, full.version, choice_names, "choice").version
    return train, choice, train_names, choice_names


def car_ap(store: ArtifactStore, detections: str) -> dict[str, float]:
    """{"<area> bev|3d @<iou>": AP} of Car for both areas."""
    out = {}
    for area_name, area in AREAS.items():
        for row in ap_table(store, [("x", detections)], area):
            if row["category"] == "Car":
                out[f"{area_name} bev @{row['iou']}"] = round(float(row["ap_bev"]), 2)
                out[f"{area_name} 3d @{row['iou']}"] = round(float(row["ap_3d"]), 2)
                out[f"{area_name} true boxes"] = int(row["num_gt"])
    return out


def curve(store: ArtifactStore, model: str) -> list[dict[str, float]]:
    """Epoch, step, train and validation loss of a detector artifact's curve.csv."""
    rows = csv.DictReader(io.StringIO(store.get(model).read_bytes("curve.csv").decode()))
    return [{k: round(float(r[k]), 4) for k in ("epoch", "global_step", "train_loss", "val_loss")} for r in rows]


def run_variant(store: ArtifactStore, name: str, train: str, choice: str) -> dict:
    """Train one variant (timed), detect on the choice drive and score it."""
    description, make = VARIANTS[name]
    params = make()
    load_before = os.getloadavg()[0]
    wall, cpu = time.monotonic(), resource.getrusage(resource.RUSAGE_SELF)
    model = run_train_detector(store, params, train, threads=1).version
    after = resource.getrusage(resource.RUSAGE_SELF)
    wall = time.monotonic() - wall
    cpu_s = (after.ru_utime - cpu.ru_utime) + (after.ru_stime - cpu.ru_stime)
    metrics = store.get(model).read_json("metrics.json")
    detections = run_detect(store, DetectParams(processes=False, device="cpu"), model, choice).version
    result = {
        "description": description, "model": model, "steps": metrics["steps"],
        "train_scans": metrics["train_scans"], "train_sequences": metrics["train_sequences"],
        "train_wall_s": round(wall, 1), "train_cpu_s": round(cpu_s, 1),
        "load_before": load_before, "load_after": os.getloadavg()[0],
        "ap": car_ap(store, detections), "curve": curve(store, model),
        "params": params.optim.model_dump(mode="json") | {"data": params.data.model_dump(mode="json")},
    }
    print(f"{name}: {result['steps']} steps, {wall:.0f} s wall, {cpu_s:.0f} s CPU, load {load_before:.1f}; "
          f"{result['ap']}", flush=True)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--store", default=None, help="keep the data and artifacts here (default: a temporary folder)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {"variants": {}}
    with tempfile.TemporaryDirectory() as scratch:
        root = args.store or scratch
        store = ArtifactStore(f"{root}/store")
        train, choice, train_names, choice_names = dataset(root, store)
        results["conditions"] = {
            "simulate": f"tiny preset, {DRIVES} drives x 60 frames, seed {SEED}; ingest tiny-32x512",
            "split": {"train": train_names, "choice (validation)": choice_names, "test": "not used"},
            "training": "run_train_detector in this process, torch.set_num_threads(1), OMP_NUM_THREADS=1, CPU",
            "areas": {k: {"x": a.x_range, "y": a.y_range, "min_points": a.min_points} for k, a in AREAS.items()},
            "machine": f"{os.cpu_count()} cores, shared (see each variant's load)",
        }
        clustering = run_detect(store, DetectParams(processes=False), "clustering", choice).version
        results["clustering"] = car_ap(store, clustering)
        for name in args.variants:
            results["variants"][name] = run_variant(store, name, train, choice)
            RESULTS.parent.mkdir(parents=True, exist_ok=True)
            RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(json.dumps({k: v["ap"] for k, v in results["variants"].items()}, indent=2))


if __name__ == "__main__":
    main()
