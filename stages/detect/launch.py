"""Entry point of one torchrun detector-training process: ``python -m stages.detect.launch``."""

from __future__ import annotations

from stages.core.processes import die_with_parent
from stages.core.store import ArtifactStore
from stages.core.training.launch import parse_process_args, read_json_model
from stages.detect.config import TrainingJob
from stages.detect.trainer import train_worker


def main(argv: list[str] | None = None) -> None:
    """Parse the arguments `train.launch_job` passes and run `train_worker` in this process
    (which dies with torchrun, its parent)."""
    die_with_parent()
    args = parse_process_args(
        "one detector training process (started by torchrun)", argv, job="JSON file of the TrainingJob"
    )
    job = read_json_model(args.job, TrainingJob)
    train_worker(ArtifactStore(args.store), job, args.workdir, args.threads)


if __name__ == "__main__":
    main()
