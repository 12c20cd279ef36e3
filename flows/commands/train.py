"""``spf2 train``: SPFNet on a dataset artifact, one process or many (torchrun, DDP), one node or many."""

from __future__ import annotations

from typing import Annotated

import typer

from flows.commands import given, stage_option
from flows.config_options import ConfigFile, Overrides, TrainingSeed, resolve
from stages.core.config import DEFAULT_STORE


def register(app: typer.Typer) -> None:
    @app.command("train")
    def train(
        dataset: str = typer.Option(..., help="Dataset artifact version (or alias) from `spf2 ingest`."),
        preset: str | None = typer.Option(
            None, help="kitti-1s, kitti-3s, nuscenes-1s, nuscenes-3s, tiny, tiny-point (or a --config naming one)."),
        nproc: int = typer.Option(1, help="Training processes on this node (one per GPU on GPU machines)."),
        store: str = typer.Option(DEFAULT_STORE, help="Artifact store root (any fsspec URI)."),
        epochs: int = typer.Option(None, help="Override the preset's number of epochs."),
        batch_size: int = typer.Option(None, help="Override the preset's global batch size."),
        threads: int = typer.Option(None, help="Torch threads per process (default: torch's choice)."),
        nnodes: Annotated[int | None, stage_option("Nodes in a multi-node run (run the same command on each).")] = None,
        node_rank: Annotated[int | None, stage_option("This node's rank; node 0 publishes the artifact.")] = None,
        master_addr: Annotated[str | None, stage_option("Address of node 0 (multi-node).")] = None,
        master_port: Annotated[int | None, stage_option("Rendezvous port on node 0 (multi-node).")] = None,
        seed: TrainingSeed = None,
        config: ConfigFile = None,
        overrides: Overrides = None,
    ) -> None:
        """Train SPFNet; resumes from the last checkpoint after a crash. Last line: the model artifact version."""
        from schemas.meta import ModelMeta
        from stages.core.store import ArtifactStore
        from stages.spfnet.train import NodeLaunch, run_train

        flags = {"--epochs": ("optim.epochs", epochs), "--batch-size": ("optim.batch_size", batch_size),
                 "--seed": ("optim.seed", seed)}
        _, params = resolve("train", preset, config, overrides, flags)
        node = NodeLaunch(**given(nnodes=nnodes, node_rank=node_rank, master_addr=master_addr, master_port=master_port))
        model = run_train(ArtifactStore(store), params, dataset, nproc=nproc, node=node, threads=threads)
        meta = model.read_meta(ModelMeta)
        typer.echo(f"validation CD {meta.val_cd:.4f} m^2 (Identity {meta.identity_val_cd:.4f} m^2)")
        typer.echo(model.version)
