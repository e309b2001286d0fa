"""The multi-view term of near-light SfS: a frame's depth explains the shading of its neighbours too.

The capsule's LEDs move with it, so consecutive frames see each surface point under different light
positions: photometric stereo for free, once the camera path is known (estimated, :mod:`recon.camera_path`).
For a reference pixel ``i`` with depth ``z_i`` (point ``X = z_i v_i``, normal ``n`` from the depth map) and a
neighbour ``j`` whose camera sees it at ``X_j = R X + t`` (``T_jr``, mm), the observed and the predicted
*ratios* of the two views' radiance must agree:

    r_ij = [log L_j(pi(X_j)) - log L_r(i)] - [log E(X_j, R n) - log E(X, n)]

with ``E`` the LEDs' irradiance (:func:`recon.sfs.near_light_model.point_irradiance`) and ``pi`` the
calibrated camera's projection. The albedo, unknown per pixel, cancels in the ratio, and so does the
exposure (both images are radiance); what is left depends on the depth through the inverse-square falloff
and the angles of both views, and, through ``pi``, on the parallax of the image texture (a direct
multi-view stereo term). This is the near-light photometric bundle adjustment of NFL-BA (2024) and of
Batlle et al. (2022), reduced to what our solver can carry: the poses are held, the albedo is eliminated
instead of estimated, and each residual depends only on its reference pixel's stencil, so the solver's
5-colour finite-difference Jacobian (:func:`recon.sfs.near_light._solve_level`) covers it unchanged.

Visibility is decided once per solve from the starting depth: the point lies in front of the neighbour,
faces it, projects inside its image onto valid pooled pixels (not specular, not dark), and is the nearest of
the reference's own points that fall in that neighbour pixel (a z-buffer, so a fold of the reference view
hides what lies behind it in the neighbour too).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from recon.sfs.near_light_model import noise_weight, point_irradiance, surface_normals

#: A point counts as facing a neighbour when the cosine between its normal and the direction to that
#: camera is at least this (grazing views carry little shading and much misregistration).
MIN_FACING_COS = 0.15
#: Z-buffer tolerance: a point is visible in a neighbour when its depth there is within this fraction of the
#: nearest reference point that projects into the same neighbour pixel.
OCCLUSION_TOL = 0.05
#: Points projecting closer than this many pooled pixels to a neighbour's image border are not used.
BORDER_PX = 1.0
#: Reference pixels darker than this fraction of the median radiance carry no multi-view residual.
MIN_SIGNAL = 0.0


@dataclass(frozen=True)
class NeighbourView:
    """One neighbouring frame as the multi-view term sees it.

    Parameters
    ----------
    radiance : (hl, wl) float, its pooled radiance at the reference's solve level
        (:func:`recon.sfs.near_light.solve_level_image`).
    valid : (hl, wl) bool, its pooled pixels with a usable signal.
    T_nr : (4, 4) float, neighbour-from-reference rigid transform, mm (``inv(T_wn) @ T_wr``).
    """

    radiance: np.ndarray
    valid: np.ndarray
    T_nr: np.ndarray


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``img`` (h, w) at pixel coordinates ``x, y`` (...), clamped to the image."""
    h, w = img.shape
    x = np.clip(x, 0.0, w - 1.000001)
    y = np.clip(y, 0.0, h - 1.000001)
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx, fy = x - x0, y - y0
    a = img[y0, x0] * (1 - fx) + img[y0, x0 + 1] * fx
    b = img[y0 + 1, x0] * (1 - fx) + img[y0 + 1, x0 + 1] * fx
    return a * (1 - fy) + b * fy


def _fill_log(L: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """log radiance with every invalid pixel set to its nearest valid one (so bilinear samples are defined)."""
    logL = np.log(np.where(valid, L, 1.0))
    if valid.all():
        return logL
    idx = ndimage.distance_transform_edt(~valid, return_distances=False, return_indices=True)
    return logL[tuple(idx)]


class ViewTerms:
    """The multi-view residuals of one reference frame at one solve level (module docstring).

    Parameters
    ----------
    views : list of NeighbourView, on the reference's solve level grid.
    rays : (hl, wl, 3) float, the level's rays (z = 1).
    L_ref : (hl, wl) float, the reference's pooled radiance.
    valid_ref : (hl, wl) bool, its valid pooled pixels.
    project : callable, (n, 3) camera-frame points (mm) -> (n, 2) full-resolution distorted pixels.
    full_shape : (H, W), px, of the full-resolution frames.
    lights : (k, 3) float, LED positions (mm, camera frame).
    intensity, mu : float, LED intensity and angular exponent.
    film_ior : float or None, the film model of the forward model.
    edge_eps : float or None, edge-aware normals (as the data term).
    weight : float, weight of every multi-view residual relative to a single-view data residual.
    z : (hl, wl) float, mm, the depth visibility is decided from.
    """

    def __init__(self, views: list[NeighbourView], rays: np.ndarray, L_ref: np.ndarray, valid_ref: np.ndarray,
                 project: Callable[[np.ndarray], np.ndarray], full_shape: tuple[int, int], lights: np.ndarray,
                 intensity: float, mu: float, film_ior: float | None, edge_eps: float | None, weight: float,
                 z: np.ndarray):
        self.rays = rays
        self.valid = valid_ref
        self.project = project
        self.lights, self.intensity, self.mu, self.film_ior, self.edge_eps = lights, intensity, mu, film_ior, edge_eps
        hl, wl = L_ref.shape
        H, W = full_shape
        self._scale = (wl / W, hl / H)
        self.logL_ref = np.log(np.where(valid_ref, L_ref, 1.0)).ravel()
        w_ref = noise_weight(L_ref, valid_ref).ravel()
        X = rays * np.asarray(z, np.float64)[..., None]
        n = surface_normals(X, valid_ref, edge_eps)
        Xf, nf = X.reshape(-1, 3), n.reshape(-1, 3)
        med = float(np.median(L_ref[valid_ref])) if valid_ref.any() else 1.0
        ref_px = np.flatnonzero((valid_ref & (L_ref >= MIN_SIGNAL * med)).ravel())
        self._views = []
        for v in views:
            if v.radiance.shape != L_ref.shape:
                raise ValueError(f"multi-view SfS: neighbour image {v.radiance.shape} px, expected the reference's "
                                 f"solve level {L_ref.shape}")
            T = np.asarray(v.T_nr, np.float64)
            R, t = T[:3, :3], T[:3, 3]
            Xj = Xf[ref_px] @ R.T + t
            nj = nf[ref_px] @ R.T
            front = Xj[:, 2] > 1e-6
            uv = np.full((len(ref_px), 2), -1e9)
            if front.any():
                uv[front] = self._level_uv(Xj[front])
            x, y = uv[:, 0], uv[:, 1]
            inside = front & (x >= BORDER_PX) & (x <= wl - 1 - BORDER_PX) & (y >= BORDER_PX) & (y <= hl - 1 - BORDER_PX)
            facing = -np.sum(nj * Xj, axis=1) / np.maximum(np.linalg.norm(Xj, axis=1), 1e-300) >= MIN_FACING_COS
            ok = inside & facing
            # the taps of the bilinear sample all valid in the neighbour
            xi = np.clip(np.floor(x).astype(np.int64), 0, wl - 2)
            yi = np.clip(np.floor(y).astype(np.int64), 0, hl - 2)
            taps = v.valid[yi, xi] & v.valid[yi, xi + 1] & v.valid[yi + 1, xi] & v.valid[yi + 1, xi + 1]
            ok &= taps
            # z-buffer of the reference's own points in the neighbour
            cell = np.rint(y).astype(np.int64).clip(0, hl - 1) * wl + np.rint(x).astype(np.int64).clip(0, wl - 1)
            zbuf = np.full(hl * wl, np.inf)
            np.minimum.at(zbuf, cell[inside], Xj[inside, 2])
            ok &= Xj[:, 2] <= zbuf[cell] * (1.0 + OCCLUSION_TOL)
            if not ok.any():
                continue
            w_n = noise_weight(v.radiance, v.valid)
            wj = _bilinear(w_n, x[ok], y[ok])
            wr = w_ref[ref_px[ok]]
            wpair = weight / np.sqrt(1.0 / np.maximum(wr, 1e-6) ** 2 + 1.0 / np.maximum(wj, 1e-6) ** 2) * np.sqrt(2.0)
            self._views.append((ref_px[ok], R, t, _fill_log(v.radiance, v.valid), wpair))
        self.pixels = np.concatenate([p for p, *_ in self._views]) if self._views else np.zeros(0, np.int64)

    @property
    def size(self) -> int:
        """Number of residuals."""
        return int(self.pixels.size)

    def _level_uv(self, Xc: np.ndarray) -> np.ndarray:
        """(n, 2) solve-level pixel coordinates of camera-frame points (pixel centres map to centres)."""
        uv = self.project(Xc.reshape(-1, 3))
        return np.stack([(uv[:, 0] + 0.5) * self._scale[0] - 0.5, (uv[:, 1] + 0.5) * self._scale[1] - 0.5], 1)

    def residuals(self, z: np.ndarray) -> np.ndarray:
        """Residuals (..., m) of the depth maps ``z`` (..., hl, wl), mm (leading axes: evaluated at once)."""
        lead = z.shape[:-2]
        X = self.rays * z[..., None]
        n = surface_normals(X, self.valid, self.edge_eps)
        Xf = X.reshape(lead + (-1, 3))
        nf = n.reshape(lead + (-1, 3))
        E_ref = point_irradiance(Xf, nf, self.lights, self.intensity, self.mu, self.film_ior)
        out = []
        for px, R, t, logL_n, wpair in self._views:
            Xj = Xf[..., px, :] @ R.T + t
            nj = nf[..., px, :] @ R.T
            E_n = point_irradiance(Xj, nj, self.lights, self.intensity, self.mu, self.film_ior)
            uv = self._level_uv(Xj).reshape(lead + (len(px), 2))
            obs = _bilinear(logL_n, uv[..., 0], uv[..., 1]) - self.logL_ref[px]
            with np.errstate(divide="ignore"):
                pred = np.log(np.maximum(E_n, 1e-300)) - np.log(np.maximum(E_ref[..., px], 1e-300))
            out.append(wpair * (obs - pred))
        if not out:
            return np.zeros(lead + (0,))
        return np.concatenate(out, axis=-1)
