"""A label-free 3D detector: ground removal, Euclidean clustering, box fitting and size rules.

Nothing is learned, so it runs on any scan without training data (the fully unsupervised option
of the paper, section 3.3). Per scan:

1. ground removal: a RANSAC plane (open3d ``segment_plane``) through the points below the sensor;
   points within ``ground_distance`` of it (or under it) are ground, points higher than
   ``max_height`` above it (tree crowns, upper floors) are dropped as well;
2. clustering: DBSCAN (open3d ``cluster_dbscan``) of the remaining points. Its cost grows with the
   number of points times their neighbours within ``eps``, i.e. with the square of the density: a
   scan with more than ``max_points`` of them (a very dense or accumulated scan) is clustered on
   one point per occupied voxel (the centroid, standing for the points it replaces), the voxel
   edge starting at ``voxel`` and doubling until at most ``max_points`` remain. A 64-beam scan
   (~120k points, ~20-60k of them above the ground) stays far below and is clustered point by
   point; a 3-million-point scan then takes about 6 s and 0.6 GB, not minutes and 11 GB (README);
3. box fitting: per cluster, the ground-plane rectangle of the search-based L-shape fit
   (Zhang et al. 2017, closeness criterion) or of the minimum-area fit, from the ground up to the
   highest point; the longer side is the length and sets the heading;
4. size rules: a cluster whose visible extents fit a class (Car, Pedestrian, Cyclist) becomes a box
   of that class; a box smaller than the class's typical size is grown to it on the side away
   from the sensor (the side a LiDAR cannot see). Everything else is not an object.

The score grows with the number of scan points of the cluster: n / (n + score_points).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from stages.detect.base import ScanDetections
from stages.geometry.ground import ground_plane as fit_ground_plane
from stages.geometry.ground import height_above

_DEG = np.pi / 180.0


class ClassRule(BaseModel):
    """Visible extents (metres) a cluster must have to be boxed as one class, and its typical size."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str
    """Class name written to the detections (``Car``, ``Pedestrian``, ``Cyclist``)."""
    height: tuple[float, float]
    """Range of the cluster's height above the ground."""
    length: tuple[float, float]
    """Range of the longer visible ground extent."""
    width: tuple[float, float]
    """Range of the shorter visible ground extent."""
    typical: tuple[float, float]
    """Typical (length, width): smaller boxes are grown to it away from the sensor."""
    end_on: tuple[float, float] | None = None
    """Range of the length of a thin face seen end-on (the sensor looks along the object, e.g. at a
    car's rear): such a face is this class's width and the object extends away from the sensor."""


DEFAULT_RULES = (
    ClassRule(name="Pedestrian", height=(1.0, 2.1), length=(0.0, 1.1), width=(0.0, 1.1), typical=(0.6, 0.6)),
    ClassRule(name="Cyclist", height=(1.0, 2.1), length=(1.1, 2.2), width=(0.0, 1.0), typical=(1.8, 0.6)),
    ClassRule(
        name="Car", height=(0.9, 2.4), length=(1.3, 6.5), width=(0.0, 2.8), typical=(4.2, 1.8), end_on=(1.0, 2.2)
    ),
)


class ClusteringConfig(BaseModel):
    """Settings of the clustering detector (defaults suit a 32- to 64-beam spinning LiDAR at 10 Hz)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    max_range: float = Field(60.0, gt=0)
    """Points farther than this (ground distance, metres) are ignored."""
    ground_distance: float = Field(0.25, gt=0)
    """RANSAC inlier distance (m): points this close to the ground plane (or below it) are ground."""
    ground_iterations: int = Field(200, ge=1)
    """RANSAC iterations of the plane fit."""
    ground_below: float = Field(0.5, ge=0)
    """Only points at least this far below the sensor (m) take part in the plane fit."""
    max_height: float = Field(3.0, gt=0)
    """Points higher than this above the ground (m) are dropped before clustering."""
    eps: float = Field(0.8, gt=0)
    """DBSCAN neighbourhood radius (m)."""
    max_points: int = Field(100_000, ge=1)
    """At most this many points are clustered; more non-ground points are thinned out to voxel centroids."""
    voxel: float = Field(0.1, gt=0)
    """Starting voxel edge (m) of the thinning-out above ``max_points``; doubled until few enough remain."""
    min_points: int = Field(5, ge=1)
    """DBSCAN core-point neighbourhood size; smaller clusters are noise."""
    fit: Literal["l-shape", "min-area"] = "l-shape"
    """Rectangle fit of a cluster's ground footprint."""
    angle_step_deg: float = Field(1.0, gt=0, le=15)
    """Heading search step of the rectangle fit (degrees over [0, 90))."""
    rules: tuple[ClassRule, ...] = DEFAULT_RULES
    """Class rules, tried in order; the first that fits names the box."""
    thin_width: float = Field(0.7, gt=0)
    """A footprint at most this wide is a single face (a candidate end-on view)."""
    end_on_angle_deg: float = Field(30.0, gt=0, le=90)
    """A thin face is end-on when its normal is within this angle of the line of sight."""
    score_points: float = Field(20.0, gt=0)
    """Score = n / (n + score_points) for a cluster of n points."""
    seed: int = 0
    """Seed of open3d's RANSAC (detections are deterministic)."""


def ground_plane(points: np.ndarray, config: ClusteringConfig) -> np.ndarray:
    """RANSAC ground plane of points (P, 3) -> (a, b, c, d), unit normal, c > 0 (`stages.geometry.ground`)."""
    return fit_ground_plane(points, config.ground_below, config.ground_distance, config.ground_iterations, config.seed)


def cluster_labels(points: np.ndarray, config: ClusteringConfig) -> np.ndarray:
    """DBSCAN labels (P,) of points (P, 3): cluster index from 0, -1 for noise."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    from stages.geometry.open3d_runtime import o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    return np.asarray(cloud.cluster_dbscan(config.eps, config.min_points, print_progress=False), np.int64)


def voxel_centroids(points: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per occupied cube of edge ``voxel`` (m) of points (P, 3): the centroids (V, 3) and how
    many points each stands for (V,)."""
    keys = np.floor(points / voxel).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    centroids = np.stack([np.bincount(inverse, points[:, axis], len(counts)) for axis in range(3)], axis=1)
    return centroids / counts[:, None], counts


def thin_out(points: np.ndarray, config: ClusteringConfig) -> tuple[np.ndarray, np.ndarray]:
    """The points (Q, 3) to cluster, Q <= max_points, and how many scan points each stands for (Q,):
    ``points`` themselves when few enough, else voxel centroids (voxel doubling from ``config.voxel``)."""
    voxel = config.voxel
    kept, counts = points, np.ones(len(points), np.int64)
    while len(kept) > config.max_points:
        kept, counts = voxel_centroids(points, voxel)
        voxel *= 2.0
    return kept, counts


def cluster_members(labels: np.ndarray) -> list[np.ndarray]:
    """Indices (ascending) of the points of each cluster 0, 1, ... of DBSCAN labels (P,); noise left out."""
    count = int(labels.max()) + 1 if labels.size else 0
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(count + 1))
    return [order[bounds[k] : bounds[k + 1]] for k in range(count)]


def _projections(xy: np.ndarray, angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates of points xy (P, 2) along e1(a) = (cos a, sin a) and e2(a) = (-sin a, cos a): (A, P) each."""
    c, s = np.cos(angles)[:, None], np.sin(angles)[:, None]
    return c * xy[None, :, 0] + s * xy[None, :, 1], -s * xy[None, :, 0] + c * xy[None, :, 1]


def _closeness(u: np.ndarray, v: np.ndarray, floor: float = 0.01) -> np.ndarray:
    """L-shape closeness criterion (A,) of projections (A, P): points near an edge of the rectangle score high."""
    du = np.minimum(u.max(1, keepdims=True) - u, u - u.min(1, keepdims=True))
    dv = np.minimum(v.max(1, keepdims=True) - v, v - v.min(1, keepdims=True))
    return (1.0 / np.maximum(np.minimum(du, dv), floor)).sum(axis=1)


def fit_rectangle(xy: np.ndarray, method: str = "l-shape", step_deg: float = 1.0) -> np.ndarray:
    """Ground rectangle of a cluster's points xy (P, 2) -> (cx, cy, length, width, yaw), metres / radians.

    ``l-shape``: heading that maximizes the closeness criterion; ``min-area``: heading of the
    smallest enclosing rectangle. Length is the longer side; yaw (its direction) is in [-pi/2, pi/2).
    """
    angles = np.arange(0.0, 90.0, step_deg) * _DEG
    u, v = _projections(xy, angles)
    if method == "l-shape":
        best = int(np.argmax(_closeness(u, v)))
    else:
        best = int(np.argmin(np.ptp(u, axis=1) * np.ptp(v, axis=1)))
    a = angles[best]
    u, v = u[best], v[best]
    du, dv = np.ptp(u), np.ptp(v)
    mu, mv = (u.max() + u.min()) / 2.0, (v.max() + v.min()) / 2.0
    centre = np.array([mu * np.cos(a) - mv * np.sin(a), mu * np.sin(a) + mv * np.cos(a)])
    if dv > du:
        du, dv, a = dv, du, a + np.pi / 2.0
    yaw = (a + np.pi / 2.0) % np.pi - np.pi / 2.0
    return np.array([centre[0], centre[1], du, dv, yaw])


def grow_away_from_sensor(rect: np.ndarray, typical: tuple[float, float]) -> np.ndarray:
    """Grow a rectangle (cx, cy, l, w, yaw) to at least ``typical`` (l, w), keeping the sensor-facing sides.

    The sensor is at the origin; a side that grows moves the centre away from it.
    """
    cx, cy, length, width, yaw = rect
    c, s = np.cos(yaw), np.sin(yaw)
    # the sensor in the box frame: u along the length, v along the width
    su, sv = -(c * cx + s * cy), -(-s * cx + c * cy)
    grow_l, grow_w = max(typical[0] - length, 0.0), max(typical[1] - width, 0.0)
    du = -np.sign(su) * grow_l / 2.0 if su else 0.0
    dv = -np.sign(sv) * grow_w / 2.0 if sv else 0.0
    return np.array([cx + c * du - s * dv, cy + s * du + c * dv, length + grow_l, width + grow_w, yaw])


def is_end_on(rect: np.ndarray, config: ClusteringConfig) -> bool:
    """Whether a rectangle (cx, cy, l, w, yaw) is one thin face turned towards the sensor at the origin."""
    cx, cy, _, width, yaw = rect
    sight = np.arctan2(cy, cx)
    normal_off = abs((sight - yaw) % np.pi - np.pi / 2.0)  # 0: the face is square to the line of sight
    return width <= config.thin_width and normal_off <= np.pi / 2.0 - config.end_on_angle_deg * _DEG


def classify(height: float, rect: np.ndarray, config: ClusteringConfig) -> tuple[ClassRule, np.ndarray] | None:
    """The class of a cluster of this height (m) and ground rectangle (cx, cy, l, w, yaw), and its
    rectangle as that class (an end-on face turned to run along the line of sight); None if no rule fits.

    End-on readings are tried first (a car's rear is as wide as a cyclist is long), then the rules in order.
    """
    length, width = rect[2], rect[3]
    if is_end_on(rect, config):
        for rule in config.rules:
            if rule.end_on and rule.height[0] <= height <= rule.height[1] and rule.end_on[0] <= length <= rule.end_on[1]:
                sight = np.arctan2(rect[1], rect[0])
                return rule, np.array([rect[0], rect[1], width, length, (sight + np.pi / 2.0) % np.pi - np.pi / 2.0])
    for rule in config.rules:
        if (
            rule.height[0] <= height <= rule.height[1]
            and rule.length[0] <= length <= rule.length[1]
            and rule.width[0] <= width <= rule.width[1]
        ):
            return rule, rect
    return None


def box_cluster(points: np.ndarray, plane: np.ndarray, config: ClusteringConfig) -> tuple[np.ndarray, str] | None:
    """Box (7,) x y z l w h yaw and class of one cluster (P, 3), or None when no class rule fits."""
    rect = fit_rectangle(points[:, :2], config.fit, config.angle_step_deg)
    top = float(height_above(points, plane).max())
    found = classify(top, rect, config)
    if found is None:
        return None
    rule, rect = found
    cx, cy, length, width, yaw = grow_away_from_sensor(rect, rule.typical)
    # ground height under the centre: a cx + b cy + c z + d = 0
    ground_z = -(plane[0] * cx + plane[1] * cy + plane[3]) / plane[2]
    return np.array([cx, cy, ground_z + top / 2.0, length, width, top, yaw]), rule.name


class ClusteringDetector:
    """Detector protocol implementation (stages.detect.base.Detector) without any learned part."""

    def __init__(self, config: ClusteringConfig | None = None) -> None:
        self.config = config or ClusteringConfig()

    def detect(self, points: np.ndarray) -> ScanDetections:
        """Boxes in ``points`` (P, 3+) x y z [...] of one scan, sensor frame (metres)."""
        cfg = self.config
        xyz = np.asarray(points, dtype=np.float64)[:, :3]
        xyz = xyz[np.isfinite(xyz).all(axis=1) & (np.hypot(xyz[:, 0], xyz[:, 1]) <= cfg.max_range)]
        plane = ground_plane(xyz, cfg)
        height = height_above(xyz, plane)
        objects, counts = thin_out(xyz[(height > cfg.ground_distance) & (height < cfg.max_height)], cfg)
        boxes, names, scores = [], [], []
        for member in cluster_members(cluster_labels(objects, cfg)):
            found = box_cluster(objects[member], plane, cfg)
            if found is not None:
                boxes.append(found[0])
                names.append(found[1])
                num_points = int(counts[member].sum())
                scores.append(num_points / (num_points + cfg.score_points))
        return ScanDetections(
            boxes=np.array(boxes, np.float64).reshape(-1, 7),
            categories=names,
            scores=np.array(scores, np.float32),
        )
