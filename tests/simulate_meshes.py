"""Test helper: open3d triangle meshes of the simulator's analytic primitives, an independent ray caster."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from stages.simulate.raycast import Primitives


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
