"""The history of an alias: every move and every refused promotion, kept in the store, shown by the CLI."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from pydantic import BaseModel
from spf2_cli import one_line_error, run_spf2

from flows import production_alias
from flows.tasks import promotion
from stages.core.errors import ArtifactError
from stages.core.store import ArtifactStore
from stages.evaluate.promotion import PipelineParams, PipelineScores, run_pipeline_record

ALIAS = "production-small"


class Params(BaseModel):
    name: str


@pytest.fixture
def models(tmp_path) -> tuple[ArtifactStore, str, str]:
    """A store with two model artifacts (the store's real write path; their payload does not matter here)."""
    store = ArtifactStore(str(tmp_path / "store"))
    old, new = (store.run_stage("train", "1", Params(name=name), [], lambda w: w.write_bytes("m", b"1")).version
                for name in ("old", "new"))
    return store, old, new


def pipelines(store: ArtifactStore, *models: str) -> list[str]:
    """A pipeline artifact of each model, with the clustering detector."""
    return [run_pipeline_record(store, PipelineParams(spfnet=m, real_detector="clustering",
                                                      forecast_detector="clustering")).version for m in models]


def scores(cd: float, aade: float | None) -> PipelineScores:
    return PipelineScores(cd=cd, aade=aade, afde=aade)


def test_retraining_aliases_are_per_preset():
    assert production_alias("small") == ALIAS
    assert production_alias("kitti-1s") == "production-kitti-1s"


def test_promotions_and_refusals_are_appended_with_metrics_preset_and_reason(models):
    store, old_model, new_model = models
    old, new = pipelines(store, old_model, new_model)
    before = datetime.now(UTC)
    first = promotion(store, ALIAS, "small", old, scores(0.5, 1.0), None, None)
    refused = promotion(store, ALIAS, "small", new, scores(0.7, 0.9), old, scores(0.5, 1.0))
    same = promotion(store, ALIAS, "small", old, scores(0.5, 1.0), old, scores(0.5, 1.0))
    promoted = promotion(store, ALIAS, "small", new, scores(0.5, 0.8), old, scores(0.5, 1.0))
    assert [d["promoted"] for d in (first, refused, same, promoted)] == [True, False, False, True]
    assert (refused["production"], promoted["production"]) == (old, new)
    history = store.alias_history(ALIAS)
    assert [(e.version, e.moved) for e in history] == [(old, True), (old, False), (new, True)]  # `same` decided nothing
    assert [e.metrics for e in history] == [
        {"candidate_cd": 0.5, "current_cd": None, "candidate_aade": 1.0, "current_aade": None},
        {"candidate_cd": 0.7, "current_cd": 0.5, "candidate_aade": 0.9, "current_aade": 1.0},
        {"candidate_cd": 0.5, "current_cd": 0.5, "candidate_aade": 0.8, "current_aade": 1.0}]
    assert all(e.preset == "small" and e.stage == "pipeline" for e in history)
    assert history[1].reason == refused["reason"] and f"refused {new}" in history[1].reason
    assert "held-out CD 0.7000 against 0.5000" in history[1].reason and "more than 5% worse" in history[1].reason
    assert f"SPF2 AADE 0.800 m against 1.000 m of the current pipeline {old}" in history[2].reason
    assert f"candidate: SPFNet {new_model}, detector clustering" in history[2].reason
    times = [e.time for e in history]
    assert times == sorted(times) and times[0] >= before and all(t.utcoffset().total_seconds() == 0 for t in times)
    assert store.get(ALIAS).version == new


def test_a_hand_set_alias_is_recorded_and_keeping_a_missing_alias_is_refused(models):
    store, old, _ = models
    store.set_alias(ALIAS, old)
    (event,) = store.alias_history(ALIAS)
    assert (event.version, event.moved, event.reason, event.preset) == (old, True, "set by hand", None)
    with pytest.raises(ArtifactError, match="no alias 'production-other'"):
        store.keep_alias("production-other", "refused")
    assert store.alias_history("production-other") == []
    assert store.aliases() == {ALIAS: f"train/{old}"}  # the history and lock files are not aliases


def test_a_corrupt_history_line_is_named_by_file_and_line(models):
    store, old, new = models
    store.set_alias(ALIAS, old)
    path = f"{store.root}/_aliases/{ALIAS}.history.jsonl"
    with open(path, "ab") as f:
        f.write(b'{"stage": "train", "version": "../../etc"}\n')
    with pytest.raises(ArtifactError, match=rf"{ALIAS}\.history\.jsonl:2: corrupt alias history line"):
        store.alias_history(ALIAS)
    store.set_alias(ALIAS, new)  # appending keeps every earlier line byte for byte, the bad one too
    with open(path, "rb") as f:
        assert f.read().splitlines()[1] == b'{"stage": "train", "version": "../../etc"}'
    error = one_line_error(run_spf2("artifacts", "alias", ALIAS, "--history", "--store", store.root))
    assert f"{path}:2: corrupt alias history line" in error


def test_cli_shows_the_history_and_wants_a_version_or_history(models):
    store, old_model, new_model = models
    old, new = pipelines(store, old_model, new_model)
    promotion(store, ALIAS, "small", old, scores(0.5, 1.0), None, None)
    promotion(store, ALIAS, "small", new, scores(0.7, 0.9), old, scores(0.5, 1.0))
    shown = run_spf2("artifacts", "alias", ALIAS, "--history", "--store", store.root)
    assert shown.returncode == 0, shown.stderr
    first, second = shown.stdout.splitlines()
    assert (f"moved  pipeline/{old}  preset=small  candidate_cd=0.5 current_cd=- candidate_aade=1 current_aade=-  "
            f"promoted {old}") in first
    assert (f"kept   pipeline/{old}  preset=small  candidate_cd=0.7 current_cd=0.5 candidate_aade=0.9 current_aade=1  "
            f"refused {new}") in second
    assert first[:20].endswith("Z") and first[:4].isdigit()
    error = one_line_error(run_spf2("artifacts", "alias", ALIAS, "--store", store.root))
    assert error == "error: artifacts alias: give either VERSION (point NAME at it) or --history (show it)"


def test_a_history_line_with_control_characters_is_refused_not_printed(models):
    store, old, _ = models
    store.set_alias(ALIAS, old)
    path = f"{store.root}/_aliases/{ALIAS}.history.jsonl"
    with open(path, "rb") as f:
        line = f.read().replace(b"set by hand", b"set by \\u001b[2Jhand")
    with open(path, "wb") as f:
        f.write(line)
    with pytest.raises(ArtifactError, match=rf"{ALIAS}\.history\.jsonl:1: corrupt alias history line \(reason"):
        store.alias_history(ALIAS)

