"""Test helper: open3d triangle meshes of the simulator's analytic primitives, an independent ray caster."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from stages.simulate.raycast import BOX, CYLINDER, Primitives


def primitive_mesh(prims: Primitives) -> o3d.geometry.TriangleMesh:
    """Triangle meshes of the primitives plus a large ground quad (independent of the analytic caster)."""
    mesh = o3d.geometry.TriangleMesh()
    for kind, p in zip(prims.kinds, prims.params):
        if kind == 1:
            m = o3d.geometry.TriangleMesh.create_box(2 * p[3], 2 * p[4], 2 * p[5])
            m.translate(-np.array([p[3], p[4], p[5]]))
            m.rotate(o3d.geometry.get_rotation_matrix_from_xyz([0, 0, p[6]]), center=np.zeros(3))
            m.translate(p[:3])
        elif kind == 2:
            m = o3d.geometry.TriangleMesh.create_cylinder(p[4], p[3] - p[2], resolution=256, split=1)
            m.translate([p[0], p[1], 0.5 * (p[2] + p[3])])
        else:
            m = o3d.geometry.TriangleMesh.create_sphere(p[3], resolution=120)
            m.translate(p[:3])
        mesh += m
    ground = o3d.geometry.TriangleMesh()
    ground.vertices = o3d.utility.Vector3dVector(np.array([[-1e3, -1e3, 0], [1e3, -1e3, 0], [1e3, 1e3, 0], [-1e3, 1e3, 0]])
                                                 + [0, 0, prims.ground_z])
    ground.triangles = o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]]))
    return mesh + ground


def primitives_near(prims: Primitives, origin: np.ndarray, reach: float) -> Primitives:
    """The primitives whose bounding sphere comes within ``reach`` metres of ``origin`` (3,): all a ray of at
    most that length from there can hit. Meshing a whole world instead (spheres of 28.8k triangles each)
    holds gigabytes in open3d's distance queries."""
    p = prims.params
    centres = np.where((prims.kinds == CYLINDER)[:, None], np.c_[p[:, :2], 0.5 * (p[:, 2] + p[:, 3])], p[:, :3])
    bounds = np.select([prims.kinds == BOX, prims.kinds == CYLINDER],
                       [np.linalg.norm(p[:, 3:6], axis=1), np.hypot(p[:, 4], 0.5 * (p[:, 3] - p[:, 2]))], p[:, 3])
    keep = np.linalg.norm(centres - origin, axis=1) - bounds <= reach
    return Primitives(prims.kinds[keep], p[keep], prims.reflectivity[keep], prims.ground_z, prims.ground_reflectivity)


def open3d_ranges(prims: Primitives, origin: np.ndarray, world_dirs: np.ndarray) -> np.ndarray:
    """Nearest-hit distances (N,) of rays from `origin` along unit `world_dirs` (N,3), by open3d."""
    scene = open3d_scene(prims)
    rays = np.c_[np.broadcast_to(origin, world_dirs.shape), world_dirs].astype(np.float32)
    return scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(np.float64)


def open3d_scene(prims: Primitives) -> o3d.t.geometry.RaycastingScene:
    """A RaycastingScene of the primitives' meshes (for distances to surfaces and ray casts)."""
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(primitive_mesh(prims)))
    return scene
