"""GPU check of SPFNet at the paper preset: training samples/s, the Chamfer share of a step, peak GPU
memory and forecast windows/s, at batch 16 (one short script, a few minutes on one GPU).

On 2 simulated drives ingested at the preset's range-map size (`_data.py`: the HDL-64E `kitti-like`
sensor for `paper-120x1024`, the `tiny` one for `tiny-32x512`):
- training: `--steps` full optimiser steps (AMP bf16 forward, Chamfer + L1 + BCE, backward, Adam)
  after one warm-up step, timed with device synchronisation;
- Chamfer share: the loss's Chamfer part alone (unprojection, mask selection, the device-side
  nearest-neighbour search both ways, its backward) on the same batch, over the step time;
- peak GPU memory of the training steps (`torch.cuda.max_memory_allocated`);
- forecast: the forecast stage (read shards, batched inference, write the table) at batch 16.
Runs on CPU too as a smoke check (`--device cpu --steps 1 --batch 2`). JSON on stdout and in
benchmarks/results/gpu.json (gpu-cpu.json for a CPU run).

    python benchmarks/gpu.py [--device cuda] [--preset kitti-1s] [--batch 16] [--steps 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import torch
from _data import simulated_dataset

from schemas.meta import ForecastsMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.store import ArtifactStore
from stages.core.training.distributed import ProcessContext
from stages.geometry.distances import chamfer_masked, pad_clouds
from stages.geometry.rangemap import get_preset as range_preset
from stages.geometry.rangemap import unproject_torch
from stages.spfnet.checkpoint import publish_untrained
from stages.spfnet.losses import mask_logit_threshold
from stages.spfnet.presets import get_preset
from stages.spfnet.stage import ScanForecastParams, run_forecast
from stages.spfnet.trainer import TrainingRun, _tensor_batch

RESULTS = Path(__file__).resolve().parent / "results"


def synced(device: torch.device, fn: Callable[[], object]) -> float:
    """Wall seconds of fn() with the device drained before and after."""
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - start


def chamfer_part(run: TrainingRun, tb: dict) -> None:
    """The Chamfer term of the objective and its backward, on predictions of the current model."""
    with torch.no_grad(), run._autocast():
        pred_range, logits = run.model(tb["past_range"], run.future)
    pred_range = pred_range.float().detach().requires_grad_()
    frames, (height, width) = pred_range.shape[0] * pred_range.shape[1], pred_range.shape[-2:]
    xyz = unproject_torch(pred_range.reshape(frames, height, width), run.spec).reshape(frames, -1, 3)
    selected = logits.float().reshape(frames, -1) > mask_logit_threshold(run.params.optim.mask_threshold)
    keep = torch.where(selected.any(1, keepdim=True), selected, tb["future_mask"].reshape(frames, -1))
    true_xyz, true_valid = pad_clouds(tb["future_points"])
    chamfer_masked(xyz, keep, true_xyz, true_valid, run.params.optim.chamfer_reduction, run.workers).sum().backward()


def training(store: ArtifactStore, dataset: str, preset: str, batch: int, steps: int, device: torch.device) -> dict:
    """Samples/s, Chamfer share and peak memory of `steps` training steps."""
    params = get_preset(preset, batch_size=batch)
    run = TrainingRun(store, dataset, params, tempfile.mkdtemp(prefix="spf2-gpu-"), ProcessContext(0, 1, 0, device))
    indices = list(range(batch))
    run.step(indices)  # warm-up (kernels, allocator)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    step_s = synced(device, lambda: [run.step(indices) for _ in range(steps)]) / steps
    peak = torch.cuda.max_memory_allocated() / 2**20 if device.type == "cuda" else None
    tb = _tensor_batch(run.train_set.batch(indices, params.model), device)
    chamfer_part(run, tb)  # warm-up
    chamfer_s = synced(device, lambda: [chamfer_part(run, tb) for _ in range(steps)]) / steps
    return {"preset": preset, "batch": batch, "steps": steps, "step_s": step_s, "samples_per_s": batch / step_s,
            "chamfer_s": chamfer_s, "chamfer_share_of_step": chamfer_s / step_s, "peak_gpu_mb": peak,
            "amp": str(run.amp_dtype)}


def forecasting(store: ArtifactStore, dataset: str, preset: str, spec: RangeMapSpec, batch: int, device: str) -> dict:
    """Windows/s of the forecast stage with a randomly initialised model (weights do not change the cost)."""
    model_version = publish_untrained(store, get_preset(preset), spec, "gpu-bench").version
    forecast = ScanForecastParams(batch_size=batch, device=device, processes=False, workers=1,
                                  label=f"bench-{uuid.uuid4().hex[:6]}")
    start = time.perf_counter()
    artifact = run_forecast(store, forecast, model_version, dataset)
    seconds = time.perf_counter() - start
    windows = artifact.read_meta(ForecastsMeta).windows
    return {"batch": batch, "windows": windows, "seconds": seconds, "windows_per_s": windows / seconds}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    parser.add_argument("--preset", default="kitti-1s")
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (CPU runs)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    params = get_preset(args.preset)
    spec = range_preset("tiny-32x512" if args.preset.startswith("tiny") else "paper-120x1024")
    frames = params.window.past + params.window.future + args.batch
    with tempfile.TemporaryDirectory(prefix="spf2-gpu-") as root:
        store = ArtifactStore(f"{root}/store")
        dataset = simulated_dataset(store, f"{root}/raw", spec.name, drives=2, frames=frames)
        result = {
            "benchmark": "gpu", "host": platform.node(), "device": args.device,
            "gpu": torch.cuda.get_device_name() if device.type == "cuda" else None,
            "torch": torch.__version__, "load_average_1min": os.getloadavg()[0],
            "training": training(store, dataset.version, args.preset, args.batch, args.steps, device),
            "forecast": forecasting(store, dataset.version, args.preset, spec, args.batch, args.device),
        }
    text = json.dumps(result, indent=2)
    print(text)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / ("gpu.json" if device.type == "cuda" else "gpu-cpu.json")).write_text(text + "\n")


if __name__ == "__main__":
    main()
