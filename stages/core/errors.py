"""Errors shared by every stage.

`InputError` (defined with the schemas, the lowest layer) is for bad user input: a file, a line, a
field, an unknown preset; its message names the culprit. `ArtifactError` is for problems of the
artifact store (missing, corrupt or immutable artifacts).
"""

from schemas.errors import InputError

__all__ = ["ArtifactError", "InputError"]


class ArtifactError(RuntimeError):
    """The artifact store cannot satisfy a request (missing, ambiguous, corrupt or write-once artifact)."""
