"""The typed reports between stages (stages.core.reports): the bytes each writer gives, read back equal, and
the errors for an artifact of the wrong kind or a report that does not validate."""

from __future__ import annotations

import json
import uuid

import pytest

from schemas.reports import MethodTrajectoryScores, SettingRecord, TrajectoryReport
from stages.core.config import StageParams
from stages.core.errors import ArtifactError, InputError
from stages.core.reports import (
    SETTINGS_FILE,
    TRAJECTORY_REPORT_FILE,
    scan_settings,
    settings_json,
    trajectory_report,
    write_trajectory_report,
)
from stages.core.store import Artifact, ArtifactStore, ArtifactWriter

SETTINGS = [
    SettingRecord(setting="toy-0.5s", horizon=0.5, method="Identity", forecast="f1", cd=0.1 + 0.2, cd_sum=31.25,
                  emd=1.5, frames=4, empty=0),
    SettingRecord(setting="toy-avg", horizon=1.0, method="Blank", forecast="f2", cd=None, cd_sum=None, emd=None,
                  frames=0, empty=6),
]
REPORT = TrajectoryReport(common_recall=0.75, methods={
    "SPF2": MethodTrajectoryScores(aade=0.2, afde=1 / 3, max_recall=0.75, num_gt=4, num_true_positives=3,
                                   curve=[(0.25, 0.2, 0.2), (0.5, 0.6, 0.6)], matched_share=[1.0, 0.5]),
    "CV": MethodTrajectoryScores(aade=None, afde=None, max_recall=0.0, num_gt=4, num_true_positives=0, curve=[]),
})


class _Fixture(StageParams):
    name: str


def publish(store: ArtifactStore, stage: str, write) -> Artifact:
    """An artifact of ``stage`` whose only payload ``write(writer)`` writes."""
    return store.run_stage(stage, "test", _Fixture(name=uuid.uuid4().hex), [], write)


@pytest.fixture()
def store() -> ArtifactStore:
    return ArtifactStore(f"memory://reports-{uuid.uuid4().hex}")


def test_settings_keep_their_bytes_and_read_back_equal(store) -> None:
    art = publish(store, "evaluate-scans", lambda w: w.write_bytes(SETTINGS_FILE, settings_json(SETTINGS)))
    text = art.read_bytes(SETTINGS_FILE).decode()
    # the records in order, keys in field order, NaN-free means as null, floats as Python writes them
    assert text.startswith('[\n  {\n    "setting": "toy-0.5s",\n    "horizon": 0.5,\n    "method": "Identity",\n'
                           '    "forecast": "f1",\n    "cd": 0.30000000000000004,\n    "cd_sum": 31.25,\n')
    assert '"cd": null,\n    "cd_sum": null,\n    "emd": null,\n    "frames": 0,\n    "empty": 6\n  }\n]' in text
    assert scan_settings(art) == SETTINGS


def test_trajectory_report_keeps_its_bytes_and_reads_back_equal(store) -> None:
    art = publish(store, "evaluate-trajectories", lambda w: write_trajectory_report(w, REPORT))
    data = art.read_bytes(TRAJECTORY_REPORT_FILE)
    assert data == json.dumps(REPORT.model_dump(), indent=2, sort_keys=True).encode()  # the store's JSON
    assert data.startswith(b'{\n  "common_recall": 0.75,\n  "methods": {\n    "CV": {\n      "aade": null,\n')
    assert b'"afde": 0.3333333333333333,' in data and b'"matched_share": [\n        1.0,\n        0.5\n      ]' in data
    back = trajectory_report(art)
    assert back == REPORT and list(back.methods) == ["CV", "SPF2"]  # published sorted by name
    assert back.methods["SPF2"].curve == [(0.25, 0.2, 0.2), (0.5, 0.6, 0.6)]


def test_an_artifact_of_another_kind_is_named_with_the_missing_file(store) -> None:
    scans = publish(store, "evaluate-scans", lambda w: w.write_bytes(SETTINGS_FILE, settings_json(SETTINGS)))
    with pytest.raises(InputError) as missing:
        trajectory_report(scans)
    assert str(missing.value) == (f"artifact evaluate-scans/{scans.version} is not a trajectory evaluation "
                                  "(no trajectory_metrics.json)")
    with pytest.raises(InputError, match=r"evaluate-trajectories/\w+ is not a scan evaluation \(no settings.json\)"):
        scan_settings(publish(store, "evaluate-trajectories", lambda w: write_trajectory_report(w, REPORT)))


def test_a_report_that_does_not_validate_names_the_artifact_file_and_field(store) -> None:
    stale = [{**SETTINGS[0].model_dump(), "seconds": 0.5}]

    def write(w: ArtifactWriter) -> None:
        w.write_json(SETTINGS_FILE, stale)

    art = publish(store, "evaluate-scans", write)
    with pytest.raises(ArtifactError, match=rf"artifact evaluate-scans/{art.version}: bad settings.json \(0.seconds: "
                                            "Extra inputs are not permitted\\)"):
        scan_settings(art)
    no_curve = REPORT.model_dump()
    del no_curve["methods"]["CV"]["curve"]
    art = publish(store, "evaluate-trajectories", lambda w: w.write_json(TRAJECTORY_REPORT_FILE, no_curve))
    with pytest.raises(ArtifactError, match=r"bad trajectory_metrics.json \(methods.CV.curve: Field required\)"):
        trajectory_report(art)
