"""Evaluation known answers: depth RMS with and without scale, Umeyama, ICP, map-to-mesh distances."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from recon import tolerances as tol
from recon.evaluate import depth_error, fit_scale_offset, icp, map_error, surface_sample, transform, umeyama


def bumpy_mesh(n=60, size=40.0):
    s = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(s, s)
    z = 3 * np.sin(x / 5) * np.cos(y / 7) + 0.02 * x * y / 4
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return trimesh.Trimesh(v, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]), process=False)


def test_depth_error_known_answers():
    rng = np.random.default_rng(0)
    gt = rng.uniform(10, 30, (20, 20))
    gt[0, 0] = 0  # no ground truth there
    est = 1.1 * gt
    e = depth_error(est, gt, "none")
    g = gt[gt > 0]
    assert e["rms_mm"] == pytest.approx(0.1 * np.sqrt(np.mean(g ** 2)), rel=1e-12)
    assert e["rms_pct"] == pytest.approx(100 * e["rms_mm"] / g.mean(), rel=1e-12)
    assert e["n_px"] == 399 and e["alignment"] == "none"
    s = depth_error(est, gt, "scale-per-frame")
    assert s["rms_mm"] < 1e-12 and s["scale"] == pytest.approx(1 / 1.1)
    est[1, 1] = 0  # no estimate: coverage drops
    assert depth_error(est, gt)["coverage"] == pytest.approx(398 / 399)


def test_fit_scale_offset():
    x = np.linspace(0, 1, 50)
    assert fit_scale_offset(x, 3 * x - 2) == pytest.approx((3.0, -2.0))


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(100, 3))
    T = np.eye(4)
    T[:3, :3] = 2.5 * Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    T[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(umeyama(P, transform(P, T), with_scale=True), T, atol=1e-10)


def test_icp_recovers_a_rigid_offset():
    mesh = bumpy_mesh()
    target = surface_sample(mesh, 0.25, rng=0)
    P = surface_sample(mesh, 1.0, rng=3)
    P = P[np.all(np.abs(P[:, :2]) < 14, 1)]  # a patch inside the mesh
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.03, -0.02, 0.05]).as_matrix()
    T[:3, 3] = [0.8, -0.6, 0.4]
    moved = transform(P, np.linalg.inv(T))
    est, _ = icp(moved, target, trim=1.0, iterations=300, tol_mm=1e-9)
    back = transform(moved, est)
    _, dist, _ = trimesh.proximity.closest_point(mesh, back)
    assert np.sqrt(np.mean(dist ** 2)) < tol.ICP_RMS_MM  # exact point-to-surface after alignment
    assert np.abs(back - P).max() < 0.1  # and the offset itself is undone


def test_map_error_of_a_known_offset():
    """Points 0.3 mm above a plane: RMS 0.3, accuracy 1 at 1 mm, 0 below 0.3 mm thresholds."""
    mesh = trimesh.creation.box(extents=(40, 40, 2))
    mesh.apply_translation([0, 0, -1])  # top face at z = 0
    xy = np.random.default_rng(0).uniform(-15, 15, (2000, 2))
    P = np.column_stack([xy, np.full(2000, 0.3)])
    ref = np.column_stack([xy, np.zeros(2000)])
    m = map_error(P, mesh, ref, ref_depth_mm=20.0, align=False)
    assert m["rms_mm"] == pytest.approx(0.3, abs=1e-9)
    assert m["rms_pct"] == pytest.approx(1.5, abs=1e-7)
    assert m["accuracy"]["1mm"] == 1.0
    assert m["completeness"]["1mm"] == 1.0
    assert m["chamfer_mm"] == pytest.approx(0.6, abs=1e-9)
