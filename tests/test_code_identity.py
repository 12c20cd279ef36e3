"""Code identity by content (issue 23 item 3): a stage's code version is a hash of the source it runs,
and a cache miss names its cause.

Unit tests compute identities in a fresh interpreter over a small tree of demo packages (the import
closure, the normalisation, the kept analyses); the end-to-end test runs a real chain of two stages,
track then evaluate-tracking, from a copy of the packages twice, then after editing each, DVC-style:
what did not change is never rebuilt, what did is, and the log says why.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from pydantic import BaseModel

from schemas.manifest import Manifest, build_manifest, key_id, manifest_seal, signature_problem
from stages.core.code_identity import CodeIdentity, code_identity, code_version
from stages.core.staleness import RunKey, changed_params, miss_cause
from stages.core.store import ArtifactStore

REPO = Path(__file__).resolve().parents[1]
IDENTITY = ("import json, sys; from stages.core.code_identity import code_identity; "
            "identity = code_identity(sys.argv[1]); "
            "print(json.dumps({'version': identity.version, 'modules': dict(identity.modules), "
            "'heavy': sorted(name for name in sys.argv[2:] if name in sys.modules)}))")
HEAVY = ("torch", "numpy", "pyarrow", "pydantic", "open3d", "dask", "scipy")
DEMO = {
    "stages/demo/__init__.py": "",
    "stages/demo/stage.py": '''
        """The demo stage."""

        from schemas.thing import THING
        from stages.demo import sub

        from . import helper

        PLUGIN = "stages.demo.plugin"  # loaded with importlib.import_module


        def run() -> int:
            """Run it."""
            from .lazy import value

            return helper.twice(value()) + THING + sub.ONE
        ''',
    "stages/demo/helper.py": '''
        """Helpers."""


        def twice(x: int) -> int:
            """Twice ``x``."""
            return 2 * x  # doubled
        ''',
    "stages/demo/sub.py": "ONE = 1\n",
    "stages/demo/lazy.py": "from .. import common\n\n\ndef value() -> int:\n    return common.BASE\n",
    "stages/demo/plugin.py": "",
    "stages/common.py": "BASE = 1\n",
    "stages/other/__init__.py": "",
    "stages/other/unused.py": "X = 1\n",
    "schemas/__init__.py": "",
    "schemas/thing.py": "THING = 1\n",
}
"""A tree of demo modules: every kind of import the closure follows, and a package it must not reach."""


def identity_in(tree: Path, module: str) -> dict:
    """{"version", "modules", "heavy"} of ``module`` computed by a fresh interpreter over ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run([sys.executable, "-c", IDENTITY, module, *HEAVY], cwd=tree, env=env,
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


@pytest.fixture()
def demo(tmp_path: Path) -> Path:
    """The demo tree beside a copy of the code-identity module (and the empty packages above it)."""
    for name in ("stages/__init__.py", "stages/core/__init__.py", "stages/core/code_identity.py"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(REPO / name, tmp_path / name)
    for name, text in DEMO.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(textwrap.dedent(text).lstrip())
    return tmp_path


def test_the_closure_follows_every_kind_of_import_and_nothing_else(demo: Path) -> None:
    identity = identity_in(demo, "stages.demo.stage")
    assert sorted(identity["modules"]) == [
        "schemas/__init__.py", "schemas/thing.py",
        "stages/__init__.py", "stages/common.py", "stages/demo/__init__.py", "stages/demo/helper.py",
        "stages/demo/lazy.py", "stages/demo/plugin.py", "stages/demo/stage.py", "stages/demo/sub.py",
    ]
    assert len(identity["version"]) == 16 and all(len(d) == 12 for d in identity["modules"].values())
    assert identity["heavy"] == []


def test_comments_docstrings_and_layout_keep_the_version(demo: Path) -> None:
    before = identity_in(demo, "stages.demo.stage")
    (demo / "stages/demo/helper.py").write_text(
        '"""Helpers, documented at length."""\n# a comment\n\n\n\ndef twice(x: int) -> int:\n'
        '    """Twice ``x``, now said otherwise."""\n\n    return (2 *\n            x)\n'
    )
    assert identity_in(demo, "stages.demo.stage") == before


def test_a_code_edit_changes_the_version_and_only_that_module_digest(demo: Path) -> None:
    before = identity_in(demo, "stages.demo.stage")  # also keeps each analysis in __pycache__
    helper = demo / "stages/demo/helper.py"
    helper.write_text(helper.read_text().replace("2 * x", "3 * x"))
    after = identity_in(demo, "stages.demo.stage")
    assert after["version"] != before["version"]
    changed = {path for path in before["modules"] if before["modules"][path] != after["modules"][path]}
    assert changed == {"stages/demo/helper.py"}


def test_a_module_outside_the_closure_does_not_count(demo: Path) -> None:
    before = identity_in(demo, "stages.demo.stage")
    (demo / "stages/other/unused.py").write_text("X = 2\n")
    assert identity_in(demo, "stages.demo.stage") == before


def test_a_corrupt_kept_analysis_is_parsed_again(demo: Path) -> None:
    before = identity_in(demo, "stages.demo.stage")
    kept = list((demo / "stages/demo/__pycache__").glob("helper.*.spf2-code.json"))
    assert len(kept) == 1
    kept[0].write_text("{not json")
    assert identity_in(demo, "stages.demo.stage") == before


def test_real_stages_are_identified_without_importing_them() -> None:
    detect = identity_in(REPO, "stages.detect.stage")
    assert detect["heavy"] == []  # parsing only: a cached rerun stays fast
    assert "stages/detect/clustering.py" in detect["modules"]  # named for importlib.import_module
    track = code_identity("stages.track.stage")
    assert "stages/core/store.py" in track.modules and "stages/track/tracker.py" in track.modules
    assert not any(path.startswith("stages/evaluate/") for path in track.modules)
    assert code_version("stages.track.stage") == track.version == identity_in(REPO, "stages.track.stage")["version"]


def test_a_module_that_is_not_in_the_packages_is_refused() -> None:
    with pytest.raises(ValueError, match="'stages.no_such_stage' is not a module of the packages"):
        code_identity("stages.no_such_stage")


def key(code: CodeIdentity, params: dict, inputs: tuple[str, ...] = (), extra: str | None = None) -> RunKey:
    return RunKey(code.version, code.modules, params, inputs, extra)


def manifest_of(version: str, created: str, run: RunKey) -> Manifest:
    return Manifest(stage="train", version=version, code_version=run.code_version, code_modules=dict(run.code_modules),
                    params=run.params, inputs=list(run.inputs), extra_key=run.extra_key, created=created, host="h",
                    packages={}, files=[])


OLD_CODE = CodeIdentity("aaaa", {"stages/spfnet/train.py": "111111111111", "stages/spfnet/trainer.py": "222222222222"})
NEW_CODE = CodeIdentity("bbbb", {"stages/spfnet/train.py": "111111111111", "stages/spfnet/trainer.py": "333333333333",
                                 "stages/spfnet/added.py": "444444444444"})


def test_a_miss_names_its_cause_relative_to_the_closest_earlier_build() -> None:
    params = {"optim": {"lr": 0.001, "batch": 8}, "seed": 0}
    now = key(NEW_CODE, params, ("d1",))
    assert miss_cause(now, []) == "no earlier build"
    code_only = manifest_of("c0de000000000000", "2024-01-01", key(OLD_CODE, params, ("d1",)))
    other_params = manifest_of("9a9a000000000000", "2024-01-02",
                               key(NEW_CODE, {"optim": {"lr": 0.01, "batch": 8}, "seed": 0}, ("d1",)))
    everything = manifest_of("e0e0000000000000", "2024-01-03", key(OLD_CODE, {"seed": 1}, ("d0",), "x"))
    assert miss_cause(now, [code_only]) == (
        "since c0de000000000000: code changed (stages/spfnet/added.py, stages/spfnet/trainer.py)")
    assert miss_cause(now, [code_only, other_params]) == "since 9a9a000000000000: params changed (optim.lr)"
    assert miss_cause(now, [everything]) == (
        "since e0e0000000000000: code changed (stages/spfnet/added.py, stages/spfnet/trainer.py), "
        "params changed (optim, seed), inputs changed, extra key changed")
    hand_kept = manifest_of("1111000000000000", "2024-01-04", key(CodeIdentity("1"), params, ("d1",)))
    assert miss_cause(now, [hand_kept]) == "since 1111000000000000: code changed (the earlier build names no modules)"


def test_changed_params_are_named_by_dotted_leaves() -> None:
    before = {"a": 1, "b": {"c": 2, "d": [1, 2]}, "gone": None}
    now = {"a": 1, "b": {"c": 3, "d": [1, 2], "e": True}, "new": 0}
    assert changed_params(before, now) == ["b.c", "b.e", "gone", "new"]


class Params(BaseModel):
    alpha: float = 1.0


def test_run_stage_records_the_identity_and_logs_one_line_per_build(tmp_path: Path, caplog) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    code = code_identity("stages.core.datasets")
    with caplog.at_level(logging.INFO, logger="stages.core.store"):
        first = store.run_stage("stage-a", code, Params(), [], lambda w: w.write_bytes("a", b"1"))
        again = store.run_stage("stage-a", code, Params(), [], lambda w: w.write_bytes("a", b"1"))
        other = store.run_stage("stage-a", code, Params(alpha=2.0), [], lambda w: w.write_bytes("a", b"2"))
    assert again.version == first.version != other.version
    assert first.manifest.code_version == code.version and first.manifest.code_modules == dict(code.modules)
    builds = [r.getMessage() for r in caplog.records if "building" in r.getMessage()]
    assert builds == [f"stage-a: building {first.version}, no earlier build",
                      f"stage-a: building {other.version}, since {first.version}: params changed (alpha)"]
    label = store.run_stage("stage-b", "fixture", Params(), [], lambda w: w.write_bytes("a", b"1"))
    assert label.manifest.code_version == "fixture" and label.manifest.code_modules == {}


def canonical(value: object) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode()


def test_a_manifest_written_before_the_module_digests_still_verifies() -> None:
    key = b"k" * 32
    fields = {"stage": "train", "version": "0" * 16, "code_version": "1", "params": {}, "inputs": [], "files": []}
    then = json.loads(build_manifest(**fields).model_dump_json(exclude={"code_modules", "seal", "signature"}))
    then["seal"] = {name: hashlib.sha256(canonical(value)).hexdigest()[:16] for name, value in then.items()}
    then["signature"] = {"key_id": key_id(key), "hmac": hmac.new(key, canonical(then), hashlib.sha256).hexdigest()}
    read_now = Manifest.model_validate(then)  # the seal and HMAC as spf2 wrote them before code_modules
    assert read_now.seal == manifest_seal(read_now) and signature_problem(read_now, key) is None


def test_a_removed_module_record_is_an_edit_that_verify_names(tmp_path: Path) -> None:
    store = ArtifactStore(str(tmp_path / "store"))
    code = code_identity("stages.core.datasets")
    art = store.run_stage("stage-a", code, Params(), [], lambda w: w.write_bytes("a", b"1"))
    path = Path(art.path) / "_MANIFEST.json"
    written = json.loads(path.read_text())
    del written["code_modules"]
    path.write_text(json.dumps(written))
    assert "manifest fields ['code_modules'] were edited" in " ".join(store.get(art.version).problems())


# the end-to-end chain: a fixture dataset (a fixed label), then two real stages
CHAIN = '''
import json, logging, sys

import numpy as np

import stages
from schemas.rangemap_spec import RangeMapSpec
from schemas.tables import boxes_table, frames_table, points_table
from stages.core.config import StageParams
from stages.core.datasets import SequenceTables, publish_dataset, publish_sequence
from stages.core.store import ArtifactStore
from stages.evaluate.tracking_report import TrackingEvalParams, run_evaluate_tracking
from stages.track.stage import TrackParams, run_track

FRAMES = 12
SPEC = RangeMapSpec(name="toy", height=2, width=4, elev_min_deg=-10.0, elev_max_deg=10.0)


class World(StageParams):
    name: str


def tables():
    """An ego driving along x at 10 m/s past a parked car and a car ahead at 12 m/s (10 Hz)."""
    frames = np.arange(FRAMES)
    poses = np.repeat(np.eye(4)[None], FRAMES, axis=0)
    poses[:, 0, 3] = frames
    rows = [(f, tid, [x - f, y, 0.8, 4.0, 1.8, 1.6, 0.0]) for f in frames
            for tid, x, y in ((1, 5.0 + 1.2 * f, 3.5), (2, 30.0, -4.0))]
    return SequenceTables(
        frames=frames_table(SPEC, "drive", frames, frames * 0.1, poses, np.zeros((FRAMES, 2, 4)),
                            np.zeros((FRAMES, 2, 4), bool), np.zeros(FRAMES)),
        points=points_table("drive", np.zeros(0, np.int32), np.zeros((0, 4), np.float32)),
        boxes=boxes_table("drive", [r[0] for r in rows], [r[1] for r in rows], ["Car"] * len(rows),
                          np.array([r[2] for r in rows])),
    )


logging.basicConfig(level=logging.WARNING, format="%(message)s")
logging.getLogger("stages.core.store").setLevel(logging.INFO)
store = ArtifactStore(sys.argv[1])
sequence = publish_sequence(store, "toy", World(name="drive"), "drive", tables)
dataset = publish_dataset(store, "toy", World(name="drive"), [sequence]).version
tracks = run_track(store, TrackParams(past=3, future=3, stride=3, detections="oracle"), dataset).version
report = run_evaluate_tracking(store, TrackingEvalParams(min_points=0), dataset, {"oracle": tracks}).version
print(json.dumps({"track": tracks, "evaluate-tracking": report, "stages": stages.__file__}))
'''


def run_chain(tree: Path) -> tuple[dict[str, str], dict[str, str]]:
    """Run the chain from the packages in ``tree``: ({stage: version}, {stage: its build line}) of the
    two real stages; a stage that was a cache hit has no build line."""
    env = {**os.environ, "PYTHONPATH": str(tree / "code")}
    done = subprocess.run([sys.executable, "-c", CHAIN, str(tree / "store")], cwd=tree, env=env,
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    versions = json.loads(done.stdout.strip().splitlines()[-1])
    assert versions.pop("stages") == str(tree / "code" / "stages" / "__init__.py")
    lines = [line.strip() for line in done.stderr.replace("\r", "\n").splitlines() if ": building " in line]
    return versions, {stage: line for stage in versions for line in lines if line.startswith(f"{stage}: ")}


def append(path: Path, text: str) -> None:
    path.write_text(path.read_text() + text)


def published(store: Path, stage: str) -> list[str]:
    """The versions in the store's folder of ``stage``: every build there ever was."""
    return sorted(p.name for p in (store / stage).iterdir() if (p / "_MANIFEST.json").is_file())


@pytest.mark.slow
def test_an_edited_stage_rebuilds_with_its_descendants_only(tmp_path: Path) -> None:
    for package in ("stages", "schemas"):
        shutil.copytree(REPO / package, tmp_path / "code" / package,
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    track, report = tmp_path / "code/stages/track/stage.py", tmp_path / "code/stages/evaluate/tracking_report.py"

    first, built = run_chain(tmp_path)
    assert built == {"track": f"track: building {first['track']}, no earlier build",
                     "evaluate-tracking": f"evaluate-tracking: building {first['evaluate-tracking']}, no earlier build"}
    assert run_chain(tmp_path) == (first, {})  # nothing changed: nothing is built

    append(track, '\n# a comment\n"""A docstring-like string statement."""\n')
    assert run_chain(tmp_path) == (first, {})  # comments and docstrings are not code

    append(report, "\nEDITED = True\n")
    second, built = run_chain(tmp_path)
    assert second["track"] == first["track"] and second["evaluate-tracking"] != first["evaluate-tracking"]
    assert built == {"evaluate-tracking": f"evaluate-tracking: building {second['evaluate-tracking']}, since "
                                          f"{first['evaluate-tracking']}: code changed "
                                          "(stages/evaluate/tracking_report.py)"}

    append(track, "\nEDITED = True\n")
    third, built = run_chain(tmp_path)
    assert third["track"] != first["track"] and third["evaluate-tracking"] not in (first["evaluate-tracking"],
                                                                                 second["evaluate-tracking"])
    assert built == {
        "track": f"track: building {third['track']}, since {first['track']}: code changed (stages/track/stage.py)",
        "evaluate-tracking": f"evaluate-tracking: building {third['evaluate-tracking']}, since "
                             f"{second['evaluate-tracking']}: inputs changed, extra key changed",  # (it lists the tracks)
    }
    assert published(tmp_path / "store", "track") == sorted([first["track"], third["track"]])
    assert published(tmp_path / "store", "evaluate-tracking") == sorted(
        run["evaluate-tracking"] for run in (first, second, third))
