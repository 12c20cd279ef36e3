"""The AP report stage: the clustering detector on random scenes of boxes, scored per class."""

import pytest
from detect_scenes import make_scene_dataset

from stages.core.errors import InputError
from stages.core.reports import detection_ap, detection_markdown
from stages.core.store import ArtifactStore
from stages.detect.stage import DetectParams, run_detect
from stages.evaluate.detection_report import DetectionEvalParams, run_evaluate_detections


def test_ap_report_of_clustering_detections(tmp_path):
    store = ArtifactStore(str(tmp_path / "store"))
    dataset = make_scene_dataset(store, sequences=1, frames=3)
    found = run_detect(store, DetectParams(processes=False), "clustering", dataset.version)
    params = DetectionEvalParams(x_range=(-30.0, 30.0), y_range=(-30.0, 30.0))
    report = run_evaluate_detections(store, params, {"clustering: real scans": found.version})
    car = [r for r in detection_ap(report) if r.category == "Car"]
    assert {r.iou for r in car} == {0.7, 0.5}
    # 6 cars a scene, 3 scenes; every AP is a percentage and the looser threshold scores no lower
    assert all(r.num_gt == 18 and 0.0 <= r.ap_bev <= 100.0 for r in car)
    loose, strict = (next(r for r in car if r.iou == t) for t in (0.5, 0.7))
    assert loose.ap_bev >= strict.ap_bev and loose.ap_bev > 50.0
    assert "| clustering: real scans | clustering | real scans | all | Car | 0.5 |" in detection_markdown(report)
    with pytest.raises(InputError, match="no detections"):
        run_evaluate_detections(store, params, {})
