"""Retraining as drives arrive (promotion by held-out CD) and the data-scaling study, on tiny data."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from flow_config import SMALL

from flows.prefect_flows import retrain, scaling
from flows.retrain import retrain_or_reuse
from flows.scaling import scaling_or_reuse
from stages.core.store import ArtifactStore


@pytest.fixture(scope="module")
def studies(tmp_path_factory, prefect_harness):
    root = tmp_path_factory.mktemp("studies")
    store, out = str(root / "store"), str(root / "reports")
    first = retrain(preset="small", config=SMALL, store=store, out_dir=out)
    second = retrain(preset="small", config=SMALL, store=store, out_dir=out, add_drives=1)
    study = scaling(preset="small", config=SMALL, drives=(2, 3), store=store, out_dir=out)
    return store, first, second, study


def test_first_retrain_promotes_and_a_new_drive_retrains(studies):
    store_uri, first, second, _ = studies
    store = ArtifactStore(store_uri)
    assert first["promoted"] and first["current"] is None
    assert store.get("production-small").version in {first["candidate"], second["candidate"]}
    assert second["current"] == first["candidate"]
    assert second["candidate"] != first["candidate"]
    assert second["test_dataset"] == first["test_dataset"]
    better = second["candidate_cd"] < second["current_cd"]
    assert second["promoted"] == better
    assert second["production"] == (second["candidate"] if better else first["candidate"])
    assert len(store.ls("ingest")) == SMALL.drives + 1


def test_scaling_scores_each_size_on_the_same_test_drives(studies):
    store_uri, _, second, study = studies
    assert study["test_dataset"] == second["test_dataset"]
    report = ArtifactStore(store_uri).get(study["report"])
    records = report.read_json("scaling.json")
    by_method = {}
    for record in records:
        by_method.setdefault(record["method"], {})[record["drives"]] = record
    assert set(by_method) == {"Identity", "SPFNet-RM"}
    identity = by_method["Identity"]
    assert identity[2]["cd"] == pytest.approx(identity[3]["cd"], rel=1e-12)
    assert all(r["cd"] > 0 and r["frames"] > 0 for r in records)
    assert json.loads(report.read_bytes("scaling.json")) == records
    assert report.read_bytes("scaling.png")[:4] == b"\x89PNG"


def test_cached_reruns_need_no_prefect_and_no_dask(studies, monkeypatch):
    """A rerun with nothing new resolves every version without a Dask cluster or a Prefect flow run."""
    store_uri, _, second, study = studies
    out = str(Path(store_uri).parent / "reports")

    def refused(what):
        def fail(*args, **kwargs):
            raise AssertionError(f"a cache hit started {what}")
        return fail

    monkeypatch.setattr("dask.distributed.LocalCluster", refused("a Dask cluster"))
    monkeypatch.setattr("flows.prefect_flows.scaling", refused("the scaling flow"))
    monkeypatch.setattr("flows.prefect_flows.retrain", refused("the retrain flow"))
    store = ArtifactStore(store_uri)
    before = {(a.version, a.manifest.created) for a in store.ls()}
    assert scaling_or_reuse(preset="small", config=SMALL, drives=(3, 2), store=store_uri, out_dir=out) == study
    decision = retrain_or_reuse(preset="small", config=SMALL, store=store_uri, out_dir=out)
    assert decision["candidate"] == second["candidate"] and decision["test_dataset"] == second["test_dataset"]
    assert decision["production"] == store.get("production-small").version == second["production"]
    assert decision["promoted"] is False  # the same candidate against the same production model
    assert {(a.version, a.manifest.created) for a in store.ls()} == before
