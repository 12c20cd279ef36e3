"""Named detector presets: `kitti` (PointPillars' KITTI grid and network) and the CPU-sized `tiny`.

`kitti`: x in [0, 69.12], y in [-39.68, 39.68], z in [-3, 1] m, 0.16 m pillars (432 x 496, the
PointPillars KITTI grid; the brief's [0, 70.4] x [-40, 40] is not a whole number of 8-pillar blocks
at 0.16 m, PointPillars itself uses these bounds), 64 pillar channels, blocks of 3/5/5 convs at
64/128/256 channels with strides 2/2/2, neck to stride 2 with 3 x 128 channels; rotated NMS at 0.1.
`tiny`: a 51.2 x 51.2 m grid around the sensor at 0.4 m pillars (128 x 128), two small blocks, output
cells of 0.8 m, batch 2, mirror and scale augmentation only, 12 epochs. It learns one drive's scene in
504 steps (tests/test_detect_learns.py). The 12 epochs were chosen by an earlier run of
benchmarks/detect_generalisation.py that scored its variants on the end-to-end split's *test* drive.
Rerun on a validation drive of the training split (README, "The 3D detector"), no variant transfers to
an unseen drive (AP|R40 BEV Car @0.5 3.7-9.7 against the clustering detector's 62.3, seed 0); the recipe
stays, as no variant is better beyond the noise of one seed.
"""

from __future__ import annotations

from stages.core.config import pick_preset
from stages.detect.config import (
    AugmentConfig,
    DecodeConfig,
    DetectorConfig,
    DetectorData,
    DetectorOptim,
    GridConfig,
    NetworkConfig,
    TrainDetectorParams,
)

KITTI = TrainDetectorParams(
    preset="kitti",
    model=DetectorConfig(
        grid=GridConfig(x_range=(0.0, 69.12), y_range=(-39.68, 39.68), z_range=(-3.0, 1.0), pillar_size=0.16),
        network=NetworkConfig(),
        decode=DecodeConfig(score_threshold=0.1, max_detections=100, nms_iou=0.1),
    ),
    optim=DetectorOptim(epochs=80, batch_size=16, lr=3e-3),
)

TINY = TrainDetectorParams(
    preset="tiny",
    model=DetectorConfig(
        grid=GridConfig(x_range=(-25.6, 25.6), y_range=(-25.6, 25.6), z_range=(-3.0, 2.0), pillar_size=0.4),
        network=NetworkConfig(
            pillar_channels=16, layer_strides=(2, 2), layer_channels=(32, 64), layer_convs=(1, 2),
            upsample_strides=(1, 2), upsample_channels=(32, 32), head_channels=16, bn_momentum=0.1,
        ),
        decode=DecodeConfig(score_threshold=0.1, max_detections=60, nms_iou=0.1),
    ),
    optim=DetectorOptim(epochs=12, batch_size=2, lr=3e-3, checkpoint_every_steps=20,
                        augment=AugmentConfig(flip_y=True, rotation=0.0, scale=(0.95, 1.05))),
    data=DetectorData(frame_stride=1, val_fraction=0.3),
)

PRESETS: dict[str, TrainDetectorParams] = {"kitti": KITTI, "tiny": TINY}


def get_preset(name: str, **optim_overrides: object) -> TrainDetectorParams:
    """The preset `name` (InputError listing the known ones if unknown), with optimiser fields replaced."""
    params = pick_preset(PRESETS, name, "detector")
    if not optim_overrides:
        return params
    optim = DetectorOptim.model_validate({**params.optim.model_dump(), **optim_overrides})
    return params.model_copy(update={"optim": optim})
