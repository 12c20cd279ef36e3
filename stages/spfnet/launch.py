"""Entry point of one torchrun training process: ``python -m stages.spfnet.launch``.

`run_train` starts it under torchrun; on a cluster, run the same `spf2 train` command on every node
(with --nnodes/--node-rank/--master-addr) and torchrun starts this module in each process.
"""

from __future__ import annotations

from stages.core.processes import die_with_parent
from stages.core.store import ArtifactStore
from stages.core.training.launch import parse_process_args, read_json_model
from stages.spfnet.config import TrainParams
from stages.spfnet.trainer import train_worker


def main(argv: list[str] | None = None) -> None:
    """Parse the arguments `run_train` passes and run `train_worker` in this process
    (which dies with torchrun, its parent)."""
    die_with_parent()
    args = parse_process_args(
        "one SPFNet training process (started by torchrun)", argv,
        dataset="dataset artifact version", params="JSON file of the TrainParams",
    )
    params = read_json_model(args.params, TrainParams)
    train_worker(ArtifactStore(args.store), args.dataset, params, args.workdir, args.threads)


if __name__ == "__main__":
    main()
