"""``spf2 detect`` (a detector on a folder of scans, or on an artifact's scans), ``spf2 train-detector``
and ``spf2 finetune-detector`` (in the style of ``spf2 train``: one process or many under torchrun)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from flows.commands import given, stage_option
from flows.config_options import ConfigFile, Overrides, TrainingSeed, resolve
from schemas.meta import DetectorModelMeta
from stages.core.config import DEFAULT_MAX_RANGE_M, DEFAULT_STORE
from stages.core.errors import InputError
from stages.detect.config import FinetuneParams

FORMATS = ("kitti-object", "parquet")
Store = Annotated[str, typer.Option(help="Artifact store root (any fsspec URI).")]


def register(app: typer.Typer) -> None:
    """Add the ``detect``, ``train-detector`` and ``finetune-detector`` commands to ``app``."""

    @app.command("detect")
    def detect(
        model: Annotated[str, typer.Option(help="Detector artifact version / alias, or `clustering`.")],
        out: Annotated[Path | None, typer.Option(help="Output folder (with --scans).")] = None,
        scans: Annotated[Path | None, typer.Option(help="Folder of .bin/.pcd/.ply scans.")] = None,
        artifact: Annotated[str | None, typer.Option(
            help="Instead of --scans: a dataset (real scans) or forecasts artifact; writes a detections artifact.")] = None,
        format: Annotated[str | None, typer.Option(
            "--format", help="kitti-object (needs --calib) or parquet; default kitti-object with --calib.")] = None,
        calib: Annotated[Path | None, typer.Option(
            help="KITTI calib (object/tracking file, or raw calib_velo_to_cam.txt beside calib_cam_to_cam.txt).")] = None,
        batch_size: Annotated[int, typer.Option(help="Scans per forward pass of a learned detector (>= 1).")] = 4,
        plot: Annotated[bool, typer.Option(help="With --scans: also a bird's-eye-view PNG per scan.")] = False,
        max_range: Annotated[float | None, typer.Option(
            help=f"With --scans: refuse a scan with a point farther than this (m; default {DEFAULT_MAX_RANGE_M:g}).")] = None,
        dask_address: Annotated[str | None, typer.Option(
            help="With --artifact: Dask scheduler address; default a LocalCluster.")] = None,
        store: Store = DEFAULT_STORE,
    ) -> None:
        """Detect objects. With --scans: one KITTI label file per scan (camera frame) or detections.parquet
        (Velodyne frame) in --out, outside the store. With --artifact: the last line is the detections
        artifact version."""
        from stages.core.store import ArtifactStore
        from stages.detect.stage import DetectParams

        params = DetectParams(batch_size=batch_size, **given(dask_address=dask_address))
        if (scans is None) == (artifact is None):
            raise InputError("give exactly one of --scans DIR (with --out) or --artifact VERSION")
        if scans is not None and dask_address is not None:
            raise InputError("--dask-address: only used with --artifact (--scans runs in this process)")
        if artifact is not None:
            from stages.detect.stage import run_detect

            folder_only = {"--out": out, "--format": format, "--calib": calib, "--plot": plot, "--max-range": max_range}
            given_options = [name for name, value in folder_only.items() if value is not None and value is not False]
            if given_options:
                raise InputError(f"{', '.join(given_options)}: only used with --scans "
                                 "(--artifact writes a detections artifact)")
            result = run_detect(ArtifactStore(store), params, model, artifact)
            from schemas.meta import DetectionsMeta

            meta = result.read_meta(DetectionsMeta)
            typer.echo(f"{meta.rows} boxes found by {meta.detector}")
            typer.echo(result.version)
            return
        chosen = format or ("kitti-object" if calib is not None else "parquet")
        if chosen not in FORMATS:
            raise InputError(f"--format must be one of {', '.join(FORMATS)}, got {chosen!r}")
        if chosen == "kitti-object" and calib is None:
            raise InputError("--format kitti-object needs --calib FILE (the camera frame comes from it)")
        if chosen == "parquet" and calib is not None:
            raise InputError("--calib is only used by --format kitti-object")
        if out is None:
            raise InputError("--scans needs --out DIR")
        max_range_m = DEFAULT_MAX_RANGE_M if max_range is None else max_range
        if not max_range_m > 0:
            raise InputError(f"--max-range must be a positive number of metres, got {max_range_m:g}")
        from flows.detect_folder import detect_folder

        written = detect_folder(ArtifactStore(store), model, scans, out, calib, params.batch_size, plot, max_range_m)
        typer.echo(f"wrote {len(written)} files to {out}")

    @app.command("train-detector")
    def train_detector(
        dataset: Annotated[str, typer.Option(help="Dataset artifact version (or alias) with boxes.")],
        preset: Annotated[str | None, typer.Option(help="tiny or kitti (or a --config naming one).")] = None,
        nproc: Annotated[int, typer.Option(help="Training processes on this node (one per GPU).")] = 1,
        epochs: Annotated[int | None, typer.Option(help="Override the preset's epochs.")] = None,
        batch_size: Annotated[int | None, typer.Option(help="Override the preset's global batch size.")] = None,
        lr: Annotated[float | None, typer.Option(help="Override the preset's peak learning rate.")] = None,
        threads: Annotated[int | None, typer.Option(help="Torch threads per process.")] = None,
        nnodes: Annotated[int | None, stage_option("Nodes in a multi-node run (same command on each).")] = None,
        node_rank: Annotated[int | None, stage_option("This node's rank; node 0 publishes.")] = None,
        master_addr: Annotated[str | None, stage_option("Address of node 0.")] = None,
        master_port: Annotated[int | None, stage_option("Rendezvous port on node 0.")] = None,
        seed: TrainingSeed = None,
        config: ConfigFile = None,
        overrides: Overrides = None,
        store: Store = DEFAULT_STORE,
    ) -> None:
        """Train the pillar detector; resumes after a crash. Last line: the detector artifact version."""
        from stages.core.store import ArtifactStore
        from stages.core.training.launch import NodeLaunch
        from stages.detect.train import run_train_detector

        flags = {"--epochs": ("optim.epochs", epochs), "--batch-size": ("optim.batch_size", batch_size),
                 "--lr": ("optim.lr", lr), "--seed": ("optim.seed", seed)}
        _, params = resolve("detector", preset, config, overrides, flags)
        node = NodeLaunch(**given(nnodes=nnodes, node_rank=node_rank, master_addr=master_addr, master_port=master_port))
        model = run_train_detector(ArtifactStore(store), params, dataset, nproc=nproc, node=node, threads=threads)
        metrics = model.read_meta(DetectorModelMeta).metrics
        typer.echo(f"validation loss {metrics['val_loss']:.4f} ({metrics['val_scans']:.0f} scans)")
        typer.echo(model.version)

    @app.command("finetune-detector")
    def finetune_detector(
        model: Annotated[str, typer.Option(help="train-detector artifact version or alias.")],
        forecasts: Annotated[str, typer.Option(help="Forecasts artifact of the detector's training drives.")],
        epochs: Annotated[int, typer.Option(help="Epochs over the forecast scans.")] = FinetuneParams().epochs,
        lr: Annotated[float, typer.Option(help="Peak learning rate.")] = FinetuneParams().lr,
        batch_size: Annotated[int, typer.Option(help="Global batch size.")] = FinetuneParams().batch_size,
        step: Annotated[list[int] | None, typer.Option(help="Forecast steps k to use (repeat; default all).")] = None,
        origin_stride: Annotated[int, typer.Option(help="Use every n-th forecast origin.")] = FinetuneParams().origin_stride,
        seed: Annotated[int | None, stage_option("Seed of the validation split, shuffling and augmentations.")] = None,
        nproc: Annotated[int, typer.Option(help="Training processes on this node.")] = 1,
        threads: Annotated[int | None, typer.Option(help="Torch threads per process.")] = None,
        store: Store = DEFAULT_STORE,
    ) -> None:
        """Fine-tune a detector on forecast scans paired with the true boxes of their frames. Last line:
        the fine-tuned detector artifact version."""
        from stages.core.store import ArtifactStore
        from stages.detect.train import run_finetune_detector

        params = FinetuneParams(epochs=epochs, lr=lr, batch_size=batch_size,
                                steps=tuple(step) if step else None, origin_stride=origin_stride, **given(seed=seed))
        tuned = run_finetune_detector(ArtifactStore(store), params, model, forecasts, nproc=nproc, threads=threads)
        metrics = tuned.read_meta(DetectorModelMeta).metrics
        typer.echo(f"validation loss {metrics['val_loss']:.4f} ({metrics['val_scans']:.0f} forecast scans)")
        typer.echo(tuned.version)
