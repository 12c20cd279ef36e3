"""Versioned, write-once artifact store on any fsspec file system.

An artifact is the folder ``ROOT/<stage>/<version>/`` holding payload files and ``_MANIFEST.json``.
Stage names are lowercase words joined by hyphens, named for the artifact or the job that writes it
(``dataset``, ``forecast``, ``train-detector``, ``trajectory-forecaster``; the evaluation stages are
``evaluate-<what>``: ``evaluate-scans``, ``evaluate-summary``); ``run_stage`` refuses any other
name, so folder names starting with ``_`` or ``.`` stay the store's own (aliases, scratch, builds).
The manifest is written last and is the commit marker: a folder without one is not an artifact.
On a local file system the whole artifact is built in a temporary sibling folder and renamed into
place, so a crash never leaves a half artifact; elsewhere (``memory://``, object stores) the payload
is written first and the manifest last. A build holds an OS file lock (``filelock``) beside its
temporary folder while it runs; the next build of the same version sweeps only temporary folders
whose lock is free, i.e. whose builder died, so two identical runs at once both succeed.

Reading never creates anything: a store root that does not exist is an error for every read.
``Artifact.verify`` checks a manifest against itself (the version recomputed from its own params and
inputs, the seal over its fields) and against the folder (file list, sizes, hashes).

``version`` = short sha256 of (stage, code version, canonical params, sorted input versions, extra
key). The code version is that of the stage module's code identity (stages.core.code_identity: a hash
of the source it runs), so editing a stage's code gives new versions of it and of what depends on it. A
second run with the same inputs is a cache hit that calls no build function; a miss logs its cause,
relative to the closest earlier build of the stage (stages.core.staleness).
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import hashlib
import io
import json
import logging
import os
import re
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Annotated, Any, BinaryIO, Generic, TypeVar

import fsspec
import pyarrow as pa
import pyarrow.parquet as pq
from filelock import FileLock, Timeout
from fsspec.implementations.local import LocalFileSystem
from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, ValidationError

from schemas.base import check_schema, validate_table
from schemas.manifest import (
    FileEntry,
    Manifest,
    build_manifest,
    canonical_params,
    key_id,
    manifest_seal,
    sign_manifest,
    signature_problem,
)
from schemas.meta import ArtifactMeta
from stages.core.code_identity import CodeIdentity
from stages.core.config import DEFAULT_STORE
from stages.core.errors import ArtifactError, InputError
from stages.core.signing import SIGNING_KEY_ENV, signing_key
from stages.core.staleness import RunKey, miss_cause

log = logging.getLogger(__name__)

MANIFEST = "_MANIFEST.json"
ALIASES = "_aliases"
SCRATCH = "_scratch"
_TMP_PREFIX = ".tmp-"
_VERSION_CHARS = 16
STAGE_NAME = re.compile(r"[a-z][a-z0-9]*(-[a-z0-9]+)*")
"""What a stage name looks like: lowercase words joined by hyphens."""
VERSION = re.compile(r"[0-9a-f]{16}")
"""A whole version: 16 lowercase hex digits."""
VERSION_PREFIX = re.compile(r"[0-9a-f]{1,16}")
ALIAS_NAME = re.compile(r"[a-z][a-z0-9_-]{0,63}")
"""What an alias name looks like; one made of hex digits only is refused too (it could be a version prefix)."""
ALIAS_HISTORY = ".history.jsonl"
"""An alias's history is ``_aliases/<alias>.history.jsonl`` beside its file ``_aliases/<alias>.json``."""

MetaT = TypeVar("MetaT", bound=ArtifactMeta)


_LOCK_SUFFIX = ".lock"


def compute_version(
    stage: str, code: CodeIdentity | str, params: BaseModel, inputs: list[str], extra_key: str | None = None
) -> str:
    """Return the content-addressed version of a stage run (16 hex characters).

    ``code``: the stage module's ``code_identity(__name__)``; a plain string is a fixed label for code
    outside the stages (test fixtures, benchmarks)."""
    return version_of(stage, as_identity(code).version, canonical_params(params), inputs, extra_key)


def as_identity(code: CodeIdentity | str) -> CodeIdentity:
    """``code`` itself, or the fixed label ``code`` as a CodeIdentity that names no modules."""
    return code if isinstance(code, CodeIdentity) else CodeIdentity(code)


def version_of(
    stage: str, code_version: str, params: dict[str, Any], inputs: list[str], extra_key: str | None
) -> str:
    """The version of a stage run from its canonical params (what a manifest holds)."""
    payload = {
        "stage": stage,
        "code_version": code_version,
        "params": params,
        "inputs": sorted(inputs),
        "extra_key": extra_key,
    }
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":")).encode()
    return hashlib.sha256(blob).hexdigest()[:_VERSION_CHARS]


def _sha256_of(fs: fsspec.AbstractFileSystem, path: str) -> tuple[str, int]:
    """Hash a stored file by reading it back in 8 MiB chunks; returns (hex digest, bytes)."""
    digest = hashlib.sha256()
    size = 0
    with fs.open(path, "rb") as f:
        while chunk := f.read(8 << 20):
            digest.update(chunk)
            size += len(chunk)
    return digest.hexdigest(), size


_CACHE_ONLY: contextvars.ContextVar[bool] = contextvars.ContextVar("spf2_cache_only", default=False)


def _parse_manifest(manifest_path: str, blob: bytes) -> Manifest:
    """The manifest in ``blob``; ArtifactError naming ``manifest_path`` when it does not validate."""
    try:
        return Manifest.model_validate_json(blob)
    except ValidationError as exc:
        raise ArtifactError(f"{manifest_path}: unreadable manifest ({_first_problem(exc)})") from None


@functools.lru_cache(maxsize=4096)
def _local_manifest(manifest_path: str, mtime_ns: int, size: int) -> Manifest:
    """The manifest of a local artifact, parsed once per process while its file keeps its modification
    time and size (a published manifest never changes; a rewritten one is read again). Manifests are
    frozen, so every Artifact can share one."""
    with open(manifest_path, "rb") as f:
        return _parse_manifest(manifest_path, f.read())


class CacheMiss(ArtifactError):
    """Raised under :func:`cache_only` where something would have to be built."""


@contextlib.contextmanager
def cache_only() -> Iterator[None]:
    """Within the block nothing is built: a stage run that is not a cache hit raises CacheMiss.

    Flows use it to resolve every version of a run without starting Dask or Prefect, and start them
    only when something needs to run.
    """
    token = _CACHE_ONLY.set(True)
    try:
        yield
    finally:
        _CACHE_ONLY.reset(token)


def check_may_build(what: str) -> None:
    """Raise CacheMiss naming ``what`` when called under :func:`cache_only`; stages call it before work."""
    if _CACHE_ONLY.get():
        raise CacheMiss(f"{what} is not in the store yet")


def _refuse_link(path: str, root: str) -> None:
    """ArtifactError when the local ``path`` is a symbolic link, or reached through one, below ``root``."""
    real = os.path.realpath(path)
    if os.path.relpath(real, os.path.realpath(root)) != os.path.relpath(path, root):
        raise ArtifactError(f"{path}: is a symbolic link (or inside one) to {real}; an artifact holds regular "
                            "files only, refusing to read it")


def _first_problem(exc: ValidationError) -> str:
    """``field: what is wrong`` of the first error of a stored JSON document that failed validation."""
    first = exc.errors()[0]
    where = ".".join(str(p) for p in first["loc"])
    return f"{where + ': ' if where else ''}{first['msg']}"


def _check_alias_name(alias: str) -> None:
    """ArtifactError unless ``alias`` is a valid alias name (never a version or a prefix of one)."""
    if not ALIAS_NAME.fullmatch(alias) or VERSION_PREFIX.fullmatch(alias):
        raise ArtifactError(
            f"invalid alias name {alias!r}: a lowercase letter, then up to 63 of a-z 0-9 _ -, not only hex digits "
            "(those name versions)"
        )


Printable = Annotated[str, Field(pattern=r"^[^\x00-\x1f\x7f-\x9f]*$")]
"""Text without control characters: a history line read from a shared store is printed as it is."""


class AliasEvent(BaseModel):
    """One line of an alias's history: where the alias points after a decision about it, and why."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    stage: str = Field(pattern=f"^{STAGE_NAME.pattern}$")
    version: str = Field(pattern=f"^{VERSION.pattern}$")
    """The artifact the alias points at after the event: the new one when it moved, the kept one when not."""
    time: AwareDatetime
    """When the event was recorded (UTC)."""
    moved: bool
    """True: the alias was moved to stage/version; False: a decision that kept it there (a refused promotion)."""
    reason: Printable
    preset: Printable | None = None
    metrics: dict[Printable, float | None] = {}
    """What the decision was based on, as the caller gave it (e.g. ``candidate_cd``, ``current_cd``)."""


class Artifact:
    """Read-only view of one published artifact."""

    def __init__(self, fs: fsspec.AbstractFileSystem, path: str, manifest: Manifest, key: bytes | None = None) -> None:
        """``key``: the signing key the manifest must be signed with before any payload is read (None: no key)."""
        self.fs = fs
        self.path = path
        self.manifest = manifest
        self._key = key
        self._signature_checked = key is None

    @property
    def version(self) -> str:
        return self.manifest.version

    @property
    def stage(self) -> str:
        return self.manifest.stage

    @property
    def params(self) -> dict[str, Any]:
        return self.manifest.params

    @property
    def inputs(self) -> list[str]:
        return self.manifest.inputs

    @property
    def meta(self) -> dict[str, Any]:
        """The raw metadata JSON (for display); stages read it typed with :meth:`read_meta`."""
        return self.manifest.meta

    def read_meta(self, kind: type[MetaT]) -> MetaT:
        """The artifact's metadata as the typed model ``kind`` (schemas.meta).

        InputError when the artifact is of a stage that does not carry ``kind`` (the wrong version was
        given); ArtifactError when its metadata does not validate (naming the artifact and fields).
        """
        if kind.STAGES and self.stage not in kind.STAGES:
            raise InputError(
                f"artifact {self.stage}/{self.version} is not a {' or '.join(kind.STAGES)} artifact "
                f"(asked for its {kind.__name__})"
            )
        try:
            return kind.model_validate(self.manifest.meta)
        except ValidationError as exc:
            problems = "; ".join(
                f"{'.'.join(map(str, e['loc'])) or 'meta'}: {e['msg']}" for e in exc.errors(include_url=False)
            )
            raise ArtifactError(f"artifact {self.stage}/{self.version}: bad {kind.__name__} in manifest ({problems})") from None

    @property
    def files(self) -> list[str]:
        return [entry.name for entry in self.manifest.files]

    def _entry(self, name: str) -> FileEntry:
        for entry in self.manifest.files:
            if entry.name == name:
                return entry
        raise ArtifactError(f"artifact {self.stage}/{self.version} has no file {name!r}; it has {self.files}")

    def _check_signature(self) -> None:
        """ArtifactError unless the manifest is signed by the configured key (once per artifact; no key: nothing)."""
        if self._signature_checked:
            return
        assert self._key is not None
        problem = signature_problem(self.manifest, self._key)
        if problem:
            raise ArtifactError(f"{self.path}/{MANIFEST}: {problem}; refusing to read {self.stage}/{self.version}")
        self._signature_checked = True

    def file_path(self, name: str) -> str:
        """Full path of payload file ``name``, checked before anything reads it: listed in the manifest, the
        manifest signed (when a key is configured), a regular file inside the artifact folder (no symlink
        anywhere on the way, local stores) of the manifest's size. The content hash is checked by
        :meth:`read_bytes` (whole files) and :meth:`verify`; tables are read in parts and checked by size."""
        entry = self._entry(name)
        self._check_signature()
        path = f"{self.path}/{name}"
        if isinstance(self.fs, LocalFileSystem):
            _refuse_link(path, os.path.dirname(os.path.dirname(self.path)))
        size = self.fs.size(path) if self.fs.exists(path) else None
        if size is None:
            raise ArtifactError(f"{path}: file of artifact {self.stage}/{self.version} is missing")
        if size != entry.bytes:
            raise ArtifactError(f"{path}: does not match its manifest ({size} bytes, manifest {entry.bytes}); "
                                "the file was changed, refusing to read it")
        return path

    def local_path(self, name: str) -> str:
        """Local file-system path of ``name`` (only for stores on the local disk)."""
        if not isinstance(self.fs, LocalFileSystem):
            raise ArtifactError(f"artifact {self.version} is not on the local file system")
        return self.file_path(name)

    def open(self, name: str, mode: str = "rb") -> BinaryIO:
        """The payload file ``name`` as a binary stream of its verified bytes (see :meth:`read_bytes`)."""
        if "w" in mode or "a" in mode:
            raise ArtifactError(f"artifact {self.stage}/{self.version} is write-once; cannot open {name!r} for writing")
        return io.BytesIO(self.read_bytes(name))

    def read_bytes(self, name: str) -> bytes:
        """The whole payload file ``name``, after checking its size and sha256 against the manifest
        (ArtifactError naming the file when they differ: nothing changed since publication is ever loaded)."""
        path = self.file_path(name)
        with self.fs.open(path, "rb") as f:
            data = f.read()
        entry = self._entry(name)
        digest = hashlib.sha256(data).hexdigest()
        if len(data) != entry.bytes or digest != entry.sha256:
            raise ArtifactError(f"{path}: does not match its manifest (sha256 {digest[:12]}, manifest "
                                f"{entry.sha256[:12]}); the file was changed, refusing to load it")
        return data

    def read_json(self, name: str) -> Any:
        return json.loads(self.read_bytes(name))

    def read_table(self, name: str, columns: list[str] | None = None, filters: Any = None) -> pa.Table:
        """Read a Parquet payload; refuses a table whose spf2 schema version is unknown."""
        path = self.file_path(name)
        check_schema(pq.read_schema(path, filesystem=self.fs), source=path)
        return pq.read_table(path, columns=columns, filters=filters, filesystem=self.fs)

    def read_row_group(
        self, name: str, group: int, columns: list[str], metadata: pq.FileMetaData | None = None
    ) -> tuple[pa.Table, pq.FileMetaData]:
        """Row group `group` of a Parquet payload, schema-checked like read_table, and the file's metadata.

        Pass the returned metadata back to skip re-reading the footer. The file is closed on return:
        an open Parquet reader keeps the last row group's buffers, so holding many open grows memory.
        """
        path = self.file_path(name)
        with self.fs.open(path, "rb") as f:
            parquet = pq.ParquetFile(f, metadata=metadata)
            if metadata is None:
                check_schema(parquet.schema_arrow, source=path)
            return parquet.read_row_group(group, columns=columns, use_threads=False), parquet.metadata

    def export(self, folder: str) -> list[str]:
        """Copy every payload file into the local ``folder`` (e.g. a report for people); returns the paths."""
        os.makedirs(folder, exist_ok=True)
        paths = []
        for name in self.files:
            path = os.path.join(folder, name)
            with open(path, "wb") as f:
                f.write(self.read_bytes(name))
            paths.append(path)
        return paths

    def problems(self) -> list[str]:
        """Everything wrong with this artifact: a forged or edited manifest, missing, extra or changed files."""
        found = []
        manifest = self.manifest
        folder = self.path.rstrip("/").rsplit("/", 1)[-1]
        recomputed = version_of(manifest.stage, manifest.code_version, manifest.params, manifest.inputs,
                                manifest.extra_key)
        if recomputed != manifest.version:
            found.append(f"version {manifest.version} is not the hash of the manifest's own params, inputs "
                         f"and code version ({recomputed}): params or inputs were edited")
        if folder != manifest.version:
            found.append(f"folder {folder} holds a manifest of version {manifest.version}")
        if not manifest.seal:
            found.append("manifest has no seal (written by an older spf2); rebuild the artifact")
        else:
            sealed = manifest_seal(manifest)  # a field added or removed since counts as edited too
            edited = sorted(k for k in sealed.keys() | manifest.seal.keys()
                            if manifest.seal.get(k) != sealed.get(k))
            if edited:
                found.append(f"manifest fields {edited} were edited after the artifact was written")
        if self._key is not None and (problem := signature_problem(manifest, self._key)):
            found.append(problem)
        present = {p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(self.path, detail=False)} - {MANIFEST}
        for name in sorted(present - set(self.files)):
            found.append(f"file {name} is in the folder but not in the manifest")
        links = self._links(present | {MANIFEST})
        found += [f"{name} is a symbolic link to {target}: an artifact holds regular files only"
                  for name, target in links.items()]
        for entry in manifest.files:
            if entry.name not in present:
                found.append(f"file {entry.name} is missing ({self.path}/{entry.name})")
                continue
            if entry.name in links:
                continue
            digest, size = _sha256_of(self.fs, f"{self.path}/{entry.name}")
            if digest != entry.sha256 or size != entry.bytes:
                found.append(f"file {entry.name} does not match its manifest ({size} bytes, sha256 {digest[:12]}; "
                             f"manifest: {entry.bytes} bytes, {entry.sha256[:12]})")
        return found

    def _links(self, names: set[str]) -> dict[str, str]:
        """{name: target} of the entries among ``names`` that are symbolic links, the folder itself as '.'
        (local stores only; elsewhere there are none)."""
        if not isinstance(self.fs, LocalFileSystem):
            return {}
        paths = {".": self.path} | {name: f"{self.path}/{name}" for name in names}
        root = os.path.dirname(os.path.dirname(self.path))
        return {name: os.path.realpath(path) for name, path in paths.items()
                if os.path.relpath(os.path.realpath(path), os.path.realpath(root)) != os.path.relpath(path, root)}

    def verify(self) -> str:
        """Raise ArtifactError naming every problem :meth:`problems` finds; else what was proven (one line)."""
        found = self.problems()
        if found:
            raise ArtifactError(f"artifact {self.stage}/{self.path.rsplit('/', 1)[-1]} fails verification: "
                                + "; ".join(found))
        agreed = f"verified {self.stage}/{self.version}: manifest, file list and hashes agree"
        if self._key is not None:
            return f"{agreed}; signed by key {key_id(self._key)} (this machine's {SIGNING_KEY_ENV})"
        signer = f"signed by key {self.manifest.signature.key_id}, " if self.manifest.signature else ""
        return (f"{agreed}; {signer}signature not checked (no {SIGNING_KEY_ENV}): this proves the files are what "
                "the manifest lists, not who wrote the manifest")

    def __repr__(self) -> str:
        return f"Artifact({self.stage}/{self.version})"


@dataclass(frozen=True)
class TypedArtifact(Generic[MetaT]):
    """An artifact and its typed metadata (read once): the base of the readers' views of an artifact kind."""

    artifact: Artifact
    meta: MetaT

    @property
    def version(self) -> str:
        return self.artifact.version


def parquet_options(schema: pa.Schema) -> dict[str, Any]:
    """Parquet writer options: zstd, with the encodings measured fastest on a 5M-point HDL-64 sequence.

    - no dictionary encoding: zstd shrinks a column of one sequence name to 36 KB without it, and
      hashing every row costs more than the rest of that column's write; on floats and integers it
      never paid (3x the time for the same compressed size on sorted frame ids);
    - byte-stream split for top-level float columns: 9.5% smaller and 38% faster to read, at the
      same write time;
    - no min/max statistics on string columns: every row of a sequence file holds the same name,
      and comparing 5M names took 60 ms of a 500 ms write.
    """
    return {
        "compression": "zstd",
        "use_dictionary": False,
        "use_byte_stream_split": [f.name for f in schema if pa.types.is_floating(f.type)] or False,
        "write_statistics": [f.name for f in schema if not pa.types.is_string(f.type)] or False,
    }


class TableSink:
    """The open end of `ArtifactWriter.table_writer`: validates and appends chunks, counts rows."""

    def __init__(self, writer: pq.ParquetWriter, schema: pa.Schema, row_group_size: int | None) -> None:
        self._writer = writer
        self.schema = schema
        self._row_group_size = row_group_size
        self.rows = 0

    def write(self, chunk: pa.Table) -> None:
        """Append ``chunk`` (a table of this file's schema, metadata included; InputError otherwise)."""
        validate_table(chunk, self.schema)
        if chunk.schema.metadata != self.schema.metadata:
            raise InputError("a chunk's schema metadata (e.g. its range-map spec) differs from its file's")
        self._writer.write_table(chunk, row_group_size=self._row_group_size)
        self.rows += chunk.num_rows


class ArtifactWriter:
    """Collects the payload of one artifact under construction (handed to a stage's build function)."""

    def __init__(self, fs: fsspec.AbstractFileSystem, work_path: str, version: str) -> None:
        self.fs = fs
        self.work_path = work_path
        self.version = version
        self._rows: dict[str, int | None] = {}
        self._meta: dict[str, Any] = {}

    def _claim(self, name: str, rows: int | None) -> str:
        if "/" in name or name.startswith((".", "_")):
            raise ArtifactError(f"invalid artifact file name {name!r}")
        if name in self._rows:
            raise ArtifactError(f"file {name!r} written twice in artifact {self.version}")
        self._rows[name] = rows
        return f"{self.work_path}/{name}"

    def write_table(self, name: str, table: pa.Table, row_group_size: int | None = None) -> None:
        """Write a Parquet file after validating ``table`` against its own spf2 schema metadata."""
        with self.table_writer(name, table.schema, row_group_size) as out:
            out.write(table)

    @contextlib.contextmanager
    def table_writer(self, name: str, schema: pa.Schema, row_group_size: int | None = None) -> Iterator[TableSink]:
        """A Parquet file written chunk by chunk: ``out.write(chunk)`` appends a table of ``schema``.

        Memory stays that of one chunk however long the file grows. Each chunk is validated against
        ``schema`` (an spf2 schema) before it is written; the row count is recorded when the block ends.
        """
        check_schema(schema)
        path = self._claim(name, None)
        with self.fs.open(path, "wb") as f, pq.ParquetWriter(f, schema, **parquet_options(schema)) as writer:
            sink = TableSink(writer, schema, row_group_size)
            yield sink
        self._rows[name] = sink.rows

    def write_bytes(self, name: str, data: bytes) -> None:
        path = self._claim(name, None)
        with self.fs.open(path, "wb") as f:
            f.write(data)

    def write_json(self, name: str, obj: Any) -> None:
        self.write_bytes(name, json.dumps(obj, indent=2, sort_keys=True, default=str).encode())

    def open(self, name: str, mode: str = "wb") -> BinaryIO:
        """A writable binary file in the artifact (e.g. for ``torch.save``)."""
        if mode != "wb":
            raise ArtifactError("artifact files can only be opened with mode 'wb' while building")
        return self.fs.open(self._claim(name, None), mode)

    def set_rows(self, name: str, rows: int) -> None:
        """Record the row count of a file written through :meth:`open`."""
        self._rows[name] = rows

    def write_meta(self, meta: ArtifactMeta) -> None:
        """Record the artifact's typed metadata (once; it replaces nothing written before)."""
        if self._meta:
            raise ArtifactError(f"artifact {self.version}: metadata written twice")
        self._meta = meta.model_dump(mode="json")

    def file_entries(self) -> list[FileEntry]:
        entries = []
        for name, rows in sorted(self._rows.items()):
            digest, size = _sha256_of(self.fs, f"{self.work_path}/{name}")
            entries.append(FileEntry(name=name, bytes=size, sha256=digest, rows=rows))
        return entries

    @property
    def meta(self) -> dict[str, Any]:
        return dict(self._meta)


class ArtifactStore:
    """A root URI holding ``<stage>/<version>/`` artifacts, aliases and scratch space."""

    def __init__(self, root: str = DEFAULT_STORE) -> None:
        """InputError naming ``root`` when its protocol is unknown or its file system is not installed; the
        signing key (``SPF2_SIGNING_KEY_FILE``) is read here, so every artifact read checks against it."""
        self.uri = root
        try:
            self.fs, path = fsspec.core.url_to_fs(root)
        except (ValueError, ImportError) as exc:
            raise InputError(f"--store {root}: {' '.join(str(exc).split())}") from None
        self.root = path.rstrip("/") or "/"
        self.is_local = isinstance(self.fs, LocalFileSystem)
        if self.is_local:
            self.root = os.path.abspath(self.root)
        self.key = signing_key(self.root if self.is_local else None)

    def __reduce__(self) -> tuple[type, tuple[str]]:
        return (ArtifactStore, (self.uri,))

    def _dir(self, stage: str, version: str) -> str:
        return f"{self.root}/{stage}/{version}"

    def _require_root(self) -> None:
        """ArtifactError when the store root does not exist (reads never create it)."""
        if not (os.path.isdir(self.root) if self.is_local else self.fs.exists(self.root)):
            raise ArtifactError(f"no artifact store at {self.uri} (the folder does not exist)")

    def _load(self, stage: str, version: str) -> Artifact | None:
        """The published artifact, None when unpublished; ArtifactError naming an unreadable manifest."""
        path = self._dir(stage, version)
        manifest_path = f"{path}/{MANIFEST}"
        if self.is_local:
            try:
                stat = os.stat(manifest_path)
            except (FileNotFoundError, NotADirectoryError):
                return None
            return Artifact(self.fs, path, _local_manifest(manifest_path, stat.st_mtime_ns, stat.st_size), self.key)
        if not self.fs.exists(manifest_path):
            return None
        with self.fs.open(manifest_path, "rb") as f:
            return Artifact(self.fs, path, _parse_manifest(manifest_path, f.read()), self.key)

    def exists(self, stage: str, version: str) -> bool:
        return self.fs.exists(f"{self._dir(stage, version)}/{MANIFEST}")

    def run_stage(
        self,
        stage: str,
        code: CodeIdentity | str,
        params: BaseModel,
        inputs: list[str],
        build: Callable[[ArtifactWriter], None],
        extra_key: str | None = None,
    ) -> Artifact:
        """Return the artifact of this stage run, building it only on a cache miss.

        ``code``: the stage module's ``code_identity(__name__)`` (a plain string: a fixed label, see
        :func:`compute_version`). ``build`` receives an :class:`ArtifactWriter`; when it returns, file
        hashes and the manifest are written and the artifact is published atomically. If ``build``
        raises, nothing is published and the temporary folder is removed. A build is logged in one
        line with its cause (stages.core.staleness).
        """
        if not STAGE_NAME.fullmatch(stage):
            raise ValueError(f"stage name {stage!r} is not lowercase words joined by hyphens")
        for version in inputs:
            self.get(version)
        code = as_identity(code)
        version = compute_version(stage, code, params, inputs, extra_key)
        existing = self._load(stage, version)
        if existing is not None:
            log.info("cache hit: %s/%s", stage, version)
            return existing
        check_may_build(f"{stage}/{version}")
        if log.isEnabledFor(logging.INFO):
            key = RunKey(code.version, code.modules, canonical_params(params), tuple(sorted(inputs)), extra_key)
            log.info("%s: building %s, %s", stage, version, miss_cause(key, self._manifests(stage)))
        self._sweep(stage, version)
        work = self._work_path(stage, version)
        with self._build_lock(work):
            return self._build(stage, code, params, inputs, build, extra_key, version, work)

    def _manifests(self, stage: str) -> list[Manifest]:
        """The manifests of the readable published artifacts of ``stage`` ([] when it has none)."""
        if not self.fs.exists(f"{self.root}/{stage}"):
            return []
        return [artifact.manifest for artifact in self.ls(stage)]

    @contextlib.contextmanager
    def _build_lock(self, work: str) -> Iterator[None]:
        """Hold the lock that marks ``work`` as a live build (local stores; released even on SIGKILL)."""
        if not self.is_local:
            yield
            return
        os.makedirs(os.path.dirname(work), exist_ok=True)
        lock = FileLock(work + _LOCK_SUFFIX)
        with lock:
            try:
                yield
            finally:
                with contextlib.suppress(FileNotFoundError):
                    os.remove(work + _LOCK_SUFFIX)

    def _build(
        self,
        stage: str,
        code: CodeIdentity,
        params: BaseModel,
        inputs: list[str],
        build: Callable[[ArtifactWriter], None],
        extra_key: str | None,
        version: str,
        work: str,
    ) -> Artifact:
        """Run ``build`` into ``work``, write the manifest and publish; nothing is left behind on failure."""
        self.fs.makedirs(work, exist_ok=True)
        writer = ArtifactWriter(self.fs, work, version)
        try:
            build(writer)
            manifest = build_manifest(
                stage=stage,
                version=version,
                code_version=code.version,
                code_modules=dict(code.modules),
                params=canonical_params(params),
                inputs=sorted(inputs),
                extra_key=extra_key,
                files=writer.file_entries(),
                meta=writer.meta,
            )
            if self.key is not None:
                manifest = sign_manifest(manifest, self.key)
            self._publish(stage, version, work, manifest)
        except BaseException:
            self._remove(work)
            raise
        artifact = self._load(stage, version)
        assert artifact is not None
        return artifact

    def _work_path(self, stage: str, version: str) -> str:
        if self.is_local:
            return f"{self.root}/{stage}/{_TMP_PREFIX}{version}-{uuid.uuid4().hex[:8]}"
        return self._dir(stage, version)

    def _publish(self, stage: str, version: str, work: str, manifest: Manifest) -> None:
        final = self._dir(stage, version)
        blob = manifest.model_dump_json(indent=2).encode()
        with self.fs.open(f"{work}/{MANIFEST}", "wb") as f:
            f.write(blob)
        if not self.is_local:
            return
        try:
            os.rename(work, final)
        except OSError as exc:
            if self.exists(stage, version):
                self._remove(work)
                return
            raise ArtifactError(f"cannot publish {stage}/{version}: {exc}") from exc

    def _remove(self, path: str) -> None:
        if self.fs.exists(path):
            self.fs.rm(path, recursive=True)

    def _sweep(self, stage: str, version: str) -> None:
        """Remove leftovers of crashed builds of ``stage/version``; a live build's folder is left alone."""
        stage_dir = f"{self.root}/{stage}"
        if not self.fs.exists(stage_dir):
            return
        for path in self.fs.ls(stage_dir, detail=False):
            name = path.rstrip("/").rsplit("/", 1)[-1]
            if name.startswith(f"{_TMP_PREFIX}{version}-") and not name.endswith(_LOCK_SUFFIX):
                self._sweep_abandoned(path)
        final = self._dir(stage, version)
        if self.fs.exists(final) and not self.exists(stage, version):
            log.warning("sweeping unpublished artifact folder: %s", final)
            self._remove(final)

    def _sweep_abandoned(self, work: str) -> None:
        """Remove the temporary folder ``work`` if no live process holds its build lock."""
        lock = FileLock(work + _LOCK_SUFFIX)
        try:
            lock.acquire(timeout=0)
        except Timeout:
            log.info("another process is building %s; leaving it alone", work)
            return
        try:
            log.warning("sweeping temporary folder of a crashed build: %s", work)
            self._remove(work)
        finally:
            lock.release()
            with contextlib.suppress(FileNotFoundError):
                os.remove(work + _LOCK_SUFFIX)

    def _stages(self) -> list[str]:
        if self.is_local:
            if not os.path.isdir(self.root):
                return []
            return sorted(e.name for e in os.scandir(self.root) if e.is_dir() and not e.name.startswith(("_", ".")))
        if not self.fs.exists(self.root):
            return []
        names = [p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(self.root, detail=False)]
        return sorted(n for n in names if not n.startswith(("_", ".")) and self.fs.isdir(f"{self.root}/{n}"))

    def ls(self, stage: str | None = None) -> list[Artifact]:
        """All readable published artifacts (of one stage, if given), oldest first."""
        return self.ls_with_broken(stage)[0]

    def ls_with_broken(self, stage: str | None = None) -> tuple[list[Artifact], list[tuple[str, str]]]:
        """(readable artifacts oldest first, [(stage/version, why unreadable)] for broken manifests)."""
        self._require_root()
        found, broken = [], []
        for name in [stage] if stage else self._stages():
            stage_dir = f"{self.root}/{name}"
            if not self.fs.exists(stage_dir):
                continue
            for path in self.fs.ls(stage_dir, detail=False):
                version = path.rstrip("/").rsplit("/", 1)[-1]
                if version.startswith("."):
                    continue
                try:
                    artifact = self._load(name, version)
                except ArtifactError as exc:
                    broken.append((f"{name}/{version}", str(exc)))
                    continue
                if artifact is not None:
                    found.append(artifact)
        return sorted(found, key=lambda a: a.manifest.created), broken

    def read_meta(self, ref: str, kind: type[MetaT]) -> MetaT:
        """Typed metadata of the artifact ``ref`` (see :meth:`Artifact.read_meta`)."""
        return self.get(ref).read_meta(kind)

    def get(self, ref: str) -> Artifact:
        """Resolve a version, a unique version prefix, ``stage/version`` or an alias (the one resolver of refs).

        Each form has its own alphabet (hex digits; a stage name and a version; an alias name), so no ref
        can name a path outside the root and an alias never shadows a version. ArtifactError otherwise.
        """
        self._require_root()
        if ALIAS_NAME.fullmatch(ref) and not VERSION_PREFIX.fullmatch(ref):
            target = self.alias_target(ref)
            if target is None:
                raise ArtifactError(f"no artifact or alias {ref!r} in store {self.uri}")
            ref = target
        if "/" in ref:
            return self._get_exact(ref)
        if not VERSION_PREFIX.fullmatch(ref):
            raise ArtifactError(f"{ref!r} is not a version (16 hex digits), a version prefix, stage/version "
                                "or an alias name")
        if VERSION.fullmatch(ref):  # a whole version: look it up in each stage, no glob (fast reruns)
            matches = [(stage, ref) for stage in self._stages()]
        else:
            matches = [
                (stage, path.rstrip("/").rsplit("/", 1)[-1])
                for stage in self._stages()
                for path in self.fs.glob(f"{self.root}/{stage}/{ref}*")
            ]
        published = [a for a in (self._load(s, v) for s, v in matches) if a is not None]
        if not published:
            raise ArtifactError(f"no artifact or alias {ref!r} in store {self.uri}")
        if len(published) > 1:
            names = ", ".join(f"{a.stage}/{a.version}" for a in published)
            raise ArtifactError(f"version prefix {ref!r} is ambiguous: {names}")
        return published[0]

    def _get_exact(self, ref: str) -> Artifact:
        """The artifact ``stage/version`` (both parts checked against their alphabets)."""
        stage, _, version = ref.partition("/")
        if not STAGE_NAME.fullmatch(stage) or not VERSION.fullmatch(version):
            raise ArtifactError(f"{ref!r} is not stage/version (a stage name, '/', 16 hex digits)")
        artifact = self._load(stage, version)
        if artifact is None:
            raise ArtifactError(f"no artifact {ref} in store {self.uri}")
        return artifact

    def lineage(self, ref: str) -> list[tuple[int, Artifact]]:
        """Walk the inputs of ``ref`` depth-first: (depth, artifact) pairs, ``ref`` itself first."""
        seen: set[str] = set()
        walk: list[tuple[int, Artifact]] = []

        def visit(version: str, depth: int) -> None:
            artifact = self.get(version)
            walk.append((depth, artifact))
            if artifact.version in seen:
                return
            seen.add(artifact.version)
            for parent in artifact.inputs:
                visit(parent, depth + 1)

        visit(ref, 0)
        return walk

    def _alias_path(self, alias: str) -> str:
        _check_alias_name(alias)
        return f"{self.root}/{ALIASES}/{alias}.json"

    def alias_target(self, alias: str) -> str | None:
        """``stage/version`` that ``alias`` points at, None when there is no such alias; ArtifactError
        naming the alias file when it is unreadable or points at something that is not stage/version."""
        path = self._alias_path(alias)
        if not self.fs.exists(path):
            return None
        with self.fs.open(path, "rb") as f:
            blob = f.read()
        try:
            record = json.loads(blob)
            stage, version = record["stage"], record["version"]
        except (ValueError, TypeError, KeyError):
            raise ArtifactError(f"{path}: corrupt alias file (expected JSON {{\"stage\": ..., \"version\": ...}})") from None
        if not (isinstance(stage, str) and STAGE_NAME.fullmatch(stage)
                and isinstance(version, str) and VERSION.fullmatch(version)):
            raise ArtifactError(f"{path}: alias points at {stage!r}/{version!r}, not a stage name and a version")
        return f"{stage}/{version}"

    def set_alias(self, alias: str, ref: str, reason: str = "set by hand", preset: str | None = None,
                  metrics: dict[str, float | None] | None = None) -> Artifact:
        """Point ``alias`` (e.g. ``production-tiny``) at an existing artifact and append the move, with
        ``reason``, ``preset`` and ``metrics``, to the alias's history; returns that artifact."""
        path = self._alias_path(alias)
        artifact = self.get(ref)
        blob = json.dumps({"stage": artifact.stage, "version": artifact.version}).encode()
        self.fs.makedirs(f"{self.root}/{ALIASES}", exist_ok=True)
        with self._alias_lock(alias):
            self._replace_file(path, blob)
            self._append_alias_event(alias, artifact, True, reason, preset, metrics)
        return artifact

    def keep_alias(self, alias: str, reason: str, preset: str | None = None,
                   metrics: dict[str, float | None] | None = None) -> Artifact:
        """Record in the history of ``alias`` a decision that leaves it where it points (e.g. a refused
        promotion: ``reason`` names what was refused); returns the kept artifact. ArtifactError when the
        alias does not exist."""
        with self._alias_lock(alias):
            target = self.alias_target(alias)
            if target is None:
                raise ArtifactError(f"no alias {alias!r} in store {self.uri} to keep")
            artifact = self._get_exact(target)
            self._append_alias_event(alias, artifact, False, reason, preset, metrics)
        return artifact

    def alias_history(self, alias: str) -> list[AliasEvent]:
        """Every recorded event of ``alias``, oldest first ([] when it has none); ArtifactError naming
        ``file:line`` of the first corrupt line."""
        self._require_root()
        path = self._alias_history_path(alias)
        if not self.fs.exists(path):
            return []
        with self.fs.open(path, "rb") as f:
            lines = f.read().decode("utf-8", errors="replace").splitlines()
        events = []
        for number, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                events.append(AliasEvent.model_validate_json(line))
            except ValidationError as exc:
                raise ArtifactError(f"{path}:{number}: corrupt alias history line ({_first_problem(exc)})") from None
        return events

    def _alias_history_path(self, alias: str) -> str:
        return self._alias_path(alias)[: -len(".json")] + ALIAS_HISTORY

    def _alias_lock(self, alias: str) -> contextlib.AbstractContextManager[Any]:
        """A local store's OS file lock of one alias (its moves and history appends in one order); elsewhere none."""
        if not self.is_local:
            return contextlib.nullcontext()
        return FileLock(self._alias_path(alias)[: -len(".json")] + _LOCK_SUFFIX)

    def _append_alias_event(self, alias: str, artifact: Artifact, moved: bool, reason: str, preset: str | None,
                            metrics: dict[str, float | None] | None) -> None:
        """Append one event to the history of ``alias``: the whole file rewritten (earlier lines byte for byte)
        and put in place atomically."""
        event = AliasEvent(stage=artifact.stage, version=artifact.version, time=datetime.now(UTC),
                           moved=moved, reason=reason, preset=preset, metrics=metrics or {})
        path = self._alias_history_path(alias)
        before = b""
        if self.fs.exists(path):
            with self.fs.open(path, "rb") as f:
                before = f.read()
        if before and not before.endswith(b"\n"):
            before += b"\n"
        self._replace_file(path, before + event.model_dump_json().encode() + b"\n")

    def _replace_file(self, path: str, blob: bytes) -> None:
        """Write ``blob`` to ``path``: on a local store into a temporary sibling renamed over it (never half written)."""
        if self.is_local:
            tmp = f"{path}.{uuid.uuid4().hex[:8]}.tmp"
            with open(tmp, "wb") as f:
                f.write(blob)
            os.replace(tmp, path)
        else:
            with self.fs.open(path, "wb") as f:
                f.write(blob)

    def aliases(self) -> dict[str, str]:
        """All readable aliases as {alias: 'stage/version'} (see :meth:`aliases_with_broken`)."""
        return self.aliases_with_broken()[0]

    def aliases_with_broken(self) -> tuple[dict[str, str], list[tuple[str, str]]]:
        """({alias: 'stage/version'}, [(alias file, why unreadable)]): one bad alias file hides no other."""
        self._require_root()
        folder = f"{self.root}/{ALIASES}"
        if not self.fs.exists(folder):
            return {}, []
        found, broken = {}, []
        for path in sorted(self.fs.glob(f"{folder}/*.json")):
            name = path.rsplit("/", 1)[-1][: -len(".json")]
            try:
                target = self.alias_target(name)
            except ArtifactError as exc:
                broken.append((path, str(exc)))
                continue
            if target is not None:
                found[name] = target
        return found, broken

    def scratch_dir(self, stage: str, key: str) -> str:
        """A local, mutable work folder (checkpoints for resume); never an artifact."""
        base = f"{self.root}/{SCRATCH}" if self.is_local else os.path.join(
            os.environ.get("TMPDIR", "/tmp"), "spf2-scratch", hashlib.sha256(self.uri.encode()).hexdigest()[:8]
        )
        path = os.path.join(base, stage, key)
        os.makedirs(path, exist_ok=True)
        return path

