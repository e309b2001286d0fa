"""Unsharp masking: the formula on known signals, clipping, and a measurable sharpness gain."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from recon.unsharp import UnsharpParams, unsharp_mask


def test_constant_image_unchanged():
    img = np.full((20, 30, 3), 0.4, np.float32)
    np.testing.assert_allclose(unsharp_mask(img), img, atol=1e-6)


def test_formula_on_impulse():
    img = np.zeros((41, 41), np.float32)
    img[20, 20] = 0.5
    p = UnsharpParams(sigma_px=2.0, amount=0.8)
    out = unsharp_mask(img, p, lo=-1.0, hi=2.0)
    # the blur of an impulse is the normalised Gaussian kernel; out = I + a (I - g)
    g = cv2.getGaussianKernel(13, 2.0)
    kernel = 0.5 * (g @ g.T)
    expected = img.copy()
    expected[14:27, 14:27] -= 0.8 * kernel
    expected[20, 20] += 0.8 * 0.5
    np.testing.assert_allclose(out, expected, atol=1e-6)


def test_step_edge_overshoot_and_clipping():
    img = np.zeros((16, 64), np.float32)
    img[:, 32:] = 0.9
    out = unsharp_mask(img, UnsharpParams(sigma_px=1.5, amount=1.0))
    assert out.max() == pytest.approx(1.0)  # overshoot clipped at 1
    assert out.min() == pytest.approx(0.0)  # undershoot clipped at 0
    free = unsharp_mask(img, UnsharpParams(sigma_px=1.5, amount=1.0), lo=-1, hi=2)
    assert free[:, 33].mean() > 0.9 and free[:, 30].mean() < 0.0  # halo on both sides of the edge
    # a Gaussian(sigma)-blurred edge has slope ~ 1/sigma; blurring again by sigma gives 1/(sigma sqrt 2), so
    # unsharp masking with amount 1 scales the central slope by 2 - 1/sqrt(2) = 1.293
    blurred = cv2.GaussianBlur(img, (0, 0), 2.0)
    sharp = unsharp_mask(blurred, UnsharpParams(sigma_px=2.0, amount=1.0), lo=-1, hi=2)
    gain = np.abs(np.diff(sharp[8])).max() / np.abs(np.diff(blurred[8])).max()
    assert gain == pytest.approx(2 - 1 / np.sqrt(2), rel=0.02)


def test_threshold_leaves_small_detail():
    rng = np.random.default_rng(0)
    img = (0.5 + rng.normal(0, 0.002, (32, 32))).astype(np.float32)
    out = unsharp_mask(img, UnsharpParams(sigma_px=1.0, amount=2.0, threshold=0.05))
    np.testing.assert_array_equal(out, img)


def test_bad_params():
    with pytest.raises(ValueError, match="sigma"):
        unsharp_mask(np.zeros((4, 4)), UnsharpParams(sigma_px=0))
