"""The typed reports between stages (stages.core.reports): the bytes each writer gives, read back equal, and
the errors for an artifact of the wrong kind or a report that does not validate."""

from __future__ import annotations

import json
import math
import uuid

import pytest

from schemas.reports import (
    CategoryTracking,
    ClearMot,
    DetectionApRow,
    MethodTrajectoryScores,
    SettingRecord,
    TrackingReport,
    TrajectoryReport,
)
from stages.core.config import StageParams
from stages.core.errors import ArtifactError, InputError
from stages.core.reports import (
    DETECTION_AP_FILE,
    DETECTION_TABLE_FILE,
    SETTINGS_FILE,
    TRACKING_REPORT_FILE,
    TRACKING_TABLE_FILE,
    TRAJECTORY_REPORT_FILE,
    detection_ap,
    detection_markdown,
    scan_settings,
    settings_json,
    tracking_markdown,
    tracking_report,
    trajectory_report,
    write_detection_ap,
    write_tracking_report,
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
AP_ROWS = [
    DetectionApRow(label="clustering: real scans", detector="clustering", scans="real scans", step="all",
                   category="Car", iou=0.7, ap_bev=0.1 + 0.2, ap_3d=21.5, num_gt=92, num_det=144),
    DetectionApRow(label="clustering: forecasts", detector="clustering", scans="SPFNet", step=3,
                   category="Cyclist", iou=0.25, ap_bev=100.0, ap_3d=0.0, num_gt=1, num_det=0),
]
UNSEEN = ClearMot(mota=math.nan, motp=math.nan, recall=math.nan, precision=0.0, idsw=0, fp=1, fn=0, num_gt=0,
                  num_matches=0)
TRACKER = CategoryTracking(
    clear_mot=ClearMot(mota=1 / 3, motp=0.75, recall=1.0, precision=0.5, idsw=1, fp=2, fn=0, num_gt=4, num_matches=4),
    samota=0.5, amota=0.25, amotp=0.375, curve=[(0.5, 0.9, 1.0, 0.5, 0.75)], min_iou=0.25, num_recalls=2,
)
NOTHING_SCORED = CategoryTracking(clear_mot=UNSEEN, samota=0.0, amota=0.0, amotp=0.0, curve=[], min_iou=0.25,
                                  num_recalls=2)
TRACKING = TrackingReport(min_iou=0.25, num_recalls=2, x_range=(-40.0, 40.0), y_range=(-40.0, 40.0), min_points=5,
                          methods={"tracker": {"Car": TRACKER}, "oracle": {"Car": NOTHING_SCORED}})


def store_json(obj: object) -> bytes:
    """The artifact writer's JSON (stages.core.store.ArtifactWriter.write_json)."""
    return json.dumps(obj, indent=2, sort_keys=True, default=str).encode()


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


def test_ap_rows_keep_their_bytes_and_read_back_equal(store) -> None:
    art = publish(store, "evaluate-detections", lambda w: write_detection_ap(w, AP_ROWS, "| the table |"))
    data = art.read_bytes(DETECTION_AP_FILE)
    assert data == store_json([row.model_dump() for row in AP_ROWS])
    # the rows in order, keys sorted, a step either "all" or k
    assert data.startswith(b'[\n  {\n    "ap_3d": 21.5,\n    "ap_bev": 0.30000000000000004,\n    "category": "Car",\n')
    assert b'"num_det": 0,\n    "num_gt": 1,\n    "scans": "SPFNet",\n    "step": 3\n  }\n]' in data
    assert detection_ap(art) == AP_ROWS
    assert detection_markdown(art) == "| the table |"


def test_tracking_report_keeps_its_bytes_and_nan_rates(store) -> None:
    art = publish(store, "evaluate-tracking", lambda w: write_tracking_report(w, TRACKING, "| the table |"))
    data = art.read_bytes(TRACKING_REPORT_FILE)
    assert data == store_json(TRACKING.model_dump())
    assert data.startswith(b'{\n  "methods": {\n    "oracle": {\n      "Car": {\n        "amota": 0.0,\n')
    # no true box: the rates are NaN, written as the JSON module writes them and read back NaN
    assert b'"mota": NaN,\n          "motp": NaN,\n          "num_gt": 0,' in data
    assert b'"x_range": [\n    -40.0,\n    40.0\n  ],' in data
    back = tracking_report(art)
    assert list(back.methods) == ["oracle", "tracker"]  # published sorted by name
    assert math.isnan(back.methods["oracle"]["Car"].clear_mot.mota) and back.x_range == (-40.0, 40.0)
    assert back.methods["tracker"] == TRACKING.methods["tracker"]
    assert store_json(back.model_dump()) == data
    assert tracking_markdown(art) == "| the table |"


def test_a_detection_or_tracking_report_of_another_kind_is_named_with_the_missing_file(store) -> None:
    scans = publish(store, "evaluate-scans", lambda w: w.write_bytes(SETTINGS_FILE, settings_json(SETTINGS)))
    with pytest.raises(InputError) as missing:
        detection_ap(scans)
    assert str(missing.value) == (f"artifact evaluate-scans/{scans.version} is not a detection evaluation "
                                  "(no detection_ap.json)")
    with pytest.raises(InputError, match=r"evaluate-scans/\w+ is not a tracking evaluation \(no tracking_metrics.json\)"):
        tracking_report(scans)
    json_only = publish(store, "evaluate-tracking", lambda w: w.write_json(TRACKING_REPORT_FILE, TRACKING.model_dump()))
    with pytest.raises(InputError, match=r"is not a tracking evaluation \(no tracking.md\)"):
        tracking_markdown(json_only)
    with pytest.raises(InputError, match=r"is not a detection evaluation \(no detection_ap.md\)"):
        detection_markdown(json_only)


def test_a_detection_or_tracking_report_that_does_not_validate_names_the_field(store) -> None:
    no_detections = [row.model_dump() for row in AP_ROWS]
    del no_detections[1]["num_det"]

    def write(w: ArtifactWriter) -> None:
        w.write_json(DETECTION_AP_FILE, no_detections)
        w.write_bytes(DETECTION_TABLE_FILE, b"")

    art = publish(store, "evaluate-detections", write)
    with pytest.raises(ArtifactError, match=rf"artifact evaluate-detections/{art.version}: bad detection_ap.json "
                                            r"\(1.num_det: Field required\)"):
        detection_ap(art)
    negative = TRACKING.model_dump()
    negative["methods"]["tracker"]["Car"]["clear_mot"]["fp"] = -1

    def write_tracking(w: ArtifactWriter) -> None:
        w.write_json(TRACKING_REPORT_FILE, negative)
        w.write_bytes(TRACKING_TABLE_FILE, b"")

    art = publish(store, "evaluate-tracking", write_tracking)
    with pytest.raises(ArtifactError, match=r"bad tracking_metrics.json \(methods.tracker.Car.clear_mot.fp: "
                                            r"Input should be greater than or equal to 0\)"):
        tracking_report(art)
