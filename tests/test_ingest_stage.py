"""Ingest stage on simulated KITTI raw drives: tables, cache hits, incremental growth, quarantine."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from schemas.tables import frames_arrays
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.ingest.stage import IngestParams, run_ingest, run_split, run_subset, split_names
from stages.simulate.config import preset_params
from stages.simulate.stage import run_simulate

FRAMES = 6


def simulate(raw: Path, drives: int) -> None:
    params = preset_params("tiny").model_copy(update={"drives": drives, "frames_per_drive": FRAMES})
    run_simulate(params, str(raw), n_workers=1, processes=False)


@pytest.fixture(scope="module")
def raw_two(tmp_path_factory) -> Path:
    raw = tmp_path_factory.mktemp("raw")
    simulate(raw, 2)
    return raw


def ingest(store: ArtifactStore, raw: Path, **kw) -> object:
    params = IngestParams(source="kitti-raw", path=str(raw), preset="tiny-32x512", processes=False, **kw)
    return run_ingest(store, params)


def scan_files(raw: Path) -> list[Path]:
    return sorted(raw.glob("*/*_sync/velodyne_points/data/*.bin"))


def test_ingest_writes_frames_points_boxes(raw_two, tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    dataset = ingest(store, raw_two)
    assert dataset.stage == "dataset"
    assert len(dataset.meta["sequences"]) == 2 and dataset.meta["quarantined"] == []
    seq = store.get(dataset.meta["sequences"][0])
    frames = seq.read_table("frames.parquet")
    points = seq.read_table("points.parquet")
    arrays = frames_arrays(frames)
    first_drive = sorted(scan_files(raw_two))[:FRAMES]
    expected_counts = [os.path.getsize(p) // 16 for p in first_drive]
    assert arrays["num_points"].tolist() == expected_counts
    assert points.num_rows == sum(expected_counts)
    raw0 = np.fromfile(first_drive[0], np.float32).reshape(-1, 4)
    frame0 = points.filter(points.column("frame").to_numpy() == 0)
    assert np.array_equal(frame0.column("x").to_numpy(), raw0[:, 0])
    assert arrays["range"].shape == (FRAMES, 32, 512)
    assert np.all(arrays["mask"] == (arrays["range"] > 0))
    assert np.all(arrays["mask"].sum(axis=(1, 2)) <= arrays["num_points"])
    assert np.allclose(arrays["pose"][:, 3], [0, 0, 0, 1])
    assert np.all(np.diff(arrays["timestamp"]) > 0)
    assert seq.read_table("boxes.parquet").num_rows > 0
    assert seq.manifest.files[1].rows == FRAMES


def test_second_ingest_is_a_cache_hit_without_a_dask_cluster(raw_two, tmp_path, monkeypatch):
    store = ArtifactStore(str(tmp_path / "store"))
    first = ingest(store, raw_two)
    before = {(a.version, a.manifest.created) for a in store.ls()}

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cache hit started a Dask cluster")

    monkeypatch.setattr("dask.distributed.LocalCluster", no_cluster)
    second = ingest(store, raw_two)
    assert second.version == first.version
    assert {(a.version, a.manifest.created) for a in store.ls()} == before


def test_a_new_drive_ingests_only_that_drive(raw_two, tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(raw_two, raw)
    store = ArtifactStore(str(tmp_path / "store"))
    first = ingest(store, raw)
    old = {a.version: a.manifest.created for a in store.ls("ingest")}
    simulate(raw, 3)
    grown = ingest(store, raw)
    assert grown.version != first.version
    assert grown.meta["sequences"][:2] == first.meta["sequences"]
    now = {a.version: a.manifest.created for a in store.ls("ingest")}
    assert len(now) == 3 and all(now[v] == created for v, created in old.items())
    held_out = first.meta["sequence_names"][:1]
    assert run_subset(store, first.version, held_out, "test").version == run_subset(
        store, grown.version, held_out, "test"
    ).version


def test_changed_raw_byte_gives_a_new_sequence_version(raw_two, tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(raw_two, raw)
    store = ArtifactStore(str(tmp_path / "store"))
    first = ingest(store, raw)
    scan = scan_files(raw)[-1]
    data = bytearray(scan.read_bytes())
    data[0] ^= 0x01
    scan.write_bytes(bytes(data))
    second = ingest(store, raw)
    assert second.meta["sequences"][0] == first.meta["sequences"][0]
    assert second.meta["sequences"][1] != first.meta["sequences"][1]


def test_bad_sequence_is_quarantined_with_its_file_named(raw_two, tmp_path):
    raw = tmp_path / "raw"
    shutil.copytree(raw_two, raw)
    bad = scan_files(raw)[-1]
    bad.write_bytes(bad.read_bytes()[:-3])
    store = ArtifactStore(str(tmp_path / "store"))
    dataset = ingest(store, raw)
    assert len(dataset.meta["sequences"]) == 1
    [record] = dataset.meta["quarantined"]
    assert record["sequence"].endswith("drive_0002_sync")
    assert bad.name in record["reason"]
    assert len(store.ls("ingest")) == 1
    with pytest.raises(InputError, match=bad.name):
        ingest(store, raw, strict=True)


def test_unknown_preset_and_an_empty_folder_are_clear_errors(raw_two, tmp_path):
    """(The unknown --source is tested through the CLI: tests/test_cli_errors.py.)"""
    store = ArtifactStore(str(tmp_path / "store"))
    with pytest.raises(InputError, match="unknown range-map preset|unknown .*preset"):
        run_ingest(store, IngestParams(source="kitti-raw", path=str(raw_two), preset="nope", processes=False))
    with pytest.raises(InputError, match="no kitti-raw sequences"):
        run_ingest(store, IngestParams(source="kitti-raw", path=str(tmp_path), preset="tiny-32x512", processes=False))


def test_split_keeps_the_test_set_fixed_as_drives_arrive(raw_two, tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    dataset = ingest(store, raw_two)
    names = dataset.meta["sequence_names"]
    train, test = split_names(names, 1)
    assert test == [min(names)]
    assert split_names([*names, "2030_01_01_drive_0099_sync"], 1)[1] == test
    subset = run_subset(store, dataset.version, train, "train")
    assert subset.meta["sequence_names"] == train
    assert subset.meta["sequences"] == [dataset.meta["sequences"][1]]
    assert subset.meta["range_spec"] == dataset.meta["range_spec"]
    with pytest.raises(InputError, match="no sequences"):
        run_subset(store, dataset.version, ["missing"], "x")
    # the split of the flows: the same subsets, or the first n training drives per size n
    (whole,), held_out = run_split(store, dataset.version, 1)
    assert whole.version == subset.version and held_out.meta["sequence_names"] == test
    (first,), again = run_split(store, dataset.version, 1, (1,))
    assert first.meta["sequence_names"] == train[:1] and again.version == held_out.version
    assert first.version == run_subset(store, dataset.version, train[:1], "train-1-drives").version
    with pytest.raises(InputError, match="the study needs 2 training drives; the dataset has 1"):
        run_split(store, dataset.version, 1, (1, 2))


def test_a_drive_written_in_chunks_equals_the_drive_written_whole(raw_two, tmp_path, monkeypatch):
    """6 frames in chunks of 4 and 2 give the same rows as one chunk of 6, and the same version."""
    whole = ingest(ArtifactStore(str(tmp_path / "whole")), raw_two)
    monkeypatch.setattr("stages.ingest.stage.FRAMES_GROUP_ROWS", 4)
    store = ArtifactStore(str(tmp_path / "chunked"))
    chunked = ingest(store, raw_two)
    assert chunked.version == whole.version  # the layout is not part of the version: the rows are
    for a, b in zip(whole.meta["sequences"], chunked.meta["sequences"], strict=True):
        one, two = ArtifactStore(str(tmp_path / "whole")).get(a), store.get(b)
        for name in ("frames.parquet", "points.parquet", "boxes.parquet"):
            assert two.read_table(name).equals(one.read_table(name), check_metadata=True), name
        assert [f.rows for f in two.manifest.files] == [f.rows for f in one.manifest.files]
        assert two.meta == one.meta


def test_a_bad_scan_in_a_later_chunk_leaves_nothing_of_its_drive(raw_two, tmp_path, monkeypatch):
    """The first chunk of drive 2 is written before its last scan turns out truncated: all of it goes."""
    monkeypatch.setattr("stages.ingest.stage.FRAMES_GROUP_ROWS", 4)
    raw = tmp_path / "raw"
    shutil.copytree(raw_two, raw)
    bad = scan_files(raw)[-1]
    bad.write_bytes(bad.read_bytes()[:-3])
    store = ArtifactStore(str(tmp_path / "store"))
    dataset = ingest(store, raw)
    [record] = dataset.meta["quarantined"]
    assert record["sequence"].endswith("drive_0002_sync") and bad.name in record["reason"]
    assert len(store.ls("ingest")) == 1
    assert len(list((tmp_path / "store" / "ingest").iterdir())) == 1  # no half-written folder either
