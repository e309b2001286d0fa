"""Vignetting estimation and correction.

The vignetting field multiplies LINEAR signal (``I = V * L``), so images handed to these functions are
linear (camera response already inverted, e.g. ``y ** gamma``). Fields are ``(h, w)`` float64 in (0, 1].

Model: the radial polynomial of the camera model, ``V(r) = 1 + a1 r^2 + a2 r^4 + a3 r^6``, with ``r`` the
pixel distance from the centre (the principal point, or the image centre) divided by ``norm_radius`` (by
default the distance to the farthest image corner, as in :mod:`simgi.camera`).

Single-image estimate: radial gradient symmetry (Zheng, Yu, Kang, Lin, Kambhamettu, "Single-image
vignetting correction using radial gradient symmetry", CVPR 2008). The radial gradient of the log image,
``g(p) = grad(log I)(p) . (p - c) / |p - c|``, has a symmetric distribution in a vignette-free image;
vignetting shifts it by ``d log V / d rho`` (rho the pixel radius), which is the same for every pixel of an
annulus. The coefficients are those that make the corrected gradients ``g - d log V / d rho`` symmetric:

- ``objective = "odd"`` (default): per annulus the mean of the bounded odd function ``tanh(g_c / s)`` is
  zero for a symmetric distribution; the squared means, weighted by the annulus' pixel count, are
  minimised with ``scipy.optimize.least_squares`` (smooth, robust to the strong edges of vessels and folds);
- ``objective = "kl"``: Zheng et al.'s measure, the symmetrised Kullback-Leibler divergence between the
  histograms of the positive corrected gradients and of the mirrored negative ones, summed over annuli,
  minimised with Nelder-Mead.

Several frames of one camera may be pooled (their gradients add up); the lens' field is the same, while
scene illumination that is not centred averages out. Illumination that IS radially symmetric about the
centre (a co-located light looking down a tube) is indistinguishable from vignetting by this method: it
is absorbed into the estimate, which then also flattens the illumination. The field is constrained to be
non-increasing with radius (a lens' vignetting is), so illumination that brightens the periphery (near
walls) cannot turn into a field that grows outwards. On rendered stomach frames the estimate is several
times less accurate than a rendered flat field (``simgi calib --flat``): use a flat field where one exists
(figures: docs/notes.md#vignetting-estimate).

Flat-field estimate: ``V = smooth(flat) / max(smooth(flat))`` from an image of a uniform white target, or
the radial polynomial fitted to it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Asymmetry objectives understood by :func:`estimate_rgs`.
OBJECTIVES = ("odd", "kl")


def default_norm_radius(shape: tuple[int, int], center: tuple[float, float]) -> float:
    """Distance (px) from ``center`` (cx, cy) to the farthest pixel centre of an image of ``shape`` (h, w)."""
    h, w = shape[:2]
    cx, cy = center
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    return float(np.max(np.hypot(corners[:, 0] - cx, corners[:, 1] - cy)))


def _center(shape, center):
    h, w = shape[:2]
    return ((w - 1) / 2.0, (h - 1) / 2.0) if center is None else (float(center[0]), float(center[1]))


def radial_poly_field(coeffs, shape: tuple[int, int], center: tuple[float, float] | None = None,
                      norm_radius: float | None = None) -> np.ndarray:
    """The field ``V = 1 + a1 r^2 + a2 r^4 + a3 r^6``.

    Parameters
    ----------
    coeffs : (3,) float ``a1, a2, a3`` (fewer are padded with zeros).
    shape : (h, w).
    center : (cx, cy) px (default the image centre).
    norm_radius : px (default :func:`default_norm_radius`).

    Returns
    -------
    (h, w) float64.
    """
    h, w = shape[:2]
    c = _center(shape, center)
    R = norm_radius or default_norm_radius(shape, c)
    a = np.concatenate([np.asarray(coeffs, float).ravel(), np.zeros(3)])[:3]
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    r2 = ((u - c[0]) ** 2 + (v - c[1]) ** 2) / R ** 2
    return 1.0 + a[0] * r2 + a[1] * r2 ** 2 + a[2] * r2 ** 3


@dataclass(frozen=True)
class RGSParams:
    """Parameters of the radial-gradient-symmetry estimate (defaults tuned on synthetic frames, see tests)."""

    objective: str = "odd"
    """``"odd"`` (robust odd-moment asymmetry, least squares) or ``"kl"`` (Zheng et al.'s KL divergence)."""
    sigma_px: float = 1.0
    """Gaussian smoothing of the image before the log gradient (px), against noise."""
    n_annuli: int = 24
    """Number of equal-width annuli between the centre and ``norm_radius``."""
    tanh_scale: float = 0.05
    """Scale ``s`` of ``tanh(g / s)`` (log-intensity per px) for ``objective = "odd"``."""
    min_intensity: float = 0.01
    """Pixels darker than this (linear) are ignored: their log gradient is mostly noise."""
    max_intensity: float = 0.98
    """Pixels brighter than this (linear, saturated or specular) are ignored."""
    max_pixels: int = 100_000
    """Gradients kept (evenly subsampled) across all frames, to bound the cost."""


@dataclass(frozen=True)
class VignettingEstimate:
    """An estimated field and its model."""

    field: np.ndarray
    """(h, w) float64 in (0, 1], normalised so its maximum is 1."""
    coeffs: tuple[float, float, float]
    """Radial polynomial a1, a2, a3 (for the un-normalised V with V(centre) = 1); nan for smooth flat fields."""
    center: tuple[float, float]
    """(cx, cy) px."""
    norm_radius: float
    """px."""


def _luma(img: np.ndarray) -> np.ndarray:
    a = np.asarray(img, np.float32)
    return a if a.ndim == 2 else a[..., :3].mean(-1)


def _radial_gradients(lin: np.ndarray, c, R, p: RGSParams, exclude: np.ndarray | None):
    """(r, g) of the usable pixels of one linear grey image: r normalised radius, g log radial gradient/px."""
    h, w = lin.shape
    sm = cv2.GaussianBlur(lin, (0, 0), p.sigma_px) if p.sigma_px > 0 else lin
    logi = np.log(np.maximum(sm, 1e-6))
    gx = cv2.Sobel(logi, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(logi, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    u, v = np.meshgrid(np.arange(w, dtype=np.float32) - c[0], np.arange(h, dtype=np.float32) - c[1])
    rho = np.hypot(u, v)
    ok = (sm > p.min_intensity) & (lin < p.max_intensity) & (rho > 2.0) & (rho < R)
    # a dark or saturated neighbour spoils the gradient too
    bad = ~((lin > p.min_intensity) & (lin < p.max_intensity))
    if exclude is not None:
        bad |= np.asarray(exclude, bool)
    ok &= ~cv2.dilate(bad.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    ok[:2], ok[-2:], ok[:, :2], ok[:, -2:] = False, False, False, False
    g = (gx * u + gy * v) / np.maximum(rho, 1e-6)
    return rho[ok] / R, g[ok]


def _dlogv(a: np.ndarray, r: np.ndarray, R: float) -> np.ndarray:
    """d log V / d rho (per px) of the radial polynomial at normalised radius r."""
    r2 = r * r
    V = 1 + a[0] * r2 + a[1] * r2 ** 2 + a[2] * r2 ** 3
    dV = 2 * a[0] * r + 4 * a[1] * r * r2 + 6 * a[2] * r * r2 ** 2
    return dV / np.maximum(V, 1e-3) / R


def _penalty(a: np.ndarray) -> np.ndarray:
    """Keep V a lens' vignetting on r in [0, 1]: V >= 0.02 and non-increasing (dV/dr <= 0)."""
    r = np.linspace(0, 1, 21)
    rr = r * r
    V = 1 + a[0] * rr + a[1] * rr ** 2 + a[2] * rr ** 3
    dV = 2 * a[0] * r + 4 * a[1] * r * rr + 6 * a[2] * r * rr ** 2
    return 10.0 * np.concatenate([np.maximum(0.02 - V, 0), np.maximum(dV, 0)])


def estimate_rgs(images, center: tuple[float, float] | None = None, norm_radius: float | None = None,
                 exclude=None, params: RGSParams = RGSParams()) -> VignettingEstimate:
    """Estimate the vignetting field from one or more linear images by radial gradient symmetry.

    Parameters
    ----------
    images : (h, w) or (h, w, 3) linear image, or a sequence of them (pooled), values in [0, 1].
    center : (cx, cy) px, the vignetting centre (default the image centre; pass the principal point).
    norm_radius : px (default the distance to the farthest image corner).
    exclude : (h, w) bool or a sequence of them (one per image): pixels to ignore (e.g. specular masks).
    params : RGSParams.

    Returns
    -------
    VignettingEstimate
    """
    p = params
    if p.objective not in OBJECTIVES:
        raise ValueError(f"vignetting objective '{p.objective}': expected one of {', '.join(OBJECTIVES)}")
    arr = np.asarray(images) if not isinstance(images, list | tuple) else None
    if arr is not None and (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[-1] in (3, 4))):
        frames = [arr]
    else:
        frames = list(images)
    if exclude is None or (isinstance(exclude, np.ndarray) and exclude.ndim == 2):
        excl = [exclude] * len(frames)
    else:
        excl = list(exclude)
    shape = frames[0].shape[:2]
    c = _center(shape, center)
    R = float(norm_radius or default_norm_radius(shape, c))
    rs, gs = [], []
    for f, e in zip(frames, excl, strict=True):
        r, g = _radial_gradients(_luma(f), c, R, p, e)
        rs.append(r)
        gs.append(g)
    r, g = np.concatenate(rs).astype(np.float64), np.concatenate(gs).astype(np.float64)
    if r.size < 100:
        raise ValueError("vignetting estimate: fewer than 100 usable pixels (image too dark, saturated or masked)")
    if r.size > p.max_pixels:
        idx = np.linspace(0, r.size - 1, p.max_pixels).astype(np.int64)
        r, g = r[idx], g[idx]
    k = np.minimum((r * p.n_annuli).astype(np.int64), p.n_annuli - 1)
    counts = np.bincount(k, minlength=p.n_annuli).astype(np.float64)
    w = np.sqrt(counts / counts.sum())
    from scipy import optimize  # here, not at import: it costs the command line seconds to start

    if p.objective == "odd":
        def resid(a):
            t = np.tanh((g - _dlogv(a, r, R)) / p.tanh_scale)
            m = np.bincount(k, weights=t, minlength=p.n_annuli) / np.maximum(counts, 1)
            return np.concatenate([w * m, _penalty(a)])

        a = optimize.least_squares(resid, np.zeros(3), x_scale=0.3, method="trf").x
    else:
        edges = np.linspace(1e-4, 0.3, 41)

        def kl(a):
            gc = g - _dlogv(a, r, R)
            tot = 0.0
            for j in range(p.n_annuli):
                sel = gc[k == j]
                if sel.size < 50:
                    continue
                hp, _ = np.histogram(sel[sel > 0], edges)
                hn, _ = np.histogram(-sel[sel < 0], edges)
                hp = (hp + 1.0) / (hp.sum() + hp.size)
                hn = (hn + 1.0) / (hn.sum() + hn.size)
                tot += counts[j] / counts.sum() * float(np.sum((hp - hn) * np.log(hp / hn)))
            return tot + float(np.sum(_penalty(a) ** 2))

        # histograms make the objective piecewise constant: start from a wide simplex
        simplex = np.array([[0, 0, 0], [-0.5, 0, 0], [0, 0.3, 0], [0, 0, 0.2]], float)
        a = optimize.minimize(kl, np.zeros(3), method="Nelder-Mead",
                              options={"initial_simplex": simplex, "xatol": 1e-3, "fatol": 1e-7,
                                       "maxiter": 400}).x
    V = radial_poly_field(a, shape, c, R)
    V = np.clip(V / V.max(), 1e-3, 1.0)
    return VignettingEstimate(V, (float(a[0]), float(a[1]), float(a[2])), c, R)


def estimate_flat_field(flat: np.ndarray, sigma_px: float = 3.0, fit: str = "smooth",
                        center: tuple[float, float] | None = None,
                        norm_radius: float | None = None) -> VignettingEstimate:
    """Vignetting field from a (linear) image of a uniform white target.

    Parameters
    ----------
    flat : (h, w) or (h, w, 3) linear image of a flat, uniformly lit target.
    sigma_px : Gaussian smoothing (px) against noise, for ``fit = "smooth"``.
    fit : ``"smooth"`` (``V = smooth(flat) / max``) or ``"radial_poly"`` (least-squares fit of the model).
    center : (cx, cy), px, or None, centre of the radial model (default the image centre; ``radial_poly``).
    norm_radius : float, px, or None, radius normalising ``r`` (default :func:`default_norm_radius`;
        ``radial_poly``).

    Returns
    -------
    VignettingEstimate (coeffs nan for ``smooth``).
    """
    f = _luma(flat).astype(np.float64)
    shape = f.shape
    c = _center(shape, center)
    R = float(norm_radius or default_norm_radius(shape, c))
    if fit == "smooth":
        sm = cv2.GaussianBlur(f, (0, 0), sigma_px) if sigma_px > 0 else f
        V = np.clip(sm / sm.max(), 1e-3, 1.0)
        return VignettingEstimate(V, (np.nan, np.nan, np.nan), c, R)
    if fit != "radial_poly":
        raise ValueError(f"flat-field fit '{fit}': expected 'smooth' or 'radial_poly'")
    h, w = shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    r2 = (((u - c[0]) ** 2 + (v - c[1]) ** 2) / R ** 2).ravel()
    A = np.stack([np.ones_like(r2), r2, r2 ** 2, r2 ** 3], 1)
    sol, *_ = np.linalg.lstsq(A, f.ravel(), rcond=None)
    a = sol[1:] / sol[0]
    V = radial_poly_field(a, shape, c, R)
    V = np.clip(V / V.max(), 1e-3, 1.0)
    return VignettingEstimate(V, (float(a[0]), float(a[1]), float(a[2])), c, R)


#: A flat-field image varies only smoothly (the field, plus noise): the RMS of its deviation from a blurred
#: copy, relative to that copy, is about the noise level (a rendered NanEye flat field: 0.02). A
#: chessboard or a scene is far above (a rendered NanEye chessboard: 1.0). ``recon preprocess --flat-field``
#: refuses images above this.
FLAT_FIELD_STRUCTURE_MAX = 0.1


def flat_field_structure(flat: np.ndarray, sigma_frac: float = 0.05) -> float:
    """How far an image is from a flat field: the relative RMS of its fine structure.

    Parameters
    ----------
    flat : (h, w) or (h, w, 3) float, a linear image meant as a flat field.
    sigma_frac : float
        Width of the Gaussian that keeps the smooth part (the field), as a fraction of the larger image side.

    Returns
    -------
    float
        RMS of ``flat / blur(flat) - 1`` over the pixels where the blur exceeds 5 % of its maximum (dark
        corners are left out); about the noise level for a flat field, large (0.3-1) for a chessboard or a
        scene. Compare with :data:`FLAT_FIELD_STRUCTURE_MAX`.
    """
    f = _luma(flat).astype(np.float64)
    sm = cv2.GaussianBlur(f, (0, 0), max(1.0, sigma_frac * max(f.shape)))
    keep = sm > 0.05 * float(sm.max()) if sm.max() > 0 else np.zeros(f.shape, bool)
    if not keep.any():
        return float("inf")  # black: no field can be read from it
    return float(np.sqrt(np.mean((f[keep] / sm[keep] - 1.0) ** 2)))


def correct(linear: np.ndarray, field: np.ndarray) -> np.ndarray:
    """Divide a linear image by the vignetting field.

    Parameters
    ----------
    linear : (h, w) or (h, w, c) float, linear signal.
    field : (h, w) float in (0, 1].

    Returns
    -------
    float32 array of ``linear``'s shape (not clipped).
    """
    V = np.asarray(field, np.float32)
    img = np.asarray(linear, np.float32)
    return img / (V[..., None] if img.ndim == 3 else V)


def relative_rms(field_est: np.ndarray, field_true: np.ndarray, mask: np.ndarray | None = None) -> float:
    """RMS of ``s * V_est / V_true - 1`` with the one global scale ``s`` that minimises it.

    Parameters
    ----------
    field_est : (h, w) float > 0, the estimated vignetting field.
    field_true : (h, w) float > 0, the true field.
    mask : (h, w) bool, pixels to evaluate (default all).

    Returns
    -------
    float, dimensionless (0.05 = 5 %).
    """
    q = np.asarray(field_est, np.float64) / np.asarray(field_true, np.float64)
    if mask is not None:
        q = q[np.asarray(mask, bool)]
    q = q.ravel()
    s = q.sum() / (q * q).sum()
    return float(np.sqrt(np.mean((s * q - 1.0) ** 2)))
