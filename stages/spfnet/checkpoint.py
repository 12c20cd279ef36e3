"""A trained SPFNet's `model.pt`: what it holds and loading it from its artifact.

Training checkpoints (atomic, for exact resume) are stages.core.training.checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from schemas.meta import ModelMeta
from schemas.rangemap_spec import RangeMapSpec
from stages.core.errors import InputError
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter
from stages.core.weights import load_weights
from stages.spfnet.config import TrainParams
from stages.spfnet.models import PointSPFNet, RangeSPFNet, build_model

MODEL_FILE = "model.pt"


@dataclass(frozen=True)
class TrainedModel:
    """A trained SPFNet in eval mode with what is needed to use it."""

    model: RangeSPFNet | PointSPFNet
    params: TrainParams
    spec: RangeMapSpec


def model_payload(model: torch.nn.Module, params: TrainParams, spec: RangeMapSpec) -> dict[str, Any]:
    """What `model.pt` of a train artifact holds: weights, the full training params and the range spec (JSON)."""
    return {
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "params": params.model_dump(mode="json"),
        "range_spec": spec.model_dump_json(),
    }


def load_trained_model(artifact: Artifact, device: str = "cpu") -> TrainedModel:
    """The SPFNet of a `train` artifact, on `device`, in eval mode."""
    if artifact.stage != "train" or MODEL_FILE not in artifact.files:
        raise InputError(f"{artifact.version} is a {artifact.stage!r} artifact, not a trained SPFNet")
    payload = load_weights(artifact, MODEL_FILE)
    params = TrainParams.model_validate(payload["params"])
    spec = RangeMapSpec.model_validate_json(payload["range_spec"])
    model = build_model(params.model, (spec.height, spec.width))
    model.load_state_dict(payload["state_dict"])
    model.to(device).eval()
    return TrainedModel(model, params, spec)


def publish_untrained(store: ArtifactStore, params: TrainParams, spec: RangeMapSpec, label: str) -> Artifact:
    """A randomly initialised SPFNet (torch seed 0) published as a ``train`` artifact with the train stage's
    layout (model.pt and ModelMeta; validation figures zero: it was never validated), versioned by the
    fixed code label ``label``. For benchmarks and tests of the stages that read trained models."""
    torch.manual_seed(0)
    model = build_model(params.model, (spec.height, spec.width))

    def build(writer: ArtifactWriter) -> None:
        with writer.open(MODEL_FILE) as f:
            torch.save(model_payload(model, params, spec), f)
        writer.write_meta(ModelMeta(
            preset=params.preset, kind=params.model.kind, past=params.window.past, future=params.window.future,
            range_spec=spec, val_cd=0.0, identity_val_cd=0.0, val_cd_per_step=[], identity_val_cd_per_step=[],
        ))

    return store.run_stage("train", label, params, [], build)
