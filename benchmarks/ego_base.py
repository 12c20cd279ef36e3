"""Which base should the `bench` ego-residual SPFNet start from? `warp`, `warp-fill` and `warp-fill-ground`, each
with point-to-point ICP or (suffix `@plane`) point-to-plane ICP for the ego motion, chosen on validation drives
(never the test drives), by CD and EMD, untrained and after a short training (`--steps 0`: untrained only).

Data: `bench-world` drives `--first`..`--first + --drives - 1` (seed 0; `bench`'s test drives are 1-4, so the
default 5.. are drives of its training pool), ingested with `tiny-32x512`; SPFNet's own split holds 20% of
them out for validation (seed 0). Model and window: `bench-ego-residual` (M = N = 10, batch 8, Adam lr 1e-3
constant), its `ego_base` set to each candidate; `--steps` optimiser steps each, the same sampler order.
Both are scored on every validation window (stride 2) before training (the model is then exactly its base)
and after: the trainer's validation CD (mean form, m^2) beside Identity's, and EMD (m) (Identity's once) on
`--emd-points` subsamples with the project's protocol (stages/geometry/emd.py; seed per window and step), truth the raw
future scans. Baseline in the same run: the plain `warp` base, the current default of ModelConfig.

    python benchmarks/ego_base.py [--drives 8] [--first 5] [--steps 120] [--emd-points 1024] [--lr 1e-3]
                                  [--bases warp,warp-fill,warp-fill-ground@plane] [--store DIR]

Writes benchmarks/results/ego_base_lr<lr>.json (and prints it).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from stages.core.store import ArtifactStore
from stages.core.training.distributed import ProcessContext
from stages.geometry.emd import emd
from stages.ingest.stage import IngestParams, run_ingest
from stages.simulate.config import preset_params
from stages.simulate.writer import existing_drive_numbers, prepare_root, simulate_and_write_drive
from stages.spfnet.presets import get_preset
from stages.spfnet.trainer import TrainingRun, _tensor_batch

RESULTS = Path(__file__).parent / "results"
BASES = ("warp", "warp-fill")


def make_dataset(store: ArtifactStore, first: int, drives: int) -> str:
    """Simulate `bench-world` drives first..first+drives-1 (those not yet in the store's raw folder) and ingest
    them (a cache hit when the store holds them already); returns the dataset version."""
    raw = Path(store.root) / "_raw"
    params = preset_params("bench-world", 0)
    prepare_root(raw, params)
    for number in sorted(set(range(first, first + drives)) - set(existing_drive_numbers(raw, params.date))):
        simulate_and_write_drive(params, number, raw)
    return run_ingest(store, IngestParams(source="kitti-raw", path=str(raw), preset="tiny-32x512")).version


def training_run(store: ArtifactStore, dataset: str, base: str, lr: float) -> TrainingRun:
    """A TrainingRun of `bench-ego-residual` starting from base `base` (`NAME` or `NAME@plane`: point-to-plane ego
    ICP), at a constant learning rate `lr`."""
    params = get_preset("bench-ego-residual", epochs=10_000, lr=lr)
    name, _, objective = base.partition("@")
    icp = params.model.ego_icp.model_copy(update={"objective": "point-to-plane"} if objective == "plane" else {})
    params = params.model_copy(update={"model": params.model.model_copy(update={"ego_base": name, "ego_icp": icp})})
    return TrainingRun(store, dataset, params, tempfile.mkdtemp(prefix="ego-base-"),
                       ProcessContext(0, 1, 0, torch.device("cpu")))


def validation_emd(run: TrainingRun, n_points: int, identity: bool = False) -> float:
    """Mean EMD (m) over every validation window and step (seed = window * N + step) of the model's forecasts,
    or with ``identity`` of the last past scan repeated."""
    run.model.eval()
    values = []
    for start in range(0, len(run.val_set), 8):
        indices = list(range(start, min(start + 8, len(run.val_set))))
        tb = _tensor_batch(run.val_set.batch(indices, run.params.model), torch.device("cpu"))
        clouds = [p for p in tb["last_points"] for _ in range(run.future)] if identity else run.predicted_clouds(tb)[0]
        for i, (pred, true) in enumerate(zip(clouds, tb["future_points"], strict=True)):
            seed = (start * run.future + i) % (2**31)
            values.append(emd(pred.double().numpy(), true.double().numpy(), n_points, seed))
    return float(np.mean(values))


def scores(run: TrainingRun, n_points: int, identity_emd: bool = False) -> dict:
    """Validation CD of the model, Identity and the base, and the model's validation EMD (and Identity's)."""
    result = run.evaluate(identity=True)
    out = {"val_cd": result["val_cd"], "identity_val_cd": result["identity_val_cd"],
           "base_val_cd": result["ego_base_val_cd"], "val_emd": validation_emd(run, n_points)}
    return out | ({"identity_val_emd": validation_emd(run, n_points, identity=True)} if identity_emd else {})


def train(run: TrainingRun, steps: int) -> float:
    """`steps` optimiser steps in the run's sampler order; returns the wall seconds."""
    started, step, epoch = time.perf_counter(), 0, 0
    while step < steps:
        for _, indices in run.sampler.local_batches(epoch):
            run.step(indices)
            step += 1
            if step >= steps:
                break
        epoch += 1
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drives", type=int, default=8)
    parser.add_argument("--first", type=int, default=5, help="first drive number (bench's test drives are 1-4)")
    parser.add_argument("--steps", type=int, default=120)
    parser.add_argument("--emd-points", type=int, default=1024)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--lr", type=float, default=1e-3, help="constant Adam learning rate (bench's: 1e-3)")
    parser.add_argument("--bases", default=",".join(BASES), help="comma-separated; the ratios need both")
    parser.add_argument("--store", help="an artifact store to reuse (its simulated drives and dataset)")
    args = parser.parse_args()
    if args.first <= 4:
        parser.error("drives 1-4 are bench's test drives: choose on others (--first 5 or later)")
    torch.set_num_threads(args.threads)
    store = ArtifactStore(args.store or tempfile.mkdtemp(prefix="ego-base-store-"))
    started = time.perf_counter()
    dataset = make_dataset(store, args.first, args.drives)
    bases = args.bases.split(",")
    for base in bases:
        name, _, objective = base.partition("@")
        if name not in ("warp", "warp-fill", "warp-fill-ground") or objective not in ("", "plane"):
            parser.error(f"--bases: {base!r} is not warp, warp-fill or warp-fill-ground, optionally with @plane")
    result: dict = {"drives": list(range(args.first, args.first + args.drives)), "steps": args.steps, "lr": args.lr,
                    "emd_points": args.emd_points, "threads": args.threads, "bases": {}}
    for base in bases:
        run = training_run(store, dataset, base, args.lr)
        untrained = scores(run, args.emd_points, identity_emd=base == bases[0])
        print(f"{base} untrained: {untrained}", flush=True)
        wall = train(run, args.steps)
        trained = scores(run, args.emd_points) if args.steps else untrained
        print(f"{base} after {args.steps} steps ({wall:.0f} s): {trained}", flush=True)
        result["bases"][base] = {"untrained": untrained, "trained": trained, "train_wall_s": wall,
                                 "val_windows": len(run.val_set), "train_windows": len(run.train_set)}
    if set(BASES) <= set(bases):
        fill, warp = result["bases"]["warp-fill"], result["bases"]["warp"]
        result["ratios_fill_over_warp"] = {
            stage: {k: fill[stage][k] / warp[stage][k] for k in ("val_cd", "val_emd")} for stage in ("untrained", "trained")
        }
    result["wall_s"] = time.perf_counter() - started
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"ego_base_lr{args.lr:g}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
