"""AP|R40 on hand-computed cases: matching, ignored boxes, IoU thresholds, BEV vs 3D, duplicates."""

import numpy as np
import pytest

from stages.evaluate.detection_metrics import (
    EvalArea,
    EvaluatedFrame,
    ap_rows,
    average_precision,
    evaluated_frame,
    match_frame,
    points_in_boxes,
    r40_from_curve,
)

CAR = np.array([0.0, 0.0, 0.0, 4.0, 2.0, 2.0, 0.0])


def car_at(x: float, y: float = 0.0, z: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return CAR + [x, y, z, 0, 0, 0, yaw]


def frame(gt, det, scores, ignored=None, gt_cats=None, det_cats=None) -> EvaluatedFrame:
    gt, det = np.array(gt).reshape(-1, 7), np.array(det).reshape(-1, 7)
    return EvaluatedFrame(gt, np.array(gt_cats or ["Car"] * len(gt)),
                      np.zeros(len(gt), bool) if ignored is None else np.array(ignored),
                      det, np.array(det_cats or ["Car"] * len(det)), np.array(scores, float))


def test_one_false_positive_between_two_hits() -> None:
    # scores 0.9 hit, 0.8 false, 0.7 hit: precision 1 up to recall 1/2, then 2/3 up to recall 1
    f = frame([car_at(0), car_at(20)], [car_at(0), car_at(50), car_at(20)], [0.9, 0.8, 0.7])
    result = average_precision([f], "Car", 0.7)
    np.testing.assert_allclose(result.recall, [0.5, 0.5, 1.0])
    np.testing.assert_allclose(result.precision, [1.0, 0.5, 2 / 3])
    assert result.ap == pytest.approx(100 * (20 * 1.0 + 20 * 2 / 3) / 40)
    assert (result.num_gt, result.num_det) == (2, 3)


@pytest.mark.parametrize("order", [[0, 1, 2], [0, 2, 1]])
def test_tied_scores_count_together_as_the_devkit_does(order: list[int]) -> None:
    # a 0.9 hit, then a hit and a false positive both at 0.5: the devkit counts every detection at
    # score >= 0.5 at once -> curve points (1/2, 1) and (1, 2/3), whichever tied detection comes first;
    # a point after each detection would give (1, 1) when the hit is listed first (AP 100)
    dets = np.array([car_at(0), car_at(20), car_at(50)])[order]
    scores = np.array([0.9, 0.5, 0.5])[order]
    result = average_precision([frame([car_at(0), car_at(20)], dets, scores)], "Car", 0.7)
    np.testing.assert_allclose(result.recall, [0.5, 1.0])
    np.testing.assert_allclose(result.precision, [1.0, 2 / 3])
    assert result.ap == pytest.approx(100 * (20 * 1.0 + 20 * 2 / 3) / 40)
    assert result.num_det == 3


def test_half_recall_at_full_precision_is_fifty() -> None:
    f = frame([car_at(0), car_at(20)], [car_at(0)], [0.9])
    assert average_precision([f], "Car", 0.7).ap == pytest.approx(50.0)


def test_frames_pool_by_score() -> None:
    # frame 1: a 0.95 false positive; frame 2: a 0.5 hit. Sorted: FP then TP -> precision 1/2 at recall 1
    f1 = frame([], [car_at(10)], [0.95])
    f2 = frame([car_at(0)], [car_at(0)], [0.5])
    assert average_precision([f1, f2], "Car", 0.7).ap == pytest.approx(50.0)


def test_detection_on_an_ignored_box_is_neither_hit_nor_false() -> None:
    f = frame([car_at(0), car_at(20)], [car_at(20), car_at(0)], [0.9, 0.5], ignored=[False, True])
    result = average_precision([f], "Car", 0.7)
    assert result.ap == pytest.approx(100.0) and result.num_gt == 1 and result.num_det == 1


def test_iou_threshold_decides_a_shifted_box() -> None:
    # shifted 1 m along a 4 m length: intersection 3 x 2 = 6, union 8 + 8 - 6 = 10 -> IoU 0.6
    f = frame([car_at(0)], [car_at(1)], [0.9])
    assert average_precision([f], "Car", 0.5).ap == pytest.approx(100.0)
    assert average_precision([f], "Car", 0.7).ap == pytest.approx(0.0)


def test_bev_ignores_height_but_3d_does_not() -> None:
    # lifted by half its 2 m height: BEV IoU 1, 3D IoU 8 / (16 + 16 - 8) = 1/3
    f = frame([car_at(0)], [car_at(0, z=1.0)], [0.9])
    assert average_precision([f], "Car", 0.5, "bev").ap == pytest.approx(100.0)
    assert average_precision([f], "Car", 0.5, "3d").ap == pytest.approx(0.0)
    assert average_precision([f], "Car", 0.3, "3d").ap == pytest.approx(100.0)


def test_a_duplicate_is_a_false_positive_and_classes_are_separate() -> None:
    f = frame([car_at(0), car_at(20)], [car_at(0), car_at(0.1), car_at(20)], [0.9, 0.8, 0.7],
              gt_cats=["Car", "Pedestrian"], det_cats=["Car", "Car", "Pedestrian"])
    car = average_precision([f], "Car", 0.7)
    assert car.num_gt == 1 and car.ap == pytest.approx(100.0)  # the duplicate comes after full recall
    assert average_precision([f], "Pedestrian", 0.5).ap == pytest.approx(100.0)
    assert np.isnan(average_precision([f], "Cyclist", 0.5).ap)


def test_matching_prefers_the_highest_iou_and_valid_boxes() -> None:
    ious = np.array([[0.8, 0.9], [0.75, 0.0]])
    assert match_frame(ious, np.array([0.9, 0.8]), np.array([False, False]), 0.7).tolist() == [1, 1]
    assert match_frame(ious, np.array([0.9, 0.8]), np.array([False, True]), 0.7).tolist() == [1, 0]


def test_r40_positions() -> None:
    recall = np.array([0.25, 0.5, 0.75, 1.0])
    assert r40_from_curve(recall, np.ones(4)) == pytest.approx(100.0)
    assert r40_from_curve(np.array([0.1]), np.array([1.0])) == pytest.approx(100.0 * 4 / 40)


def test_points_and_area_decide_what_is_ignored() -> None:
    rng = np.random.default_rng(0)
    box = car_at(10, yaw=np.pi / 4)
    inside = box[:3] + rng.uniform(-0.5, 0.5, (7, 3))
    assert points_in_boxes(np.r_[inside, [[0, 0, 0], [10, 3, 0]]], box[None]).tolist() == [7]
    gt = np.array([box, car_at(-30), car_at(12, 10)])
    f = evaluated_frame(gt, np.array(["Car"] * 3), inside, np.array([car_at(-30)]), np.array(["Car"]), np.array([0.5]),
                    EvalArea(x_range=(0.0, 50.0), y_range=(-20.0, 20.0), min_points=5))
    assert f.gt_ignored.tolist() == [False, True, True]  # outside x; inside but without points
    assert len(f.det_boxes) == 0  # the detection outside the area is dropped


def test_ap_rows_use_kitti_thresholds() -> None:
    f = frame([car_at(0)], [car_at(1)], [0.9])
    rows = ap_rows([f], ["Car", "Pedestrian"])
    assert [(r["category"], r["iou"], r["ap_bev"]) for r in rows] == [("Car", 0.7, 0.0), ("Car", 0.5, 100.0)]
