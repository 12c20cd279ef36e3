"""Nothing in a store runs code, and no ref leaves it: planted pickle payloads (as a model, behind a symbolic
link, with a forged manifest), the keyed signature, and refs and aliases that try to leave the root, all
through the real CLI. A payload here would create a marker file; every test asserts it never appears."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path

import pytest
import torch
from scan_world import make_dataset, make_sequence
from spf2_cli import one_line_error, run_spf2

from schemas.manifest import Manifest, manifest_seal
from stages.core.errors import ArtifactError
from stages.core.store import MANIFEST, ArtifactStore
from stages.detect.model import model_payload as detector_payload
from stages.detect.network import PillarDetectorNet
from stages.detect.presets import get_preset as detector_preset
from stages.geometry.rangemap import get_preset
from stages.spfnet.checkpoint import load_trained_model, publish_untrained
from stages.spfnet.presets import get_preset as train_preset
from stages.trajectories.lstm import TrajectoryLSTM, save_model
from stages.trajectories.lstm_config import LSTMConfig
from stages.trajectories.train import MODEL_FILE as FORECASTER_FILE
from stages.trajectories.train import load_forecaster

SPEC = get_preset("tiny-32x512")


class Payload:
    """Unpickling this creates the file ``marker``: the stand-in for an attacker's code."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self) -> tuple:
        return (open, (self.marker, "w"))


def spfnet_model(store: ArtifactStore):
    """A randomly initialised SPFNet `train` artifact with the real `model.pt` layout."""
    params = train_preset("tiny")
    params = params.model_copy(update={"window": params.window.model_copy(update={"past": 3, "future": 2})})
    return publish_untrained(store, params, SPEC, "test-security")


@pytest.fixture()
def world(tmp_path: Path):
    """(store, model artifact, dataset artifact, marker path) in a fresh store."""
    store = ArtifactStore(str(tmp_path / "store"))
    dataset = make_dataset(store, SPEC, [make_sequence(store, SPEC, "a", frames=6, speed=4.0, seed=3)])
    return store, spfnet_model(store), dataset, tmp_path / "PAYLOAD_RAN"


def plant(path: Path, marker: Path) -> None:
    """Replace ``path`` by a torch file whose state dict unpickles to the payload."""
    path.chmod(0o644)
    with open(path, "wb") as f:
        torch.save({"state_dict": Payload(marker), "params": {}, "range_spec": "{}"}, f)


def forge_manifest(folder: Path, name: str) -> None:
    """What an attacker without the key can do: re-hash ``name`` into the manifest and recompute its seal."""
    manifest = Manifest.model_validate_json((folder / MANIFEST).read_bytes())
    data = (folder / name).read_bytes()
    files = [f.model_copy(update={"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()})
             if f.name == name else f for f in manifest.files]
    forged = manifest.model_copy(update={"files": files})
    forged = forged.model_copy(update={"seal": manifest_seal(forged)})
    (folder / MANIFEST).write_text(forged.model_dump_json(indent=2))


def forecast(store: ArtifactStore, model: str, dataset: str, **env: str):
    return run_spf2("forecast", "--model", model, "--dataset", dataset, "--store", store.root,
                    "--no-processes", "--workers", "1", **env)


def test_a_planted_model_is_refused_by_its_manifest_and_never_runs(world) -> None:
    store, model, dataset, marker = world
    plant(Path(model.path) / "model.pt", marker)
    line = one_line_error(forecast(store, model.version, dataset.version))
    assert "model.pt" in line and "does not match its manifest" in line
    assert not marker.exists()
    verify = one_line_error(run_spf2("artifacts", "show", model.version, "--verify", "--store", store.root))
    assert "file model.pt does not match its manifest" in verify


def test_a_forged_manifest_still_cannot_run_code(world) -> None:
    store, model, dataset, marker = world
    plant(Path(model.path) / "model.pt", marker)
    forge_manifest(Path(model.path), "model.pt")
    shown = run_spf2("artifacts", "show", model.version, "--verify", "--store", store.root)
    assert shown.returncode == 0, shown.stderr
    assert "not who wrote the manifest" in shown.stdout  # what --verify proves without a key
    line = one_line_error(forecast(store, model.version, dataset.version))
    assert "model.pt: not a file of tensors and plain values, refusing to load it" in line
    assert not marker.exists()


def test_a_signing_key_refuses_a_manifest_it_did_not_sign(world, tmp_path: Path) -> None:
    store, model, dataset, marker = world
    key = tmp_path / "seal.key"
    key.write_text("k" * 32)
    os.environ["SPF2_SIGNING_KEY_FILE"] = str(key)
    try:
        signed_store = ArtifactStore(store.root)
        signed = signed_store.run_stage("train", "test-signed", train_preset("tiny-point"), [],
                                        lambda w: w.write_bytes("x.bin", b"weights"))
        assert signed.manifest.signature is not None
        assert signed_store.get(signed.version).read_bytes("x.bin") == b"weights"
        assert "signed by key" in signed_store.get(signed.version).verify()
    finally:
        del os.environ["SPF2_SIGNING_KEY_FILE"]
    (Path(signed.path) / "x.bin").write_bytes(b"evil!!!")
    forge_manifest(Path(signed.path), "x.bin")
    line = one_line_error(run_spf2("artifacts", "show", signed.version, "--verify", "--store", store.root,
                                   SPF2_SIGNING_KEY_FILE=str(key)))
    assert "signature does not match its contents" in line
    # an artifact written before the key existed is refused for reading too
    line = one_line_error(forecast(store, model.version, dataset.version, SPF2_SIGNING_KEY_FILE=str(key)))
    assert "_MANIFEST.json: manifest" in line and "refusing to read" in line
    assert not marker.exists()
    inside = Path(store.root) / "key"
    inside.write_text("k" * 32)
    line = one_line_error(run_spf2("artifacts", "ls", "--store", store.root, SPF2_SIGNING_KEY_FILE=str(inside)))
    assert "must not be inside the store" in line


def test_a_payload_behind_a_symbolic_link_is_refused(world, tmp_path: Path) -> None:
    store, model, dataset, marker = world
    weights = Path(model.path) / "model.pt"
    outside = tmp_path / "outside.pt"
    shutil.copy(weights, outside)  # same bytes, so the hash still matches: only the link gives it away
    weights.unlink()
    weights.symlink_to(outside)
    line = one_line_error(forecast(store, model.version, dataset.version))
    assert "model.pt: is a symbolic link" in line
    verify = one_line_error(run_spf2("artifacts", "show", model.version, "--verify", "--store", store.root))
    assert "model.pt is a symbolic link to" in verify
    plant(outside, marker)  # the file behind the link swapped later
    one_line_error(forecast(store, model.version, dataset.version))
    assert not marker.exists()


def test_detector_and_trajectory_models_load_only_verified_tensors(tmp_path: Path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    marker = tmp_path / "PAYLOAD_RAN"
    params = detector_preset("tiny")
    net = PillarDetectorNet(params.model)
    detector = store.run_stage("train-detector", "test", params, [],
                               lambda w: w.write_bytes("model.pt", _saved(detector_payload(net, params))))
    lstm = TrajectoryLSTM(LSTMConfig(past=3, future=2, embed=4, hidden=8, noise_dim=0))
    forecaster = store.run_stage("trajectory-forecaster", "test", params, [],
                                 lambda w: w.write_bytes(FORECASTER_FILE, _saved(save_model(lstm))))
    assert load_forecaster(store, forecaster.version).config.hidden == 8
    for artifact, name in ((detector, "model.pt"), (forecaster, FORECASTER_FILE)):
        plant(Path(artifact.path) / name, marker)
        forge_manifest(Path(artifact.path), name)
    scans = tmp_path / "scans"
    scans.mkdir()
    (scans / "000000.bin").write_bytes(torch.zeros(64, 4).numpy().tobytes())
    line = one_line_error(run_spf2("detect", "--model", detector.version, "--scans", scans, "--out",
                                   tmp_path / "out", "--store", store.root))
    assert "model.pt: not a file of tensors" in line
    with pytest.raises(ArtifactError, match="not a file of tensors"):
        load_forecaster(store, forecaster.version)
    assert not marker.exists()


def _saved(payload: dict) -> bytes:
    path = Path(os.environ.get("TMPDIR", "/tmp")) / f"spf2-test-{os.getpid()}.pt"
    torch.save(payload, path)
    data = path.read_bytes()
    path.unlink()
    return data


def test_a_good_model_still_loads(world) -> None:
    store, model, _, _ = world
    assert load_trained_model(store.get(model.version)).spec == SPEC


@pytest.mark.parametrize("ref, message", [
    ("../store/train/{v}", "is not stage/version"),
    ("train/../../{v}", "is not stage/version"),
    ("{v}*", "is not a version"),
    ("/etc/passwd", "is not stage/version"),
])
def test_refs_cannot_leave_the_store(world, ref: str, message: str) -> None:
    store, model, _, _ = world
    line = one_line_error(run_spf2("artifacts", "show", ref.format(v=model.version), "--store", store.root))
    assert message in line


def test_aliases_stay_inside_and_never_shadow_a_version(world) -> None:
    store, model, _, _ = world
    for bad in (model.version[:6], "a..b", "up\nlate", "../x", "Prod"):
        line = one_line_error(run_spf2("artifacts", "alias", bad, model.version, "--store", store.root))
        assert "invalid alias name" in line
    assert run_spf2("artifacts", "alias", "production", model.version, "--store", store.root).returncode == 0
    aliases = Path(store.root) / "_aliases"
    (aliases / "escape.json").write_text(json.dumps({"stage": "..", "version": model.version}))
    (aliases / "garbage.json").write_text("{not json")
    line = one_line_error(run_spf2("artifacts", "show", "escape", "--store", store.root))
    assert "escape.json: alias points at '..'" in line
    line = one_line_error(run_spf2("artifacts", "show", "garbage", "--store", store.root))
    assert "garbage.json: corrupt alias file" in line
    listed = run_spf2("artifacts", "ls", "--store", store.root)
    assert listed.returncode == 0, listed.stderr
    assert f"alias production -> train/{model.version}" in listed.stdout
    assert listed.stdout.count("alias BROKEN") == 2


def test_an_unknown_store_protocol_is_one_line() -> None:
    line = one_line_error(run_spf2("artifacts", "ls", "--store", "nosuchproto://bucket/x"))
    assert "--store nosuchproto://bucket/x" in line and "nosuchproto" in line
