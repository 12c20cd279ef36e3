"""Artifact store: versions, cache hits, write-once, atomic publish, crash sweep, aliases, lineage."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import uuid

import numpy as np
import pyarrow as pa
import pytest
from pydantic import BaseModel, ConfigDict

from schemas.base import make_schema
from schemas.meta import ArtifactMeta, DatasetMeta
from stages.core.errors import ArtifactError, InputError
from stages.core.store import ArtifactStore, compute_version


class Params(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    alpha: float = 1.0
    name: str = "a"


TABLE_SCHEMA = make_schema("test-values", 1, [pa.field("v", pa.int64(), nullable=False)])


class NoteMeta(ArtifactMeta):
    STAGES = ("stage-a",)
    note: str
    count: int


def values_table(n: int) -> pa.Table:
    return pa.Table.from_arrays([pa.array(np.arange(n), pa.int64())], schema=TABLE_SCHEMA)


@pytest.fixture(params=["local", "memory"])
def store(request, tmp_path) -> ArtifactStore:
    if request.param == "local":
        return ArtifactStore(str(tmp_path / "store"))
    return ArtifactStore(f"memory://store-{uuid.uuid4().hex}")


def test_publish_records_files_rows_and_hashes(store):
    def build(w):
        w.write_table("values.parquet", values_table(5))
        w.write_json("info.json", {"x": 1})
        w.write_meta(NoteMeta(note="hello", count=3))

    art = store.run_stage("stage-a", "1", Params(), [], build)
    entries = {e.name: e for e in art.manifest.files}
    assert entries["values.parquet"].rows == 5
    assert entries["info.json"].rows is None
    assert len(entries["info.json"].sha256) == 64
    assert art.read_table("values.parquet").column("v").to_pylist() == [0, 1, 2, 3, 4]
    assert art.read_json("info.json") == {"x": 1}
    assert art.meta == {"note": "hello", "count": 3}
    assert art.read_meta(NoteMeta) == NoteMeta(note="hello", count=3)
    assert store.read_meta(art.version, NoteMeta).count == 3
    assert art.params == {"alpha": 1.0, "name": "a"}
    art.verify()


def test_a_table_written_in_chunks_reads_back_whole_and_refuses_a_foreign_chunk(store):
    other = make_schema("test-values", 1, [pa.field("v", pa.int64(), nullable=False)], {b"spec": b"other"})

    def build(w):
        with w.table_writer("values.parquet", TABLE_SCHEMA, row_group_size=2) as out:
            out.write(values_table(3))
            out.write(values_table(0))
            out.write(values_table(2))

    art = store.run_stage("stage-a", "1", Params(), [], build)
    assert art.read_table("values.parquet").column("v").to_pylist() == [0, 1, 2, 0, 1]
    assert [e.rows for e in art.manifest.files] == [5]
    art.verify()

    def foreign(w):
        with w.table_writer("values.parquet", TABLE_SCHEMA) as out:
            out.write(values_table(3))
            out.write(pa.Table.from_arrays([pa.array([7], pa.int64())], schema=other))

    with pytest.raises(InputError, match="a chunk's schema metadata .* differs from its file's"):
        store.run_stage("stage-a", "1", Params(name="b"), [], foreign)
    assert len(store.ls("stage-a")) == 1


def test_typed_meta_is_checked_on_write_and_on_read(store):
    def twice(w):
        w.write_meta(NoteMeta(note="a", count=1))
        w.write_meta(NoteMeta(note="b", count=2))

    with pytest.raises(ArtifactError, match="metadata written twice"):
        store.run_stage("stage-a", "1", Params(), [], twice)
    art = store.run_stage("stage-a", "1", Params(name="bad"), [], lambda w: w.write_bytes("a", b"1"))
    with pytest.raises(ArtifactError, match=r"stage-a/\w+: bad NoteMeta in manifest \(note: Field required; count"):
        art.read_meta(NoteMeta)
    with pytest.raises(InputError, match=r"is not a dataset artifact \(asked for its DatasetMeta\)"):
        art.read_meta(DatasetMeta)


def test_second_run_is_a_cache_hit_that_does_no_work(store):
    calls = []

    def build(w):
        calls.append(1)
        w.write_bytes("a.bin", b"x")

    first = store.run_stage("stage-a", "1", Params(), [], build)
    second = store.run_stage("stage-a", "1", Params(), [], build)
    assert calls == [1]
    assert first.version == second.version


def test_changed_param_input_code_or_key_gives_new_version(store):
    base = store.run_stage("stage-a", "1", Params(), [], lambda w: w.write_bytes("a", b"1"))
    other_input = store.run_stage("stage-b", "1", Params(), [], lambda w: w.write_bytes("a", b"2"))
    versions = {
        base.version,
        compute_version("stage-a", "1", Params(alpha=2.0), []),
        compute_version("stage-a", "2", Params(), []),
        compute_version("stage-a", "1", Params(), [other_input.version]),
        compute_version("stage-a", "1", Params(), [], extra_key="sha-of-changed-raw-bytes"),
    }
    assert len(versions) == 5
    assert compute_version("stage-a", "1", Params(), ["b", "a"]) == compute_version("stage-a", "1", Params(), ["a", "b"])


def test_failed_build_publishes_nothing(store):
    def build(w):
        w.write_bytes("half.bin", b"partial")
        raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        store.run_stage("stage-a", "1", Params(), [], build)
    assert store.ls() == []
    version = compute_version("stage-a", "1", Params(), [])
    assert not store.fs.exists(f"{store.root}/stage-a/{version}")


def test_artifact_cannot_be_overwritten_or_opened_for_writing(store):
    art = store.run_stage("stage-a", "1", Params(), [], lambda w: w.write_bytes("a.bin", b"1"))
    with pytest.raises(ArtifactError):
        art.open("a.bin", "wb")
    again = store.run_stage("stage-a", "1", Params(), [], lambda w: w.write_bytes("a.bin", b"2"))
    assert again.read_bytes("a.bin") == b"1"


def test_writer_refuses_duplicate_and_reserved_names(store):
    def dup(w):
        w.write_bytes("a.bin", b"1")
        w.write_bytes("a.bin", b"2")

    with pytest.raises(ArtifactError, match="twice"):
        store.run_stage("stage-a", "1", Params(), [], dup)
    with pytest.raises(ArtifactError, match="invalid"):
        store.run_stage("stage-a", "1", Params(), [], lambda w: w.write_bytes("_MANIFEST.json", b"{}"))


def test_unknown_input_version_is_refused(store):
    with pytest.raises(ArtifactError, match="no artifact"):
        store.run_stage("stage-a", "1", Params(), ["deadbeef00000000"], lambda w: None)


@pytest.mark.parametrize("name", ["evaluate_scans", "Train", "_aliases", "evaluate-", ""])
def test_a_stage_name_is_lowercase_words_joined_by_hyphens(store, name):
    with pytest.raises(ValueError, match="lowercase words joined by hyphens"):
        store.run_stage(name, "1", Params(), [], lambda w: None)


def test_get_by_prefix_alias_and_lineage(store):
    raw = store.run_stage("ingest", "1", Params(name="raw"), [], lambda w: w.write_bytes("a", b"1"))
    model = store.run_stage("train", "1", Params(), [raw.version], lambda w: w.write_bytes("m", b"2"))
    report = store.run_stage("report", "1", Params(), [model.version, raw.version], lambda w: w.write_bytes("r", b"3"))
    assert store.get(model.version[:8]).version == model.version
    assert store.get(f"train/{model.version}").version == model.version
    store.set_alias("production", model.version)
    assert store.get("production").version == model.version
    assert store.aliases() == {"production": f"train/{model.version}"}
    walk = [(depth, a.stage) for depth, a in store.lineage(report.version)]
    assert walk == [(0, "report"), (1, "train"), (2, "ingest"), (1, "ingest")]
    with pytest.raises(ArtifactError, match="no artifact"):
        store.get("ffffffffffff")


def test_verify_detects_corruption(tmp_path):
    store = ArtifactStore(str(tmp_path))
    art = store.run_stage("stage-a", "1", Params(), [], lambda w: w.write_bytes("a.bin", b"good"))
    with open(art.local_path("a.bin"), "wb") as f:
        f.write(b"evil")
    with pytest.raises(ArtifactError, match="file a.bin does not match its manifest"):
        art.verify()


def test_unknown_schema_version_is_refused_on_read(tmp_path):
    store = ArtifactStore(str(tmp_path))
    future = pa.schema([pa.field("v", pa.int64())], metadata={b"spf2.schema": b"test-values", b"spf2.schema_version": b"99"})
    import pyarrow.parquet as pq

    def build(w):
        with w.open("values.parquet") as f:
            pq.write_table(pa.Table.from_arrays([pa.array([1], pa.int64())], schema=future), f)

    art = store.run_stage("stage-a", "1", Params(), [], build)
    with pytest.raises(InputError, match="version 99"):
        art.read_table("values.parquet")


def test_killed_build_leaves_no_artifact_and_next_run_sweeps(tmp_path):
    """A process SIGKILLed mid-build leaves only a temporary folder, which the next run removes."""
    root = tmp_path / "store"
    script = textwrap.dedent(
        f"""
        import os, signal
        from pydantic import BaseModel
        from stages.core.store import ArtifactStore
        class Params(BaseModel):
            alpha: float = 1.0
            name: str = "a"
        def build(w):
            w.write_bytes("half.bin", b"x" * 1000)
            os.kill(os.getpid(), signal.SIGKILL)
        ArtifactStore({str(root)!r}).run_stage("stage-a", "1", Params(), [], build)
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], cwd=os.getcwd(), check=False)
    assert proc.returncode == -9
    leftovers = sorted(os.listdir(root / "stage-a"))
    assert len(leftovers) == 2 and leftovers[0].startswith(".tmp-") and leftovers[1] == leftovers[0] + ".lock"
    store = ArtifactStore(str(root))
    assert store.ls() == []
    art = store.run_stage("stage-a", "1", Params(), [], lambda w: w.write_bytes("full.bin", b"y"))
    assert os.listdir(root / "stage-a") == [art.version]
    assert art.files == ["full.bin"]


def test_export_copies_every_payload_file(tmp_path):
    store = ArtifactStore(f"memory://store-{uuid.uuid4().hex}")
    art = store.run_stage("report", "1", Params(), [], lambda w: (w.write_bytes("a.md", b"# A"), w.write_json("b.json", [1])))
    paths = art.export(str(tmp_path / "out"))
    assert sorted(os.path.basename(p) for p in paths) == ["a.md", "b.json"]
    assert (tmp_path / "out" / "a.md").read_bytes() == b"# A"
    assert (tmp_path / "out" / "b.json").read_bytes() == art.read_bytes("b.json")
