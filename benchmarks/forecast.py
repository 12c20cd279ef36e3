"""Benchmark of batch forecasting: windows per second of the SPFNet forecast stage and the baselines.

On 2 simulated drives (``_data.py``: the ``tiny`` sensor) at the ``tiny`` preset (32 x 512 range maps,
M = N = 5), times the whole forecast stage (shard planning, reading, batched inference, writing the
sharded table) with batch size 16 against batch size 1 in the same run, on CPU and, when there is
one, on GPU; and the Identity, GT-Ego and Align-ICP baseline stages on the same windows. The model
is randomly initialised: weights do not change the cost. ``--paper`` adds the paper preset
(120 x 1024, M = N = 10, drives of the HDL-64E ``kitti-like`` sensor). Writes JSON to stdout and to benchmarks/results/forecast.json.

    python benchmarks/forecast.py [--threads 2] [--frames 40] [--paper]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
import uuid
from pathlib import Path

import torch
from _data import simulated_dataset

from schemas.meta import DatasetMeta, ForecastsMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.baselines.stage import BaselineParams, run_baseline
from stages.core.store import Artifact, ArtifactStore
from stages.spfnet.checkpoint import publish_untrained
from stages.spfnet.config import TrainParams
from stages.spfnet.presets import get_preset as train_preset
from stages.spfnet.stage import ScanForecastParams, run_forecast

RESULTS = Path(__file__).resolve().parent / "results" / "forecast.json"


def model_artifact(store: ArtifactStore, params: TrainParams, spec: RangeMapSpec) -> Artifact:
    """A randomly initialised SPFNet published with the train stage's layout."""
    return publish_untrained(store, params, spec, "bench")


def timed(run) -> tuple[float, Artifact]:
    start = time.perf_counter()
    artifact = run()
    return time.perf_counter() - start, artifact


def forecast_rate(store: ArtifactStore, model: str, dataset: str, batch: int, device: str) -> dict:
    """Windows/s of one forecast stage run (a fresh label forces a cache miss)."""
    params = ScanForecastParams(batch_size=batch, device=device, processes=False, workers=1,
                                label=f"bench-{uuid.uuid4().hex[:6]}")
    seconds, artifact = timed(lambda: run_forecast(store, params, model, dataset))
    windows = artifact.read_meta(ForecastsMeta).windows
    return {"batch_size": batch, "device": device, "windows": windows, "seconds": seconds,
            "windows_per_s": windows / seconds}


def baseline_rate(store: ArtifactStore, method: str, dataset: str, past: int, future: int) -> dict:
    params = BaselineParams(method=method, past=past, future=future, processes=False, workers=1)
    seconds, artifact = timed(lambda: run_baseline(store, params, dataset))
    windows = artifact.read_meta(ForecastsMeta).windows
    return {"method": method, "windows": windows, "seconds": seconds, "windows_per_s": windows / seconds}


def preset_results(store: ArtifactStore, raw: str, preset: str, range_preset: str, frames: int,
                   baselines: bool) -> dict:
    params = train_preset(preset)
    dataset = simulated_dataset(store, raw, range_preset, drives=2, frames=frames)
    spec = dataset.read_meta(DatasetMeta).range_spec
    model = model_artifact(store, params, spec).version
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    runs = [forecast_rate(store, model, dataset.version, batch, device) for device in devices for batch in (1, 16)]
    result = {"preset": preset, "range_map": range_preset, "frames_per_sequence": frames, "forecast": runs}
    for device in devices:
        one, sixteen = (r["windows_per_s"] for r in runs if r["device"] == device)
        result[f"batch16_vs_batch1_speedup_{device}"] = sixteen / one
    if baselines:
        window = params.window
        result["baselines"] = [baseline_rate(store, m, dataset.version, window.past, window.future)
                               for m in ("identity", "gt-ego", "align-icp")]
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--frames", type=int, default=40)
    parser.add_argument("--paper", action="store_true", help="also the paper preset (slow on CPU)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as root:
        store = ArtifactStore(f"{root}/store")
        presets = [preset_results(store, f"{root}/raw-tiny", "tiny", "tiny-32x512", args.frames, baselines=True)]
        if args.paper:
            presets.append(preset_results(store, f"{root}/raw-kitti", "kitti-1s", "paper-120x1024", 25, baselines=False))
    result = {
        "benchmark": "forecast",
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "threads": args.threads,
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
        "presets": presets,
    }
    text = json.dumps(result, indent=2)
    print(text)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(text + "\n")


if __name__ == "__main__":
    main()
