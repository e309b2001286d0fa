"""Tsai-Shah linear shape-from-shading (Tsai & Shah 1994; Turan et al. eqs. 8-22).

Tsai, P.-S. and Shah, M., "Shape from shading using linear approximation", Image and Vision Computing
12(8), 1994. The surface is a height field ``Z(x, y)`` seen orthographically, lit by a distant light
of direction ``L = (cos(tilt) sin(slant), sin(tilt) sin(slant), cos(slant))``; Lambertian reflectance

    R(p, q) = (cos(slant) - p cos(tilt) sin(slant) - q sin(tilt) sin(slant)) / sqrt(1 + p^2 + q^2)

with the surface normal ``(-p, -q, 1) / sqrt(1 + p^2 + q^2)``.

Frame used throughout this module: ``x`` is the image column (right), ``y`` the image row (down), the
third axis points from the surface towards the viewer, so ``Z`` is a *height* towards the camera (depth
is ``const - Z``) and the light direction points from the surface towards the light. ``slant`` is the
angle between the light and the viewing direction, ``tilt`` the angle of the light's image-plane
component measured from +x towards +y (image rows, i.e. clockwise on screen). In the OpenCV camera frame
(z forward) the light direction is ``(cos(tilt) sin(slant), sin(tilt) sin(slant), -cos(slant))``.

Discretisation (the paper's): forward differences ``p = Z(x, y) - Z(x-1, y)``, ``q = Z(x, y) - Z(x, y-1)``
(pixel units), so ``f(Z) = E - R(p, q) = 0`` at every pixel depends on ``Z(x, y)`` with
``dp/dZ(x, y) = dq/dZ(x, y) = 1``. Linearised around ``Z^{n-1}`` this gives the per-pixel Newton update

    Z^n = Z^{n-1} + (-f(Z^{n-1})) / (df/dZ),    df/dZ = -(dR/dp + dR/dq),

applied to all pixels at once (Jacobi), from ``Z^0 = 0``. Where ``df/dZ`` vanishes (at ``Z = 0`` under a
frontal light, ``slant = 0``, it does everywhere) the plain Newton step is undefined; Tsai and Shah
regularise it with a Kalman-style gain, ``K = S df / (W + S df^2)``; with a constant ``S = 1`` this is the
damped Newton step ``-f df / (df^2 + W)`` used here (``damping = W``; ``W -> 0`` is the plain Newton step).

The result is a height in pixel units, determined up to an additive constant and, in practice, a scale:
score it after a fit (see :func:`recon.evaluate.fit_scale_offset`).
"""

from __future__ import annotations

import numpy as np

#: Default damping W of the Newton step (Tsai & Shah's Kalman gain with S = 1).
DEFAULT_DAMPING = 1e-2


def reflectance(p: np.ndarray, q: np.ndarray, slant: float, tilt: float) -> np.ndarray:
    """Lambertian reflectance map R(p, q) under a distant light, clamped at 0 (attached shadow).

    Parameters
    ----------
    p, q : (h, w) float, surface gradients dZ/dx, dZ/dy (height per pixel).
    slant, tilt : float, radians, light direction (module docstring).

    Returns
    -------
    (h, w) float64, cosine of the incidence angle, in [0, 1].
    """
    a, b, c = np.cos(tilt) * np.sin(slant), np.sin(tilt) * np.sin(slant), np.cos(slant)
    return np.maximum((c - p * a - q * b) / np.sqrt(1.0 + p * p + q * q), 0.0)


def _gradients(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One-sided differences ``p = Z(x) - Z(x-1)``, ``q = Z(y) - Z(y-1)``, with ``Z = 0`` beyond the image."""
    p = Z.copy()
    q = Z.copy()
    p[:, 1:] -= Z[:, :-1]
    q[1:, :] -= Z[:-1, :]
    return p, q


def tsai_shah(image: np.ndarray, slant: float, tilt: float, albedo: float = 1.0, mask: np.ndarray | None = None,
              iterations: int = 300, damping: float = DEFAULT_DAMPING, tol: float = 0.0,
              orient: bool = True) -> np.ndarray:
    """Height from a single shaded image by Tsai & Shah's linear method.

    Parameters
    ----------
    image : (h, w) float, linear image intensity (radiance-proportional, not gamma-encoded).
    slant, tilt : float, radians, light direction (module docstring); estimate them with
        :func:`recon.sfs.illuminant.estimate_illuminant` when unknown.
    albedo : float, so that ``image / albedo`` is the reflectance ``R`` in [0, 1] (light strength folded in).
    mask : (h, w) bool or None, pixels to reconstruct; outside it ``Z`` is held at 0 (the differences
        at the border of the mask use that 0, a Dirichlet boundary).
    iterations : int, Newton iterations (Jacobi sweeps); information travels one pixel per sweep, so use
        at least ``h + w`` for the solution to reach the whole image.
    damping : float >= 0, ``W`` of the damped step ``-f df / (df^2 + W)``.
    tol : float, stop early when the largest height change of an iteration is below this (pixels).
    orient : bool, choose the direction of the one-sided differences against the light (mirror the image
        so that the light's image-plane component points towards -x and -y, solve, mirror back). The
        Jacobi update transports errors along the difference direction; pointing it away from the light
        is what makes the iteration converge on surfaces it can represent (measured in
        tests/test_sfs_tsai_shah.py). ``False`` is the paper's fixed ``x-1, y-1`` choice.

    Returns
    -------
    (h, w) float64 height ``Z`` towards the viewer, pixel units, 0 outside ``mask``.
    """
    E = np.clip(np.asarray(image, np.float64) / float(albedo), 0.0, 1.0)
    m = np.ones(E.shape, bool) if mask is None else np.asarray(mask, bool)
    a, b, c = np.cos(tilt) * np.sin(slant), np.sin(tilt) * np.sin(slant), np.cos(slant)
    flip_x = bool(orient and a > 0)
    flip_y = bool(orient and b > 0)
    if flip_x:
        E, m, a = E[:, ::-1], m[:, ::-1], -a
    if flip_y:
        E, m, b = E[::-1, :], m[::-1, :], -b
    Z = np.zeros_like(E)
    for _ in range(int(iterations)):
        p, q = _gradients(Z)
        N = np.sqrt(1.0 + p * p + q * q)
        A = c - p * a - q * b
        lit = A > 0
        R = np.where(lit, A / N, 0.0)
        f = E - R
        # df/dZ = -(dR/dp + dR/dq); dR/dp = -a/N - A p/N^3, dR/dq = -b/N - A q/N^3
        df = np.where(lit, (a + b) / N + A * (p + q) / N ** 3, 0.0)
        step = -f * df / (df * df + damping)
        step[~m] = 0.0
        Z += step
        if tol > 0 and np.abs(step).max() < tol:
            break
    if flip_y:
        Z = Z[::-1, :]
    if flip_x:
        Z = Z[:, ::-1]
    return np.ascontiguousarray(Z)
