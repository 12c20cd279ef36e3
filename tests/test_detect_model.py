"""The pillar detector's parts on known geometry: pillars, targets -> decoding round trip, focal loss,
rotated NMS, augmentations, network shapes of both presets."""

import math

import numpy as np
import pytest
import torch

from stages.detect.augment import augment_scan, sample_rng
from stages.detect.config import AugmentConfig, DetectorConfig, GridConfig, NetworkConfig
from stages.detect.decode import decode_maps, rotated_nms
from stages.detect.losses import focal_loss, gather_regression
from stages.detect.network import PillarDetectorNet
from stages.detect.pillars import pillarize
from stages.detect.presets import get_preset
from stages.detect.targets import cell_size, draw_gaussian, gaussian_radius, output_shape, scan_targets
from stages.evaluate.detection_metrics import points_in_boxes

TINY = get_preset("tiny").model


def test_pillarize_bins_points_and_decorates_them_with_offsets() -> None:
    grid = GridConfig(x_range=(0.0, 4.0), y_range=(0.0, 4.0), z_range=(-1.0, 1.0), pillar_size=1.0)
    points = torch.tensor([[0.2, 0.5, 0.0], [0.6, 0.5, 0.4], [3.5, 2.5, 0.0], [9.0, 0.0, 0.0], [1.0, 1.0, 5.0]])
    pillars = pillarize([points, torch.tensor([[0.5, 0.5, 0.0]])], grid)
    # scan 0: two points in cell (0, 0), one in (row 2, col 3); the far and the high point drop
    assert pillars.cells.tolist() == [0, 2 * 4 + 3, 16 + 0]
    assert pillars.pillar_of_point.tolist() == [0, 0, 1, 2]
    first = pillars.features[0]
    np.testing.assert_allclose(first[:3].numpy(), [0.2, 0.5, 0.0], atol=1e-6)
    np.testing.assert_allclose(first[3:6].numpy(), [-0.2, 0.0, -0.2], atol=1e-6)  # minus the pillar mean
    np.testing.assert_allclose(first[6:].numpy(), [-0.3, 0.0], atol=1e-6)  # minus the pillar centre


def test_gaussian_radius_and_drawing() -> None:
    # a 10 x 10 cell box at overlap 0.7: the smallest root is r1 = (20 - sqrt(400 - 4 * 100 * 0.3 / 1.7)) / 2
    assert gaussian_radius(np.array([10.0]), np.array([10.0]), 0.7)[0] == pytest.approx(
        min((20 + math.sqrt(400 - 4 * 100 * 0.3 / 1.7)) / 2, (40 + math.sqrt(1600 - 16 * 30)) / 2,
            (-2 * 0.7 * 20 + math.sqrt((2 * 0.7 * 20) ** 2 + 4 * 2.8 * 30)) / 2)
    )
    heat = np.zeros((5, 5), np.float32)
    draw_gaussian(heat, 0, 0, 1)
    assert heat[0, 0] == 1.0 and heat[0, 1] == pytest.approx(math.exp(-1 / (2 * 0.5**2)))
    assert heat[2:, 2:].sum() == 0


def _maps_from_targets(boxes: np.ndarray, labels: np.ndarray, cfg: DetectorConfig) -> dict[str, torch.Tensor]:
    """Head maps that a perfect network would output for these boxes."""
    targets = scan_targets(boxes, labels, cfg)
    height, width = output_shape(cfg)
    heat = np.clip(targets.heatmap, 1e-6, 1 - 1e-6)
    reg = np.zeros((8, height * width), np.float32)
    reg[:, targets.index[targets.mask]] = targets.regression[targets.mask].T
    reg = torch.from_numpy(reg.reshape(1, 8, height, width))
    return {"heatmap": torch.from_numpy(np.log(heat / (1 - heat)))[None], "offset": reg[:, 0:2], "z": reg[:, 2:3],
            "size": reg[:, 3:6], "rot": reg[:, 6:8]}


def test_targets_decode_back_to_the_boxes() -> None:
    boxes = np.array([[10.3, -4.7, -0.9, 4.2, 1.8, 1.5, 0.4], [-20.1, 15.55, -0.8, 0.6, 0.6, 1.7, -2.0],
                      [3.0, 24.0, -1.0, 1.8, 0.6, 1.7, 3.0]])
    labels = np.array([0, 1, 2])
    found = decode_maps(_maps_from_targets(boxes, labels, TINY), TINY)[0]
    assert found.categories == ["Car", "Pedestrian", "Cyclist"] or sorted(found.categories) == sorted(
        ["Car", "Pedestrian", "Cyclist"])
    order = [found.categories.index(c) for c in ("Car", "Pedestrian", "Cyclist")]
    np.testing.assert_allclose(found.boxes[order], boxes, atol=1e-5)
    assert np.all(found.scores[order] > 0.999)


def test_regression_is_gathered_at_the_target_cells() -> None:
    maps = {name: torch.arange(2 * c * 6, dtype=torch.float32).reshape(2, c, 2, 3)
            for name, c in (("offset", 2), ("z", 1), ("size", 3), ("rot", 2))}
    got = gather_regression(maps, torch.tensor([[4], [0]]))
    assert got.shape == (2, 1, 8)
    assert got[0, 0, 0].item() == 4 and got[0, 0, 1].item() == 10  # offset channels of batch 0, cell 4
    assert got[1, 0, 0].item() == 12  # batch 1 starts at 2 * 6


def test_focal_loss_by_hand() -> None:
    target = torch.tensor([[[[1.0, 0.5]]]])
    logits = torch.logit(torch.tensor([[[[0.8, 0.3]]]]))
    pos = math.log(0.8) * 0.2**2
    neg = math.log(0.7) * 0.3**2 * 0.5**4
    assert focal_loss(logits, target).item() == pytest.approx(-(pos + neg), rel=1e-5)


def test_rotated_nms_keeps_the_best_of_overlapping_boxes() -> None:
    boxes = np.array([[0, 0, 0, 4, 2, 1.5, 0], [0.2, 0, 0, 4, 2, 1.5, 0.05], [10, 0, 0, 4, 2, 1.5, 0],
                      [0, 0, 0, 4, 2, 1.5, np.pi / 2]])
    scores = np.array([0.6, 0.9, 0.5, 0.8])
    # box 3 crosses box 1 at IoU 4 / 12 = 1/3
    assert rotated_nms(boxes, scores, 0.5).tolist() == [1, 3, 2]
    assert rotated_nms(boxes, scores, 0.2).tolist() == [1, 2]


def test_augmentation_keeps_points_inside_their_boxes() -> None:
    rng = np.random.default_rng(0)
    boxes = np.array([[8.0, 3.0, -0.9, 4.2, 1.8, 1.5, 0.3], [-5.0, -9.0, -0.8, 0.6, 0.6, 1.7, 1.0]])
    inside = np.concatenate([b[:3] + rng.uniform(-0.3, 0.3, (50, 3)) * [1, 1, 1] for b in boxes])
    points = np.concatenate([inside, rng.uniform(-30, 30, (200, 3))]).astype(np.float32)
    before = points_in_boxes(points, boxes)
    cfg = AugmentConfig(rotation=math.pi, scale=(0.9, 1.1))
    for index in range(5):
        moved, moved_boxes = augment_scan(points, boxes, cfg, sample_rng(0, 1, index))
        np.testing.assert_array_equal(points_in_boxes(moved, moved_boxes), before)
    a = augment_scan(points, boxes, cfg, sample_rng(3, 2, 7))
    b = augment_scan(points, boxes, cfg, sample_rng(3, 2, 7))
    np.testing.assert_array_equal(a[0], b[0])


@pytest.mark.parametrize("preset, shape", [("tiny", (64, 64)), ("kitti", (248, 216))])
def test_head_maps_have_the_preset_output_grid(preset: str, shape: tuple[int, int]) -> None:
    cfg = get_preset(preset).model
    assert output_shape(cfg) == shape
    assert cell_size(cfg) == pytest.approx(cfg.grid.pillar_size * 2)
    if preset == "kitti":
        assert (cfg.grid.nx, cfg.grid.ny) == (432, 496)
        return
    net = PillarDetectorNet(cfg).eval()
    with torch.no_grad():
        maps = net([torch.rand(500, 3) * 40 - 20, torch.zeros(0, 3)])
    assert maps["heatmap"].shape == (2, 3, *shape) and maps["rot"].shape == (2, 2, *shape)


def test_network_config_refuses_mismatched_branches() -> None:
    with pytest.raises(ValueError, match="different strides"):
        NetworkConfig(layer_strides=(2, 2), layer_channels=(8, 8), layer_convs=(1, 1), upsample_strides=(1, 1),
                      upsample_channels=(8, 8))
    with pytest.raises(ValueError, match="whole number"):
        GridConfig(x_range=(0.0, 70.3), pillar_size=0.16)
