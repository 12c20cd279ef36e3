"""The train stage end to end on ray-cast toy drives (tests/scan_world.py): artifact, cache hit, DDP
equivalence, crash + resume."""

import os
import subprocess
import sys

import pytest
import torch
from scan_world import make_dataset, make_sequence
from training_crash import REPO, assert_same_weights, kill_at_checkpoint, result_weights
from typer.testing import CliRunner

from schemas.meta import ModelMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.core.training.checkpoint import CHECKPOINT_NAME, load_checkpoint
from stages.geometry.rangemap import get_preset as get_range_preset
from stages.spfnet.checkpoint import load_trained_model
from stages.spfnet.config import ModelConfig, TrainParams, WindowConfig
from stages.spfnet.presets import get_preset
from stages.spfnet.train import NodeLaunch, _torchrun_command, run_train
from stages.spfnet.trainer import RESULT_DIR, train_worker

MICRO_SPEC = RangeMapSpec(name="micro-16x128", height=16, width=128, elev_min_deg=-25.0, elev_max_deg=3.0)
MICRO_MODEL = ModelConfig(
    channels=(4, 8, 8, 16, 16, 32, 32, 32),
    strides=((2, 2), (1, 2), (1, 2), (2, 2), (2, 2), (2, 2), (1, 2), (1, 1)),
    feature_dim=64,
)


def small_params(epochs: int, batch_size: int = 4, every: int = 50, mask_threshold: float = 0.5) -> TrainParams:
    """A micro network on 16 x 128 range maps and 2 + 2 frame windows, half the sequences for validation."""
    params = get_preset(
        "tiny", epochs=epochs, batch_size=batch_size, checkpoint_every_steps=every, mask_threshold=mask_threshold
    )
    window = WindowConfig(past=2, future=2, val_fraction=0.5)
    return params.model_copy(update={"preset": "micro", "model": MICRO_MODEL, "window": window})


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> ArtifactStore:
    return ArtifactStore(str(tmp_path_factory.mktemp("store")))


def toy_dataset(store: ArtifactStore, spec: RangeMapSpec, frames: int, seed: int) -> str:
    """2 drives of `frames` scans down the toy street, at 6 and 10 m/s (a car ahead moving at 3 m/s)."""
    drives = [make_sequence(store, spec, f"toy_{seed}_{i}", frames=frames, speed=speed, object_speed=3.0, seed=seed + i)
              for i, speed in enumerate((6.0, 10.0))]
    return make_dataset(store, spec, drives).version


@pytest.fixture(scope="module")
def one_step_dataset(store: ArtifactStore) -> str:
    """2 sequences of 7 frames: 4 windows of 2 + 2 each, so one epoch of batch 4 is one step."""
    return toy_dataset(store, MICRO_SPEC, frames=7, seed=1)


@pytest.fixture(scope="module")
def dataset(store: ArtifactStore) -> str:
    """2 sequences of 19 frames: 16 training windows (4 steps of batch 4)."""
    return toy_dataset(store, MICRO_SPEC, frames=19, seed=2)


def test_train_publishes_model_artifact_and_second_run_is_cache_hit(
    store: ArtifactStore, dataset: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    params = small_params(epochs=2)
    model = run_train(store, params, dataset, threads=1)
    assert set(model.files) >= {"model.pt", "config.json", "curve.csv", "curve.png", "metrics.json"}
    metrics = model.read_json("metrics.json")
    assert len(metrics["val_cd_per_step"]) == 2 and metrics["identity_val_cd"] > 0
    assert metrics["torch_threads"] == 1  # recorded: torch's float results depend on its thread count
    meta = model.read_meta(ModelMeta)
    assert meta.val_cd == metrics["val_cd"] and model.inputs == [dataset]
    assert meta.range_spec == MICRO_SPEC and (meta.past, meta.future, meta.kind) == (2, 2, "range")
    curve = model.read_bytes("curve.csv").decode().splitlines()
    assert curve[0].startswith("epoch,global_step,lr,train_loss") and len(curve) == 3
    assert model.read_bytes("curve.png").startswith(b"\x89PNG")
    assert not os.path.exists(store.scratch_dir("train", model.version) + "/" + CHECKPOINT_NAME)
    trained = load_trained_model(model)
    assert trained.params == params and trained.spec == MICRO_SPEC  # the model's H x W is the dataset's
    with torch.no_grad():
        range_map, _ = trained.model(torch.rand(1, 2, 16, 128) * 30, 2)
    assert range_map.shape == (1, 2, 16, 128)
    # the rerun is a cache hit: no training is launched and the artifact is the same one
    # (what a cache hit costs in seconds is measured by benchmarks/cache_hits.py, not here)
    def no_training(*args, **kwargs):
        raise AssertionError("a cache hit launched training")

    monkeypatch.setattr("stages.spfnet.train._launch", no_training)
    before = [(a.version, a.manifest.created) for a in store.ls("train")]
    again = run_train(store, params, dataset, threads=1)
    assert again.version == model.version and again.manifest.created == model.manifest.created
    assert [(a.version, a.manifest.created) for a in store.ls("train")] == before


def test_two_gloo_processes_match_one_process_on_the_same_global_batch(
    store: ArtifactStore, one_step_dataset: str, tmp_path: str
) -> None:
    # a low mask threshold keeps every pixel in the predicted clouds: at initialisation many mask logits
    # sit near 0, where rounding-level differences would flip pixels in or out of the Chamfer term
    params = small_params(epochs=1, mask_threshold=0.01)
    single, double = str(tmp_path / "one"), str(tmp_path / "two")
    os.makedirs(single), os.makedirs(double)
    train_worker(store, one_step_dataset, params, single, threads=1)
    params_file = os.path.join(double, "params.json")
    with open(params_file, "w") as f:
        f.write(params.model_dump_json())
    command = _torchrun_command(store, one_step_dataset, params_file, double, 2, NodeLaunch(), threads=1)
    subprocess.run(command, check=True, cwd=REPO, capture_output=True)
    one, two = load_checkpoint(single), load_checkpoint(double)
    assert one["position"] == two["position"] == (1, 0, 1)
    assert two["world"] == 2
    for index, state in one["optimizer"]["state"].items():
        # Adam's first moment after one step is (1 - beta1) * gradient. At initialisation the predicted
        # points are clustered, so float32 rounding of the batch statistics (summed in another order)
        # flips some nearest-neighbour pairs of the Chamfer term, and batch norm amplifies that
        # upstream; relative gradient errors of ~1e-2 are that, not a DDP error (the float64 test in
        # test_spfnet_distributed.py checks the DDP and batch-norm arithmetic exactly).
        grad_one, grad_two = state["exp_avg"], two["optimizer"]["state"][index]["exp_avg"]
        assert ((grad_one - grad_two).norm() / grad_one.norm()).item() < 5e-2, f"gradient {index}"
    # Adam's first step moves each weight by about lr * sign(gradient); weights whose gradient is near
    # zero may flip sign, so: within one lr step everywhere, identical for almost all weights.
    diffs = torch.cat([(v.double() - two["model"][k].double()).abs().flatten() for k, v in one["model"].items()
                       if v.is_floating_point()])
    assert diffs.max().item() <= 2.01 * params.optim.lr
    assert (diffs > 1e-6).double().mean().item() < 0.05

def test_killed_mid_epoch_resumes_to_the_same_final_weights(
    store: ArtifactStore, dataset: str, tmp_path: str
) -> None:
    params = small_params(epochs=2, every=1)
    straight, crashed = str(tmp_path / "straight"), str(tmp_path / "crashed")
    os.makedirs(straight), os.makedirs(crashed)
    params_file = os.path.join(crashed, "params.json")
    with open(params_file, "w") as f:
        f.write(params.model_dump_json())
    command = [sys.executable, "-m", "stages.spfnet.launch", "--store", store.uri, "--dataset", dataset,
               "--params", params_file, "--workdir", crashed, "--threads", "1"]
    position = kill_at_checkpoint(command, crashed, lambda position: position[1] > 0, timeout=90.0)
    assert position[1] > 0  # killed inside an epoch, after at least one step of it
    assert not os.path.exists(os.path.join(crashed, RESULT_DIR))
    train_worker(store, dataset, params, crashed, threads=1)  # resumes
    train_worker(store, dataset, params, straight, threads=1)
    assert_same_weights(result_weights(crashed, RESULT_DIR), result_weights(straight, RESULT_DIR))


def test_training_errors_name_the_problem(store: ArtifactStore, dataset: str, one_step_dataset: str) -> None:
    with pytest.raises(InputError, match="fewer than one batch"):
        run_train(store, small_params(epochs=1, batch_size=8), one_step_dataset, threads=1)
    with pytest.raises(InputError, match="not divisible"):
        run_train(store, small_params(epochs=1, batch_size=3), dataset, nproc=2)
    with pytest.raises(InputError, match="unknown training preset 'nope'"):
        get_preset("nope")


def test_cli_prints_model_version_last(store: ArtifactStore) -> None:
    import typer

    from flows.commands import train as train_command

    app = typer.Typer()
    train_command.register(app)

    @app.callback()
    def _root() -> None: ...

    # tiny windows are 5 + 5 frames: 2 sequences of 11 frames give 2 windows each
    dataset = toy_dataset(store, get_range_preset("tiny-32x512"), frames=11, seed=3)
    arguments = ["train", "--dataset", dataset, "--preset", "tiny", "--store", store.uri, "--epochs", "1",
                 "--threads", "1"]
    result = CliRunner().invoke(app, [*arguments, "--batch-size", "2"])
    assert result.exit_code == 0, result.output
    model = store.get(result.output.strip().splitlines()[-1])
    assert model.stage == "train" and model.read_meta(ModelMeta).preset == "tiny" and model.params["optim"]["batch_size"] == 2
    failed = CliRunner().invoke(app, arguments)  # batch 8 > 2 training windows
    assert isinstance(failed.exception, InputError) and "fewer than one batch" in str(failed.exception)


def test_in_memory_sequences_train_exactly_like_streamed_ones(store: ArtifactStore, dataset: str, tmp_path) -> None:
    """`TrainingRun(open_sequences=read_sequence_arrays)` (the memory benchmark's baseline) takes the same
    steps as the default streaming loader: same windows, same logged objective and terms."""
    from stages.core.training.distributed import ProcessContext
    from stages.spfnet.data import read_sequence_arrays
    from stages.spfnet.trainer import TrainingRun

    ctx = ProcessContext(0, 1, 0, torch.device("cpu"))
    streamed = TrainingRun(store, dataset, small_params(1), str(tmp_path / "a"), ctx)
    in_memory = TrainingRun(store, dataset, small_params(1), str(tmp_path / "b"), ctx, read_sequence_arrays)
    assert streamed.train_set.windows == in_memory.train_set.windows
    for indices in ([0, 5, 9, 2], [3, 1, 15, 7]):
        torch.testing.assert_close(torch.from_numpy(in_memory.step(indices)), torch.from_numpy(streamed.step(indices)),
                                   rtol=0, atol=0)
