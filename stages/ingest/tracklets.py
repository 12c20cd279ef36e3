"""KITTI raw tracklets (stages.core.kitti_tracklets reads the file) -> per-frame boxes with track ids.

Tracklet boxes are in the Velodyne frame with tz at the box BOTTOM; we return the centre (tz + h / 2)
and yaw = rz. The track id of a box is the index of its tracklet in the file.
"""

from __future__ import annotations

import numpy as np

from stages.core.errors import InputError
from stages.core.kitti_tracklets import Tracklet
from stages.ingest.records import Boxes


def tracklets_to_boxes(tracklets: list[Tracklet], num_frames: int, source: str) -> Boxes:
    """Per-frame boxes (centre z = tz + h/2, yaw = rz), track id = tracklet index.

    InputError naming `source` if a tracklet runs past the last of the `num_frames` frames.
    """
    frames, track_ids, categories, rows = [], [], [], []
    for t_index, tr in enumerate(tracklets):
        count = tr.translation.shape[0]
        last = tr.first_frame + count - 1
        if count and last >= num_frames:
            raise InputError(
                f"{source}: tracklet {t_index} ({tr.category}) runs to frame {last} but the drive has {num_frames} frames"
            )
        frames.append(np.arange(tr.first_frame, tr.first_frame + count))
        track_ids.append(np.full(count, t_index))
        categories.extend([tr.category] * count)
        size = np.tile(tr.size, (count, 1))
        centre = tr.translation + np.array([0.0, 0.0, tr.size[2] / 2])
        rows.append(np.column_stack([centre, size, tr.rotation[:, 2]]))
    if not rows:
        return Boxes.empty()
    return Boxes.build(np.concatenate(frames), np.concatenate(track_ids), categories, np.concatenate(rows))
