"""TSDF mesh known answers: depth maps of the inside of a sphere seen from several poses."""

from __future__ import annotations

import numpy as np
import pytest

from recon.fusion import fuse_depth_maps
from recon.mesh import tsdf_fuse, tsdf_mesh
from tests import tolerances as tol

N, F = 48, 40.0
C = (N - 1) / 2
RADIUS = 20.0


def project(X):
    X = np.asarray(X, np.float64).reshape(-1, 3)
    return np.stack([F * X[:, 0] / X[:, 2] + C, F * X[:, 1] / X[:, 2] + C], 1)


def rays():
    u, v = np.meshgrid(np.arange(N, dtype=float), np.arange(N, dtype=float))
    return np.dstack([(u - C) / F, (v - C) / F, np.ones((N, N))])


def look(origin, target):
    """Camera-to-world pose at ``origin`` with +z towards ``target``."""
    z = np.asarray(target, float) - origin
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = origin
    return T


def inside_sphere_depth(T, r):
    """z-depth of the sphere (centre 0, RADIUS) seen from inside by a camera at pose ``T``."""
    d = r @ T[:3, :3].T  # world ray directions (not normalised, z-component 1 in the camera)
    o = T[:3, 3]
    a = np.sum(d * d, -1)
    b = 2 * d @ o
    c = o @ o - RADIUS ** 2
    t = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)  # the far root: inside the sphere
    return t  # the ray has z = 1 in the camera, so t is the z-depth


def views():
    r = rays()
    poses = [look(np.array([x, y, 0.0]), [0.0, 0.0, 30.0]) for x, y in ((0, 0), (3, 0), (0, 3), (-3, 0), (0, -3))]
    return r, poses, [inside_sphere_depth(T, r) for T in poses]


def test_the_mesh_lies_on_the_sphere_the_depth_maps_saw():
    r, poses, depths = views()
    P, _ = fuse_depth_maps(depths, poses, r, voxel_mm=0.5)
    tsdf, weight, origin, vox = tsdf_fuse(depths, poses, project, r, P, voxel_mm=0.5, trunc_mm=2.0)
    V, Fc = tsdf_mesh(tsdf, weight, origin, vox)
    assert len(Fc) > 1000
    err = np.abs(np.linalg.norm(V, axis=1) - RADIUS)
    assert np.sqrt(np.mean(err ** 2)) < tol.MESH_SPHERE_RMS_MM
    # one sheet, not a shell: every fused point is near the mesh and the mesh spans them
    assert np.ptp(V[:, 0]) > 0.8 * np.ptp(P[:, 0])


def test_no_walls_where_no_frame_looked():
    r, poses, depths = views()
    P, _ = fuse_depth_maps(depths, poses, r, voxel_mm=0.5)
    tsdf, weight, origin, vox = tsdf_fuse(depths, poses, project, r, P, voxel_mm=0.5, trunc_mm=2.0)
    V, _ = tsdf_mesh(tsdf, weight, origin, vox)
    # the cameras look towards +z: the sphere's far side is seen, its back half (z < 0) never
    assert V[:, 2].min() > 0.0
    # no vertex off the sphere (the truncation band's inner edge would be 2 mm inside it)
    assert np.abs(np.linalg.norm(V, axis=1) - RADIUS).max() < tol.MESH_SPHERE_MAX_MM


def test_a_grid_too_large_is_refused_with_the_voxel_size():
    r, poses, depths = views()
    P = np.array([[0.0, 0, 0], [1e5, 1e5, 1e5]])
    with pytest.raises(ValueError, match="voxel"):
        tsdf_fuse(depths, poses, project, r, P, voxel_mm=0.5)


def test_a_surface_too_few_frames_saw_gives_no_triangles():
    r, poses, depths = views()
    P, _ = fuse_depth_maps(depths, poses, r, voxel_mm=0.5)
    grid = tsdf_fuse(depths, poses, project, r, P, voxel_mm=0.5, trunc_mm=2.0)
    V, Fc = tsdf_mesh(*grid, min_weight=len(poses) + 1)
    assert V.shape == (0, 3) and Fc.shape == (0, 3)
