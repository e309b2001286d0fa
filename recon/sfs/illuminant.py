"""Illuminant direction and albedo from image statistics (Zheng & Chellappa 1991).

Zheng, Q. and Chellappa, R., "Estimation of illuminant direction, albedo, and shape from shading",
IEEE TPAMI 13(7), 1991. Under a distant light ``L = (cos(tilt) sin(slant), sin(tilt) sin(slant),
cos(slant))`` (frame of :mod:`recon.sfs.tsai_shah`: x = column, y = row, third axis towards the viewer)
and a Lambertian surface whose normals are spread as Zheng and Chellappa assume, the first two moments of
the image intensity are

    E[I]   = pi * rho * cos(slant) / 4,
    E[I^2] = rho^2 * (1 + 3 cos^2(slant)) / 6,

so ``rho = sqrt(6 pi^2 E[I^2] - 48 E[I]^2) / pi`` and ``cos(slant) = 4 E[I] / (pi rho)``. The tilt is the
direction of the mean unit image gradient, ``tilt = atan2(E[I_y / |grad I|], E[I_x / |grad I|])``
(the image brightens towards the light). ``rho`` here is the product of albedo and light strength: the
factor that maps the reflectance ``cos(incidence)`` to the image.

The moment model is exact only for its normal distribution; on an orthographic sphere it is biased (the
bias is bounded in tests/test_sfs_tsai_shah.py, test_zheng_chellappa_on_sphere, at slants 0.8 and 1.0 rad;
on a 50 px sphere, albedo 0.8, slant 30 deg is estimated as 39.4 deg and slant 5 as 23.1 deg). A light at
the viewer (``slant = 0``, the capsule's case) leaves the tilt undefined; it is then returned as 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass(frozen=True)
class Illuminant:
    """A distant light and albedo estimated from one image.

    slant : float, radians in [0, pi/2].
    tilt : float, radians in (-pi, pi].
    albedo : float, image units per unit reflectance.
    """

    slant: float
    tilt: float
    albedo: float

    @property
    def direction(self) -> np.ndarray:
        """(3,) unit vector towards the light, SfS frame (x column, y row, third axis towards the viewer)."""
        return np.array([np.cos(self.tilt) * np.sin(self.slant), np.sin(self.tilt) * np.sin(self.slant),
                         np.cos(self.slant)])


def estimate_illuminant(image: np.ndarray, mask: np.ndarray | None = None) -> Illuminant:
    """Zheng-Chellappa estimate of slant, tilt and albedo from image statistics.

    Parameters
    ----------
    image : (h, w) float, linear intensity.
    mask : (h, w) bool or None, pixels of the surface; the gradient statistics use only pixels whose
        3x3 neighbourhood is inside it (so the mask's border adds no false edges).

    Returns
    -------
    :class:`Illuminant`.
    """
    I = np.asarray(image, np.float64)
    m = np.isfinite(I) if mask is None else (np.asarray(mask, bool) & np.isfinite(I))
    if m.sum() < 16:
        raise ValueError("estimate_illuminant: fewer than 16 valid pixels")
    v = I[m]
    mu1, mu2 = float(v.mean()), float((v * v).mean())
    g2 = 6 * np.pi ** 2 * mu2 - 48 * mu1 ** 2
    gamma = float(np.sqrt(max(g2, 0.0)))
    if gamma <= 0:
        albedo, slant = 4 * mu1 / np.pi, 0.0
    else:
        albedo = gamma / np.pi
        slant = float(np.arccos(np.clip(4 * mu1 / gamma, -1.0, 1.0)))
    inner = ndimage.binary_erosion(m, np.ones((3, 3), bool))
    Iz = np.where(m, I, 0.0)
    gy, gx = np.gradient(Iz)
    mag = np.hypot(gx, gy)
    ok = inner & (mag > 1e-12)
    if ok.sum() == 0:
        tilt = 0.0
    else:
        tilt = float(np.arctan2((gy[ok] / mag[ok]).mean(), (gx[ok] / mag[ok]).mean()))
    return Illuminant(slant=slant, tilt=tilt, albedo=float(albedo))
