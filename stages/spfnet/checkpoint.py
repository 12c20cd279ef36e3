"""A trained SPFNet's `model.pt`: what it holds and loading it from its artifact.

Training checkpoints (atomic, for exact resume) are stages.core.training.checkpoint.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from schemas.rangemap_spec import RangeMapSpec
from stages.core.errors import InputError
from stages.core.store import Artifact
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
