"""Errors shared by every stage.

`InputError` is for bad user input (a file, a line, a field, an unknown preset); its message names the
culprit. `ArtifactError` is for problems of the artifact store (missing, corrupt or immutable artifacts).
"""


class InputError(ValueError):
    """Bad input data or configuration; the message names the file, line or field."""


class ArtifactError(RuntimeError):
    """The artifact store cannot satisfy a request (missing, ambiguous, corrupt or write-once artifact)."""
