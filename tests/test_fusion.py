"""Fusion known answers: exact depth of a closed spherical cavity from inside, exact poses -> the sphere."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from recon.evaluate import map_error
from recon.fusion import VoxelMap, backproject, fuse_depth_maps
from tests import tolerances as tol

RADIUS = 30.0


def rays_pinhole(n=48, f=30.0):
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    c = (n - 1) / 2
    return np.dstack([(u - c) / f, (v - c) / f, np.ones((n, n))])


def cavity_depth(rays, T_wc):
    """Exact z-depth of the inside of a sphere (centre 0, RADIUS) seen from pose T_wc (camera inside)."""
    R, c = T_wc[:3, :3], T_wc[:3, 3]
    d = rays @ R.T  # world directions, camera z = 1
    a = np.sum(d * d, 2)
    b = np.sum(d * c, 2)
    t = (-b + np.sqrt(b * b - a * (c @ c - RADIUS ** 2))) / a  # far root: the camera is inside
    return t  # the ray is scaled so that camera-frame z = 1, hence t is the z-depth


def poses(n, rng):
    rng = np.random.default_rng(rng)
    out = []
    for _ in range(n):
        T = np.eye(4)
        T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T[:3, 3] = rng.uniform(-8, 8, 3)
        out.append(T)
    return out


def test_fused_cavity_lies_on_the_true_surface():
    rays = rays_pinhole()
    Ts = poses(12, 1)
    depths = [cavity_depth(rays, T) for T in Ts]
    P, counts = fuse_depth_maps(depths, Ts, rays, voxel_mm=0.5)
    r = np.linalg.norm(P, axis=1)
    assert np.sqrt(np.mean((r - RADIUS) ** 2)) < tol.FUSION_EXACT_RMS_MM
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)
    ref = np.concatenate([backproject(d, rays, T, stride=2) for d, T in zip(depths, Ts, strict=True)])
    m = map_error(P, mesh, ref, ref_depth_mm=float(np.mean([d.mean() for d in depths])), align=False)
    assert m["rms_mm"] < tol.FUSION_EXACT_RMS_MM
    assert m["accuracy"]["1mm"] == 1.0 and m["completeness"]["1mm"] == 1.0
    assert counts.sum() == sum(d.size for d in depths)


def test_voxel_map_merges_repeated_points_and_keeps_their_mean():
    rng = np.random.default_rng(0)
    P = rng.uniform(0, 10, (1000, 3))
    vm = VoxelMap(1.0)
    vm.add(P)
    vm.add(P[::-1])  # the same points again, in another order
    Q, _, c = vm.points()
    assert len(Q) <= 1000 and c.sum() == 2000
    # every merged point is the mean of the points in its voxel
    key = np.floor(P / 1.0).astype(int)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    means = np.zeros((inv.max() + 1, 3))
    np.add.at(means, inv.ravel(), P)
    means /= np.bincount(inv.ravel())[:, None]
    got = {tuple(np.floor(q).astype(int)): q for q in Q}
    for k in range(len(means)):
        q = got[tuple(np.floor(means[k]).astype(int))]
        np.testing.assert_allclose(q, means[k], atol=1e-9)


def test_min_count_drops_isolated_voxels():
    vm = VoxelMap(1.0)
    vm.add(np.array([[0.5, 0.5, 0.5], [0.6, 0.5, 0.5], [5.5, 5.5, 5.5]]))
    Q, _, c = vm.points(min_count=2)
    assert len(Q) == 1 and c[0] == 2


# ---- the mosaic route's geometry (recon.mapping) ---------------------------------------------------------
def test_mosaic_to_plane_inverts_the_frame_projection():
    from recon.mapping import mosaic_to_plane

    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    T_cp = np.eye(4)
    T_cp[:3, :3] = Rotation.from_rotvec([0.1, -0.05, 0.2]).as_matrix()
    T_cp[:3, 3] = [0.1, -0.2, 1.0]
    H = np.array([[1.5, 0.1, 20], [-0.1, 1.5, 30], [0, 0, 1.0]])  # frame px -> mosaic px
    X = np.array([0.3, -0.1, 0.0, 1.0])  # a plane point
    x = K @ (T_cp @ X)[:3]
    m = H @ (x / x[2])
    p = mosaic_to_plane(H, T_cp, K) @ m
    np.testing.assert_allclose(p[:2] / p[2], X[:2], atol=1e-12)


def test_height_map_points_and_grid_mesh():
    from recon.mapping import grid_mesh, height_map_points

    Z = np.arange(12, dtype=float).reshape(3, 4)
    mask = np.ones((3, 4), bool)
    mask[0, 0] = False
    A = np.diag([0.5, 0.5, 1.0])  # 0.5 plane units per mosaic pixel
    P, idx = height_map_points(Z, mask, A, up=-1.0)
    assert len(P) == 11
    k = np.flatnonzero((idx[:, 0] == 2) & (idx[:, 1] == 3))[0]
    np.testing.assert_allclose(P[k], [1.5, 1.0, -11 * 0.5])
    faces = grid_mesh(idx, Z.shape)
    assert len(faces) == 2 * (6 - 1)  # 6 grid squares, one loses a corner
