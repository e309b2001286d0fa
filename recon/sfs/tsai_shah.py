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

Discretisation (the paper's): one-sided differences ``p = Z(x, y) - Z(x-1, y)``, ``q = Z(x, y) - Z(x, y-1)``
(pixel units), so ``f(Z) = E - R(p, q) = 0`` at every pixel depends on ``Z(x, y)`` with
``dp/dZ(x, y) = dq/dZ(x, y) = 1``. Linearised around ``Z^{n-1}`` this gives the per-pixel Newton update

    Z^n = Z^{n-1} + (-f(Z^{n-1})) / (df/dZ),    df/dZ = -(dR/dp + dR/dq),

applied to all pixels at once (Jacobi; Tsai and Shah's own C code also reads ``Z^{n-1}`` only), from
``Z^0 = 0``. Where ``df/dZ`` vanishes the plain Newton step is undefined; Tsai and Shah regularise it with a
Kalman-style gain, ``K = S df / (W + S df^2)``; with a constant ``S = 1`` this is the damped Newton step
``-f df / (df^2 + W)`` (``damping = W``). This is ``scheme="paper"`` (default).

Why the paper's scheme fails on steep surfaces. Linearising the per-pixel equation in the neighbours, an
error propagates as ``dZ(x, y) = w_p dZ(x-1, y) + w_q dZ(x, y-1)`` with ``w_p = R_p / (R_p + R_q)``,
``w_q = R_q / (R_p + R_q)``. Where ``R_p`` and ``R_q`` have opposite signs one weight exceeds 1 and the other
is negative: a checkerboard error grows by ``|w_p - w_q| > 1`` per pixel, and on ``R_p + R_q = 0`` the update
is singular. On a sphere these unstable wedges fan out from the brightest point over about half of the
visible surface, whatever the light; neither a fixed orientation nor Gauss-Seidel ordering removes them.

``scheme="upwind"`` keeps Tsai and Shah's per-pixel equation with one-sided differences and Jacobi sweeps
from ``Z^0 = 0``, with two changes:

1. each axis's one-sided difference is taken towards the *brighter* of the two neighbours, so information
   flows outwards from the brightest point, as in characteristic-strip methods: the weights ``w_p, w_q`` are
   then both in [0, 1] (a monotone scheme);
2. the per-pixel equation is solved exactly on its upwind branch (for a Lambertian ``R`` a quadratic in
   ``Z(x, y)``, closed form) instead of by one Newton step, which jumps between the two roots on steep
   slopes; where that branch has no root (near the brightest point) the quadratic's vertex is used.

"Towards the brighter neighbour" is the stable direction where the surface is a dome (a sphere) and the
unstable one on cup-like parts (the skirt of a bump), and one-sided differences are kept within
``max_slope`` of the neighbours (a safeguard, not in the paper) so that near-terminator pixels cannot run
away at oblique light.

``scheme="boundary"`` keeps the same per-pixel equation but lets information flow *in* from the mask's
boundary, where ``Z = 0``, as Rouy and Tourin's viscosity-solution scheme does for the eikonal case (Rouy, E.
and Tourin, A., "A viscosity solutions approach to shape-from-shading", SIAM J. Numer. Anal. 29(3), 1992),
generalised to an oblique light by enumerating the Godunov cases: the four quadrants of one-sided
differences (roots with ``s_x R_p <= 0`` and ``s_y R_q <= 0``) and the four single-axis cases (the other
axis's slope at the value that maximises ``R``, kept only between that axis's one-sided differences); the
pixel takes the smallest candidate, starting from heights above any solution (``max_slope * max(h, w)``), so
heights only decrease. It recovers shallow bumps and frontally lit spheres, not an obliquely lit sphere,
whose attached-shadow edge is a boundary the image does not give heights for.

``scheme="auto"`` runs ``upwind`` and ``boundary`` and keeps the height whose shading, computed with central
differences (independent of either scheme's one-sided choices), explains the image better (median
``|R - E|`` over the mask eroded by 2 px, :func:`shading_residual`). It cannot choose at slant 0, where a
surface and its mirror image shade alike, and costs both solves. Neither scheme is a general solver:
``recon run`` keeps the paper's scheme (the seed paper's method, whose figures the validation reproduces).

Measurements of each scheme: docs/notes.md#tsai-shah-schemes

The result is a height in pixel units, determined up to an additive constant and, in practice, a scale:
score it after a fit (see :func:`recon.evaluate.fit_scale_offset`).
"""

from __future__ import annotations

import numpy as np

#: Default damping W of the Newton step (Tsai & Shah's Kalman gain with S = 1).
DEFAULT_DAMPING = 1e-2
#: Default bound on the one-sided slopes of ``scheme="upwind"`` (pixels per pixel; 5 = 79 deg from the view
#: axis). Chosen among 5, 10, 20 on the test sphere: docs/notes.md#tsai-shah-schemes
DEFAULT_MAX_SLOPE = 5.0


def reflectance(p: np.ndarray, q: np.ndarray, slant: float, tilt: float) -> np.ndarray:
    """Lambertian reflectance map R(p, q) under a distant light, clamped at 0 (attached shadow).

    Parameters
    ----------
    p : (h, w) float, surface gradient dZ/dx (height per pixel).
    q : (h, w) float, surface gradient dZ/dy (height per pixel).
    slant : float, radians, angle between the light and the viewing direction (module docstring).
    tilt : float, radians, angle of the light's image-plane component from +x towards +y.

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


SCHEMES = ("paper", "upwind", "boundary", "auto")


def _upwind_root(E: np.ndarray, Zx: np.ndarray, Zy: np.ndarray, sx: np.ndarray, sy: np.ndarray,
                 a: float, b: float, c: float) -> np.ndarray:
    """Solve ``E = R(p, q)`` for the pixel's own height on the upwind branch (``scheme="upwind"``, step 2).

    Parameters
    ----------
    E : (n,) float, reflectance in [0, 1].
    Zx : (n,) float, pixel units, height of the x neighbour the difference is taken towards.
    Zy : (n,) float, pixel units, height of the y neighbour the difference is taken towards.
    sx : (n,) int, +1 where the x neighbour is at ``x-1`` (``p = Z - Zx``), -1 where at ``x+1``
        (``p = Zx - Z``).
    sy : (n,) int, the same for the y neighbour (``y-1`` or ``y+1``, ``q``).
    a : float, x component of the light direction (``cos(tilt) sin(slant)``).
    b : float, y component of the light direction (``sin(tilt) sin(slant)``).
    c : float, component towards the viewer (``cos(slant)``).

    Returns
    -------
    (n,) float64 height, pixel units: the root of ``E^2 (1 + p^2 + q^2) = (c - a p - b q)^2`` with
    ``c - a p - b q >= 0`` and ``dR/dZ >= 0``; where there is none (the image is brighter than any slope
    allows), the vertex of that quadratic, i.e. the height that minimises ``E^2 (1 + p^2 + q^2) - (c - a p - b q)^2``
    (the exact maximiser of ``R`` along the update was tried and diverges).
    """
    # p = sx u + p0, q = sy u + q0 with u the unknown height.
    p0, q0 = -sx * Zx, -sy * Zy
    al = c - a * p0 - b * q0
    be = a * sx + b * sy
    ga = sx * p0 + sy * q0
    de = 1.0 + p0 * p0 + q0 * q0
    E2 = E * E
    qa = 2.0 * E2 - be * be
    qb = 2.0 * (E2 * ga + al * be)
    qc = E2 * de - al * al
    disc = qb * qb - 4.0 * qa * qc
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        sq = np.sqrt(np.maximum(disc, 0.0))
        half = -0.5 * (qb + np.where(qb >= 0, sq, -sq))      # stable quadratic formula
        roots = (half / qa, qc / half)
        out = np.full(E.shape, np.nan)
        for u in roots:
            p, q = sx * u + p0, sy * u + q0
            N = np.sqrt(1.0 + p * p + q * q)
            A = c - a * p - b * q
            dR = sx * (-a / N - A * p / N ** 3) + sy * (-b / N - A * q / N ** 3)
            ok = (disc >= 0) & np.isfinite(u) & (A >= 0) & (dR >= 0) & np.isnan(out)
            out = np.where(ok, u, out)
        peak = np.where(qa != 0, -qb / (2.0 * qa), 0.5 * (Zx + Zy))
    return np.where(np.isnan(out), np.where(np.isfinite(peak), peak, 0.5 * (Zx + Zy)), out)


def tsai_shah(image: np.ndarray, slant: float, tilt: float, albedo: float = 1.0, mask: np.ndarray | None = None,
              iterations: int = 300, damping: float = DEFAULT_DAMPING, tol: float = 0.0,
              orient: bool = True, scheme: str = "paper", max_slope: float = DEFAULT_MAX_SLOPE,
              report: dict | None = None) -> np.ndarray:
    """Height from a single shaded image by Tsai & Shah's linear method.

    Parameters
    ----------
    image : (h, w) float, linear image intensity (radiance-proportional, not gamma-encoded).
    slant : float, radians, angle between the light and the viewing direction (module docstring);
        estimate it with :func:`recon.sfs.illuminant.estimate_illuminant` when unknown.
    tilt : float, radians, angle of the light's image-plane component from +x towards +y (same).
    albedo : float, so that ``image / albedo`` is the reflectance ``R`` in [0, 1] (light strength folded in).
    mask : (h, w) bool or None, pixels to reconstruct; outside it ``Z`` is held at 0 (a difference that
        reaches outside the mask uses that 0, a Dirichlet boundary).
    iterations : int, Jacobi sweeps; information travels one pixel per sweep, so use at least ``h + w``
        for the solution to reach the whole image.
    damping : float >= 0, ``W`` of the damped Newton step ``-f df / (df^2 + W)`` (``scheme="paper"`` only).
    tol : float, stop early when the largest height change of a sweep is below this (pixels).
    orient : bool, ``scheme="paper"`` only: choose the direction of the one-sided differences towards the
        light (mirror the image so that the light's image-plane component points towards -x and -y, solve,
        mirror back); ``False`` is the paper's fixed ``x-1, y-1`` choice.
    scheme : ``"paper"`` (default: Tsai and Shah's fixed differences and one damped Newton step per sweep),
        ``"upwind"`` (differences towards the brighter neighbour, per-pixel equation solved on its upwind
        branch: information flows out of the brightest point), ``"boundary"`` (Rouy-Tourin-style monotone
        choice per pixel: information flows in from the mask's boundary, where ``Z = 0``) or ``"auto"``
        (both of the last two, keeping the one whose shading explains the image better); see the module
        docstring for where each one holds and fails.
    max_slope : float > 0, ``scheme="upwind"``: each pixel's one-sided differences are kept within
        ``+-max_slope`` (pixels per pixel) of both neighbours (a safeguard; see the module docstring);
        ``scheme="boundary"``: its start height is ``max_slope * max(h, w)`` (above any such surface).
    report : dict or None, ``scheme="auto"``: filled with the scheme it kept and both shading residuals
        (:func:`shading_residual`).

    Returns
    -------
    (h, w) float64 height ``Z`` towards the viewer, pixel units, 0 outside ``mask``.
    """
    if scheme not in SCHEMES:
        raise ValueError(f"tsai_shah: scheme '{scheme}': expected one of {', '.join(SCHEMES)}")
    E = np.clip(np.asarray(image, np.float64) / float(albedo), 0.0, 1.0)
    m = np.ones(E.shape, bool) if mask is None else np.asarray(mask, bool)
    a, b, c = np.cos(tilt) * np.sin(slant), np.sin(tilt) * np.sin(slant), np.cos(slant)
    if scheme == "upwind":
        return _tsai_shah_upwind(E, m, a, b, c, int(iterations), tol, float(max_slope))
    z_init = float(max_slope) * max(E.shape)
    if scheme == "boundary":
        return _tsai_shah_boundary(E, m, a, b, c, int(iterations), tol, z_init)
    if scheme == "auto":
        with np.errstate(all="ignore"):
            cand = {"upwind": _tsai_shah_upwind(E, m, a, b, c, int(iterations), tol, float(max_slope)),
                    "boundary": _tsai_shah_boundary(E, m, a, b, c, int(iterations), tol, z_init)}
        res = {k: shading_residual(z, E, m, a, b, c) for k, z in cand.items()}
        pick = min(res, key=res.get)
        if report is not None:
            report.update(scheme=pick, residual_upwind=res["upwind"], residual_boundary=res["boundary"])
        return cand[pick]
    flip_x = bool(orient and a > 0)
    flip_y = bool(orient and b > 0)
    if flip_x:
        E, m, a = E[:, ::-1], m[:, ::-1], -a
    if flip_y:
        E, m, b = E[::-1, :], m[::-1, :], -b
    Z = _paper_sweeps(E, m, a, b, c, np.zeros_like(E), int(iterations), damping, tol)
    if flip_y:
        Z = Z[::-1, :]
    if flip_x:
        Z = Z[:, ::-1]
    return np.ascontiguousarray(Z)


def _paper_sweeps(E: np.ndarray, m: np.ndarray, a: float, b: float, c: float, Z: np.ndarray, iterations: int,
                  damping: float, tol: float) -> np.ndarray:
    """``scheme="paper"`` Jacobi sweeps with differences towards ``x-1, y-1``, from the heights ``Z`` (h, w).

    ``E`` (h, w) reflectance, ``m`` (h, w) bool mask (``Z`` is held outside it); returns the new (h, w) heights.
    Each sweep is ``p, q = _gradients(Z)``, ``N = sqrt(1 + p^2 + q^2)``, ``A = c - p a - q b``, ``R = A / N``
    where lit (``A > 0``, else 0), ``df = (a + b) / N + A (p + q) / N^3`` where lit, ``Z += -(E - R) df /
    (df^2 + damping)`` inside the mask, written in place into six buffers in the same order of operations
    (the same heights bit for bit, which matters: the scheme amplifies rounding differences; no temporaries,
    so faster: bench_sfs.py times it).
    """
    Z = np.array(Z, np.float64)
    p, q, N, A, t, u = (np.empty_like(Z) for _ in range(6))
    off = ~np.asarray(m, bool)
    for _ in range(iterations):
        p[:, 0] = Z[:, 0]  # _gradients: Z = 0 beyond the image
        np.subtract(Z[:, 1:], Z[:, :-1], out=p[:, 1:])
        q[0, :] = Z[0, :]
        np.subtract(Z[1:, :], Z[:-1, :], out=q[1:, :])
        np.multiply(p, p, out=N)
        N += 1.0
        np.multiply(q, q, out=t)
        N += t
        np.sqrt(N, out=N)  # (1 + p^2) + q^2
        np.multiply(p, a, out=A)
        np.subtract(c, A, out=A)
        np.multiply(q, b, out=t)
        A -= t  # (c - p a) - q b
        dark = ~(A > 0)  # not lit (NaN included, as np.where(A > 0, ...) has it)
        np.divide(A, N, out=t)
        t[dark] = 0.0  # R
        np.subtract(E, t, out=t)  # f = E - R
        # df/dZ = -(dR/dp + dR/dq); dR/dp = -a/N - A p/N^3, dR/dq = -b/N - A q/N^3
        np.add(p, q, out=u)
        u *= A
        np.power(N, 3, out=p)
        u /= p
        np.divide(a + b, N, out=q)
        u += q
        u[dark] = 0.0  # df
        np.multiply(u, u, out=p)
        p += damping
        np.multiply(t, u, out=q)
        np.negative(q, out=q)
        q /= p  # the step
        q[off] = 0.0
        Z += q
        if tol > 0 and np.abs(q).max() < tol:
            break
    return Z


def _tsai_shah_upwind(E: np.ndarray, m: np.ndarray, a: float, b: float, c: float, iterations: int,
                      tol: float, max_slope: float, Z0: np.ndarray | None = None) -> np.ndarray:
    """``scheme="upwind"`` Jacobi sweeps (module docstring); ``E`` (h, w) reflectance, ``m`` (h, w) bool mask.

    Pixels in attached shadow (``E = 0``) carry no slope information: they take the mean height of their two
    upwind neighbours. ``Z0`` (h, w) pixel units: starting heights (default 0; also held outside ``m``).
    """
    Em = np.pad(np.where(m, E, 0.0), 1)
    # +1: the brighter neighbour is at x-1 (y-1); -1: at x+1 (y+1). Pixels outside the mask count as dark.
    sx = np.where(Em[1:-1, :-2] > Em[1:-1, 2:], 1, -1)[m]
    sy = np.where(Em[:-2, 1:-1] > Em[2:, 1:-1], 1, -1)[m]
    ii, jj = np.nonzero(m)
    jx, iy = jj + 1 - sx, ii + 1 - sy                   # neighbour indices in the padded array
    Ev = E[m]
    Zp = np.zeros((E.shape[0] + 2, E.shape[1] + 2))
    if Z0 is not None:
        Zp[1:-1, 1:-1] = Z0
    lit = Ev > 0
    for _ in range(iterations):
        Zx, Zy = Zp[ii + 1, jx], Zp[iy, jj + 1]
        with np.errstate(all="ignore"):
            new = np.where(lit, _upwind_root(Ev, Zx, Zy, sx, sy, a, b, c), 0.5 * (Zx + Zy))
        new = np.clip(new, np.maximum(Zx, Zy) - max_slope, np.minimum(Zx, Zy) + max_slope)
        change = np.abs(new - Zp[ii + 1, jj + 1]).max() if new.size else 0.0
        Zp[ii + 1, jj + 1] = new
        if tol > 0 and change < tol:
            break
    return np.ascontiguousarray(Zp[1:-1, 1:-1])


def _quadrant_roots(E: np.ndarray, Zx: np.ndarray, Zy: np.ndarray, sx: int, sy: int, a: float, b: float,
                    c: float) -> np.ndarray:
    """``scheme="boundary"``: the pixel's height from both one-sided differences of one quadrant.

    Solves ``E^2 (1 + p^2 + q^2) = (c - a p - b q)^2`` for ``u`` with ``p = sx (u - Zx)``, ``q = sy (u - Zy)``
    (``sx = +1``: the x neighbour is at ``x-1``), keeping roots on the lit side (``c - a p - b q >= 0``) and on
    the boundary-inflow branch ``sx R_p <= 0``, ``sy R_q <= 0`` (the height rises from the neighbours:
    a monotone choice whose information comes from the mask's boundary). Inputs (n,); returns (n,) float64,
    the smaller such root, NaN where there is none.
    """
    p0, q0 = -sx * Zx, -sy * Zy
    al = c - a * p0 - b * q0
    be = a * sx + b * sy
    E2 = E * E
    qa = 2.0 * E2 - be * be
    qb = 2.0 * (E2 * (sx * p0 + sy * q0) + al * be)
    qc = E2 * (1.0 + p0 * p0 + q0 * q0) - al * al
    disc = qb * qb - 4.0 * qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    half = -0.5 * (qb + np.where(qb >= 0, sq, -sq))
    out = np.full(E.shape, np.nan)
    for u in (half / qa, qc / half):
        p, q = sx * u + p0, sy * u + q0
        N = np.sqrt(1.0 + p * p + q * q)
        A = c - a * p - b * q
        Rp, Rq = -a / N - A * p / N ** 3, -b / N - A * q / N ** 3
        ok = (disc >= 0) & np.isfinite(u) & (A >= 0) & (sx * Rp <= 1e-12) & (sy * Rq <= 1e-12)
        out = np.where(ok & ~(out < u), u, out)
    return out


def _axis_roots(E: np.ndarray, Zn: np.ndarray, s: int, a1: float, b1: float, c: float, Zo_minus: np.ndarray,
                Zo_plus: np.ndarray) -> np.ndarray:
    """``scheme="boundary"``: the pixel's height from one axis's one-sided difference alone.

    Along this axis ``p = s (u - Zn)`` (light component ``a1``); the other axis's slope ``q`` takes the value
    that maximises ``R`` for that ``p``, ``q* = -b1 (1 + p^2) / (c - a1 p)``, where ``max_q R = E`` reads
    ``(E^2 - b1^2)(1 + p^2) = (c - a1 p)^2``. Kept where ``q*`` lies between the other axis's two one-sided
    differences (``u - Zo_minus <= q* <= Zo_plus - u``, the Godunov case in which that axis is not upwinded)
    and on the boundary-inflow branch. Inputs (n,); returns (n,) float64, the smaller root, NaN where none.
    """
    k = E * E - b1 * b1
    qa, qb, qc = k - a1 * a1, 2.0 * a1 * c, k - c * c
    disc = qb * qb - 4.0 * qa * qc
    sq = np.sqrt(np.maximum(disc, 0.0))
    out = np.full(E.shape, np.nan)
    for sg in (1.0, -1.0):
        p = (-qb + sg * sq) / (2.0 * qa)
        u = Zn + s * p
        al = c - a1 * p
        dR = -a1 * al * (1.0 + p * p) - p * al * al          # sign of d(max_q R)/dp
        qs = -b1 * (1.0 + p * p) / al
        ok = ((k > 0) & (disc >= 0) & np.isfinite(p) & (al >= 0) & (s * dR <= 1e-12)
              & (u - Zo_minus <= qs + 1e-9) & (qs <= Zo_plus - u + 1e-9))
        out = np.where(ok & ~(out < u), u, out)
    return out


def _tsai_shah_boundary(E: np.ndarray, m: np.ndarray, a: float, b: float, c: float, iterations: int, tol: float,
                        z_init: float) -> np.ndarray:
    """``scheme="boundary"`` Jacobi sweeps (module docstring); ``E`` (h, w) reflectance, ``m`` (h, w) bool mask.

    Starts from ``Z = z_init`` inside the mask (above any solution: heights then only decrease, as in Rouy and
    Tourin's scheme) and ``Z = 0`` outside it and beyond the image (the Dirichlet boundary). Each sweep takes,
    per pixel, the smallest consistent candidate of the four quadrants (:func:`_quadrant_roots`) and the four
    single-axis cases (:func:`_axis_roots`); where none exists the pixel takes its highest neighbour. Pixels in
    attached shadow (``E = 0``) take their lowest neighbour. Returns (h, w) float64 heights, pixel units.
    """
    ii, jj = np.nonzero(m)
    Ev = E[m]
    lit = Ev > 0
    Zp = np.zeros((E.shape[0] + 2, E.shape[1] + 2))
    Zp[1:-1, 1:-1][m] = z_init
    r, cc = ii + 1, jj + 1
    for _ in range(iterations):
        ZL, ZR, ZU, ZD = Zp[r, cc - 1], Zp[r, cc + 1], Zp[r - 1, cc], Zp[r + 1, cc]
        best = np.full(Ev.shape, np.inf)
        with np.errstate(all="ignore"):
            for sx, Zx in ((1, ZL), (-1, ZR)):
                for sy, Zy in ((1, ZU), (-1, ZD)):
                    best = np.fmin(best, _quadrant_roots(Ev, Zx, Zy, sx, sy, a, b, c))
                best = np.fmin(best, _axis_roots(Ev, Zx, sx, a, b, c, ZU, ZD))
            for sy, Zy in ((1, ZU), (-1, ZD)):
                best = np.fmin(best, _axis_roots(Ev, Zy, sy, b, a, c, ZL, ZR))
        nb_max = np.maximum(np.maximum(ZL, ZR), np.maximum(ZU, ZD))
        nb_min = np.minimum(np.minimum(ZL, ZR), np.minimum(ZU, ZD))
        new = np.where(lit, np.where(np.isfinite(best), best, nb_max), nb_min)
        change = np.abs(new - Zp[r, cc]).max() if new.size else 0.0
        Zp[r, cc] = new
        if tol > 0 and change < tol:
            break
    return np.ascontiguousarray(Zp[1:-1, 1:-1])


def shading_residual(Z: np.ndarray, E: np.ndarray, mask: np.ndarray, a: float, b: float, c: float) -> float:
    """Median of ``|R(p, q) - E|`` with ``p, q`` the central differences of ``Z``, over the mask eroded by 2 px.

    How well a height field explains the image it was solved from, independent of the one-sided differences
    any scheme used (``scheme="auto"`` keeps the solution with the smaller residual). ``Z``, ``E`` (h, w) float
    (pixel units; reflectance in [0, 1]), ``mask`` (h, w) bool, ``a, b, c`` the light direction (module
    docstring). Returns a float in [0, 1]; ``inf`` where ``Z`` is not finite on the mask.
    """
    from scipy.ndimage import binary_erosion

    inner = binary_erosion(mask, iterations=2, border_value=0)
    if not inner.any():
        inner = mask
    if not np.isfinite(Z[inner]).all():
        return float("inf")
    gy, gx = np.gradient(Z)
    with np.errstate(all="ignore"):
        R = np.maximum((c - gx * a - gy * b) / np.sqrt(1.0 + gx * gx + gy * gy), 0.0)
    r = np.abs(R - E)[inner]
    return float(np.median(np.nan_to_num(r, nan=1.0)))
