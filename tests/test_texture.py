"""Procedural mucosa texture: determinism, mean albedo, seamless wrap, vessels, chessboard exactness."""

from __future__ import annotations

import cv2
import numpy as np

from simgi.rng import stream
from simgi.texture import chessboard, mucosa_albedo, periodic_noise, texture_shape, voronoi_edges


def test_shape_and_cap():
    assert texture_shape((100.0, 50.0), 8.0) == (400, 800)
    r, c = texture_shape((1000.0, 500.0), 8.0, max_px=1024)
    assert c == 1024 and r == 512


def test_deterministic_and_mean():
    a = mucosa_albedo((40.0, 30.0), px_per_mm=6.0, rng=stream(3, "texture"))
    b = mucosa_albedo((40.0, 30.0), px_per_mm=6.0, rng=stream(3, "texture"))
    c = mucosa_albedo((40.0, 30.0), px_per_mm=6.0, rng=stream(4, "texture"))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.shape == (180, 240, 3)
    assert a.min() >= 0.02 and a.max() <= 0.98
    np.testing.assert_allclose(a.reshape(-1, 3).mean(0), (0.75, 0.35, 0.30), rtol=0.02)
    # red-pink: red dominates everywhere
    assert (a[..., 0] > a[..., 1]).mean() > 0.99


def test_noise_is_periodic():
    """Differences across the wrap seam are like differences between neighbouring interior texels."""
    n = periodic_noise((256, 384), 20.0, np.random.default_rng(0))
    seam_v = np.abs(n[0] - n[-1]).mean()
    seam_u = np.abs(n[:, 0] - n[:, -1]).mean()
    inner = np.abs(np.diff(n, axis=0)).mean()
    assert seam_v < 1.5 * inner and seam_u < 1.5 * inner
    assert abs(n.mean()) < 0.1 and abs(n.std() - 1) < 1e-4
    e = voronoi_edges((200, 200), 10.0, np.random.default_rng(0))
    assert e.min() >= 0 and (e < 1.0).mean() > 0.05  # borders exist


def test_vessels_darken_and_add_detail():
    kw = dict(px_per_mm=8.0, albedo_variation=0.0)
    with_v = mucosa_albedo((30.0, 30.0), vessel_density=2.0, rng=1, **kw)
    no_v = mucosa_albedo((30.0, 30.0), vessel_density=0.0, rng=1, **kw)
    # vessels: a set of texels much darker in green than the vessel-free texture ever is (relative to mean)
    g1 = with_v[..., 1] / with_v[..., 1].mean()
    g0 = no_v[..., 1] / no_v[..., 1].mean()
    assert (g1 < np.percentile(g0, 0.5)).mean() > 0.03


def test_texture_has_features_for_sift():
    a = mucosa_albedo((30.0, 30.0), px_per_mm=8.0, rng=0)
    g = cv2.cvtColor((np.clip(a, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    kp = cv2.SIFT_create().detect(g, None)
    assert len(kp) > 200, len(kp)


def test_chessboard_texture():
    t = chessboard(4, 3, texels_per_square=8, margin_squares=1, black=0.0, white=1.0)
    assert t.shape == (5 * 8, 6 * 8, 3)
    assert (t[:8] == 1).all() and (t[:, :8] == 1).all()  # margin white
    assert t[8, 8, 0] == 0.0 and t[8, 16, 0] == 1.0 and t[16, 16, 0] == 0.0  # squares alternate
    assert t[15, 15, 0] == 0.0 and t[15, 16, 0] == 1.0  # edges on texel boundaries
