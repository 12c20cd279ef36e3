"""A trained pillar detector as a `Detector`: its `model.pt` payload, loading it, batched inference."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from stages.core.errors import InputError
from stages.core.store import Artifact
from stages.detect.base import ScanDetections
from stages.detect.config import TrainDetectorParams

if TYPE_CHECKING:
    import torch

    from stages.detect.network import PillarDetectorNet

MODEL_FILE = "model.pt"
DETECTOR_STAGES = ("train-detector", "finetune-detector")


def model_payload(net: torch.nn.Module, params: TrainDetectorParams) -> dict[str, Any]:
    """What `model.pt` of a detector artifact holds: the weights and the full training params."""
    return {
        "state_dict": {k: v.detach().cpu() for k, v in net.state_dict().items()},
        "params": params.model_dump(mode="json"),
    }


@dataclass
class LearnedDetector:
    """A pillar detector in eval mode on `device`; implements the Detector protocol."""

    net: PillarDetectorNet
    params: TrainDetectorParams
    device: str = "cpu"

    def detect(self, points: np.ndarray) -> ScanDetections:
        """Boxes in one scan (P, 3+) float, metres, sensor frame."""
        return self.detect_many([points])[0]

    def detect_many(self, scans: list[np.ndarray], batch_size: int = 8) -> list[ScanDetections]:
        """Boxes in each of several scans, `batch_size` scans per forward pass."""
        import torch

        from stages.detect.decode import decode_maps

        out: list[ScanDetections] = []
        for start in range(0, len(scans), batch_size):
            chunk = [torch.from_numpy(np.ascontiguousarray(np.asarray(s, np.float32)[:, :3])).to(self.device)
                     for s in scans[start : start + batch_size]]
            with torch.no_grad():
                out += decode_maps(self.net(chunk), self.params.model)
        return out


def detector_from_payload(payload: dict[str, Any], device: str = "cpu") -> LearnedDetector:
    """Rebuild a LearnedDetector from a `model_payload` dict."""
    from stages.detect.network import PillarDetectorNet

    params = TrainDetectorParams.model_validate(payload["params"])
    net = PillarDetectorNet(params.model)
    net.load_state_dict(payload["state_dict"])
    net.to(device).eval()
    return LearnedDetector(net, params, device)


def load_detector(artifact: Artifact, device: str = "cpu") -> LearnedDetector:
    """The detector of a `train-detector` or `finetune-detector` artifact, on `device`, in eval mode."""
    if artifact.stage not in DETECTOR_STAGES or MODEL_FILE not in artifact.files:
        raise InputError(f"{artifact.version} is a {artifact.stage!r} artifact, not a trained detector")
    from stages.core.weights import load_weights

    payload = load_weights(artifact, MODEL_FILE)
    return detector_from_payload(payload, device)
