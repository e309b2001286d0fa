"""Tsai-Shah known answers (distant light, orthographic, Lambertian) and the illuminant estimator.

Two renders of the sphere: an exact per-pixel formula in numpy (:func:`sphere_image`) and a Mitsuba render
(:func:`mitsuba_sphere`: ``directional`` emitter, ``orthographic`` sensor, ``diffuse`` BSDF on a tessellated
sphere with its exact vertex normals, box-filtered pixels; :func:`simgi.mitsuba.render_distant_light_view`).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest

from recon.sfs.illuminant import estimate_illuminant
from recon.sfs.tsai_shah import (
    DEFAULT_DAMPING,
    DEFAULT_MAX_SLOPE,
    _paper_sweeps,
    _tsai_shah_upwind,
    reflectance,
    tsai_shah,
)
from tests import tolerances as simgi_tol
from tests import tolerances as tol

N = 128


def light(slant, tilt):
    return np.array([np.cos(tilt) * np.sin(slant), np.sin(tilt) * np.sin(slant), np.cos(slant)])


def shade(height, slant, tilt):
    """Lambertian image of a height field from its exact (central-difference) normals."""
    gy, gx = np.gradient(height)
    a, b, c = light(slant, tilt)
    return np.maximum((c - gx * a - gy * b) / np.sqrt(1 + gx * gx + gy * gy), 0.0)


def sphere_image(radius, slant, tilt, albedo=1.0):
    y, x = np.mgrid[0:N, 0:N] - (N - 1) / 2
    r2 = x * x + y * y
    h = np.sqrt(np.maximum(radius ** 2 - r2, 0))
    a, b, c = light(slant, tilt)
    E = albedo * np.maximum((x * a + y * b + h * c) / radius, 0) * (r2 < radius ** 2)
    return E, h, r2 < radius ** 2


def test_reflectance_is_cosine_of_incidence():
    p, q = np.array([[0.3]]), np.array([[-0.2]])
    n = np.array([-0.3, 0.2, 1.0]) / np.sqrt(1 + 0.09 + 0.04)
    assert reflectance(p, q, 0.5, 1.1)[0, 0] == pytest.approx(float(n @ light(0.5, 1.1)), rel=1e-12)


@pytest.mark.parametrize("tilt_deg", [45, 135, 225, 315])
def test_shallow_bump_recovered_without_fit(tilt_deg):
    """Gaussian bump, amplitude 5 px, sigma 20 px (max slope 0.15), slant 30 deg: height RMS / amplitude."""
    y, x = np.mgrid[0:N, 0:N] - (N - 1) / 2
    h = 5.0 * np.exp(-(x * x + y * y) / (2 * 20.0 ** 2))
    slant, tilt = np.radians(30), np.radians(tilt_deg)
    Z = tsai_shah(shade(h, slant, tilt), slant, tilt, iterations=300)
    assert np.sqrt(np.mean((Z - h) ** 2)) / 5.0 < tol.SFS_TSAI_SHAH_BUMP_REL


def sphere_error(Z, h, E, radius):
    """RMS of ``a Z + b - h`` (least-squares a, b) over the scored region / radius, and the fitted scale a.

    Scored region: r < 0.9 R (the near-vertical rim, slope > 2, is excluded: a one-sided difference of one
    pixel cannot follow it) and E > 0 (pixels in attached shadow carry no shading information).
    """
    rr = np.hypot(*(np.mgrid[0:N, 0:N] - (N - 1) / 2))
    m = (rr < 0.9 * radius) & (E > 0)
    A = np.stack([Z[m], np.ones(m.sum())], 1)
    coef, *_ = np.linalg.lstsq(A, h[m], rcond=None)
    return float(np.sqrt(np.mean((A @ coef - h[m]) ** 2)) / radius), float(coef[0])


@pytest.mark.parametrize("slant_deg, tilt_deg", [(0, 0), (5, 45), (30, 45), (30, -120), (20, 135), (40, 45), (45, 160)])
def test_sphere_shape_to_three_percent_of_radius_upwind(slant_deg, tilt_deg):
    """Orthographic Lambertian sphere (exact per-pixel render, radius 50 px) under a distant light, upwind scheme:
    height RMS after a scale-and-offset fit < 3 % of the radius; the height is in pixels, so the scale is ~1."""
    slant, tilt = np.radians(slant_deg), np.radians(tilt_deg)
    E, h, inside = sphere_image(50.0, slant, tilt)
    Z = tsai_shah(E, slant, tilt, mask=inside, iterations=300, scheme="upwind")
    err, scale = sphere_error(Z, h, E, 50.0)
    assert err < tol.SFS_TSAI_SHAH_SPHERE_REL
    assert abs(scale - 1) < tol.SFS_TSAI_SHAH_SPHERE_SCALE


@pytest.mark.xfail(strict=True, reason="the paper's fixed one-sided differences and one Newton step per sweep miss "
                   "3 % on a sphere: measured 15.5 % (slant 30, tilt 45) and 15.8 % (slant 5), fitted scale ~0.05: "
                   "the update has negative weights in wedges around the brightest point (recon/sfs/tsai_shah.py)")
@pytest.mark.parametrize("slant_deg", [5, 30])
def test_sphere_shape_to_three_percent_of_radius_paper_scheme(slant_deg):
    """Same sphere, the paper's scheme (the default, kept for the seed paper's pipeline)."""
    slant, tilt = np.radians(slant_deg), np.radians(45)
    E, h, inside = sphere_image(50.0, slant, tilt)
    Z = tsai_shah(E, slant, tilt, mask=inside, iterations=300)
    assert sphere_error(Z, h, E, 50.0)[0] < tol.SFS_TSAI_SHAH_SPHERE_REL


@pytest.mark.xfail(strict=True, reason="upwind scheme on a Gaussian bump diverges (its brighter-neighbour rule is the "
                   "unstable direction on the bump's convex skirt); the paper's scheme recovers it (test above)")
def test_upwind_on_shallow_bump():
    y, x = np.mgrid[0:N, 0:N] - (N - 1) / 2
    h = 5.0 * np.exp(-(x * x + y * y) / (2 * 20.0 ** 2))
    slant, tilt = np.radians(30), np.radians(45)
    with np.errstate(all="ignore"):
        Z = tsai_shah(shade(h, slant, tilt), slant, tilt, iterations=300, scheme="upwind")
    assert np.sqrt(np.mean((Z - h) ** 2)) / 5.0 < tol.SFS_TSAI_SHAH_BUMP_REL


@pytest.mark.xfail(strict=True, reason="upwind scheme misses 3 % on the sphere at slant 60 deg (measured 6.9 %, "
                   "fitted scale 0.76, with the default slope bound 5)")
def test_upwind_sphere_strongly_oblique_light():
    slant, tilt = np.radians(60), np.radians(45)
    E, h, inside = sphere_image(50.0, slant, tilt)
    with np.errstate(all="ignore"):
        Z = tsai_shah(E, slant, tilt, mask=inside, iterations=300, scheme="upwind")
    assert sphere_error(np.nan_to_num(Z), h, E, 50.0)[0] < tol.SFS_TSAI_SHAH_SPHERE_REL


def test_true_sphere_is_unstable_under_the_paper_update():
    """The diagnosis: started from the true sphere with the true heights held outside 0.9 R, the paper's update
    drifts away (its error weights are negative in wedges around the brightest point); the upwind update stays."""
    slant, tilt = np.radians(30), np.radians(225)           # light towards -x, -y: the paper's x-1, y-1 as is
    a, b, c = light(slant, tilt)
    E, h, inside = sphere_image(50.0, slant, tilt)
    inner = np.hypot(*(np.mgrid[0:N, 0:N] - (N - 1) / 2)) < 45
    paper = _paper_sweeps(E, inner, a, b, c, h, 300, DEFAULT_DAMPING, 0.0)
    with np.errstate(all="ignore"):
        upwind = _tsai_shah_upwind(E, inner, a, b, c, 300, 0.0, DEFAULT_MAX_SLOPE, Z0=h)
    assert sphere_error(paper, h, E, 50.0)[0] > 3 * tol.SFS_TSAI_SHAH_SPHERE_REL
    assert sphere_error(upwind, h, E, 50.0)[0] < tol.SFS_TSAI_SHAH_SPHERE_REL / 3


def test_unknown_scheme_is_refused():
    with pytest.raises(ValueError, match="scheme"):
        tsai_shah(np.ones((4, 4)), 0.1, 0.0, scheme="jacobi")


@pytest.mark.parametrize("slant", [0.8, 1.0])
@pytest.mark.parametrize("tilt", [-2.5, 0.3, 2.0])
def test_zheng_chellappa_on_sphere(slant, tilt):
    E, _, inside = sphere_image(60.0, slant, tilt, albedo=0.8)
    est = estimate_illuminant(E, inside)
    assert abs(np.angle(np.exp(1j * (est.tilt - tilt)))) < tol.ILLUMINANT_TILT_RAD
    assert abs(est.slant - slant) < tol.ILLUMINANT_SLANT_RAD
    assert est.albedo == pytest.approx(0.8, rel=tol.ILLUMINANT_ALBEDO_REL)


# ---- the sphere rendered by Mitsuba (issue 7's known answer: "on a rendered Lambertian sphere") ----------
MI_RADIUS_PX = 50.0
MI_PIXEL_MM = 0.1
MI_CENTRE_MM = (0.0, 0.0, 20.0)
MI_ALBEDO = 0.6


@lru_cache(maxsize=16)
def mitsuba_sphere(slant_deg: float, tilt_deg: float):
    """Mitsuba render of a Lambertian sphere (radius 50 px = 5 mm, centred, 128 x 128, 16 spp) under a distant
    light of the given slant/tilt (Tsai-Shah frame). Returns (view, reflectance E = L / (albedo / pi), true
    height (N, N) px, hit mask)."""
    import trimesh

    from simgi.mitsuba import render_distant_light_view

    s = trimesh.creation.icosphere(subdivisions=5, radius=MI_RADIUS_PX * MI_PIXEL_MM)
    sl, tl = np.radians(slant_deg), np.radians(tilt_deg)
    ld = np.array([np.cos(tl) * np.sin(sl), np.sin(tl) * np.sin(sl), -np.cos(sl)])  # OpenCV camera frame
    view = render_distant_light_view(s.vertices + np.array(MI_CENTRE_MM), s.faces, MI_ALBEDO, ld, N, N,
                                     MI_PIXEL_MM, spp=16, vertex_normals=s.vertices)
    E = view.radiance[..., 0].astype(np.float64) / (MI_ALBEDO / np.pi)
    y, x = np.mgrid[0:N, 0:N] - (N - 1) / 2
    h = np.sqrt(np.maximum(MI_RADIUS_PX ** 2 - x * x - y * y, 0.0))
    return view, E, h, view.depth_mm > 0


def test_mitsuba_distant_light_view_matches_the_analytic_sphere():
    """The render itself: pixel-centre depth and normals are the analytic sphere's, the radiance is
    albedo / pi * cos(incidence) (over r < 0.9 R: the box-filtered rim pixels are excluded)."""
    view, E, h, hit = mitsuba_sphere(30.0, 45.0)
    rr = np.hypot(*(np.mgrid[0:N, 0:N] - (N - 1) / 2))
    assert np.array_equal(hit, rr < MI_RADIUS_PX)
    inner = rr < 0.9 * MI_RADIUS_PX
    z_true = MI_CENTRE_MM[2] - h * MI_PIXEL_MM
    assert np.abs(view.depth_mm - z_true)[inner].max() < simgi_tol.DEPTH_ON_MESH_MM
    y, x = np.mgrid[0:N, 0:N] - (N - 1) / 2
    n_true = np.dstack([x, y, -h]) / MI_RADIUS_PX                     # OpenCV frame, towards the camera
    cos_err = np.sum(view.normals * n_true, axis=2)[inner]
    assert np.degrees(np.arccos(np.clip(cos_err, -1, 1))).max() < simgi_tol.NORMAL_DEG
    sl, tl = np.radians(30.0), np.radians(45.0)
    expected = np.maximum(n_true @ np.array([np.cos(tl) * np.sin(sl), np.sin(tl) * np.sin(sl), -np.cos(sl)]), 0)
    assert np.abs(E - expected)[inner].max() < simgi_tol.RADIOMETRY_RTOL


def test_distant_light_view_on_scalar_variant_matches_the_llvm_one():
    """The same view (64 px, flat-shaded icosphere, off-centre, non-square image) from scalar_rgb and from the
    variant simgi chooses: identical pixel-centre depth (same geometry, same rays) and radiance equal within the
    sampling noise of the box-filtered pixels."""
    import trimesh

    from simgi.mitsuba import render_distant_light_view

    s = trimesh.creation.icosphere(subdivisions=4, radius=1.2)  # 15 px: inside the 64 x 48 frame
    args = (s.vertices + [0.4, -0.3, 10.0], s.faces, 0.5, [0.3, 0.2, -0.9], 64, 48, 0.08)
    auto = render_distant_light_view(*args, spp=16)
    scal = render_distant_light_view(*args, spp=16, variant="scalar_rgb")
    hit = auto.depth_mm > 0
    assert np.array_equal(hit, scal.depth_mm > 0) and hit.sum() > 500
    np.testing.assert_allclose(scal.depth_mm[hit], auto.depth_mm[hit], atol=1e-4)
    jj, ii = np.meshgrid(np.arange(64), np.arange(48))
    centre_col = np.average(jj[hit]) * 0.08 - (64 - 1) / 2 * 0.08
    centre_row = np.average(ii[hit]) * 0.08 - (48 - 1) / 2 * 0.08
    assert centre_col == pytest.approx(0.4, abs=0.02) and centre_row == pytest.approx(-0.3, abs=0.02)
    L_a, L_s = auto.radiance[..., 0][hit], scal.radiance[..., 0][hit]
    assert abs(L_s.mean() / L_a.mean() - 1) < simgi_tol.RADIOMETRY_RTOL


@pytest.mark.parametrize("slant_deg, tilt_deg", [(0, 0), (5, 45), (30, 45), (30, -120), (45, 160)])
def test_mitsuba_sphere_to_three_percent_of_radius_upwind(slant_deg, tilt_deg):
    """Issue 7's known answer on the Mitsuba-rendered sphere, true light and albedo, upwind scheme: height RMS
    after a scale-and-offset fit < 3 % of the radius (measured 0.10 % at slant 0, 0.45 % at 30, 0.83 % at 45 deg),
    fitted scale within 5 % of 1 (0.98-0.99). Slant 60 deg is left out: it is at the edge of the scheme and
    depends on sub-percent image details (2.2 % on this render, 6.9 % on the numpy one; at 70 deg 6.1 %)."""
    _, E, h, hit = mitsuba_sphere(float(slant_deg), float(tilt_deg))
    slant, tilt = np.radians(slant_deg), np.radians(tilt_deg)
    with np.errstate(all="ignore"):
        Z = tsai_shah(E, slant, tilt, mask=hit, iterations=300, scheme="upwind")
    err, scale = sphere_error(Z, h, E, MI_RADIUS_PX)
    assert err < tol.SFS_TSAI_SHAH_SPHERE_REL
    assert abs(scale - 1) < tol.SFS_TSAI_SHAH_SPHERE_SCALE


@pytest.mark.xfail(strict=True, reason="the paper's scheme misses 3 % on the Mitsuba-rendered sphere as on the "
                   "numpy one: measured 15.7 % at slant 5 and at slant 30 (tilt 45), fitted scale 0.11 and "
                   "0.02 (unstable update in wedges around the brightest point, recon/sfs/tsai_shah.py)")
@pytest.mark.parametrize("slant_deg", [5, 30])
def test_mitsuba_sphere_to_three_percent_of_radius_paper_scheme(slant_deg):
    _, E, h, hit = mitsuba_sphere(float(slant_deg), 45.0)
    slant, tilt = np.radians(slant_deg), np.radians(45.0)
    Z = tsai_shah(E, slant, tilt, mask=hit, iterations=300, scheme="paper")
    assert sphere_error(Z, h, E, MI_RADIUS_PX)[0] < tol.SFS_TSAI_SHAH_SPHERE_REL


# ---- one scheme for the sphere and the bump (scheme="boundary" and scheme="auto") -----------------------
def bump(tilt_deg, slant_deg=30.0):
    y, x = np.mgrid[0:N, 0:N] - (N - 1) / 2
    h = 5.0 * np.exp(-(x * x + y * y) / (2 * 20.0 ** 2))
    slant, tilt = np.radians(slant_deg), np.radians(tilt_deg)
    return shade(h, slant, tilt), h, slant, tilt


def test_auto_scheme_recovers_the_rendered_sphere_and_the_shallow_bump():
    """scheme="auto" solves with both the upwind (flow out of the brightest point) and the boundary (flow in
    from Z = 0 at the mask's edge) schemes and keeps the one whose central-difference shading explains the
    image better: it keeps upwind on the Mitsuba sphere (0.45 % of the radius; boundary alone 12.6 %) and
    boundary on the bump (1.1 % of the amplitude, no fit; upwind alone diverges)."""
    _, E, h, hit = mitsuba_sphere(30.0, 45.0)
    rep = {}
    Z = tsai_shah(E, np.radians(30), np.radians(45), mask=hit, iterations=300, scheme="auto", tol=1e-4,
                  report=rep)
    err, scale = sphere_error(Z, h, E, MI_RADIUS_PX)
    assert rep["scheme"] == "upwind" and err < tol.SFS_TSAI_SHAH_SPHERE_REL
    assert abs(scale - 1) < tol.SFS_TSAI_SHAH_SPHERE_SCALE
    Eb, hb, slant, tilt = bump(45)
    rep = {}
    Z = tsai_shah(Eb, slant, tilt, iterations=300, scheme="auto", tol=1e-4, report=rep)
    assert rep["scheme"] == "boundary" and rep["residual_boundary"] < rep["residual_upwind"]
    assert np.sqrt(np.mean((Z - hb) ** 2)) / 5.0 < tol.SFS_TSAI_SHAH_BUMP_REL


@pytest.mark.slow
@pytest.mark.parametrize("tilt_deg", [45, 135, 225, 315])
def test_boundary_scheme_on_shallow_bump(tilt_deg):
    """The bump of test_shallow_bump_recovered_without_fit, boundary scheme: 1.1 % of the amplitude at every tilt."""
    E, h, slant, tilt = bump(tilt_deg)
    Z = tsai_shah(E, slant, tilt, iterations=300, scheme="boundary", tol=1e-4)
    assert np.sqrt(np.mean((Z - h) ** 2)) / 5.0 < tol.SFS_TSAI_SHAH_BUMP_REL


@pytest.mark.slow
def test_boundary_scheme_on_sphere_near_normal_light():
    """Mitsuba sphere, slant 0 and 5 deg (no shadowed pixels): the boundary data Z = 0 at the rim is the whole
    truth, the boundary scheme reaches 2.2 / 2.4 % of the radius (first-order error of the steep rim; fitted
    scale 1.09)."""
    for slant_deg in (0.0, 5.0):
        _, E, h, hit = mitsuba_sphere(slant_deg, 45.0)
        Z = tsai_shah(E, np.radians(slant_deg), np.radians(45), mask=hit, iterations=300, scheme="boundary",
                      tol=1e-4)
        assert sphere_error(Z, h, E, MI_RADIUS_PX)[0] < tol.SFS_TSAI_SHAH_SPHERE_REL


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="boundary scheme on an obliquely lit sphere: the attached shadow's edge is "
                   "a boundary whose heights the image does not give (measured 12.6 % of the radius at slant 30; "
                   "3.5 % with the true heights held in the shadow); scheme='auto' keeps upwind there")
def test_boundary_scheme_on_obliquely_lit_sphere():
    _, E, h, hit = mitsuba_sphere(30.0, 45.0)
    Z = tsai_shah(E, np.radians(30), np.radians(45), mask=hit, iterations=300, scheme="boundary", tol=1e-4)
    assert sphere_error(Z, h, E, MI_RADIUS_PX)[0] < tol.SFS_TSAI_SHAH_SPHERE_REL


@pytest.mark.xfail(strict=True, reason="with the light estimated from the image (Zheng-Chellappa) the upwind scheme "
                   "misses 3 % on the Mitsuba sphere: 8.6 % at slant 30 (estimated 39.5 deg), 4.7 % at slant 45 "
                   "(estimated 49.0); the slant bias dominates: the true slant with the estimated albedo gives "
                   "1.6 % and 1.3 %")
@pytest.mark.parametrize("slant_deg, tilt_deg", [(30, 45), (45, 160)])
def test_mitsuba_sphere_with_estimated_illuminant(slant_deg, tilt_deg):
    view, E, h, hit = mitsuba_sphere(float(slant_deg), float(tilt_deg))
    L = view.radiance[..., 0].astype(np.float64)
    est = estimate_illuminant(L, hit)
    with np.errstate(all="ignore"):
        Z = tsai_shah(L, est.slant, est.tilt, albedo=est.albedo, mask=hit, iterations=300, scheme="upwind")
    assert sphere_error(Z, h, E, MI_RADIUS_PX)[0] < tol.SFS_TSAI_SHAH_SPHERE_REL


def test_paper_sweeps_in_place_are_the_array_expressions_bit_for_bit():
    """The in-place sweeps give the heights of the paper's update written as plain array expressions, bit for
    bit (the scheme amplifies rounding differences, so a reordered formula would give other heights), on a
    noisy image whose sweeps diverge and on a lit sphere, with unlit pixels and a mask."""
    from recon.sfs.tsai_shah import _gradients

    def reference(E, m, a, b, c, iterations, damping):
        Z = np.zeros_like(E)
        for _ in range(iterations):
            p, q = _gradients(Z)
            Nn = np.sqrt(1.0 + p * p + q * q)
            A = c - p * a - q * b
            lit = A > 0
            f = E - np.where(lit, A / Nn, 0.0)
            df = np.where(lit, (a + b) / Nn + A * (p + q) / Nn ** 3, 0.0)
            step = -f * df / (df * df + damping)
            step[~m] = 0.0
            Z += step
        return Z

    rng = np.random.default_rng(0)
    noisy = np.clip(0.6 + 0.1 * rng.standard_normal((40, 50)), 0, 1)
    E_s, _, m_s = sphere_image(40, np.radians(30), np.radians(60))
    for E, m, abc in ((noisy, np.arange(50)[None, :] > 3 * np.ones((40, 1)), (0.2, 0.1, 0.97)),
                      (E_s, m_s, tuple(light(np.radians(30), np.radians(60))))):
        want = reference(E, m, *abc, 120, DEFAULT_DAMPING)
        got = _paper_sweeps(E, m, *abc, np.zeros_like(E), 120, DEFAULT_DAMPING, 0.0)
        assert np.array_equal(got, want, equal_nan=True)
