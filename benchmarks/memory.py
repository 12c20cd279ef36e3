"""Peak memory and throughput of a training process as the dataset grows: streaming vs in-memory loader.

Simulates `tiny` drives once (the real simulator and ingest stage, KITTI raw layout, `tiny-32x512`
range maps; kept in `--work` for reruns), cuts datasets of the first 2, 4, 8 and 16 drives, and for
each runs one training process per loader, both on this checkout: `TrainingRun` (which opens the
dataset) and `--steps` shuffled training steps of the `tiny` preset (batch 8, 1 thread).

- "streaming": the trainer's loader (Parquet row groups read on demand into a 64 MiB cache, the next
  batch prefetched on a background thread).
- "in-memory": the baseline, every window in memory: the same `TrainingRun` with its sequences read
  whole by the current dataset reader (`stages.spfnet.data.read_sequence_arrays`), each step reading
  its batch from those arrays. The loader this replaced (commit 6b672f8) cannot read datasets written
  with today's typed metadata, so the baseline is rebuilt this way rather than run from that commit.

The two alternate per size, each case in its own process, and the whole sweep repeats `--rounds`
times. One more process, on the largest dataset, checks that the prefetch hides the decoding: the
same steps with each batch decoded before its step, then decoded on the prefetch thread while the
previous step runs (two runs in one process, each with its own cold row-group cache). Reports, per
loader and size, the median over rounds of samples/s and the largest peak RSS (ru_maxrss), every
round's values, and the machine load; writes JSON to stdout and benchmarks/results/memory.json and
the curve to benchmarks/memory.png.

    OMP_NUM_THREADS=1 python benchmarks/memory.py [--drives 2,4,8,16] [--steps 6] [--rounds 1] [--work /tmp/spf2-memory]
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import resource
import statistics
import sys
import time
from pathlib import Path

from _baseline import REPO, run_case_in

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
LOADERS = ("in-memory", "streaming")


def first_batches(sampler, steps: int) -> list[tuple[int, list[int]]]:
    """The first `steps` (step, window indices) of the shuffled epochs 0, 1, ... of `sampler`.

    A small dataset has fewer batches per epoch than `steps` (2 tiny drives: 6 of batch 8), so the
    batches run on into the next epochs: every case times the same number of steps.
    """
    if sampler.steps_per_epoch < 1:
        raise SystemExit("memory.py: the dataset has no full batch; lower --batch")
    batches: list[tuple[int, list[int]]] = []
    epoch = 0
    while len(batches) < steps:
        batches.extend(itertools.islice(sampler.local_batches(epoch), steps - len(batches)))
        epoch += 1
    return batches


def open_run(store_root: str, dataset: str, batch: int, open_sequences):
    """A 1-thread `tiny` TrainingRun on `dataset` whose sequences `open_sequences` opens, and its params."""
    import tempfile

    import torch

    from stages.core.store import ArtifactStore
    from stages.core.training.distributed import ProcessContext
    from stages.spfnet.presets import get_preset
    from stages.spfnet.trainer import TrainingRun

    torch.set_num_threads(1)
    params = get_preset("tiny", batch_size=batch)
    run = TrainingRun(ArtifactStore(store_root), dataset, params, tempfile.mkdtemp(prefix="spf2-mem-"),
                      ProcessContext(0, 1, 0, torch.device("cpu")), open_sequences)
    return run, params


def run_case(store_root: str, dataset: str, steps: int, batch: int, loader: str) -> dict:
    """`steps` shuffled training steps of `tiny` on `dataset`, batches read by `loader` (see the module doc)."""
    from stages.core.training.prefetch import prefetched
    from stages.spfnet.data import read_sequence_arrays
    from stages.spfnet.streaming import stream_sequences

    started = time.perf_counter()
    run, params = open_run(store_root, dataset, batch,
                           read_sequence_arrays if loader == "in-memory" else stream_sequences)
    open_s = time.perf_counter() - started
    batches = first_batches(run.sampler, steps)
    if loader == "in-memory":  # each step reads its batch from the arrays in memory
        items = [(item, None) for item in batches]
    else:
        items = prefetched(batches, lambda item: run.train_set.batch(item[1], params.model))
    started = time.perf_counter()
    for (_, indices), loaded in items:
        run.step(indices, loaded)
    seconds = time.perf_counter() - started
    return {"loader": loader, "train_windows": len(run.train_set), "open_s": open_s, "steps": steps,
            "samples_per_s": steps * batch / seconds,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def median_ms(seconds: list[float]) -> float:
    """Median of `seconds`, in milliseconds."""
    return 1000 * statistics.median(seconds)


def overlap_case(store_root: str, dataset: str, steps: int, batch: int) -> dict:
    """Does decoding the next batch on the prefetch thread slow the step running meanwhile?

    Opens `dataset` twice for streaming (two runs, each with its own row-group cache, both cold) and
    runs the same `steps` batches on each in one process: on the first, each batch is decoded before
    its step; on the second, through the trainer's prefetch. Reports the median decode and step times
    (ms) of the first, the median step time of the second (the next batch decoding alongside), and
    wall ms per step of both.
    """
    from stages.core.training.prefetch import prefetched
    from stages.spfnet.streaming import stream_sequences

    synchronous, params = open_run(store_root, dataset, batch, stream_sequences)
    overlapping, _ = open_run(store_root, dataset, batch, stream_sequences)
    batches = first_batches(synchronous.sampler, steps)
    decode, alone = [], []
    started = time.perf_counter()
    for _, indices in batches:
        tick = time.perf_counter()
        loaded = synchronous.train_set.batch(indices, params.model)
        decode.append(time.perf_counter() - tick)
        tick = time.perf_counter()
        synchronous.step(indices, loaded)
        alone.append(time.perf_counter() - tick)
    sync_wall = time.perf_counter() - started
    alongside = []
    started = time.perf_counter()
    for (_, indices), loaded in prefetched(batches, lambda item: overlapping.train_set.batch(item[1], params.model)):
        tick = time.perf_counter()
        overlapping.step(indices, loaded)
        alongside.append(time.perf_counter() - tick)
    prefetch_wall = time.perf_counter() - started
    return {"loader": "overlap", "steps": steps, "decode_ms": median_ms(decode), "step_alone_ms": median_ms(alone),
            "step_with_decode_alongside_ms": median_ms(alongside),
            "wall_ms_per_step_synchronous": 1000 * sync_wall / steps,
            "wall_ms_per_step_prefetched": 1000 * prefetch_wall / steps}


def make_datasets(work: str, sizes: list[int]) -> tuple[str, dict[int, str]]:
    """(store root, {drives: dataset version}) of the first n simulated tiny drives."""
    from stages.core.store import ArtifactStore
    from stages.ingest.stage import IngestParams, run_ingest, run_subset
    from stages.simulate.config import preset_params
    from stages.simulate.stage import run_simulate

    raw, root = os.path.join(work, "raw"), os.path.join(work, "store")
    run_simulate(preset_params("tiny").model_copy(update={"drives": max(sizes)}), raw, n_workers=2)
    store = ArtifactStore(root)
    full = run_ingest(store, IngestParams(source="kitti-raw", path=raw, preset="tiny-32x512"))
    names = sorted(full.meta["sequence_names"])
    return root, {n: run_subset(store, full.version, names[:n], f"first-{n}").version for n in sizes}


def summarise(runs: list[dict]) -> dict:
    """One case over its rounds: the median samples/s, the largest peak RSS and the (min, max) load."""
    loads = [r["load_average_1min"] for r in runs]
    return {"drives": runs[0]["drives"], "loader": runs[0]["loader"], "train_windows": runs[0]["train_windows"],
            "samples_per_s": statistics.median(r["samples_per_s"] for r in runs),
            "peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
            "load_average_1min_range": [min(loads), max(loads)]}


def curve_png(rows: list[dict], path: Path, rounds: int, steps: int, batch: int) -> None:
    """Peak RSS and samples/s over drives, one line per loader (axes from 0)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (rss, speed) = plt.subplots(1, 2, figsize=(9, 3.5))
    for loader in ("in-memory", "streaming"):
        mine = [r for r in rows if r["loader"] == loader]
        rss.plot([r["drives"] for r in mine], [r["peak_rss_mb"] for r in mine], "o-", label=loader)
        speed.plot([r["drives"] for r in mine], [r["samples_per_s"] for r in mine], "o-", label=loader)
    rss.set(xlabel="tiny drives in the dataset", ylabel="peak RSS per training process (MB)", xscale="log")
    speed.set(xlabel="tiny drives in the dataset", ylabel="training samples/s (1 thread)", xscale="log")
    for ax in (rss, speed):
        ax.set_xticks([r["drives"] for r in rows if r["loader"] == "streaming"], minor=False)
        ax.get_xaxis().set_major_formatter(matplotlib.ticker.ScalarFormatter())
        ax.get_xaxis().set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.legend()
    loads = [load for r in rows for load in r["load_average_1min_range"]]
    fig.suptitle(f"one tiny training process per point, 1 thread, {steps} steps of batch {batch}; samples/s the median and"
                 f" RSS the largest of {rounds} rounds; load {min(loads):.1f}-{max(loads):.1f} on {os.cpu_count()} cores",
                 fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--drives", default="2,4,8,16")
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=1, help="sweeps over all cases, alternating")
    parser.add_argument("--work", default="/tmp/spf2-memory")
    parser.add_argument("--case", nargs=5, metavar=("STORE", "DATASET", "STEPS", "BATCH", "LOADER"),
                        help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        root, dataset, steps, batch, loader = args.case
        case = overlap_case(root, dataset, int(steps), int(batch)) if loader == "overlap" else \
            run_case(root, dataset, int(steps), int(batch), loader)
        print(json.dumps(case))
        return
    sizes = [int(n) for n in args.drives.split(",")]
    root, datasets = make_datasets(args.work, sizes)
    load_start = os.getloadavg()
    runs = []
    for round_ in range(args.rounds):
        for n in sizes:
            for loader in LOADERS:
                row = run_case_in(REPO, __file__, [root, datasets[n], str(args.steps), str(args.batch), loader])
                runs.append({"round": round_, "drives": n, **row, "load_average_1min": os.getloadavg()[0]})
                print(json.dumps(runs[-1]), file=sys.stderr)
    overlap = run_case_in(REPO, __file__, [root, datasets[max(sizes)], str(args.steps), str(args.batch), "overlap"])
    print(json.dumps(overlap), file=sys.stderr)
    rows = [summarise([r for r in runs if r["drives"] == n and r["loader"] == loader])
            for n in sizes for loader in LOADERS]

    def of(loader: str, n: int, key: str) -> float:
        return next(r[key] for r in rows if r["drives"] == n and r["loader"] == loader)

    rss = {loader: [of(loader, n, "peak_rss_mb") for n in sizes] for loader in LOADERS}
    report = {
        "benchmark": "memory", "baseline": "in-memory: every window loaded by read_sequence_arrays (this checkout)",
        "threads": 1, "steps": args.steps, "batch": args.batch, "rounds": args.rounds,
        "load_average_start": load_start, "load_average_end": os.getloadavg(), "rows": rows, "runs": runs,
        "prefetch_overlap": {"drives": max(sizes), **overlap},
        "peak_rss_max_over_min": {loader: max(values) / min(values) for loader, values in rss.items()},
        "peak_rss_streaming_over_in_memory": {n: of("streaming", n, "peak_rss_mb") / of("in-memory", n, "peak_rss_mb")
                                              for n in sizes},
        "throughput_streaming_over_in_memory": {n: of("streaming", n, "samples_per_s") / of("in-memory", n, "samples_per_s")
                                                for n in sizes},
    }
    RESULTS.mkdir(parents=True, exist_ok=True)
    curve_png(rows, HERE / "memory.png", args.rounds, args.steps, args.batch)
    text = json.dumps(report, indent=2)
    (RESULTS / "memory.json").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
