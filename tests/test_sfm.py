"""recon.sfm: COLMAP's camera of an OpenCV camera, the pairs of sequential matching, and the metric scale of
a model from metric depth (known answers on constructed models)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from recon import sfm


def test_colmap_camera_shifts_the_principal_point_and_picks_the_model():
    K = np.array([[120.0, 0, 124.5], [0, 121.0, 120.0], [0, 0, 1]])
    name, p = sfm.colmap_camera(K, np.array([-0.3, 0.08, 4e-4, -3e-4, 0.0]))
    assert name == "OPENCV" and p == [120.0, 121.0, 125.0, 120.5, -0.3, 0.08, 4e-4, -3e-4]
    name, p = sfm.colmap_camera(K, np.array([-0.3, 0.08, 4e-4, -3e-4, 0.01]))
    assert name == "FULL_OPENCV" and len(p) == 12 and p[8] == 0.01


def test_sequential_pairs_with_loop_pairs():
    pairs = sfm.sequential_pairs(6, 2)
    assert pairs == [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (2, 4), (3, 4), (3, 5), (4, 5)]
    rng = np.random.default_rng(0)
    base = rng.normal(size=(3, 16))
    thumbs = np.array([base[k % 3] for k in range(12)])  # frames 0, 3, 6, 9 look alike
    thumbs /= np.linalg.norm(thumbs, axis=1, keepdims=True)
    loops = set(sfm.sequential_pairs(12, 2, 1, thumbs)) - set(sfm.sequential_pairs(12, 2))
    assert loops and all((j - i) % 3 == 0 and j - i > 2 for i, j in loops)


def _model(scale_mm: float, n_frames: int = 6, seed: int = 0):
    """A model whose unit is 1/scale_mm mm: poses and points, with the metric depth maps they imply."""
    rng = np.random.default_rng(seed)
    X_mm = np.column_stack([rng.uniform(-15, 15, 400), rng.uniform(-15, 15, 400), np.full(400, 30.0)])
    poses_mm, depth, obs = {}, {}, {}
    for f in range(n_frames):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec([0, 0.02 * f, 0]).as_matrix()
        T[:3, 3] = [0.5 * f, 0, 0]
        poses_mm[f] = T
        Tcw = np.linalg.inv(T)
        Xc = X_mm @ Tcw[:3, :3].T + Tcw[:3, 3]
        uv = (Xc[:, :2] / Xc[:, 2:]) * 100.0 + 63.5
        ok = (uv > 1).all(1) & (uv < 126).all(1)
        # a metric depth map of the plane z_world = 30 seen by this camera (exact for the plane)
        u, v = np.meshgrid(np.arange(128.0), np.arange(128.0))
        rays_c = np.dstack([(u - 63.5) / 100, (v - 63.5) / 100, np.ones_like(u)])
        d_w = rays_c @ T[:3, :3].T
        t = (30.0 - T[2, 3]) / d_w[..., 2]
        depth[f] = t  # z-depth: the ray has z = 1 in the camera
        obs[f] = (uv[ok], np.flatnonzero(ok))
    model_poses = {f: T.copy() for f, T in poses_mm.items()}
    for T in model_poses.values():
        T[:3, 3] /= scale_mm
    res = sfm.SfmResult(poses=model_poses, points=X_mm / scale_mm, observations=obs, left_out={}, model_sizes=[6])
    return res, depth, poses_mm


def test_metric_scale_recovers_the_unit_and_scaled_poses_are_mm():
    res, depth, poses_mm = _model(scale_mm=2.5)
    m = sfm.metric_scale(depth, res)
    assert m["scale"] == pytest.approx(2.5, rel=1e-6) and m["log_mad"] < 1e-6 and m["n_frames"] == 6
    P = sfm.scaled_poses(res.poses, m["scale"], origin=0)
    assert np.allclose(P[0], np.eye(4))
    for f in poses_mm:
        assert np.allclose(P[f], np.linalg.inv(poses_mm[0]) @ poses_mm[f], atol=1e-9)


def test_metric_scale_is_robust_to_a_wrong_frame_and_says_when_it_cannot():
    res, depth, _ = _model(scale_mm=2.0)
    depth[3] = depth[3] * 3.0  # one frame's depth wildly off: the median ignores it
    assert sfm.metric_scale(depth, res)["scale"] == pytest.approx(2.0, rel=1e-6)
    none = sfm.metric_scale({f: np.zeros_like(d) for f, d in depth.items()}, res)
    assert np.isnan(none["scale"]) and none["n_samples"] == 0
