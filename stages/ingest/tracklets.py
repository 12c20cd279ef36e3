"""KITTI raw `tracklet_labels.xml` (boost serialization XML) -> per-frame boxes with track ids.

Layout: boost_serialization/tracklets/{count, item*}; each item has objectType, h, w, l, first_frame and
poses/{count, item*} with tx ty tz rx ry rz state occlusion truncation ... per frame. Boxes are in the
Velodyne frame with tz at the box BOTTOM; we return the centre (tz + h / 2) and yaw = rz. The track id
of a box is the index of its tracklet in the file.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.core.errors import InputError
from stages.ingest.records import Boxes


@dataclass(frozen=True)
class Tracklet:
    """One labelled object: category, size (h, w, l metres), first frame, poses (N, 6) tx ty tz rx ry rz."""

    category: str
    height: float
    width: float
    length: float
    first_frame: int
    poses: np.ndarray


def _text(node: ET.Element, field: str, where: str) -> str:
    child = node.find(field)
    if child is None or child.text is None or not child.text.strip():
        raise InputError(f"{where}: missing field <{field}>")
    return child.text.strip()


def _number(node: ET.Element, field: str, where: str, kind: type = float) -> float:
    text = _text(node, field, where)
    try:
        value = kind(text)
    except ValueError:
        raise InputError(f"{where}: field <{field}> is not a number: {text[:30]!r}") from None
    if not np.isfinite(value):
        raise InputError(f"{where}: field <{field}> is not finite")
    return value


def _count_items(node: ET.Element, where: str) -> list[ET.Element]:
    items = node.findall("item")
    count = int(_number(node, "count", where, int))
    if count != len(items):
        raise InputError(f"{where}: <count> says {count} items but {len(items)} are present")
    return items


def parse_tracklets(path: str | Path) -> list[Tracklet]:
    """Parse a tracklet file; InputError naming the file, tracklet, pose and field on malformed input."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as err:
        raise InputError(f"{path}: malformed XML ({err})") from None
    except FileNotFoundError:
        raise InputError(f"{path}: tracklet file is missing") from None
    node = root.find("tracklets") if root.tag != "tracklets" else root
    if node is None:
        raise InputError(f"{path}: no <tracklets> element")
    tracklets = []
    for t_index, item in enumerate(_count_items(node, f"{path}: <tracklets>")):
        where = f"{path}: tracklet {t_index}"
        poses_node = item.find("poses")
        if poses_node is None:
            raise InputError(f"{where}: missing field <poses>")
        poses = [
            [_number(pose, f, f"{where} pose {p_index}") for f in ("tx", "ty", "tz", "rx", "ry", "rz")]
            for p_index, pose in enumerate(_count_items(poses_node, f"{where} <poses>"))
        ]
        tracklet = Tracklet(
            category=_text(item, "objectType", where),
            height=_number(item, "h", where),
            width=_number(item, "w", where),
            length=_number(item, "l", where),
            first_frame=int(_number(item, "first_frame", where, int)),
            poses=np.asarray(poses, dtype=np.float64).reshape(-1, 6),
        )
        if tracklet.first_frame < 0 or min(tracklet.height, tracklet.width, tracklet.length) <= 0:
            raise InputError(f"{where}: negative first_frame or non-positive size")
        tracklets.append(tracklet)
    return tracklets


def tracklets_to_boxes(tracklets: list[Tracklet], num_frames: int, source: str) -> Boxes:
    """Per-frame boxes (centre z = tz + h/2, yaw = rz), track id = tracklet index.

    InputError naming `source` if a tracklet runs past the last of the `num_frames` frames.
    """
    frames, track_ids, categories, rows = [], [], [], []
    for t_index, tr in enumerate(tracklets):
        count = tr.poses.shape[0]
        last = tr.first_frame + count - 1
        if count and last >= num_frames:
            raise InputError(
                f"{source}: tracklet {t_index} ({tr.category}) runs to frame {last} but the drive has {num_frames} frames"
            )
        frames.append(np.arange(tr.first_frame, tr.first_frame + count))
        track_ids.append(np.full(count, t_index))
        categories.extend([tr.category] * count)
        size = np.tile([tr.length, tr.width, tr.height], (count, 1))
        centre = tr.poses[:, :3] + np.array([0.0, 0.0, tr.height / 2])
        rows.append(np.column_stack([centre, size, tr.poses[:, 5]]))
    if not rows:
        return Boxes.empty()
    return Boxes.build(np.concatenate(frames), np.concatenate(track_ids), categories, np.concatenate(rows))
