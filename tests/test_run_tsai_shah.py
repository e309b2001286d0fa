"""recon run's per-frame Tsai-Shah depth (recon.pipeline.tsai_shah_depth): solving at a capped resolution
gives the height field of the native-size solution, in full-resolution pixel units."""

from __future__ import annotations

import numpy as np

from recon.pipeline import tsai_shah_depth
from recon.sfs.tsai_shah import reflectance


def _bump_image(n: int, amplitude: float, sigma: float, slant: float, tilt: float):
    y, x = np.mgrid[0:n, 0:n] - (n - 1) / 2
    h = amplitude * np.exp(-(x * x + y * y) / (2 * sigma ** 2))
    gy, gx = np.gradient(h)
    return reflectance(gx, gy, slant, tilt), h


def _height_error(z: np.ndarray, h: np.ndarray, amplitude: float) -> float:
    """RMS of (w - z) - h after removing the mean (the method's additive constant), / amplitude."""
    Z = z.shape[1] - z
    d = (Z - Z.mean()) - (h - h.mean())
    return float(np.sqrt(np.mean(d * d)) / amplitude)


#: Largest RMS difference (fraction of the bump's amplitude) between the capped and the native solution.
CAP_AGREEMENT_REL = 0.03


def test_capped_resolution_gives_the_native_heights():
    """A 256 px bump (amplitude 10 px, sigma 40 px, slopes <= 0.15) solved at 128 px: heights come back in
    full-resolution pixels and agree with the solution at 256 px to 3 % of the amplitude (both carry the same
    illuminant-estimate error against the truth); at or below the cap nothing changes."""
    slant, tilt = np.radians(30), np.radians(225)
    E, h = _bump_image(256, 10.0, 40.0, slant, tilt)
    mask = np.ones(E.shape, bool)
    z_cap, info = tsai_shah_depth(E, mask, 300, max_side=128)
    z_full, info_full = tsai_shah_depth(E, mask, 300, max_side=256)
    assert z_cap.shape == E.shape and info["solved_at"] == [128, 128] and info_full["solved_at"] == [256, 256]
    d = (z_cap - z_cap.mean()) - (z_full - z_full.mean())
    assert np.sqrt(np.mean(d * d)) / 10.0 < CAP_AGREEMENT_REL
    assert abs(_height_error(z_cap, h, 10.0) - _height_error(z_full, h, 10.0)) < CAP_AGREEMENT_REL
    assert np.array_equal(z_full, tsai_shah_depth(E, mask, 300, max_side=1000)[0])


def test_outside_the_mask_is_empty():
    E, _ = _bump_image(200, 5.0, 30.0, np.radians(20), np.radians(45))
    mask = np.zeros(E.shape, bool)
    mask[20:180, 30:170] = True
    z, _ = tsai_shah_depth(E, mask, 100, max_side=64)
    assert np.all(z[~mask] == 0) and np.all(z[mask] > 0)
