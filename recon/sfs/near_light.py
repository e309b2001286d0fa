"""Near-light perspective shape-from-shading: metric depth from one image and known photometry.

Method. The light sources are the capsule's LEDs, point lights at known positions ``P_k`` in the camera
frame, with radiant intensity ``I0 cos^mu(theta_k)`` (theta from the LED axis +z) and inverse-square
falloff; the surface is Lambertian with albedo ``rho``; the camera is a (calibrated, undistorted) pinhole.
A pixel with ray ``v = (x, y, 1)`` sees the point ``X = z v`` and the radiance

    L = rho / pi * sum_k I0 cos^mu(theta_k) max(0, n . l_k) / r_k^2,   l_k = (P_k - X) / r_k,

with ``n`` the surface normal from the depth map's finite differences. The ``1/r^2`` term is what makes
the perspective, near-light problem well-posed and gives *metric* depth (Prados & Faugeras, "Shape from
shading: a well-posed problem?", CVPR 2005; Visentini-Scarzanella, Stoyanov & Yang, "Metric depth recovery
from monocular images using shape-from-shading and specularities", ICIP 2012, apply it to endoscopy).
Instead of their PDE/viscosity solvers this module solves the same image-irradiance equation as a
regularised non-linear least-squares problem (the route of variational near-light SfS, e.g. Queau et al.,
"A variational approach to shape-from-shading under natural illumination / near point lights", 2017-18):

    min_u  sum_i rho_robust( log L_i(u) - log L_obs,i )  +  lambda^2 sum_i |Delta_h (1/z)_i|^2 * z_ref^2

over ``u = log z`` per pixel (each log residual weighted by ``min(1, sqrt(L / median L))``, the shot-noise
standard deviation of ``log L`` relative to the median pixel, so that dark, noisy pixels pull less), with
``Delta_h`` the second differences along rows and columns of inverse depth (exactly zero on any plane,
since ``1/z`` of a plane is affine in ``x, y``). Solved by
Levenberg-Marquardt (finite-difference Jacobian from 5 grouped evaluations, sparse direct solves of the
normal equations) coarse to fine over an image pyramid, initialised at the coarsest level with the
fronto-parallel closed form

    z0 = sqrt(rho * n_leds * I0 * |v|^-(mu + 2) / (pi L))

(all LEDs at the optical centre, surface facing the camera). The log residual makes the error relative,
and an optional soft-L1 refinement limits the pull of specular highlights and albedo texture.

Depth discontinuities (the lumen's occluding folds, far wall behind near wall): the normals inside the
data term use edge-aware differences (WENO-like blend of the one-sided differences, Liu, Osher & Chan
1994, :func:`recon.sfs.near_light_model._masked_diff`), so a jump does not tilt the normals beside it; the
solved (coarse) depth is brought to full resolution by joint bilateral upsampling guided by the image's log
radiance (Kopf et al. 2007, :func:`joint_bilateral_upsample`) instead of bilinear interpolation, so it does
not bleed across the fold. An optional Cauchy penalty on the curvature (``smooth_scale``) is off by default:
the far side of a fold is fitted by a tilted nearer ramp about as well as by the true far wall (the
near-light ambiguity, not the smoothness term, holds it near).
Figures: docs/notes.md#near-light-folds-and-interreflections

Interreflections (production renders, real cavities): ``interreflections=1`` predicts the light the
reconstructed seen surface sends to itself (:func:`recon.sfs.near_light_model.interreflection_radiance`, the
forward model of Nayar, Ikeuchi & Kanade, "Shape from interreflections", IJCV 1991, 3 bounces, no occlusion
test), subtracts it and solves again. It cannot remove the light from the unseen part of the cavity, which
still makes the surface look nearer. Figures: docs/notes.md#near-light-folds-and-interreflections

Albedo: a single known mean albedo (from the scene description; in vivo from a colour chart or literature
values) or a per-pixel map. Where the true albedo varies around the mean, depth errs locally by about half
the relative albedo deviation (z ~ sqrt(rho)); interreflections, which add light the model does not have,
make the surface look nearer than it is. Both are reported by the evaluation, not hidden.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import linalg as splinalg

from recon.sfs.near_light_model import (
    DEFAULT_EDGE_EPS,
    fronto_parallel_depth,
    interreflection_radiance,
    noise_weight,
    render_radiance,
    unclipped_mean,
)

#: Default weight of the inverse-depth curvature term.
DEFAULT_SMOOTHNESS = 0.5
#: Edge-aware normals only on pyramid levels whose longer side has at least this many pixels: on coarser
#: ones a pixel spans millimetres and ordinary wall curvature looks like a jump.
#: Measurements: docs/notes.md#near-light-edge-weights
DEFAULT_EDGE_MIN_SIDE = 96
#: Range standard deviation (log radiance) of the joint bilateral upsampling of the solved depth.
DEFAULT_SIGMA_R = 0.3
#: Pixels (and pooled pyramid pixels) whose radiance falls below this fraction of the median are left out of
#: the data term (shadowed, or no signal above the noise). Kept low: where a region of the far lumen is left
#: out, nothing but the curvature term holds its inverse depth, which then runs towards 0 (the depth to
#: hundreds of mm). Measurements: docs/notes.md#near-light-dark-signal
DARK_FRACTION = 0.005
#: Depth bound: no pixel's depth exceeds this multiple of its fronto-parallel closed form
#: (:func:`recon.sfs.near_light_model.fronto_parallel_depth` of the pixel's radiance, 3 x 3 box-averaged). With
#: the LEDs at the optical centre that closed form is the farthest a Lambertian patch of the given albedo can
#: be and still send the pixel its light (every cosine <= 1); the factor allows for albedo above the mean
#: (up to 2.25 x), light from interreflections and the LED ring's offset. It stops the dark far lumen, whose
#: inverse depth the curvature term lets run to 0 unpenalised, from running off to hundreds of mm.
DEPTH_BOUND_FACTOR = 1.5
#: Linear solvers of the Levenberg-Marquardt steps (:func:`_solve_spd`).
SOLVERS = ("superlu", "cg")
#: Relative residual at which conjugate gradients stop.
CG_RTOL = 1e-4
#: Conjugate-gradient iterations at most per step.
CG_MAXITER = 1000


def _colours(h: int, w: int) -> np.ndarray:
    """Colouring of the pixel grid such that no residual depends on two pixels of one colour.

    Every residual depends on pixels at most 2 apart in the L1 sense (5-point normals, 3-point second
    differences); ``(x + 2 y) mod 5`` differs between any two such pixels, so 5 residual evaluations give
    the whole Jacobian by finite differences.
    """
    y, x = np.mgrid[0:h, 0:w]
    return ((x + 2 * y) % 5).ravel()


def _n_curvature(h: int, w: int) -> int:
    """Number of curvature residuals of an (h, w) level: second differences along rows, then along columns."""
    return h * (w - 2) + (h - 2) * w


def _stencil(h: int, w: int, extra_pixels: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) of the Jacobian's non-zeros, each row listed with the columns it may depend on: the data
    residuals, the curvature residuals, then one row per entry of ``extra_pixels`` (flat pixel indices of
    residuals that, like the data term, depend on a pixel's 5-point stencil: the multi-view term)."""
    n = h * w
    idx = np.arange(n).reshape(h, w)
    rows, cols = [], []
    pad = np.pad(idx, 1, constant_values=-1)
    offsets = ((0, 0), (0, -1), (0, 1), (-1, 0), (1, 0))
    for dy, dx in offsets:
        c = pad[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]
        ok = c >= 0
        rows.append(idx[ok])
        cols.append(c[ok])
    sx = n + np.arange(h * (w - 2)).reshape(h, w - 2)
    for o in range(3):
        rows.append(sx.ravel())
        cols.append(idx[:, o:o + w - 2].ravel())
    sy = n + h * (w - 2) + np.arange((h - 2) * w).reshape(h - 2, w)
    for o in range(3):
        rows.append(sy.ravel())
        cols.append(idx[o:o + h - 2, :].ravel())
    if extra_pixels is not None and len(extra_pixels):
        er = n + _n_curvature(h, w) + np.arange(len(extra_pixels))
        py, px = np.divmod(np.asarray(extra_pixels, np.int64), w)
        for dy, dx in offsets:
            c = pad[1 + py + dy, 1 + px + dx]
            ok = c >= 0
            rows.append(er[ok])
            cols.append(c[ok])
    return np.concatenate(rows), np.concatenate(cols)


def _solve_spd(A, b: np.ndarray, solver: str = "superlu") -> np.ndarray:
    """Solve ``A x = b`` for a sparse symmetric positive definite ``A`` (n, n) (the damped normal equations).

    ``superlu``: SuperLU in symmetric mode (minimum degree on ``A + A^T``, diagonal pivots: no pivoting is
    needed for an SPD matrix), several times faster than plain ``spsolve`` (whose row pivoting destroys the
    symmetric ordering) for the same solution: docs/notes.md#near-light-sparse-solve. ``cg``: conjugate
    gradients with a Jacobi preconditioner to relative residual :data:`CG_RTOL`; the Levenberg-Marquardt
    step needs no more, and it avoids the factorisation, which dominates the solver's time
    (bench/results/sfs_profile.md).
    """
    b = np.asarray(b, np.float64)
    if solver == "cg":
        return _pcg(sparse.csr_matrix(A), b, CG_RTOL, CG_MAXITER)
    lu = splinalg.splu(sparse.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    return lu.solve(b)


def _pcg(A, b: np.ndarray, rtol: float, maxiter: int) -> np.ndarray:
    """Conjugate gradients with a Jacobi preconditioner for ``A x = b``, ``A`` (n, n) sparse SPD (CSR), from 0.

    The iteration and stopping rule of ``scipy.sparse.linalg.cg`` (stop once ``|r| < rtol |b|``, checked
    before each step), written out because scipy's LinearOperator wrapping costs more than the
    matrix-vector product itself on our ~4000-unknown systems.
    """
    inv_d = 1.0 / A.diagonal()
    x = np.zeros_like(b)
    r = b.copy()
    tol = rtol * float(np.sqrt(b @ b))
    if tol == 0.0:
        return x
    p = None
    rho_prev = 0.0
    for _ in range(int(maxiter)):
        if float(np.sqrt(r @ r)) < tol:
            break
        z = inv_d * r
        rho = float(r @ z)
        p = z if p is None else z + (rho / rho_prev) * p
        q = A @ p
        alpha = rho / float(p @ q)
        x += alpha * p
        r -= alpha * q
        rho_prev = rho
    return x


def _anchor_terms(anchors: np.ndarray | None, shape: tuple[int, int], full_shape: tuple[int, int]):
    """Depth anchors moved to a pyramid level: flat pixel indices, log depths and weights (``1 / sigma^2``)."""
    if anchors is None or len(anchors) == 0:
        return None
    h, w = shape
    H, W = full_shape
    a = np.asarray(anchors, np.float64).reshape(-1, 4)
    # pixel centres: a full-resolution coordinate u maps to (u + 0.5) * w / W - 0.5 on the level
    uu = np.rint((a[:, 0] + 0.5) * w / W - 0.5).astype(int)
    vv = np.rint((a[:, 1] + 0.5) * h / H - 0.5).astype(int)
    ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h) & (a[:, 2] > 0) & (a[:, 3] > 0)
    if not ok.any():
        return None
    return vv[ok] * w + uu[ok], np.log(a[ok, 2]), 1.0 / a[ok, 3] ** 2


def _solve_level(L_obs, rays, valid, z_init, lights, intensity, mu, albedo, smoothness, max_iter, robust,
                 f_scale, edge_eps=None, smooth_scale=None, anchors=None, solver="superlu", rel_tol=1e-7,
                 film_ior=None, views=None):
    """Levenberg-Marquardt on ``u = log z``: finite-difference Jacobian (5 colours), sparse solves
    (:func:`_solve_spd` with ``solver``); stops after ``max_iter`` iterations or when an iteration lowers the
    cost by less than ``rel_tol`` of it. ``anchors`` (from :func:`_anchor_terms`) add
    ``(u_i - log z_a)^2 / sigma^2``, linear in ``u``; ``views`` (a :class:`recon.sfs.multiview.ViewTerms`)
    appends the multi-view residuals (robust like the data term)."""
    h, w = L_obs.shape
    n = h * w
    if anchors is not None:
        a_idx, a_logz, a_w = anchors
        a_diag = np.bincount(a_idx, a_w, minlength=n)

        def anchor_cost(u):
            return 0.5 * float(np.sum(a_w * (u[a_idx] - a_logz) ** 2))
    else:
        def anchor_cost(u):
            return 0.0
    logL = np.log(np.where(valid, L_obs, 1.0))
    z_ref = float(np.nanmedian(z_init))
    # shot noise: std(log L) ~ 1 / sqrt(L); weight dark pixels down (1 at and above the median radiance)
    wnoise = noise_weight(L_obs, valid).ravel()

    def residuals(u):
        """Residuals of ``u`` (n,), or of each row of ``u`` (b, n) at once (the Jacobian's colours)."""
        lead = u.shape[:-1]
        z = np.exp(u.reshape(lead + (h, w)))
        pred = render_radiance(z, rays, lights, intensity, mu, albedo, mask=valid, edge_eps=edge_eps,
                               film_ior=film_ior)
        rd = np.where(valid, np.log(np.maximum(pred, 1e-300)) - logL, 0.0)
        rd = rd.reshape(lead + (n,)) * wnoise
        inv = z_ref / z
        sx = smoothness * (inv[..., 2:] - 2 * inv[..., 1:-1] + inv[..., :-2])
        sy = smoothness * (inv[..., 2:, :] - 2 * inv[..., 1:-1, :] + inv[..., :-2, :])
        parts = [rd, sx.reshape(lead + (-1,)), sy.reshape(lead + (-1,))]
        if views is not None:
            parts.append(views.residuals(z))
        return np.concatenate(parts, axis=-1)

    colours = _colours(h, w)
    u = np.log(z_init).ravel().astype(np.float64)
    r = residuals(u)
    rows, cols = _stencil(h, w, None if views is None else views.pixels)
    col_colour = colours[cols]
    n_smooth = _n_curvature(h, w)

    def weights(r):
        wt = np.ones_like(r)
        if robust:
            wt[:n] = 1.0 / np.sqrt(np.sqrt(1.0 + (r[:n] / f_scale) ** 2))  # sqrt of the soft-L1 IRLS weight
            e = r[n + n_smooth:]  # the multi-view residuals, relative to their own weight
            wt[n + n_smooth:] = 1.0 / np.sqrt(np.sqrt(1.0 + (e / f_scale) ** 2))
        if smooth_scale is not None:
            # Cauchy penalty on the curvature residuals: sqrt of its IRLS weight 1 / (1 + (s / c)^2)
            wt[n:n + n_smooth] = 1.0 / np.sqrt(1.0 + (r[n:n + n_smooth] / smooth_scale) ** 2)
        return wt

    def cost(r, wt, u):
        with np.errstate(over="ignore", invalid="ignore"):
            return 0.5 * float(np.sum((wt * r) ** 2)) + anchor_cost(u)

    lam = 1e-3
    eps = 1e-6
    for _ in range(int(max_iter)):
        wt = weights(r)
        # the 5 colours' perturbed residuals in one batched evaluation (same values as one by one)
        dR = (residuals(u + eps * (colours[None, :] == np.arange(5)[:, None])) - r) / eps
        vals = dR[col_colour, rows]
        J = sparse.csr_matrix((vals * wt[rows], (rows, cols)), shape=(r.size, n))
        rw = wt * r
        JtJ = (J.T @ J).tocsc()
        g = J.T @ rw
        if anchors is not None:
            JtJ = (JtJ + sparse.diags(a_diag)).tocsc()
            g = g + np.bincount(a_idx, a_w * (u[a_idx] - a_logz), minlength=n)
        c0 = cost(r, wt, u)
        diag = JtJ.diagonal() + 1e-12
        improved = False
        for _ in range(10):
            A = JtJ + sparse.diags(lam * diag)
            step = -_solve_spd(A, g, solver)
            u_new = u + step
            with np.errstate(all="ignore"):
                r_new = residuals(u_new)
            c_new = cost(r_new, wt, u_new)
            if np.isfinite(c_new) and c_new < c0:
                improved = True
                lam = max(lam / 3, 1e-9)
                break
            lam *= 4
        if not improved:
            break
        rel = (c0 - c_new) / max(c0, 1e-300)
        u, r = u_new, r_new
        if rel < rel_tol or np.abs(step).max() < 1e-7:
            break
    return np.exp(u.reshape(h, w))


def joint_bilateral_upsample(values: np.ndarray, guide_coarse: np.ndarray, guide: np.ndarray,
                             valid_coarse: np.ndarray | None = None, sigma_s: float = 1.0, sigma_r: float = 0.3,
                             radius: int = 2) -> np.ndarray:
    """Upsample a coarse map with weights from a full-resolution guide image (joint bilateral upsampling).

    Kopf, Cohen, Lischinski & Uyttendaele, "Joint bilateral upsampling", SIGGRAPH 2007: each fine pixel
    ``p`` averages the coarse samples ``q`` around it with weights
    ``exp(-|p - q|^2 / (2 sigma_s^2)) exp(-(g(p) - g_c(q))^2 / (2 sigma_r^2))``, so a coarse sample on the
    other side of an edge of the guide (here log radiance: the near fold bright, the far lumen behind it
    dark) does not leak across it, as bilinear interpolation does.

    Parameters
    ----------
    values : (hc, wc) float, the coarse map (e.g. log depth).
    guide_coarse : (hc, wc) float, the guide at the coarse samples.
    guide : (h, w) float, the guide at full resolution (nan = no guide there: spatial weights only).
    valid_coarse : (hc, wc) bool or None, coarse samples that may be used (None: all).
    sigma_s : float, spatial standard deviation, coarse pixels.
    sigma_r : float, range standard deviation, guide units.
    radius : int, window half-size around the nearest coarse sample, coarse pixels.

    Returns
    -------
    (h, w) float64; where no valid sample lies in the window, the bilinear interpolation of ``values``.
    """
    hc, wc = values.shape
    h, w = guide.shape
    cy = (np.arange(h) + 0.5) * hc / h - 0.5
    cx = (np.arange(w) + 0.5) * wc / w - 0.5
    iy0 = np.rint(cy).astype(int)
    ix0 = np.rint(cx).astype(int)
    vc = np.ones((hc, wc), bool) if valid_coarse is None else np.asarray(valid_coarse, bool)
    g = np.asarray(guide, np.float64)
    g_ok = np.isfinite(g)
    num = np.zeros((h, w))
    den = np.zeros((h, w))
    ok_c = vc & np.isfinite(values)
    val_c = np.where(ok_c, values, 0.0)
    g0 = np.where(g_ok, g, 0.0)
    for dy in range(-radius, radius + 1):
        iy = np.clip(iy0 + dy, 0, hc - 1)
        wy = np.exp(-((iy - cy) ** 2) / (2 * sigma_s ** 2))
        rows_val, rows_g, rows_ok = val_c[iy], guide_coarse[iy], ok_c[iy]  # gathered once per row offset
        for dx in range(-radius, radius + 1):
            ix = np.clip(ix0 + dx, 0, wc - 1)
            wx = np.exp(-((ix - cx) ** 2) / (2 * sigma_s ** 2))
            q_g = rows_g[:, ix]
            q_ok = rows_ok[:, ix]
            # range weight 1 where the guide has no value, 0 where the coarse sample has no guide
            wr = np.exp(-((g0 - q_g) ** 2) / (2 * sigma_r ** 2))
            wr = np.where(g_ok, wr, 1.0)
            wr[~np.isfinite(wr)] = 0.0
            wt = np.where(q_ok, np.outer(wy, wx) * wr, 0.0)
            num += wt * rows_val[:, ix]
            den += wt
    fallback = cv2.resize(values, (w, h), interpolation=cv2.INTER_LINEAR)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = num / den
    return np.where(den > 1e-12, out, fallback)


def near_light_sfs(radiance: np.ndarray, rays: np.ndarray, light_positions: np.ndarray, intensity: float,
                   mu: float, albedo: float | np.ndarray, mask: np.ndarray | None = None,
                   smoothness: float = DEFAULT_SMOOTHNESS, levels: int = 4, max_iter: int = 30, refine_iter: int = 6,
                   max_side: int | None = None, fill_px: int = 4,
                   robust: bool = False, f_scale: float = 0.1, min_size: int = 16,
                   edge_eps: float | None = DEFAULT_EDGE_EPS, smooth_scale: float | None = None,
                   upsample: str = "joint-bilateral", sigma_r: float = DEFAULT_SIGMA_R,
                   guide_blur: float = 1.0, interreflections: int = 0, bounces: int = 3,
                   edge_min_side: int = DEFAULT_EDGE_MIN_SIDE, anchors: np.ndarray | None = None,
                   z_init: np.ndarray | None = None, solver: str = "superlu",
                   depth_bound: float | None = None, sensor_noise: tuple | None = None,
                   dark_fraction: float | None = None, film_ior: float | None = None,
                   views: list | None = None, project=None, view_weight: float = 1.0,
                   indirect: np.ndarray | None = None) -> np.ndarray:
    """Metric z-depth from one image under the capsule's near point lights (module docstring).

    Parameters
    ----------
    radiance : (h, w) float, linear radiance (response and vignetting removed, see
        :func:`recon.sfs.near_light_model.radiance_from_codes`), in the units of ``intensity``.
    rays : (h, w, 3) float, per-pixel rays with z = 1, of the *undistorted* geometry
        (``CameraModel.pixel_rays()`` for a distorted image, or ``K^-1 (u, v, 1)`` for an undistorted one).
    light_positions : (k, 3) float, mm, camera frame.
    intensity : float, on-axis radiant intensity of each LED.
    mu : float, LED angular profile exponent.
    albedo : float or (h, w) float, diffuse albedo (mean albedo of the tissue when unknown per pixel).
    mask : (h, w) bool or None, pixels to use in the data term (e.g. not specular, inside the image
        circle); depth is filled in elsewhere by the smoothness term.
    smoothness : float >= 0, weight ``lambda`` of the inverse-depth curvature term.
    levels : int >= 1, pyramid levels (each halves the resolution; stops at ``min_size`` pixels).
    max_iter : int, Levenberg-Marquardt iterations at the coarsest pyramid level.
    refine_iter : int, iterations at each finer level (started from the upsampled coarser solution).
    robust : bool, after the least-squares solve at full resolution, refine with a soft-L1 loss on the
        log-radiance residual (limits the pull of specular highlights and albedo texture).
    f_scale : float, soft-L1 scale of the log-radiance residual (0.1 = 10 %).
    min_size : int, smallest pyramid level side (pixels).
    max_side : int or None, solve only on pyramid levels whose longer side is at most this and resize
        the result to full resolution (``upsample``; None: solve at full resolution). Trades detail for time.
    fill_px : int, also return depth in holes of the data mask that a closing with a ``2 fill_px + 1``
        square fills (specular spots); elsewhere outside the data mask (dark borders, masked regions) the
        depth is an extrapolation of the smoothness term and is not returned.
    edge_eps : float or None, edge-aware normals in the data term
        (:func:`recon.sfs.near_light_model._masked_diff`); None = central differences.
    edge_min_side : int, use ``edge_eps`` only on levels whose longer side is at least this (pixels).
    smooth_scale : float or None, Cauchy scale of the curvature residuals (IRLS); None = quadratic.
    upsample : ``"joint-bilateral"`` (guided by the image's log radiance, :func:`joint_bilateral_upsample`)
        or ``"bilinear"``, from the solve level to full resolution.
    sigma_r : float, range standard deviation of the joint bilateral upsampling, log radiance.
    guide_blur : float, Gaussian blur of the full-resolution guide, in solve-level pixels (x 1/2).
    interreflections : int, rounds of interreflection correction at the finest solve level: predict the
        light the reconstructed surface sends to itself (:func:`interreflection_radiance`, ``bounces``),
        subtract it from the image (keeping at least 20 % of it) and solve again from the current depth
        (Nayar et al. 1991's iteration). 0 = none (direct-light model only, right for preview renders).
    bounces : int, bounces of the interreflection estimate.
    anchors : (m, 4) float or None, depth constraints ``(u_px, v_px, z_mm, sigma)`` at full-resolution pixel
        positions (e.g. triangulated structure-from-motion points): each adds ``(log z - log z_mm)^2 /
        sigma^2`` (``sigma``: relative depth uncertainty) to the cost at the pixel it falls in, on every
        solve level, so the solution keeps the shading's detail and the points' shape.
    z_init : (h, w) float or None, mm: start from this depth at the finest solve level (a warm start, e.g.
        an earlier unanchored solve, or the previous frame's depth of a video) with ``refine_iter``
        iterations instead of the coarse-to-fine pyramid.
    solver : ``"superlu"`` (sparse factorisation) or ``"cg"`` (conjugate gradients), the linear solver of
        each Levenberg-Marquardt step (:func:`_solve_spd`).
    depth_bound : float or None, clip each returned depth to this multiple of the pixel's fronto-parallel
        closed form, the photometric upper bound of :data:`DEPTH_BOUND_FACTOR` (None: no bound).
    sensor_noise : (e_per_L, read_noise_e) or None: the sensor's noise model, ``e_per_L`` float or (h, w)
        electrons per radiance unit (full well x exposure x vignetting), ``read_noise_e`` the read noise in
        electrons. With it every seen pixel, zero radiance included (pass those in ``mask``), is averaged
        into the pyramid in electrons and each level's means are corrected for the clipping at zero
        (:func:`recon.sfs.near_light_model.unclipped_mean`): a dark region's pooled radiance is then
        unbiased, where leaving out its zeros and averaging the clipped rest makes it look brighter, hence
        nearer. None: the pyramid averages the valid pixels as they read.
    dark_fraction : float or None, radiance below this fraction of the median is left out of the data term
        (None: :data:`DARK_FRACTION`).
    film_ior : float or None, the tissue under a smooth dielectric film (mucus) of this refractive index: the
        forward model's diffuse term falls at grazing angles as the film's transmittance does
        (:func:`recon.sfs.near_light_model.film_factor`); None: bare Lambertian.
    views : list of :class:`recon.sfs.multiview.NeighbourView` or None, neighbouring frames with known
        relative poses whose shading the depth must explain too (the multi-view term of
        :mod:`recon.sfs.multiview`), on the finest solve level's grid (:func:`solve_level_image`); used on
        that level only, not in the interreflection rounds. None: single view.
    project : callable, (n, 3) camera-frame points (mm) -> (n, 2) full-resolution pixels (``CameraModel.project``);
        needed with ``views``.
    view_weight : float, weight of each multi-view residual relative to a single-view data residual.
    indirect : (h, w) float or None, the interreflected part of ``radiance`` where it is known from elsewhere
        (e.g. rendered on the fused surface of many frames), nan where not: it is subtracted before the solve
        (keeping at least 20 % of each pixel), and the interreflection rounds estimate only the rest (solve-level
        blocks mostly not covered by it).

    Returns
    -------
    (h, w) float64 z-depth, mm; nan where there is no estimate.
    """
    if solver not in SOLVERS:
        raise ValueError(f"near_light_sfs: solver {solver!r}: expected one of {', '.join(SOLVERS)}")
    L = np.asarray(radiance, np.float64)
    rays = np.asarray(rays, np.float64)
    lights = np.asarray(light_positions, np.float64).reshape(-1, 3)
    h, w = L.shape
    if indirect is not None:
        # a known interreflected part leaves the image before anything is solved (at least 20 % of each pixel
        # kept, as in the rounds below)
        indirect = np.asarray(indirect, np.float64)
        if indirect.shape != (h, w):
            raise ValueError(f"near_light_sfs: indirect is {indirect.shape}, expected the image's {(h, w)}")
        L = np.where(np.isfinite(indirect) & (L > 0), np.maximum(L - np.nan_to_num(indirect), 0.2 * L), L)
    pyr, valid, alb, dark = _pyramid(L, rays, mask, albedo, levels, max_side, min_size, sensor_noise, dark_fraction)
    if views and project is None:
        raise ValueError("near_light_sfs: views need project (the camera's projection)")
    finest_eps = edge_eps if max(pyr[0][0].shape) >= edge_min_side else None

    def view_terms(z_level, L_level=None):
        """The multi-view residuals at the finest solve level, visibility from ``z_level``."""
        if not views:
            return None
        from recon.sfs.multiview import ViewTerms

        Lc, rc, vc, _ = pyr[0]
        return ViewTerms(views, rc, Lc if L_level is None else L_level, vc, project, (h, w), lights, intensity, mu,
                         film_ior, finest_eps, view_weight, z_level)

    z = None
    levels_solved = list(reversed(pyr))
    if z_init is not None:
        zi = np.asarray(z_init, np.float64)
        ok = np.isfinite(zi) & (zi > 0)
        if not ok.any():
            raise ValueError("near_light_sfs: z_init has no finite positive depth")
        hh, ww = pyr[0][0].shape
        # holes (highlights, newly seen borders) take the nearest known depth, then the area average
        near = ndimage.distance_transform_edt(~ok, return_distances=False, return_indices=True)
        z = cv2.resize(zi[tuple(near)], (ww, hh), interpolation=cv2.INTER_AREA)
        levels_solved = []
    for level, (Lc, rc, vc, ac) in enumerate(levels_solved):
        hh, ww = Lc.shape
        if z is None:
            z0 = fronto_parallel_depth(np.where(vc, Lc, np.nan), rc, len(lights), intensity, mu, ac, film_ior)
            fill = np.nanmedian(z0)
            z0 = np.where(np.isfinite(z0), z0, fill)
        else:
            z0 = cv2.resize(z, (ww, hh), interpolation=cv2.INTER_LINEAR)
        iters = max_iter if level == 0 else refine_iter
        last = level == len(levels_solved) - 1
        z = _solve_level(Lc, rc, vc, z0, lights, intensity, mu, ac, smoothness, iters, False, f_scale,
                         edge_eps if max(hh, ww) >= edge_min_side else None, smooth_scale,
                         _anchor_terms(anchors, (hh, ww), (h, w)), solver=solver, film_ior=film_ior,
                         views=view_terms(z0) if last else None)
    if z_init is not None:
        Lc, rc, vc, ac = pyr[0]
        z = _solve_level(Lc, rc, vc, z, lights, intensity, mu, ac, smoothness, refine_iter, False, f_scale,
                         finest_eps, smooth_scale, _anchor_terms(anchors, Lc.shape, (h, w)), solver=solver,
                         film_ior=film_ior, views=view_terms(z))
    if max(pyr[0][0].shape) < edge_min_side:
        edge_eps = None
    if interreflections > 0:
        Lc, rc, vc, ac = pyr[0]
        # where the interreflected light was given it is out of the image already: no estimate there
        known = None if indirect is None else cv2.resize(np.isfinite(indirect).astype(np.float64),
                                                         (Lc.shape[1], Lc.shape[0]), interpolation=cv2.INTER_AREA)
        for _ in range(int(interreflections)):
            L_ind = interreflection_radiance(z, rc, lights, intensity, mu, ac, vc, bounces, edge_eps)
            if known is not None:
                L_ind = np.where(known > 0.5, 0.0, L_ind)
            L_dir = np.where(vc, np.maximum(Lc - L_ind, 0.2 * Lc), Lc)
            z = _solve_level(L_dir, rc, vc, z, lights, intensity, mu, ac, smoothness, refine_iter, False, f_scale,
                             edge_eps, smooth_scale, _anchor_terms(anchors, Lc.shape, (h, w)), solver=solver,
                             film_ior=film_ior)
        pyr[0] = (L_dir, rc, vc, ac)
    if robust:
        Lc, rc, vc, ac = pyr[0]
        z = _solve_level(Lc, rc, vc, z, lights, intensity, mu, ac, smoothness, refine_iter, True, f_scale,
                         edge_eps, smooth_scale, _anchor_terms(anchors, Lc.shape, (h, w)), solver=solver,
                         film_ior=film_ior, views=view_terms(z, Lc))
    if z.shape != (h, w):
        if upsample == "joint-bilateral":
            Lc, vc = pyr[0][0], pyr[0][2]
            gc = np.where(vc & (Lc > 0), np.log(np.maximum(Lc, 1e-300)), np.nan)
            gf = np.log(np.where(valid, L, np.nan))
            if guide_blur > 0:
                # blur the guide at the solve level's scale: noise and fine texture do not select samples
                sig = guide_blur * w / z.shape[1] / 2
                num = cv2.GaussianBlur(np.nan_to_num(gf), (0, 0), sig)
                den = cv2.GaussianBlur(np.isfinite(gf).astype(np.float64), (0, 0), sig)
                with np.errstate(invalid="ignore", divide="ignore"):
                    gf = np.where(valid & (den > 1e-6), num / den, np.nan)
            z = np.exp(joint_bilateral_upsample(np.log(z), gc, gf, vc, sigma_r=sigma_r))
        else:
            z = cv2.resize(z, (w, h), interpolation=cv2.INTER_LINEAR)
    if fill_px > 0:
        k = np.ones((2 * fill_px + 1, 2 * fill_px + 1), np.uint8)
        keep = cv2.morphologyEx(valid.astype(np.uint8), cv2.MORPH_CLOSE, k) > 0
    else:
        keep = valid
    if depth_bound is not None:
        z = np.minimum(z, depth_bound * _bound_depth(L, rays, valid, len(lights), intensity, mu, alb, film_ior))
    return np.where(keep, z, np.nan)


def _pyramid(L: np.ndarray, rays: np.ndarray, mask: np.ndarray | None, albedo, levels: int, max_side: int | None,
             min_size: int, sensor_noise: tuple | None, dark_fraction: float | None):
    """The image pyramid of :func:`near_light_sfs`: its solve levels ``[(L, rays, valid, albedo), ...]`` (those
    within ``max_side``) from the finest down (area averages, rays renormalised to z = 1; with ``sensor_noise``
    every seen pixel pooled in electrons and each level's mean corrected for the clipping at zero), and the
    full-resolution ``valid`` mask, albedo and dark cut."""
    h, w = L.shape
    # seen: the pixels the pyramid averages (with a sensor noise model, zeros too: they are noise around a
    # dark signal); valid: those of the full-resolution data term
    seen = np.isfinite(L) & ((L >= 0) if sensor_noise is not None else (L > 0))
    if mask is not None:
        seen &= np.asarray(mask, bool)
    lit = seen & (L > 0)
    if lit.sum() < 4:
        raise ValueError("near_light_sfs: fewer than 4 usable pixels")
    dark = (DARK_FRACTION if dark_fraction is None else float(dark_fraction)) * np.median(L[lit])
    valid = lit & (L > dark)
    alb = np.broadcast_to(np.asarray(albedo, np.float64), (h, w)) if np.ndim(albedo) else float(albedo)
    if sensor_noise is not None:
        # every seen pixel pooled in electrons; each level's mean is corrected for the clipping at zero
        # (:func:`unclipped_mean`) before the dark cut
        e_per_L = np.broadcast_to(np.asarray(sensor_noise[0], np.float64), (h, w))
        E, Kp, Wp = np.where(seen, L * e_per_L, 0.0), np.where(seen, e_per_L, 0.0), seen.astype(np.float64)
    # pyramid (area averages; rays averaged and renormalised to z = 1)
    pyr = [(L, rays, valid, alb)]
    # at least ``levels`` levels, and more where needed for a level within ``max_side`` (large sensors)
    while len(pyr) < levels or (max_side is not None and max(pyr[-1][0].shape) > max_side):
        Lc, rc, vc, ac = pyr[-1]
        hh, ww = Lc.shape
        if min(hh, ww) // 2 < min_size:
            break
        size = (ww // 2, hh // 2)
        rn = cv2.resize(rc, size, interpolation=cv2.INTER_AREA)
        rn = rn / rn[..., 2:3]
        an = cv2.resize(ac, size, interpolation=cv2.INTER_AREA) if np.ndim(ac) else ac
        if sensor_noise is None:
            wsum = cv2.resize(vc.astype(np.float64), size, interpolation=cv2.INTER_AREA)
            Ln = cv2.resize(np.where(vc, Lc, 0.0), size, interpolation=cv2.INTER_AREA) / np.maximum(wsum, 1e-12)
            vn = wsum > 0.5
        else:
            # block means over the full-resolution seen pixels (the seen fraction, the electrons and their
            # scale are carried as masked means, so each level averages the same pixels as one area resize)
            E, Kp, Wp = (cv2.resize(a, size, interpolation=cv2.INTER_AREA) for a in (E, Kp, Wp))
            ws = np.maximum(Wp, 1e-12)
            Ln = unclipped_mean(E / ws, float(sensor_noise[1])) / np.maximum(Kp / ws, 1e-300)
            vn = (Wp > 0.5) & (Ln > dark)
        pyr.append((Ln, rn, vn, an))
    if max_side is not None:
        pyr = [lv for lv in pyr if max(lv[0].shape) <= max_side] or pyr[-1:]
    return pyr, valid, alb, dark


def solve_level_image(radiance: np.ndarray, rays: np.ndarray, mask: np.ndarray | None = None,
                      max_side: int | None = None, levels: int = 4, min_size: int = 16,
                      sensor_noise: tuple | None = None, dark_fraction: float | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """The pooled image :func:`near_light_sfs` solves on (its finest solve level) with the same arguments: what
    a neighbouring view contributes to the multi-view term (:mod:`recon.sfs.multiview`).

    Parameters
    ----------
    radiance, rays, mask, max_side, levels, min_size, sensor_noise, dark_fraction : as :func:`near_light_sfs`.

    Returns
    -------
    L : (hl, wl) float64, pooled radiance.
    valid : (hl, wl) bool, pooled pixels of the data term.
    """
    L = np.asarray(radiance, np.float64)
    pyr, _, _, _ = _pyramid(L, np.asarray(rays, np.float64), mask, 1.0, levels, max_side, min_size, sensor_noise,
                            dark_fraction)
    return pyr[0][0], pyr[0][2]


def _bound_depth(L: np.ndarray, rays: np.ndarray, valid: np.ndarray, n_lights: int, intensity: float, mu: float,
                 albedo, film_ior: float | None = None) -> np.ndarray:
    """(h, w) fronto-parallel closed-form depth of the 3 x 3 box-averaged radiance of valid pixels (inf where
    a neighbourhood has no valid pixel: no bound there)."""
    w = cv2.blur(valid.astype(np.float64), (3, 3))
    Lm = cv2.blur(np.where(valid, L, 0.0), (3, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        Lm = np.where(w > 0, Lm / w, np.nan)
    z0 = fronto_parallel_depth(Lm, rays, n_lights, intensity, mu, albedo, film_ior)
    return np.where(np.isfinite(z0), z0, np.inf)
