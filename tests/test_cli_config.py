"""``--config FILE`` and ``--set KEY=VALUE`` on the commands with a ``--preset``, ``spf2 presets``, ``--seed``
and ``spf2 --version``: layering order, round trips through the YAML, one-line errors naming file, line and key."""

from __future__ import annotations

import re
import subprocess
from importlib.metadata import version

import pytest
import yaml
from scan_world import make_dataset, make_sequence
from spf2_cli import ROOT, one_line_error, run_spf2
from test_spfnet_train import MICRO_SPEC, small_params

from flows.config_options import KINDS, resolve
from schemas.manifest import canonical_params
from stages.core.config_files import PRESET_KEY, config_yaml, parse_overrides
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.spfnet.presets import PRESETS as TRAIN_PRESETS


def test_every_preset_reads_back_from_its_yaml_unchanged(tmp_path) -> None:
    for kind_name, kind in KINDS.items():
        presets, model = kind.load()
        assert list(presets) == list(kind.preset_names())
        for name, params in presets.items():
            path = tmp_path / f"{kind_name}-{name}.yaml"
            path.write_text(config_yaml(params, name))
            assert resolve(kind_name, None, path, None) == (name, params), (kind_name, name)
            # no layer: the preset's own params, hashed alike, so every existing artifact keeps its version
            assert canonical_params(resolve(kind_name, name, None, None)[1]) == canonical_params(params)
            if PRESET_KEY not in model.model_fields:  # a whole config needs no preset to start from
                whole = yaml.safe_load(path.read_text())
                del whole[PRESET_KEY]
                path.write_text(yaml.safe_dump(whole))
                assert resolve(kind_name, None, path, None) == (None, params), (kind_name, name)


def test_layers_apply_preset_then_file_then_options_then_set(tmp_path) -> None:
    path = tmp_path / "my.yaml"
    path.write_text("preset: tiny\noptim:\n  epochs: 3\n  lr: 0.01\nwindow:\n  past: 2\n")
    flags = {"--epochs": ("optim.epochs", 4), "--seed": ("optim.seed", 7), "--batch-size": ("optim.batch_size", None)}
    name, params = resolve("train", None, path, ["optim.epochs=5", "optim.grad_clip=2", "optim.betas=[0.8, 0.9]"],
                           flags)
    tiny = TRAIN_PRESETS["tiny"]
    assert name == "tiny" and params.preset == "tiny"
    assert params.optim.epochs == 5  # --set beats --epochs beats the file
    assert params.optim.lr == 0.01 and params.optim.seed == 7 and params.optim.grad_clip == 2.0
    assert params.optim.betas == (0.8, 0.9) and params.optim.batch_size == tiny.optim.batch_size
    assert params.window == tiny.window.model_copy(update={"past": 2})  # the file's window merges into the preset's
    assert params.model == tiny.model
    assert resolve("train", "tiny", path, None, flags)[1].optim.epochs == 4  # an option beats the file


def test_set_values_are_yaml_and_keys_dotted() -> None:
    layer = parse_overrides(["optim.lr=1.0e-3", "optim.grad_clip=null", "model.strides=[[2, 2], [1, 2]]", "a.b.c=x"])
    assert layer.values == {"optim": {"lr": 0.001, "grad_clip": None}, "model": {"strides": [[2, 2], [1, 2]]},
                            "a": {"b": {"c": "x"}}}
    assert layer.where[("a", "b", "c")] == "--set a.b.c=x"
    for bad in ("optim.epochs", "=3", "optim..lr=1"):
        with pytest.raises(InputError, match="expected KEY=VALUE"):
            parse_overrides([bad])


def test_a_broken_file_or_no_preset_at_all_is_named(tmp_path) -> None:
    path = tmp_path / "broken.yaml"
    for text, message in (("optim: [1\n", "broken.yaml:2: not valid YAML"),
                          ("optim:\n  lr: 1\noptim: {}\n", r"broken.yaml:3: optim: duplicate key \(first on line 1\)"),
                          ("- 1\n", "broken.yaml:1: a config file is a mapping"),
                          ("preset: [tiny]\n", "broken.yaml:1: preset: expected a preset name")):
        path.write_text(text)
        with pytest.raises(InputError, match=message):
            resolve("train", None, path, None)
    with pytest.raises(InputError, match=r"--preset: give a training preset \(kitti-1s, .*\) or a --config file"):
        resolve("train", None, None, None)
    with pytest.raises(InputError, match="--set preset=x: choose the preset with --preset NAME"):
        resolve("train", "tiny", None, ["preset=x"])


def test_a_file_naming_a_preset_of_its_own_must_hold_a_whole_config(tmp_path) -> None:
    mine = TRAIN_PRESETS["tiny"].model_copy(update={"preset": "my-tiny"})
    path = tmp_path / "mine.yaml"
    path.write_text(config_yaml(mine))
    assert resolve("train", None, path, None) == ("my-tiny", mine)
    path.write_text("preset: tinny\noptim:\n  epochs: 2\n")
    with pytest.raises(InputError, match=r"mine.yaml:1: unknown training preset 'tinny'.*model: missing"):
        resolve("train", None, path, None)


def test_presets_list_and_show_round_trip_through_the_command_line(tmp_path) -> None:
    listed = run_spf2("presets", "list")
    assert listed.returncode == 0, listed.stderr
    lines = {line.split(" ", 1)[0]: line for line in listed.stdout.splitlines()}
    assert set(lines) == set(KINDS) and "tiny-ego" in lines["train"] and "bench-world" in lines["simulate"]
    shown = run_spf2("presets", "show", "train", "tiny", "--set", "optim.epochs=2", "--set", "optim.seed=3")
    assert shown.returncode == 0, shown.stderr
    saved = yaml.safe_load(shown.stdout)
    assert saved["preset"] == "tiny" and saved["optim"]["epochs"] == 2 and saved["optim"]["seed"] == 3
    path = tmp_path / "tiny.yaml"
    path.write_text(shown.stdout)
    again = run_spf2("presets", "show", "train", "--config", path)
    assert again.returncode == 0 and again.stdout == shown.stdout


@pytest.fixture()
def bad_files(tmp_path):
    files = {
        "unknown.yaml": "preset: tiny\noptim:\n  epochz: 3\n",
        "other.yaml": "preset: kitti-like\n",
        "ingest.yaml": "preset: tiny-32x512\nstrictt: true\n",
    }
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    return tmp_path


@pytest.mark.parametrize(("args", "message"), [
    (("train", "--dataset", "x", "--config", "{d}/unknown.yaml"),
     "invalid TrainParams: {d}/unknown.yaml:3: optim.epochz: unknown key (did you mean epochs?)"),
    (("train-detector", "--dataset", "x", "--preset", "tiny", "--set", "optim.lr=fast"),
     "invalid TrainDetectorParams: --set optim.lr=fast: optim.lr: Input should be a valid number"),
    (("simulate", "--out", "{d}/raw", "--preset", "tiny", "--config", "{d}/other.yaml"),
     "{d}/other.yaml:1: preset 'kitti-like' disagrees with --preset 'tiny'"),
    (("ingest", "--source", "folder", "--path", "{d}", "--config", "{d}/ingest.yaml"),
     "{d}/ingest.yaml:2: strictt: unknown key (did you mean strict?)"),
    (("reproduce", "--store", "{d}/store", "--set", "seeds=0"),
     "invalid ReproduceConfig: --set seeds=0: seeds: Input should be greater than or equal to 1 (got 0)"),
])
def test_bad_config_is_one_line_naming_file_line_and_key(bad_files, args, message) -> None:
    line = one_line_error(run_spf2(*(a.format(d=bad_files) for a in args)))
    assert message.format(d=bad_files) in line, line


def test_version_names_the_package_and_its_commit() -> None:
    result = run_spf2("--version")
    assert result.returncode == 0, result.stderr
    match = re.fullmatch(r"spf2 (\S+)(?: \(commit ([0-9a-f]+)(-dirty)?\))?\n", result.stdout)
    assert match and match[1] == version("spf2"), result.stdout
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    if head.returncode == 0:
        assert match[2] and head.stdout.startswith(match[2])


def test_train_takes_a_whole_config_file_a_seed_and_overrides(tmp_path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    drives = [make_sequence(store, MICRO_SPEC, f"cfg_{i}", frames=7, speed=speed, seed=i)
              for i, speed in enumerate((6.0, 10.0))]
    dataset = make_dataset(store, MICRO_SPEC, drives).version
    path = tmp_path / "micro.yaml"
    path.write_text(config_yaml(small_params(epochs=1)))  # preset: micro, a config of its own
    result = run_spf2("train", "--dataset", dataset, "--config", path, "--seed", "3", "--set", "optim.epochs=2",
                      "--store", store.uri, "--threads", "1")
    assert result.returncode == 0, result.stderr
    model = store.get(result.stdout.splitlines()[-1])
    expected = small_params(epochs=2).model_copy(update={"optim": small_params(2).optim.model_copy(update={"seed": 3})})
    assert model.params == canonical_params(expected)
    logs = f"{store.root}/_logs/train/{model.version}"
    assert f"TensorBoard logs: {logs}; watch with `tensorboard --logdir {logs}`" in result.stderr
