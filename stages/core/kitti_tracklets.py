"""KITTI raw `tracklet_labels.xml` (boost serialization XML): one model of a tracklet, its writer and its reader.

Layout: boost_serialization/tracklets/{count, item_version, item*}; each item has objectType, h, w, l,
first_frame and poses/{count, item_version, item*} with tx ty tz rx ry rz state occlusion occlusion_kf
truncation amt_occlusion amt_occlusion_kf amt_border_l amt_border_r amt_border_kf per frame, in the
Velodyne frame of that frame with tz at the box BOTTOM. The simulator writes these files
(stages.simulate) and ingest reads them (stages.ingest.tracklets turns them into per-frame boxes).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.core.errors import InputError

POSE_FIELDS = ("tx", "ty", "tz", "rx", "ry", "rz")
"""The pose of a box in one frame: translation of its bottom centre (metres) and rotation (radians)."""


@dataclass(frozen=True)
class Tracklet:
    """One labelled object over consecutive frames, in the Velodyne frame of each frame (KITTI convention).

    category: KITTI objectType; size (3,) l w h metres; first_frame; translation (n,3): box BOTTOM centre;
    rotation (n,3): rx ry rz (rz = yaw); state (n,) 1 interpolated / 2 labelled keyframe; occlusion (n,)
    0 visible, 1 partly, 2 largely occluded, 3 unknown; occlusion_fraction (n,) (-1: unknown); truncation
    (n,) with respect to camera 0: 0 in image, 2 out of image, 99 behind it.
    """

    category: str
    size: np.ndarray
    first_frame: int
    translation: np.ndarray
    rotation: np.ndarray
    state: np.ndarray
    occlusion: np.ndarray
    occlusion_fraction: np.ndarray
    truncation: np.ndarray


def format_tracklets(tracklets: list[Tracklet]) -> str:
    """`tracklet_labels.xml` in KITTI's boost-serialization layout (class ids on first occurrences only)."""
    out = ['<?xml version="1.0" encoding="UTF-8" standalone="yes" ?>', "<!DOCTYPE boost_serialization>",
           '<boost_serialization signature="serialization::archive" version="9">',
           '<tracklets class_id="0" tracking_level="0" version="0">',
           f"\t<count>{len(tracklets)}</count>", "\t<item_version>1</item_version>"]
    first_pose = True
    for index, tr in enumerate(tracklets):
        out.append('\t<item class_id="1" tracking_level="0" version="1">' if index == 0 else "\t<item>")
        out += [f"\t\t<objectType>{tr.category}</objectType>", f"\t\t<h>{tr.size[2]:.6f}</h>",
                f"\t\t<w>{tr.size[1]:.6f}</w>", f"\t\t<l>{tr.size[0]:.6f}</l>",
                f"\t\t<first_frame>{tr.first_frame}</first_frame>"]
        out.append('\t\t<poses class_id="2" tracking_level="0" version="0">' if index == 0 else "\t\t<poses>")
        out += [f"\t\t\t<count>{len(tr.translation)}</count>", "\t\t\t<item_version>2</item_version>"]
        for k in range(len(tr.translation)):
            out.append('\t\t\t<item class_id="3" tracking_level="0" version="2">' if first_pose else "\t\t\t<item>")
            first_pose = False
            tx, ty, tz = tr.translation[k]
            rx, ry, rz = tr.rotation[k]
            out += [f"\t\t\t\t<tx>{tx:.6f}</tx>", f"\t\t\t\t<ty>{ty:.6f}</ty>", f"\t\t\t\t<tz>{tz:.6f}</tz>",
                    f"\t\t\t\t<rx>{rx:.6f}</rx>", f"\t\t\t\t<ry>{ry:.6f}</ry>", f"\t\t\t\t<rz>{rz:.6f}</rz>",
                    f"\t\t\t\t<state>{int(tr.state[k])}</state>",
                    f"\t\t\t\t<occlusion>{int(tr.occlusion[k])}</occlusion>",
                    "\t\t\t\t<occlusion_kf>-1</occlusion_kf>",
                    f"\t\t\t\t<truncation>{int(tr.truncation[k])}</truncation>",
                    f"\t\t\t\t<amt_occlusion>{tr.occlusion_fraction[k]:.4f}</amt_occlusion>",
                    "\t\t\t\t<amt_occlusion_kf>-1</amt_occlusion_kf>",
                    "\t\t\t\t<amt_border_l>0.0</amt_border_l>", "\t\t\t\t<amt_border_r>0.0</amt_border_r>",
                    "\t\t\t\t<amt_border_kf>-1</amt_border_kf>", "\t\t\t</item>"]
        out += ["\t\t</poses>", "\t\t<finished>1</finished>", "\t</item>"]
    out += ["</tracklets>", "</boost_serialization>"]
    return "\n".join(out) + "\n"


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


def _pose_column(poses: list[ET.Element], field: str, where: str, kind: type = float) -> np.ndarray:
    """One per-frame field of every pose of a tracklet (n,)."""
    return np.array([_number(pose, field, f"{where} pose {k}", kind) for k, pose in enumerate(poses)],
                    dtype=np.float64 if kind is float else np.int64)


def _tracklet(item: ET.Element, where: str) -> Tracklet:
    poses_node = item.find("poses")
    if poses_node is None:
        raise InputError(f"{where}: missing field <poses>")
    poses = _count_items(poses_node, f"{where} <poses>")
    pose = np.stack([_pose_column(poses, f, where) for f in POSE_FIELDS], axis=1).reshape(-1, 6)
    size = np.array([_number(item, f, where) for f in ("l", "w", "h")])
    first_frame = int(_number(item, "first_frame", where, int))
    if first_frame < 0 or size.min() <= 0:
        raise InputError(f"{where}: negative first_frame or non-positive size")
    return Tracklet(
        category=_text(item, "objectType", where), size=size, first_frame=first_frame,
        translation=pose[:, :3], rotation=pose[:, 3:],
        state=_pose_column(poses, "state", where, int), occlusion=_pose_column(poses, "occlusion", where, int),
        occlusion_fraction=_pose_column(poses, "amt_occlusion", where),
        truncation=_pose_column(poses, "truncation", where, int),
    )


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
    return [_tracklet(item, f"{path}: tracklet {index}")
            for index, item in enumerate(_count_items(node, f"{path}: <tracklets>"))]
