"""The near-light forward model: the radiance a depth map shows under the capsule's LEDs (direct light,
:func:`render_radiance`; light the seen surface sends to itself, :func:`interreflection_radiance`), the
surface normals it uses, the inverse of the sensor response, and the closed-form depth of a fronto-parallel
patch.

Apart from :mod:`recon.sfs.near_light` (the solver that inverts it) because it holds no solver state and
is used on its own: to predict the image of a known depth map (the known-answer tests) and to turn sensor
codes into radiance.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import special

#: Edge-aware normals: ``eps`` of the one-sided difference weights (relative depth change squared; 0.01 =
#: 10 % per pixel), see :func:`_masked_diff`.
#: Measurements: docs/notes.md#near-light-edge-weights
DEFAULT_EDGE_EPS = 0.01


def radiance_from_codes(png: np.ndarray, bit_depth: int, gain: float, gamma: float, exposure: float = 1.0,
                        vignetting: np.ndarray | None = None) -> np.ndarray:
    """Invert the sensor response: 16-bit PNG values of ``bit_depth``-bit codes to linear radiance.

    ``y = code / (2^bit_depth - 1)``, ``L = y^gamma / gain / exposure / V`` (dataset format v1, camera.json
    ``response`` and ``vignetting``).

    Parameters
    ----------
    png : (h, w) or (h, w, c) uint16, codes shifted left by ``16 - bit_depth``.
    bit_depth : int.
    gain : float, response gain (camera.json ``response.gain``).
    gamma : float, response exponent, ``L ~ y ** gamma``.
    exposure : float, exposure factor (1 = the rendered exposure).
    vignetting : (h, w) float in (0, 1] or None.

    Returns
    -------
    float64 array like ``png``, radiance in render units.
    """
    code = np.asarray(png).astype(np.float64) / 2 ** (16 - bit_depth)
    y = code / (2 ** bit_depth - 1)
    L = y ** gamma / gain / exposure
    if vignetting is not None:
        V = np.asarray(vignetting, np.float64)
        L = L / (V[..., None] if L.ndim == 3 else V)
    return L


def unclipped_mean(m: np.ndarray, read_noise_e: float, iterations: int = 30) -> np.ndarray:
    """Mean signal ``mu`` (electrons) of pixels whose read-out, clipped at zero, averages ``m`` (electrons).

    A sensor's signal ``X ~ N(mu, mu + r^2)`` (Poisson shot noise and Gaussian read noise ``r``) is clipped at
    zero by the response, so dark pixels read brighter on average than they are:
    ``E[max(0, X)] = mu Phi(t) + sigma phi(t)``, ``t = mu / sigma``. This inverts that relation from ``mu = m``
    (the clipped mean is never below the signal) by Newton steps with the slope ``Phi(t)`` of the mean at a
    fixed ``sigma``. It is consistent for means over many pixels of about the same signal, not for one
    pixel. Where ``m`` is at or below the mean of pure read noise (``r / sqrt(2 pi)``) no positive signal
    explains it; the result is then ``floor`` = 1 % of ``r``.

    Parameters
    ----------
    m : (...) float, mean clipped signal, electrons.
    read_noise_e : float >= 0, read-noise standard deviation, electrons.
    iterations : int, Newton steps at most.

    Returns
    -------
    (...) float64 mean signal, electrons (``m`` itself where ``read_noise_e`` is 0 and ``m`` > 0).
    """
    m = np.asarray(m, np.float64)
    r = float(read_noise_e)
    floor = 0.01 * r if r > 0 else 1e-12
    mu = np.maximum(m, floor)
    if r <= 0:
        return mu
    for _ in range(int(iterations)):
        sig = np.sqrt(np.maximum(mu, 0.0) + r * r)
        t = mu / sig
        cdf = special.ndtr(t)
        f = mu * cdf + sig * np.exp(-0.5 * t * t) / np.sqrt(2 * np.pi)
        step = (f - m) / np.maximum(cdf, 1e-12)
        mu = np.maximum(mu - step, floor)
        if float(np.max(np.abs(step))) < 1e-9 * max(r, 1.0):
            break
    return mu


def _masked_diff(X: np.ndarray, m: np.ndarray, axis: int, edge_eps: float | None = None) -> np.ndarray:
    """Derivative of ``X`` along ``axis`` from neighbours inside ``m`` only (central, else one-sided).

    With ``edge_eps`` the central difference becomes a blend of the two one-sided ones weighted by
    ``1 / (edge_eps + beta)^2``, ``beta`` the squared relative change of the depth (``X[..., 2]``) on that
    side (the smoothness indicator of WENO schemes, Liu, Osher & Chan 1994): equal on smooth surfaces,
    the one-sided difference away from a depth discontinuity (an occluding fold), so a jump does not tilt
    the normals of the pixels beside it. Any blend of tangents of a plane lies in it: planes stay exact.
    Pixels next to a border pixel along ``axis`` (one with no neighbour beyond it in the mask) keep the
    central difference, so a border pixel stays coupled to its neighbours' normals.
    """
    nb = X.ndim - 3  # leading batch axes of X (several depth maps of one image at once)
    Xa = np.moveaxis(X, nb + axis, 0)
    ma = np.moveaxis(m, axis, 0)
    ma = ma.reshape(ma.shape[:1] + (1,) * nb + ma.shape[1:])
    fwd = np.zeros_like(Xa)
    bwd = np.zeros_like(Xa)
    vf = np.zeros(ma.shape, bool)
    vb = np.zeros(ma.shape, bool)
    fwd[:-1] = Xa[1:] - Xa[:-1]
    vf[:-1] = ma[1:] & ma[:-1]
    bwd[1:] = Xa[1:] - Xa[:-1]
    vb[1:] = ma[1:] & ma[:-1]
    both = vf & vb
    if edge_eps is None:
        central = 0.5 * (fwd + bwd)
    else:
        zc = np.maximum(np.abs(Xa[..., 2]), 1e-300)
        wf = 1.0 / (edge_eps + (fwd[..., 2] / zc) ** 2) ** 2
        wb = 1.0 / (edge_eps + (bwd[..., 2] / zc) ** 2) ** 2
        a = wf / (wf + wb)
        # Next to a pixel that is itself at the border along this axis (image edge or mask edge: nothing
        # beyond it), blend equally (central difference): a step towards a border pixel cannot be told from
        # that pixel running away. With the edge-aware weight there, nothing but its own residual holds a
        # border pixel, whose one-sided normal then lets it detach into a one-pixel cliff with a grazing
        # normal that explains a dark, noisy pixel (docs/notes.md#near-light-edge-weights).
        at_border = np.zeros_like(both)
        at_border[:-1] |= ~vf[1:]
        at_border[1:] |= ~vb[:-1]
        a = np.where(at_border, 0.5, a)[..., None]
        central = a * fwd + (1.0 - a) * bwd
    d = np.where(both[..., None], central, np.where(vf[..., None], fwd, np.where(vb[..., None], bwd, 0)))
    return np.moveaxis(d, 0, nb + axis)


def surface_normals(points: np.ndarray, mask: np.ndarray | None = None,
                    edge_eps: float | None = None) -> np.ndarray:
    """Unit normals of a depth map's points, oriented towards the camera (``n . X < 0``).

    Parameters
    ----------
    points : (..., h, w, 3) float, mm, camera frame (leading axes: several depth maps of one image).
    mask : (h, w) bool or None; differences use only neighbours inside it (central where both are,
        one-sided at its border and at the image border), so a silhouette does not bend the normals.
    edge_eps : float or None, edge-aware differences (:func:`_masked_diff`); None = central.

    Returns
    -------
    (..., h, w, 3) float64 unit normals; where no tangent exists (isolated pixel) the normal faces the camera.
    """
    m = np.ones(points.shape[-3:-1], bool) if mask is None else np.asarray(mask, bool)
    du = _masked_diff(points, m, 1, edge_eps)
    dv = _masked_diff(points, m, 0, edge_eps)
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    bad = norm[..., 0] <= 1e-300
    n = n / np.where(norm > 1e-300, norm, 1.0)
    n[bad] = -points[bad] / (np.linalg.norm(points[bad], axis=1, keepdims=True) + 1e-300)
    flip = np.sum(n * points, axis=-1) > 0
    n[flip] *= -1
    return n


def noise_weight(radiance: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Weight of each pixel's log-radiance residual: ``min(1, sqrt(L / median L))``, the shot-noise standard
    deviation of ``log L`` relative to the median valid pixel, so dark, noisy pixels pull less (0 where not
    valid).

    Parameters
    ----------
    radiance : (h, w) float, radiance.
    valid : (h, w) bool, the pixels with a data term.

    Returns
    -------
    (h, w) float64 weights in [0, 1].
    """
    L = np.asarray(radiance, np.float64)
    med = float(np.median(L[valid])) if valid.any() else 1.0
    return np.where(valid, np.sqrt(np.minimum(np.where(valid, L, 0.0) / med, 1.0)), 0.0)


def fresnel_reflectance(cos_t: np.ndarray, eta: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance of a smooth dielectric interface, light arriving at ``cos_t`` (...) in
    [0, 1] from the side of relative index ``eta`` = n_beyond / n_here (total internal reflection: 1)."""
    c = np.clip(np.asarray(cos_t, np.float64), 0.0, 1.0)
    s2 = (1.0 - c * c) / (eta * eta)  # sin^2 of the refracted angle
    ct = np.sqrt(np.maximum(1.0 - s2, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        rs = (c - eta * ct) / (c + eta * ct)
        rp = (eta * c - ct) / (eta * c + ct)
        F = 0.5 * (rs * rs + rp * rp)
    return np.where(s2 >= 1.0, 1.0, np.nan_to_num(F, nan=1.0))


def film_factor(cos_in: np.ndarray, cos_out: np.ndarray, ior: float) -> np.ndarray:
    """Diffuse reflection under a smooth dielectric film relative to a bare Lambertian surface of the same albedo.

    Light enters the film (transmittance ``1 - F(cos_in)``), is scattered diffusely by the tissue, part of it
    is reflected back down inside the film (the internal diffuse reflectance ``F_dr``) and the rest leaves it
    towards the camera (``1 - F(cos_out)``), spread over a solid angle ``ior^2`` larger:
    ``(1 - F(cos_in)) (1 - F(cos_out)) / (ior^2 (1 - F_dr))``, the diffuse term of a coated (``plastic``)
    BSDF, linear in the albedo. About 1.02 at normal incidence for ``ior`` 1.47, 0.62 at 75 deg: grazing
    walls under the mucus look darker than Lambertian ones.

    Parameters
    ----------
    cos_in, cos_out : (...) float, cosines of incidence and of exitance towards the camera.
    ior : float > 1, refractive index of the film (air outside).

    Returns
    -------
    (...) float64 factor.
    """
    return (1.0 - fresnel_reflectance(cos_in, ior)) * _film_exit(cos_out, ior)


def _film_exit(cos_out: np.ndarray, ior: float) -> np.ndarray:
    """The exit half of :func:`film_factor`: ``(1 - F(cos_out)) / (ior^2 (1 - F_dr))``."""
    return (1.0 - fresnel_reflectance(cos_out, ior)) / (ior * ior * (1.0 - internal_diffuse_reflectance(ior)))


@functools.lru_cache(maxsize=16)  # a constant of the film, asked for on every forward-model evaluation
def internal_diffuse_reflectance(ior: float, n: int = 2048) -> float:
    """Hemispherical average ``int F(mu) 2 mu dmu`` of the reflectance seen from inside a film of index ``ior``."""
    mu = (np.arange(n) + 0.5) / n
    return float(np.sum(fresnel_reflectance(mu, 1.0 / ior) * 2 * mu) / n)


def render_radiance(depth: np.ndarray, rays: np.ndarray, light_positions: np.ndarray, intensity: float,
                    mu: float, albedo: float | np.ndarray, normals: np.ndarray | None = None,
                    mask: np.ndarray | None = None, edge_eps: float | None = None,
                    film_ior: float | None = None) -> np.ndarray:
    """Radiance the near-light model predicts for a depth map (the forward model of this module).

    Parameters
    ----------
    depth : (..., h, w) float, mm, z-depth (leading axes: several depth maps of one image, evaluated at once).
    rays : (h, w, 3) float, per-pixel rays with z = 1 (``CameraModel.pixel_rays()``).
    light_positions : (k, 3) float, mm, camera frame.
    intensity : float, on-axis radiant intensity of each LED.
    mu : float, angular profile exponent ``cos^mu``.
    albedo : float or (h, w) float.
    normals : (h, w, 3) float or None, unit normals towards the camera; None = from ``depth``.
    mask : (h, w) bool or None, the surface's pixels (see :func:`surface_normals`).
    edge_eps : float or None, edge-aware normals (see :func:`surface_normals`).
    film_ior : float or None, a smooth dielectric film of this index over the Lambertian tissue
        (:func:`film_factor`); None: bare Lambertian.

    Returns
    -------
    (..., h, w) float64 radiance.
    """
    X = rays * np.asarray(depth, np.float64)[..., None]
    n = surface_normals(X, mask, edge_eps) if normals is None else normals
    return np.asarray(albedo) / np.pi * point_irradiance(X, n, light_positions, intensity, mu, film_ior)


def point_irradiance(points: np.ndarray, normals: np.ndarray, light_positions: np.ndarray, intensity: float,
                     mu: float, film_ior: float | None = None) -> np.ndarray:
    """The LEDs' direct light at surface points, ``sum_k I0 cos^mu(theta_k) max(0, n . l_k) / r_k^2`` (times the
    film's factor): the radiance of :func:`render_radiance` before ``albedo / pi``, for points and normals in
    any camera's frame (the LEDs move with the camera), as the multi-view term needs.

    Parameters
    ----------
    points : (..., 3) float, mm, camera frame.
    normals : (..., 3) float, unit surface normals (towards the camera).
    light_positions : (k, 3) float, mm, camera frame.
    intensity : float, on-axis radiant intensity of each LED.
    mu : float, angular profile exponent ``cos^mu``.
    film_ior : float or None, a smooth dielectric film of this index (:func:`film_factor`); None: bare.

    Returns
    -------
    (...) float64 irradiance.
    """
    X = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    E = np.zeros(X.shape[:-1])
    for P in np.asarray(light_positions, np.float64).reshape(-1, 3):
        d = P - X
        r2 = np.sum(d * d, axis=-1)
        r = np.sqrt(r2)
        cos_inc = np.maximum(np.sum(n * d, axis=-1) / r, 0.0)
        cos_led = np.maximum(-d[..., 2] / r, 0.0)
        if film_ior is not None:
            cos_inc = cos_inc * (1.0 - fresnel_reflectance(cos_inc, film_ior))
        E += intensity * cos_led ** mu * cos_inc / r2
    if film_ior is not None:
        # film_factor, split: the entry term per LED above, the exit term towards the camera here
        E *= _film_exit(np.maximum(-np.sum(n * X, axis=-1) / np.linalg.norm(X, axis=-1), 0.0), film_ior)
    return E


def fronto_parallel_depth(radiance: np.ndarray, rays: np.ndarray, n_lights: int, intensity: float, mu: float,
                          albedo: float | np.ndarray, film_ior: float | None = None) -> np.ndarray:
    """Closed-form depth of each pixel as if it were a patch facing the camera, all LEDs at the centre.

    Parameters
    ----------
    radiance : (h, w) float.
    rays : (h, w, 3) float, z = 1.
    n_lights : int, number of LEDs (all taken at the optical centre).
    intensity : float, on-axis radiant intensity of each LED.
    mu : float, LED angular profile exponent ``cos^mu``.
    albedo : float or (h, w) float, diffuse albedo.
    film_ior : float or None, the film of :func:`render_radiance` (its factor at normal incidence).

    Returns
    -------
    (h, w) float64 depth, mm (nan where radiance <= 0).
    """
    vn = np.linalg.norm(rays, axis=2)
    g = 1.0 if film_ior is None else float(film_factor(1.0, 1.0, film_ior))
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.sqrt(g * np.asarray(albedo) * n_lights * intensity * vn ** (-(mu + 2)) / (np.pi * radiance))
    z[~(radiance > 0)] = np.nan
    return z


def interreflection_radiance(depth: np.ndarray, rays: np.ndarray, light_positions: np.ndarray, intensity: float,
                              mu: float, albedo: float | np.ndarray, mask: np.ndarray | None = None,
                              bounces: int = 3, edge_eps: float | None = DEFAULT_EDGE_EPS,
                              chunk: int = 512) -> np.ndarray:
    """Radiance the seen surface sends to the camera by light it received from itself (interreflections).

    The shape-from-interreflections forward model (Nayar, Ikeuchi & Kanade, "Shape from interreflections",
    IJCV 6(3), 1991), restricted to the surface the camera sees: each pixel is a Lambertian patch of area
    ``dA_j = z_j^2 |v_j| omega_j / |cos theta_view,j|`` (``omega_j`` the pixel's area on the z = 1 plane); its
    radiosity ``B = rho / pi (E_direct + E_indirect)`` and

        E_indirect,i = sum_j B_j cos(theta_i) cos(theta_j) / d_ij^2 dA_j

    (no occlusion test other than both patches facing each other), iterated ``bounces`` times from
    ``E_indirect = 0``. The unseen part of the cavity (behind the capsule) is left out, so this is a lower
    bound of the indirect light of a closed cavity.

    Parameters
    ----------
    depth : (h, w) float, mm, z-depth (nan = none).
    rays : (h, w, 3) float, per-pixel rays with z = 1.
    light_positions : (k, 3) float, mm, camera frame.
    intensity : float, on-axis radiant intensity of each LED.
    mu : float, LED angular profile exponent ``cos^mu``.
    albedo : float or (h, w) float, diffuse albedo.
    mask : (h, w) bool or None, patches to use (None: finite depth).
    bounces : int >= 1, light bounces within the seen surface.
    edge_eps : float or None, normals as in :func:`surface_normals`.
    chunk : int, receiver patches per block (bounds the memory of the pairwise terms).

    Returns
    -------
    (h, w) float64, radiance ``rho / pi * E_indirect`` (0 outside ``mask``).
    """
    z = np.asarray(depth, np.float64)
    m = np.isfinite(z) & (z > 0) if mask is None else (np.asarray(mask, bool) & np.isfinite(z) & (z > 0))
    zz = np.where(m, z, np.nanmedian(z[m]))
    X = rays * zz[..., None]
    n = surface_normals(X, m, edge_eps)
    E_d = render_radiance(zz, rays, light_positions, intensity, mu, 1.0, normals=n) * np.pi
    # pixel area on the z = 1 plane, from the ray differences
    du = np.gradient(rays[..., :2], axis=1)
    dv = np.gradient(rays[..., :2], axis=0)
    omega = np.abs(du[..., 0] * dv[..., 1] - du[..., 1] * dv[..., 0])
    vn = np.linalg.norm(rays, axis=2)
    cos_view = np.abs(np.sum(n * rays, axis=2)) / vn
    area = zz ** 2 * omega / (vn * np.maximum(cos_view, 0.1))  # solid angle omega/|v|^3 times R^2/cos
    rho = np.broadcast_to(np.asarray(albedo, np.float64), z.shape)[m]
    P, N, A, Ed = X[m], n[m], area[m], E_d[m]
    E_i = np.zeros(len(P))
    for _ in range(int(bounces)):
        B = rho / np.pi * (Ed + E_i) * A
        new = np.empty(len(P))
        for s0 in range(0, len(P), chunk):
            d = P[None, :, :] - P[s0:s0 + chunk, None, :]  # receiver -> emitter
            d2 = np.sum(d * d, axis=2)
            np.maximum(d2, 1e-6, out=d2)
            inv = 1.0 / np.sqrt(d2)
            ci = np.maximum(np.einsum("rk,rek->re", N[s0:s0 + chunk], d) * inv, 0.0)
            ce = np.maximum(-np.einsum("ek,rek->re", N, d) * inv, 0.0)
            new[s0:s0 + chunk] = (ci * ce / d2) @ B
        E_i = new
    out = np.zeros(z.shape)
    out[m] = rho / np.pi * E_i
    return out
