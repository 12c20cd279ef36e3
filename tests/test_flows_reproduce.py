"""The whole Prefect flow on a very small simulated dataset, run twice: the second run is all cache hits."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from flow_config import SMALL

from flows.definitions import cached
from flows.prefect_flows import reproduce
from flows.reproduce import PRESETS
from stages.core.errors import InputError
from stages.core.store import ArtifactStore
from stages.simulate.stage import raw_drives_dir

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def run(small_run):
    """The session's run of the flow on SMALL (tests/conftest.py)."""
    return small_run


def test_flow_publishes_every_stage_and_the_reports(run):
    root, store_uri, summary = run
    store = ArtifactStore(store_uri)
    stages = {a.stage for a in store.ls()}
    assert {"ingest", "dataset", "train", "forecast", "evaluate-scans", "track", "trajectories", "detections",
            "ego", "evaluate-tracking"} <= stages
    assert len(summary["forecasts"]) == 3
    report_dir = root / "reports" / "small"
    assert json.loads((report_dir / "summary.json").read_text())["model"] == summary["model"]
    metrics = json.loads((report_dir / "trajectories" / "trajectory_metrics.json").read_text())
    assert set(metrics["methods"]) == set(summary["trajectories"])
    assert metrics["methods"]["oracle-tracks+CV"]["max_recall"] > 0.5
    front = (report_dir / "README.md").read_text()
    assert "| Setting | Metric | Identity | GT-Ego | SPFNet-RM |" in front and "| oracle-tracks+CV |" in front
    assert "![ADE over recall](trajectories/ade_over_recall.png)" in front
    # Table 3 analogue: SPF2 under both ego protocols, detect-then-forecast on the same tracker, verdict
    assert "| forecast-then-detect | clustering | SPF2: SPFNet forecasts (ego: estimated) |" in front
    assert "| forecast-then-detect | clustering | true future scans (ego: oracle) |" in front
    assert "| detect-then-forecast | clustering | S-LSTM (trained on ground-truth tracks) |" in front
    assert "| detect-then-forecast | clustering | S-LSTM (trained on tracker output) |" in front
    assert "| tracker only | clustering | tracker only: coasting over the forecast frames, no detections |" in front
    assert "**Verdict.**" in front and "tracker-only control" in front
    assert "| clustering + AB3DMOT-style tracker | Car |" in front
    assert any(name.startswith("SPF2: SPFNet forecasts (ego: estimated)") for name in metrics["methods"])
    lineage = {a.stage for _, a in store.lineage(summary["scan_report"])}
    assert {"forecast", "train", "dataset", "ingest"} <= lineage


def test_second_run_is_all_cache_hits(run):
    root, store_uri, summary = run
    before = {(a.version, a.manifest.created) for a in ArtifactStore(store_uri).ls()}
    again = reproduce(preset="small", config=SMALL, store=store_uri, out_dir=str(root / "reports"))
    assert again == summary
    assert {(a.version, a.manifest.created) for a in ArtifactStore(store_uri).ls()} == before


def test_unknown_preset_is_a_clear_error(prefect_harness, tmp_path):
    assert "tiny" in PRESETS
    with pytest.raises(InputError, match="unknown reproduce preset 'nope'"):
        reproduce.fn(preset="nope", store=str(tmp_path))


def test_a_given_raw_folder_is_only_read(prefect_harness, tmp_path):
    raw = tmp_path / "raw"
    raw.mkdir()
    with pytest.raises(InputError, match="no kitti-raw sequences"):
        reproduce(preset="small", config=SMALL, store=str(tmp_path / "store"), raw_dir=str(raw),
                  out_dir=str(tmp_path / "reports"))
    assert list(raw.iterdir()) == []


def test_a_cached_rerun_needs_no_prefect_and_no_dask(run, monkeypatch, tmp_path):
    """Everything cached: the versions are resolved without a Dask cluster (or Prefect), nothing is built."""
    root, store_uri, summary = run

    def no_cluster(*args, **kwargs):
        raise AssertionError("a cache hit started a Dask cluster")

    monkeypatch.setattr("dask.distributed.LocalCluster", no_cluster)
    before = {(a.version, a.manifest.created) for a in ArtifactStore(store_uri).ls()}
    assert cached("reproduce", preset="small", config=SMALL, store=store_uri, out_dir=str(root / "reports")) == summary
    assert {(a.version, a.manifest.created) for a in ArtifactStore(store_uri).ls()} == before
    # a new store holds none of it: the first stage that would build stops the resolution, nothing is written
    raw = raw_drives_dir(store_uri, SMALL.simulate)
    fresh = tmp_path / "fresh"
    assert cached("reproduce", preset="small", config=SMALL, store=str(fresh), raw_dir=raw, out_dir=str(tmp_path)) is None
    assert not fresh.exists() or ArtifactStore(str(fresh)).ls() == []


def test_a_cached_rerun_imports_no_torch_dask_prefect_or_open3d(run, tmp_path):
    """An all-cached rerun in a fresh process resolves every version and exports the reports without
    importing the libraries only builds need (what keeps it to a few seconds; benchmarks/startup.py)."""
    _, store_uri, _ = run
    heavy = ["torch", "open3d", "distributed", "prefect"]
    code = ("import json, sys; from flow_config import SMALL; from flows.definitions import cached; "
            "summary = cached('reproduce', preset='small', config=SMALL, store=sys.argv[1], out_dir=sys.argv[2]); "
            f"print(json.dumps([summary is not None, [n for n in {heavy!r} if n in sys.modules]]))")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}
    done = subprocess.run([sys.executable, "-c", code, store_uri, str(tmp_path)], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=600, check=True)
    assert json.loads(done.stdout.strip().splitlines()[-1]) == [True, []]


def test_fresh_processes_give_the_same_bytes_and_seeds_a_spread(run, prefect_harness, tmp_path):
    """The same setting run again in a fresh process (two seeds there) publishes every artifact of the first
    run with the same version and byte-identical files (but the front page, titled by its folder), and over
    both seeds a front page of mean ± std."""
    _, store_uri, _ = run
    other = tmp_path / "store"
    code = ("import sys; from flow_config import SMALL; from flows.definitions import run_or_reuse; "
            "run_or_reuse('reproduce', preset='small', config=SMALL.model_copy(update={'seeds': 2}), store=sys.argv[1], "
            "out_dir=sys.argv[2])")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}
    done = subprocess.run([sys.executable, "-c", code, str(other), str(tmp_path / "reports")], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=1800, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    again = {(a.stage, a.version): a for a in ArtifactStore(str(other)).ls()}
    # every artifact but the one-seed front page, whose title is its report folder's name (here "seed-0")
    for artifact in ArtifactStore(store_uri).ls():
        if artifact.stage == "evaluate-summary":
            continue
        twin = again.get((artifact.stage, artifact.version))
        assert twin is not None, f"{artifact.stage}/{artifact.version} not rebuilt with the same version"
        differ = sorted({f.name for f in twin.manifest.files} ^ {f.name for f in artifact.manifest.files}
                        | {a.name for a, b in zip(artifact.manifest.files, twin.manifest.files, strict=False) if a != b})
        assert not differ, f"{artifact.stage}/{artifact.version}: {differ} differ"
    front = (tmp_path / "reports" / "small" / "README.md").read_text()
    assert "end-to-end results over 2 training seeds (0, 1)" in front and " ± " in front
    assert "[seed 1](seed-1/README.md)" in front and (tmp_path / "reports" / "small" / "seed-1" / "README.md").is_file()
