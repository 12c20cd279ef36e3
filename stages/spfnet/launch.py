"""Entry point of one torchrun training process: ``python -m stages.spfnet.launch``.

`run_train` starts it under torchrun; on a cluster, run the same `spf2 train` command on every node
(with --nnodes/--node-rank/--master-addr) and torchrun starts this module in each process.
"""

from __future__ import annotations

import argparse
import logging

from stages.core.store import ArtifactStore
from stages.spfnet.config import TrainParams
from stages.spfnet.trainer import train_worker


def main(argv: list[str] | None = None) -> None:
    """Parse the arguments `run_train` passes and run `train_worker` in this process."""
    parser = argparse.ArgumentParser(description="one SPFNet training process (started by torchrun)")
    parser.add_argument("--store", required=True, help="artifact store URI seen by every process")
    parser.add_argument("--dataset", required=True, help="dataset artifact version")
    parser.add_argument("--params", required=True, help="JSON file of the TrainParams")
    parser.add_argument("--workdir", required=True, help="checkpoint and result folder (used by rank 0)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads of this process")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    with open(args.params) as f:
        params = TrainParams.model_validate_json(f.read())
    train_worker(ArtifactStore(args.store), args.dataset, params, args.workdir, args.threads)


if __name__ == "__main__":
    main()
