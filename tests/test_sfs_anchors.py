"""Near-light SfS depth corrected by triangulated points (recon.sfs.anchors): known answers on synthetic maps."""

from __future__ import annotations

import numpy as np

from recon.sfs.anchors import AnchorOptions, anchor_field, anchored_depth
from tests import tolerances as tol


def _scene(n_points: int, rng):
    """A true depth map (a tilted, curved wall with fine ripples), an SfS-like estimate that has the ripples but
    a wrong smooth shape (a 15 % low-frequency error), and points with the true depth (0.5 % noise, 5 % of
    them wrong by a factor 1.3-2)."""
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w] / 100.0
    true = 30.0 + 8.0 * xx + 5.0 * (yy - 0.6) ** 2 + 0.4 * np.sin(40 * xx) * np.cos(35 * yy)
    wrong = 0.15 * np.sin(2.5 * xx + 1.0) * np.cos(2.0 * yy) + 0.05
    est = true * np.exp(wrong)
    uv = np.c_[rng.uniform(0, w - 1, n_points), rng.uniform(0, h - 1, n_points)]
    iu, iv = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    zp = true[iv, iu] * np.exp(rng.normal(0, 0.005, n_points))
    bad = rng.random(n_points) < 0.05
    zp[bad] *= rng.uniform(1.3, 2.0, bad.sum())
    return true, est, uv, zp, (iu, iv), wrong


def _rel_rms(z, true):
    return float(np.sqrt(np.mean((z - true) ** 2)) / true.mean())


def test_points_remove_the_smooth_error_and_keep_the_detail():
    rng = np.random.default_rng(0)
    true, est, uv, zp, (iu, iv), wrong = _scene(500, rng)
    z, info = anchored_depth(est, uv, zp, z_at_points=est[iv, iu])
    before, after = _rel_rms(est, true), _rel_rms(z, true)
    assert info["applied"] and info["points"] == 500
    assert after < tol.ANCHOR_REMAINING_FRACTION * before, (before, after)
    assert info["rms_after"] < info["rms_before"]
    # the correction is the smooth error undone, not a copy of the points: the ripples stay the estimate's
    field = np.log(z / est)
    assert np.sqrt(np.mean((field + wrong) ** 2)) < tol.ANCHOR_FIELD_FRACTION * np.sqrt(np.mean(wrong ** 2))


def test_too_few_points_leave_the_depth_as_it_is():
    rng = np.random.default_rng(1)
    true, est, uv, zp, _, _ = _scene(10, rng)
    z, info = anchored_depth(est, uv, zp, AnchorOptions(min_points=30))
    assert not info["applied"] and np.array_equal(z, est)
    field, info = anchor_field(est.shape, uv, np.full(10, np.nan))
    assert field is None and info["points"] == 0


def test_pixels_without_depth_stay_empty_and_points_outside_are_ignored():
    rng = np.random.default_rng(2)
    true, est, uv, zp, _, _ = _scene(400, rng)
    est[:, :20] = 0.0
    uv_out = np.r_[uv, [[-5.0, 3.0], [500.0, 10.0]]]
    zp_out = np.r_[zp, [40.0, 40.0]]
    z, info = anchored_depth(est, uv_out, zp_out)
    assert info["points"] <= 400 and np.all(z[:, :20] == 0) and np.all(z[:, 20:] > 0)


def test_the_pull_takes_the_field_to_the_median_where_no_point_is():
    """Points only in the left half, log ratios rising from 0 to 0.2 towards the middle: without a pull the
    field carries about the middle's 0.2 across the empty right half; with it, the far right tends to the
    frame's median correction (0.1), and the fit at the points stays."""
    h, w = 90, 160
    rng = np.random.default_rng(2)
    uv = np.c_[rng.uniform(0, w / 2, 400), rng.uniform(0, h - 1, 400)]
    r = 0.4 * uv[:, 0] / w
    med = float(np.median(r))
    fields = {}
    for pull in (1e-6, 1e-3):
        f, info = anchor_field((h, w), uv, r, AnchorOptions(smoothness=1e-3, pull=pull))
        fields[pull] = f
        ix = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
        assert np.median(np.abs(f[ix[1], ix[0]] - r)) < 0.02  # the points are still followed
    right = (slice(None), slice(w - 10, w))
    assert fields[1e-6][right].mean() > 0.15  # about the middle's value, carried outwards
    assert abs(fields[1e-3][right].mean() - med) < abs(fields[1e-6][right].mean() - med) / 2
