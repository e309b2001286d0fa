"""Procedural gastric mucosa albedo (plain numpy/scipy; knows nothing of Mitsuba).

The texture covers the anatomy's uv square ``[0, 1]^2`` (u along the columns = along the centreline,
v along the rows = around the circumference) with a physical extent ``extent_mm = (length_mm,
circumference_mm)``, so features have sizes in millimetres whatever the mesh. Every layer is periodic in
both directions (FFT-filtered noise, periodic Worley/Voronoi cells), so the texture wraps seamlessly around the lumen.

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

    Synthesised directly in the frequency domain (complex Gaussian coefficients times the spectral
    envelope, one inverse FFT).

    Returns
    -------
    (rows, cols) float32.
    """
    from scipy import fft as sfft

    rows, cols = shape
    f0 = 1.0 / max(wavelength_px, 2.0)
    fmax = 2.5 * f0  # the envelope is < 1e-5 beyond
    ky = min(rows // 2, int(np.ceil(fmax * rows)) + 1)
    kx = min(cols // 2, int(np.ceil(fmax * cols)) + 1)
    iy = np.concatenate([np.arange(0, ky + 1), np.arange(rows - ky, rows)]) if 2 * ky + 1 < rows else np.arange(rows)
    ix = np.arange(0, kx + 1)
    fy = np.fft.fftfreq(rows)[iy].astype(np.float32)[:, None]
    fx = np.fft.rfftfreq(cols)[ix].astype(np.float32)[None, :]
    f = np.sqrt(fx * fx + fy * fy)
    env = np.exp(-0.5 * ((f - np.float32(f0)) / np.float32(0.5 * f0)) ** 2).astype(np.float32)
    coef = rng.standard_normal(env.shape, dtype=np.float32) + 1j * rng.standard_normal(env.shape, dtype=np.float32)
    spec = np.zeros((rows, cols // 2 + 1), np.complex64)
    spec[np.ix_(iy, ix)] = coef * env  # only the band where the envelope is non-negligible is drawn
    out = sfft.irfft2(spec, s=shape, workers=2)
    sd = out.std()
    return (out / sd if sd > 0 else out).astype(np.float32)


def voronoi_edges(shape: tuple[int, int], cell_px: float, rng: np.random.Generator) -> np.ndarray:
    """:func:`voronoi_grid_edges`, computed at half resolution (then bilinearly upsampled) for cells > 16 px."""
    rows, cols = shape
    if cell_px <= 16 or rows < 16 or cols < 16:
        return voronoi_grid_edges(shape, cell_px, rng)
    import cv2

    half = voronoi_grid_edges(((rows + 1) // 2, (cols + 1) // 2), cell_px / 2, rng) * 2
    return cv2.resize(half, (cols, rows), interpolation=cv2.INTER_LINEAR)


def voronoi_grid_edges(shape: tuple[int, int], cell_px: float, rng: np.random.Generator) -> np.ndarray:
    """Distance (texels) to the nearest cell border, ``(F2 - F1) / 2``, of a periodic jittered-grid Voronoi
    pattern (Worley noise: one random site per grid cell of about ``cell_px``; the 3 x 3 neighbouring cells
    hold the two nearest sites).

    Returns
    -------
    (rows, cols) float32, 0 on cell borders.
    """
    rows, cols = shape
    ny, nx = max(3, int(round(rows / cell_px))), max(3, int(round(cols / cell_px)))
    cy, cx = rows / ny, cols / nx
    site = rng.uniform(0, 1, size=(ny, nx, 2)).astype(np.float32)
    yy = (np.arange(rows, dtype=np.float32) + 0.5) / cy
    xx = (np.arange(cols, dtype=np.float32) + 0.5) / cx
    iy, ix = np.floor(yy).astype(np.int64), np.floor(xx).astype(np.int64)
    f1 = np.full(shape, np.inf, np.float32)
    f2 = np.full(shape, np.inf, np.float32)
    for dy in (-1, 0, 1):
        jy = iy + dy
        sy = site[jy % ny]  # (rows, nx, 2)
        for dx in (-1, 0, 1):
            jx = ix + dx
            s = sy[:, jx % nx]  # (rows, cols, 2)
            py = (jy[:, None] + s[..., 0] - yy[:, None]) * cy
            px = (jx[None, :] + s[..., 1] - xx[None, :]) * cx
            d = np.sqrt(py * py + px * px)
            f2 = np.where(d < f1, f1, np.minimum(f2, d))
            f1 = np.minimum(f1, d)
    return ((f2 - f1) / 2).astype(np.float32)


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
    base = np.asarray(albedo_mean, np.float32)[None, None, :]
    # large-scale variation (two octaves), slightly decorrelated per channel
    big = 0.7 * periodic_noise(shape, 25 * ppm, rng) + 0.3 * periodic_noise(shape, 8 * ppm, rng)
    tint = periodic_noise(shape, 15 * ppm, rng)
    var = float(albedo_variation) * 0.6
    m = (1 + var * big[..., None] * np.array([1.0, 1.2, 1.1], np.float32)
         + 0.3 * var * tint[..., None] * np.array([0.4, -1.0, -0.6], np.float32))
    # mucosal pattern: Voronoi cells of ~2.5 mm with darker grooves (~0.3 mm wide), fine pits
    edge = voronoi_edges(shape, 2.5 * ppm, rng)
    groove = np.exp(-((edge / max(0.18 * ppm, 0.6)) ** 2))
    m *= 1 - 0.35 * groove[..., None] * np.array([0.8, 1.0, 1.0], np.float32)
    cell_shade = 1 + 0.08 * periodic_noise(shape, 2.5 * ppm, rng)
    pits = 1 + 0.06 * periodic_noise(shape, max(0.4 * ppm, 2.5), rng)
    m *= (cell_shade * pits)[..., None]
    # vessels: ridged noise, zero crossings of smooth fields become thin dark lines
    if vessel_density > 0:
        vessel_color = np.array([0.55, 0.25, 0.45], np.float32)  # multiplier: dark, purplish red
        for wl_mm, width_mm, strength in ((7.0, 0.25, 0.8), (2.2, 0.08, 0.45)):
            n1 = periodic_noise(shape, wl_mm * ppm, rng)
            mask_field = periodic_noise(shape, 3 * wl_mm * ppm, rng)
            # keep vessels where a coarse field exceeds a density-dependent threshold
            thresh = float(np.clip(1.0 - 0.8 * vessel_density, -3, 3))
            presence = 1 / (1 + np.exp(-4 * (mask_field - thresh + 0.5)))
            # |n1| small = near a zero crossing; the gradient scale converts to distance in texels
            g = np.hypot(*np.gradient(n1))
            dist_px = np.abs(n1) / np.maximum(g, 1e-6)
            line = np.exp(-((dist_px / max(width_mm * ppm, 0.5)) ** 2)) * presence
            m *= 1 - strength * line[..., None] * (1 - vessel_color)
    m /= m.reshape(-1, 3).mean(0, dtype=np.float64).astype(np.float32)  # mean = albedo_mean before clipping
    return np.clip(base * m, 0.02, 0.98).astype(np.float32)


def relief_tile(extent_mm: float, *, cell_mm: float = 2.5, px_per_mm: float = 8.0, rng=None,
                max_px: int = MAX_TEXTURE_PX) -> np.ndarray:
    """A periodic bump-map tile of the areae gastricae: polygonal domes separated by furrows.

    Height ``h = 1 - (1 - min(e / (0.4 cell), 1))^2`` of the distance ``e`` (mm) to the nearest border of a
    periodic Voronoi pattern of ``cell_mm`` cells (:func:`voronoi_edges`): 0 in the furrows, rising smoothly
    to 1 inside a cell (a flat-topped dome); then low-passed by a Gaussian of 0.15 mm (about 0.06 cells), so
    the slopes are continuous and band-limited. Unit amplitude: scale the slopes by the relief height (mm).

    Parameters
    ----------
    extent_mm : float, side of the square tile (mm); the pattern is periodic over it.
    cell_mm : float, mean cell size (mm).
    px_per_mm : float, texels per mm (reduced if the side would exceed ``max_px``).
    rng : numpy Generator, int or None.
    max_px : int, largest side (texels).

    Returns
    -------
    (n, n, 3) float32: channel 0 = ``dh/dx`` along the columns, channel 1 = ``dh/dy`` along the rows (per
    mm, for a height of amplitude 1 mm), channel 2 = ``h`` in [0, 1].
    """
    from scipy import ndimage

    rng = np.random.default_rng(rng)
    rows, cols = texture_shape((extent_mm, extent_mm), px_per_mm, max_px)
    ppm = cols / float(extent_mm)
    e_mm = voronoi_edges((rows, cols), cell_mm * ppm, rng) / ppm
    t = 1.0 - np.minimum(e_mm / (0.4 * cell_mm), 1.0)
    h = ndimage.gaussian_filter((1.0 - t * t).astype(np.float32), 0.15 * ppm, mode="wrap")
    dy = (np.roll(h, -1, 0) - np.roll(h, 1, 0)) * (0.5 * ppm)  # central differences, periodic
    dx = (np.roll(h, -1, 1) - np.roll(h, 1, 1)) * (0.5 * ppm)
    return np.stack([dx, dy, h], -1).astype(np.float32)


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
