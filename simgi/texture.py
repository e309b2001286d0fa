"""Procedural gastric mucosa albedo (plain numpy/scipy; knows nothing of Mitsuba).

The texture covers the anatomy's uv square ``[0, 1]^2`` (u along the columns = along the centreline,
v along the rows = around the circumference) with a physical extent ``extent_mm = (length_mm,
circumference_mm)``, so features have sizes in millimetres whatever the mesh. Every layer is periodic in
both directions (FFT-filtered noise, periodic Voronoi), so the texture wraps seamlessly around the lumen.

Layers (multiplicative on the linear-RGB ``albedo_mean``):

* base variation: smooth noise at 8-30 mm scale, relative amplitude ``albedo_variation`` (red-pink to
  paler patches);
* mucosal pattern (areae gastricae): a Voronoi cell pattern of about 2.5 mm cells with darker, slightly
  redder grooves between cells, plus fine 0.3 mm pit noise;
* vessel network: ridged band-limited noise (thin lines where a smooth random field crosses zero) at two
  scales (about 6 mm and 2 mm wavelengths), darker and bluish-red; ``vessel_density`` scales how many
  vessels appear (0 = none).

The result is deterministic in ``rng`` (pass ``simgi.rng.stream(seed, "texture")``) and clipped to
``[0.02, 0.98]``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

#: Largest texture side (texels); the resolution is reduced beyond it.
MAX_TEXTURE_PX = 4096


def texture_shape(extent_mm: tuple[float, float], px_per_mm: float, max_px: int = MAX_TEXTURE_PX
                  ) -> tuple[int, int]:
    """(rows, cols) of the albedo texture: rows span the circumference (v), cols the length (u)."""
    length, circ = (float(e) for e in extent_mm)
    scale = min(1.0, max_px / max(length * px_per_mm, circ * px_per_mm, 1.0))
    cols = max(8, int(round(length * px_per_mm * scale)))
    rows = max(8, int(round(circ * px_per_mm * scale)))
    return rows, cols


def periodic_noise(shape: tuple[int, int], wavelength_px: float, rng: np.random.Generator) -> np.ndarray:
    """Zero-mean, unit-variance periodic Gaussian noise with a Gaussian spectrum peaked at ``wavelength_px``.

    Returns
    -------
    (rows, cols) float64.
    """
    rows, cols = shape
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(rows)[:, None]
    fx = np.fft.rfftfreq(cols)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    f0 = 1.0 / max(wavelength_px, 2.0)
    spec = np.exp(-0.5 * ((f - f0) / (0.5 * f0)) ** 2)
    out = np.fft.irfft2(np.fft.rfft2(white) * spec, s=shape)
    sd = out.std()
    return out / sd if sd > 0 else out


def voronoi_edges(shape: tuple[int, int], cell_px: float, rng: np.random.Generator) -> np.ndarray:
    """Distance (texels) to the nearest cell border of a periodic Voronoi pattern (F2 - F1) / 2.

    Returns
    -------
    (rows, cols) float64, 0 on cell borders.
    """
    rows, cols = shape
    n = max(4, int(rows * cols / max(cell_px, 1.0) ** 2))
    pts = rng.uniform([0, 0], [rows, cols], size=(n, 2))
    tree = cKDTree(pts, boxsize=[rows, cols])
    yy, xx = np.meshgrid(np.arange(rows) + 0.5, np.arange(cols) + 0.5, indexing="ij")
    q = np.stack([yy.ravel() % rows, xx.ravel() % cols], 1)
    d, _ = tree.query(q, k=2, workers=1)
    return ((d[:, 1] - d[:, 0]) / 2).reshape(shape)


def mucosa_albedo(extent_mm: tuple[float, float], *, albedo_mean=(0.75, 0.35, 0.30), albedo_variation: float = 0.25,
                  vessel_density: float = 1.0, px_per_mm: float = 8.0, rng=None,
                  max_px: int = MAX_TEXTURE_PX) -> np.ndarray:
    """The mucosa albedo texture.

    Parameters
    ----------
    extent_mm : (length_mm, circumference_mm), physical size of the uv square.
    albedo_mean : (3,) float, mean linear-RGB diffuse albedo.
    albedo_variation : float, relative amplitude of the large-scale variation (0..1).
    vessel_density : float, 0 = no vessels, 1 = default network.
    px_per_mm : float, texels per mm.
    rng : numpy Generator, int or None.
    max_px : int, largest side (texels).

    Returns
    -------
    (rows, cols, 3) float32 linear albedo in [0.02, 0.98].
    """
    rng = np.random.default_rng(rng)
    shape = texture_shape(extent_mm, px_per_mm, max_px)
    rows, cols = shape
    # effective texels per mm after capping (same in both axes up to rounding)
    ppm = cols / float(extent_mm[0])
    base = np.asarray(albedo_mean, np.float64)[None, None, :]
    # large-scale variation (two octaves), slightly decorrelated per channel
    big = 0.7 * periodic_noise(shape, 25 * ppm, rng) + 0.3 * periodic_noise(shape, 8 * ppm, rng)
    tint = periodic_noise(shape, 15 * ppm, rng)
    var = albedo_variation * 0.6
    m = 1 + var * big[..., None] * np.array([1.0, 1.2, 1.1]) + 0.3 * var * tint[..., None] * np.array([0.4, -1.0, -0.6])
    # mucosal pattern: Voronoi cells of ~2.5 mm with darker grooves (~0.3 mm wide), fine pits
    edge = voronoi_edges(shape, 2.5 * ppm, rng)
    groove = np.exp(-((edge / max(0.18 * ppm, 0.6)) ** 2))
    m = m * (1 - 0.35 * groove[..., None] * np.array([0.8, 1.0, 1.0]))
    cell_shade = 1 + 0.08 * periodic_noise(shape, 2.5 * ppm, rng)
    pits = 1 + 0.06 * periodic_noise(shape, max(0.4 * ppm, 2.5), rng)
    m = m * (cell_shade * pits)[..., None]
    # vessels: ridged noise, zero crossings of smooth fields become thin dark lines
    if vessel_density > 0:
        vessel_color = np.array([0.55, 0.25, 0.45])  # multiplier: dark, purplish red
        for wl_mm, width_mm, strength in ((7.0, 0.25, 0.8), (2.2, 0.08, 0.45)):
            n1 = periodic_noise(shape, wl_mm * ppm, rng)
            mask_field = periodic_noise(shape, 3 * wl_mm * ppm, rng)
            # keep vessels where a coarse field exceeds a density-dependent threshold
            thresh = np.clip(1.0 - 0.8 * vessel_density, -3, 3)
            presence = 1 / (1 + np.exp(-4 * (mask_field - thresh + 0.5)))
            # |n1| small = near a zero crossing; the gradient scale converts to distance in texels
            g = np.hypot(*np.gradient(n1))
            dist_px = np.abs(n1) / np.maximum(g, 1e-6)
            line = np.exp(-((dist_px / max(width_mm * ppm, 0.5)) ** 2)) * presence
            m = m * (1 - strength * line[..., None] * (1 - vessel_color))
    m = m / m.reshape(-1, 3).mean(0)  # the texture's mean is albedo_mean (before clipping)
    return np.clip(base * m, 0.02, 0.98).astype(np.float32)


def chessboard(cols: int, rows: int, texels_per_square: int = 32, margin_squares: int = 1,
               black: float = 0.05, white: float = 0.9) -> np.ndarray:
    """A chessboard albedo texture of ``cols x rows`` squares plus a white margin, square edges on texel edges.

    Returns
    -------
    (rows_px, cols_px, 3) float32 with ``rows_px = (rows + 2 margin) * texels_per_square``.
    """
    tc, tr = cols + 2 * margin_squares, rows + 2 * margin_squares
    j, i = np.meshgrid(np.arange(tr * texels_per_square), np.arange(tc * texels_per_square), indexing="ij")
    sj, si = j // texels_per_square - margin_squares, i // texels_per_square - margin_squares
    inside = (sj >= 0) & (sj < rows) & (si >= 0) & (si < cols)
    dark = inside & ((sj + si) % 2 == 0)
    img = np.where(dark, black, white).astype(np.float32)
    return np.repeat(img[..., None], 3, axis=2)
