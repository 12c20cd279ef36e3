"""SPFNet training throughput and peak memory at the `tiny` and paper (`kitti-1s`) presets.

Each (preset, device) case runs in its own subprocess (so peak RSS belongs to that case) on a
synthetic dataset of the preset's range-map size (`stages.spfnet.synthetic`). It times full
optimiser steps (forward, Chamfer + L1 + BCE objective, backward, Adam) and, as the baseline in
the same run, the network alone (forward + backward of a plain L1 objective on the same batch), so
the ratio shows what the exact KD-tree Chamfer term costs. Output: JSON on stdout and in
benchmarks/results/train.json.

    python benchmarks/train.py [--threads 2] [--steps 3] [--paper-batch 2]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "train.json")


def run_case(preset: str, device: str, batch: int, steps: int, threads: int) -> dict:
    """Time `steps` training steps of `preset` on `device` (inside this process)."""
    import torch

    from stages.core.store import ArtifactStore
    from stages.geometry.rangemap import get_preset as range_preset
    from stages.spfnet.distributed import ProcessContext
    from stages.spfnet.presets import get_preset
    from stages.spfnet.synthetic import SyntheticParams, make_synthetic_dataset
    from stages.spfnet.trainer import TrainingRun, _tensor_batch

    torch.set_num_threads(threads)
    params = get_preset(preset, batch_size=batch)
    spec = range_preset("tiny-32x512" if params.model.height == 32 else "paper-120x1024")
    frames = params.window.past + params.window.future + batch
    store = ArtifactStore(tempfile.mkdtemp(prefix="spf2-bench-"))
    dataset = make_synthetic_dataset(store, SyntheticParams(range_spec=spec, sequences=2, frames=frames))
    ctx = ProcessContext(0, 1, 0, torch.device(device))
    run = TrainingRun(store, dataset.version, params, tempfile.mkdtemp(), ctx)
    indices = list(range(batch))
    run.step(indices)  # warm-up
    if device == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    started = time.perf_counter()
    for _ in range(steps):
        run.step(indices)
    if device == "cuda":
        torch.cuda.synchronize()
    step_s = (time.perf_counter() - started) / steps
    tb = _tensor_batch(run.train_set.batch(indices, params.model), ctx.device)
    started = time.perf_counter()
    for _ in range(steps):
        with run._autocast():
            pred, logits = run.model(tb["past_range"], params.window.future)
        ((pred.float() - tb["future_range"]).abs().mean() + logits.float().mean()).backward()
    if device == "cuda":
        torch.cuda.synchronize()
    network_s = (time.perf_counter() - started) / steps
    result = {
        "preset": preset, "device": device, "batch": batch, "threads": threads,
        "past": params.window.past, "future": params.window.future,
        "range_map": [params.model.height, params.model.width],
        "step_s": step_s, "samples_per_s": batch / step_s,
        "network_only_step_s": network_s, "full_over_network_only": step_s / network_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }
    if device == "cuda":
        result["peak_gpu_mb"] = torch.cuda.max_memory_allocated() / 2**20
        result["gpu"] = torch.cuda.get_device_name()
        result["amp"] = str(run.amp_dtype)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--paper-batch", type=int, default=2, help="paper-preset batch on CPU (16 on GPU)")
    parser.add_argument("--case", nargs=3, metavar=("PRESET", "DEVICE", "BATCH"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        preset, device, batch = args.case
        print(json.dumps(run_case(preset, device, int(batch), args.steps, args.threads)))
        return
    import torch

    cases = [("tiny", "cpu", 8), ("kitti-1s", "cpu", args.paper_batch)]
    if torch.cuda.is_available():
        cases += [("tiny", "cuda", 8), ("kitti-1s", "cuda", 16)]
    results = []
    for preset, device, batch in cases:
        command = [sys.executable, __file__, "--case", preset, device, str(batch),
                   "--steps", str(args.steps), "--threads", str(args.threads)]
        out = subprocess.run(command, check=True, capture_output=True, text=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
        print(json.dumps(results[-1]), file=sys.stderr)
    report = {"benchmark": "spfnet-train", "cases": results}
    os.makedirs(os.path.dirname(RESULTS), exist_ok=True)
    with open(RESULTS, "w") as f:
        json.dump(report, f, indent=2)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
