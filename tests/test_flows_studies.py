"""Retraining of the SPF2 pipeline as drives arrive (promotion by held-out CD and SPF2 AADE) and the
data-scaling study over seeds, on tiny data."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from flow_config import SMALL
from flow_trace import traced
from spf2_cli import run_spf2

from flows.definitions import run_or_reuse
from flows.graph import plan_flow
from flows.prefect_flows import retrain, scaling
from flows.reproduce import resolve_setting
from flows.scaling import SUFFIX as SCALING_SUFFIX
from flows.scaling import scaling_pipeline, study_sizes
from stages.core.config_files import config_yaml
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.detect.config import FinetuneParams
from stages.evaluate.promotion import PROMOTION_RULE, PipelineScores
from stages.evaluate.scaling_report import spf2_method

LEARNED = SMALL.model_copy(update={"detector_preset": "tiny", "detector_epochs": 1,
                                   "finetune": FinetuneParams(epochs=1, origin_stride=5)})
"""SMALL with the learned detector (one epoch of pretraining, one of fine-tuning on forecasts)."""
SIZES, SEEDS = (2, 3), 2


@pytest.fixture(scope="module")
def studies(tmp_path_factory, small_run):
    """Two retrainings (the second after a new drive) and a scaling study, on a copy of the store of the session's
    reproduce run of SMALL (tests/conftest.py): the same drives, so their ingest, split and the first SPFNet of
    the flows are cache hits; everything the studies add is built here."""
    root = tmp_path_factory.mktemp("studies")
    store, out = str(root / "store"), str(root / "reports")
    shutil.copytree(small_run[1], store, symlinks=True)
    first = retrain(preset="small", config=LEARNED, store=store, out_dir=out)
    second = retrain(preset="small", config=LEARNED, store=store, out_dir=out, add_drives=1)
    study = scaling(preset="small", config=SMALL, drives=SIZES, store=store, out_dir=out, seeds=SEEDS)
    return store, first, second, study


def finetuned(store: ArtifactStore) -> set[str]:
    return {a.version for a in store.ls("finetune-detector")}


def test_retraining_promotes_a_pipeline_and_refits_the_detector_for_a_new_spfnet(studies):
    store_uri, first, second, _ = studies
    store = ArtifactStore(store_uri)
    assert first["promoted"] and first["current"] is None
    assert second["current"] == first["candidate"] and second["candidate"] != first["candidate"]
    assert second["test_dataset"] == first["test_dataset"]
    assert second["labelled_dataset"] == first["labelled_dataset"]  # the new drive is unlabeled
    old, new = (second["pipelines"][first["candidate"]], second["pipelines"][second["candidate"]])
    assert new["spfnet"] != old["spfnet"]
    assert new["real_detector"] == old["real_detector"]  # pretrained once, on the labelled drives
    assert new["forecast_detector"] != old["forecast_detector"]  # re-fine-tuned on the new model's forecasts
    assert finetuned(store) == {old["forecast_detector"], new["forecast_detector"]}
    inputs = store.get(new["forecast_detector"]).inputs  # a manifest lists its inputs sorted
    assert len(inputs) == 2 and new["real_detector"] in inputs
    (tuned_on,) = set(inputs) - {new["real_detector"]}
    assert set(store.get(tuned_on).inputs) == {new["spfnet"], second["labelled_dataset"]}  # its forecasts of them
    rule_says = PROMOTION_RULE.decide(
        second["candidate"], PipelineScores(cd=second["candidate_cd"], aade=second["candidate_aade"],
                                            afde=second["candidate_afde"]),
        second["current"], PipelineScores(cd=second["current_cd"], aade=second["current_aade"], afde=second["current_afde"]),
    )
    assert second["promoted"] == rule_says.promote and second["reason"].startswith(rule_says.reason)
    assert second["rule"] == PROMOTION_RULE.model_dump()
    assert store.get("production-small").stage == "pipeline"
    assert second["production"] == (second["candidate"] if second["promoted"] else first["candidate"])
    history = store.alias_history("production-small")
    assert [(e.version, e.moved) for e in history] == [(first["candidate"], True),
                                                       (second["production"], second["promoted"])]
    assert history[1].metrics == {"candidate_cd": second["candidate_cd"], "current_cd": second["current_cd"],
                                  "candidate_aade": second["candidate_aade"], "current_aade": second["current_aade"]}
    assert history[1].reason == second["reason"] and f"SPFNet {new['spfnet']}" in history[1].reason
    shown = run_spf2("artifacts", "alias", "production-small", "--history", "--store", store_uri)
    assert shown.returncode == 0, shown.stderr
    assert [line.split()[2] for line in shown.stdout.splitlines()] == [
        f"pipeline/{first['candidate']}", f"pipeline/{second['production']}"]
    assert len(store.ls("ingest")) == SMALL.drives + 1


def test_scaling_reports_cd_emd_and_spf2_aade_per_size_over_seeds(studies):
    store_uri, _, second, study = studies
    assert study["test_dataset"] == second["test_dataset"]
    store = ArtifactStore(store_uri)
    report = store.get(study["report"])
    rows = report.read_json("scaling.json")["rows"]
    assert [(r["method"], r["drives"]) for r in rows] == [("SPF2", 2), ("SPF2", 3), ("Identity", None),
                                                          ("DtF CV", None), ("DtF LSTM", None)]
    for r in rows[:2]:
        assert set(r["per_seed"]) == {"0", "1"}
        assert all(v["cd"] > 0 and v["emd"] > 0 and isinstance(v["aade"], float) for v in r["per_seed"].values())
        assert r["stats"]["cd"]["n"] == SEEDS and r["stats"]["cd"]["std"] > 0  # the seeds train different models
        assert r["hours"] == pytest.approx(r["drives"] * SMALL.frames_per_drive / 10.0 / 3600.0)
    assert rows[2]["stats"]["cd"]["std"] == 0.0  # Identity: the same forecasts in every seed
    models = [seed["models"] for seed in study["seeds"].values()]
    assert len({m for seed in models for m in seed}) == len(SIZES) * SEEDS
    trajectories = store.get(study["seeds"]["0"]["trajectories"]).read_json("trajectory_metrics.json")
    assert set(trajectories["methods"]) == {spf2_method(2), spf2_method(3), "DtF CV", "DtF LSTM"}
    out = Path(store_uri).parent / "reports" / "small-scaling"
    page = (out / "README.md").read_text()
    assert "| SPF2 (SPFNet) | 3 | " in page and "| DtF LSTM (reference) | - | - | - | - | " in page
    assert " ± " in page and "**Closing note.** SPF2 AADE went from " in page and "## Each seed" in page
    assert (out / "scaling.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "scaling.json").read_text())["rows"] == rows


def test_cached_reruns_need_no_prefect_and_no_dask_and_refit_nothing(studies, monkeypatch, tmp_path):
    """A rerun with nothing new resolves every version without a Dask cluster or a Prefect flow run: the
    retraining with no new drive trains no SPFNet and fine-tunes no detector."""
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
    assert run_or_reuse("scaling", preset="small", config=SMALL, drives=(3, 2), store=store_uri, out_dir=out,
                        seeds=SEEDS) == study
    decision = run_or_reuse("retrain", preset="small", config=LEARNED, store=store_uri, out_dir=out)
    assert decision["candidate"] == second["candidate"] and decision["test_dataset"] == second["test_dataset"]
    assert decision["production"] == store.get("production-small").version == second["production"]
    assert {(a.version, a.manifest.created) for a in store.ls()} == before
    config = tmp_path / "small.yaml"
    config.write_text(config_yaml(SMALL, "small"))
    shown = run_spf2("scaling", "--config", str(config), "--drives", "2,3", "--seeds", str(SEEDS), "--store", store_uri,
                     "--out", out)
    assert shown.returncode == 0, shown.stderr
    assert "| SPF2 (SPFNet) | 2 | " in shown.stdout and shown.stdout.splitlines()[-1] == study["report_dir"]


def test_the_labelled_drives_must_be_in_every_training_set():
    assert study_sizes((3, 2, 3), None) == ((2, 3), 2)
    with pytest.raises(InputError, match=r"--labelled-drives: expected 1 to 2 \(the smallest size\), got 3"):
        study_sizes((3, 2), 3)


def test_the_plan_of_the_study_is_the_graph_of_stage_runs_it_ran(studies, tmp_path):
    """`spf2 graph --flow scaling` plans the stage runs the study ran (flows.graph), each reading the same runs."""
    store, _, _, _ = studies
    config = SMALL.model_copy(update={"seeds": SEEDS})
    planned = plan_flow("scaling", "small", config, SIZES, store)
    run = resolve_setting("small", config, store, None, str(tmp_path), SCALING_SUFFIX, builds=False)
    assert [(node.stage, node.inputs) for node in planned] == traced(
        lambda call: scaling_pipeline(run, SIZES, None, None, 1, None, call))
    assert sum(node.stage == "train" for node in planned) == len(SIZES) * SEEDS
