"""Loading a model file of an artifact without running code from it.

Model files are ``torch.save`` dictionaries of tensors and plain values (numbers, strings, lists,
dicts). They are read through ``Artifact.read_bytes`` (size and sha256 checked against the manifest,
symbolic links refused, the signature checked when a key is configured) and unpickled with
``weights_only=True``, torch's restricted unpickler that builds only tensors and plain containers:
a file holding any other object, such as a pickle payload that would run code, is refused.
"""

from __future__ import annotations

import io
import pickle
from typing import Any

from stages.core.errors import ArtifactError
from stages.core.store import Artifact


def load_weights(artifact: Artifact, name: str) -> dict[str, Any]:
    """The dictionary saved in the payload file ``name`` of ``artifact``, tensors on the CPU.

    ArtifactError naming the file when it does not match its manifest, or holds anything but tensors
    and plain values (nothing in it is run).
    """
    import torch

    data = artifact.read_bytes(name)
    source = f"{artifact.path}/{name}"
    try:
        payload = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ArtifactError(f"{source}: not a file of tensors and plain values, refusing to load it ({first})") from None
    if not isinstance(payload, dict):
        raise ArtifactError(f"{source}: holds a {type(payload).__name__}, not a dictionary of weights")
    return payload
