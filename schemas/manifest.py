"""The artifact manifest: what an artifact is, where it came from, and what it holds."""

from __future__ import annotations

import datetime as dt
import functools
import hashlib
import hmac
import importlib.metadata
import json
import socket
from typing import Any

from pydantic import BaseModel, ConfigDict

MANIFEST_VERSION = 1
_TRACKED_PACKAGES = ("spf2", "numpy", "pyarrow", "torch", "scipy", "open3d", "dask", "prefect", "pydantic")


class FileEntry(BaseModel):
    """One payload file: name inside the artifact, size in bytes, sha256, row count for tables."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    name: str
    bytes: int
    sha256: str
    rows: int | None = None


class ManifestSignature(BaseModel):
    """Who signed a manifest (``key_id``: sha256 prefix of the key, not the key) and the HMAC-SHA256 (hex)."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    key_id: str
    hmac: str


class Manifest(BaseModel):
    """Contents of ``_MANIFEST.json``, the commit marker of an artifact."""

    model_config = ConfigDict(frozen=True, extra="forbid")
    manifest_version: int = MANIFEST_VERSION
    stage: str
    version: str
    code_version: str
    """The code identity's version (stages.core.code_identity), or a fixed label of code outside the stages
    (test fixtures); older manifests hold a hand-kept number."""
    code_modules: dict[str, str] = {}
    """{source file, e.g. ``stages/track/stage.py``: sha256 prefix of its normalised source} of every module
    the code version is the hash of; empty for a fixed label and in manifests written before it existed."""
    params: dict[str, Any]
    inputs: list[str]
    extra_key: str | None = None
    created: str
    host: str
    packages: dict[str, str]
    files: list[FileEntry]
    meta: dict[str, Any] = {}
    seal: dict[str, str] = {}
    """sha256 (16 hex) of every other field's canonical JSON when written: shows a later hand edit
    (anyone can recompute it, so it proves nothing about who wrote the manifest; the signature does)."""
    signature: ManifestSignature | None = None
    """HMAC-SHA256 of the manifest under a key kept outside the store, when the writer had one."""


_ADDED_FIELDS = ("code_modules",)
"""Fields added after manifests were first sealed and signed: left out of the seal and the HMAC while
empty, so a manifest written before a field existed still verifies."""


def _canonical(value: Any) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode()


def _sealed_fields(manifest: Manifest, exclude: set[str]) -> dict[str, Any]:
    """The JSON form of the manifest's fields but ``exclude``, without the added fields that are empty."""
    fields = manifest.model_dump(mode="json", exclude=exclude)
    return {name: value for name, value in fields.items() if value or name not in _ADDED_FIELDS}


def manifest_seal(manifest: Manifest) -> dict[str, str]:
    """{field: sha256 prefix of its canonical JSON} over every field but the seal and the signature."""
    fields = _sealed_fields(manifest, {"seal", "signature"})
    return {name: hashlib.sha256(_canonical(value)).hexdigest()[:16] for name, value in fields.items()}


def key_id(key: bytes) -> str:
    """The public name of a signing key: the first 16 hex digits of its sha256."""
    return hashlib.sha256(key).hexdigest()[:16]


def manifest_hmac(manifest: Manifest, key: bytes) -> str:
    """HMAC-SHA256 (hex) under ``key`` of the canonical JSON of every field but the signature (seal included)."""
    return hmac.new(key, _canonical(_sealed_fields(manifest, {"signature"})), hashlib.sha256).hexdigest()


def sign_manifest(manifest: Manifest, key: bytes) -> Manifest:
    """``manifest`` with its signature under ``key``."""
    return manifest.model_copy(update={"signature": ManifestSignature(key_id=key_id(key), hmac=manifest_hmac(manifest, key))})


def signature_problem(manifest: Manifest, key: bytes) -> str | None:
    """Why ``manifest`` is not signed by ``key`` (None when it is)."""
    if manifest.signature is None:
        return "manifest is not signed (the store was written without SPF2_SIGNING_KEY_FILE)"
    if manifest.signature.key_id != key_id(key):
        return f"manifest is signed by key {manifest.signature.key_id}, not by this machine's key {key_id(key)}"
    if not hmac.compare_digest(manifest.signature.hmac, manifest_hmac(manifest, key)):
        return "manifest signature does not match its contents: the manifest was edited after it was signed"
    return None


def canonical_params(params: BaseModel) -> dict[str, Any]:
    """JSON-ready params with sorted keys: the form hashed into a version and saved in the manifest."""
    return json.loads(json.dumps(params.model_dump(mode="json"), sort_keys=True))


@functools.cache
def package_versions() -> dict[str, str]:
    """Installed versions of the packages whose behaviour shapes artifacts."""
    versions = {}
    for name in _TRACKED_PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions


def build_manifest(**fields: Any) -> Manifest:
    """A manifest stamped with the time, host and package versions of this process."""
    manifest = Manifest(
        created=dt.datetime.now(dt.UTC).isoformat(timespec="microseconds"),
        host=socket.gethostname(),
        packages=package_versions(),
        **fields,
    )
    return manifest.model_copy(update={"seal": manifest_seal(manifest)})
