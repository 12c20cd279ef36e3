"""The key that signs manifests: a file outside the store, named by ``SPF2_SIGNING_KEY_FILE``.

Without a key, a manifest's seal and file hashes show edits made by hand, but anyone who can write to
the store can rewrite a file *and* recompute its manifest. With a key, every manifest this machine
writes carries an HMAC-SHA256 under it, and every read that could matter (``Artifact.read_bytes``,
tables, ``--verify``) refuses a manifest that the key did not sign: only a holder of the key can make
an artifact that loads. The key must not live inside the store it protects.
"""

from __future__ import annotations

import os

from stages.core.errors import InputError

SIGNING_KEY_ENV = "SPF2_SIGNING_KEY_FILE"
MIN_KEY_BYTES = 16


def signing_key(store_root: str | None) -> bytes | None:
    """The signing key (bytes of the key file, whitespace stripped), or None when no key is configured.

    ``store_root``: the local store's absolute root (a key file inside it is refused), None for remote
    stores. InputError naming the file when it is missing, too short or inside the store.
    """
    path = os.environ.get(SIGNING_KEY_ENV, "")
    if not path:
        return None
    real = os.path.realpath(path)
    if store_root is not None and (real + os.sep).startswith(os.path.realpath(store_root) + os.sep):
        raise InputError(f"{path}: the signing key ({SIGNING_KEY_ENV}) must not be inside the store it signs")
    try:
        with open(real, "rb") as f:
            key = f.read().strip()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the signing key ({SIGNING_KEY_ENV}): {exc.strerror}") from None
    if len(key) < MIN_KEY_BYTES:
        raise InputError(f"{path}: a signing key needs at least {MIN_KEY_BYTES} bytes, the file has {len(key)}")
    return key
