"""Radiometric known answers: a Lambertian plane under point LEDs follows rho/pi cos(theta_s) I cos^mu / r^2."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simgi.camera import Lights, preset
from simgi.material import Material
from simgi.render import ViewRenderer, plane_mesh
from tests.tolerances import RADIOMETRY_RTOL


def small_camera(name: str, width: int, lights: Lights, **kw):
    """The preset scaled to ``width`` px wide (same field of view and distortion)."""
    cam = preset(name)
    s = width / cam.width
    K = cam.K_array.copy()
    K[0, 0] *= s
    K[1, 1] *= s
    h = int(round(cam.height * s))
    K[0, 2], K[1, 2] = (width - 1) / 2, (h - 1) / 2
    return dataclasses.replace(cam, width=width, height=h, K=tuple(map(tuple, K)), lights=lights, **kw)


def plane_points(cam, z0: float, tilt_deg: float, uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Exact hit points (n, 3) of the rays through pixels ``uv`` (default: all centres) on the plane, and its normal."""
    a = np.radians(tilt_deg)
    n = np.array([0.0, -np.sin(a), np.cos(a)])  # plane_mesh's normal after the tilt about x
    if uv is None:
        rays = cam.pixel_rays().reshape(-1, 3)
    else:
        rays = np.concatenate([cam.undistort_pixels(uv), np.ones((len(uv), 1))], 1)
    t = (n @ np.array([0, 0, z0])) / (rays @ n)
    return rays * t[:, None], n


def analytic_radiance(points: np.ndarray, normal: np.ndarray, lights: Lights, rho: float) -> np.ndarray:
    """L = sum_k rho/pi * |cos theta_s| * I * max(cos theta_k, 0)^mu / r_k^2 (Mitsuba's diffuse BSDF is rho/pi)."""
    L = np.zeros(len(points))
    for p in np.asarray(lights.positions_mm, float):
        d = points - p
        r = np.linalg.norm(d, axis=1)
        cos_led = np.maximum(d[:, 2] / r, 0)
        cos_s = np.abs(d @ normal) / r
        L += rho / np.pi * cos_s * lights.intensity * cos_led ** lights.mu / r ** 2
    return L


@pytest.mark.parametrize("tilt_deg,mu", [(0.0, 2.0), (30.0, 1.0)])
def test_single_led_at_optical_centre_pixel_centres(variant, tilt_deg, mu):
    lights = Lights(((0.0, 0.0, 0.0),), 80.0, mu)
    cam = small_camera("naneye", 48 if variant == "scalar_rgb" else 125, lights)
    rho, z0 = 0.6, 20.0
    v, f, _ = plane_mesh(z0, 500.0, tilt_deg)
    r = ViewRenderer([(v, f, None, Material(np.array([rho] * 3), film=False))], cam, spp=1, variant=variant)
    rad = r.scene.render_radiance(np.eye(4), seed=0, center=True)
    _, _, _, spec, direct = r.scene.render_gt(np.eye(4))
    pts, n = plane_points(cam, z0, tilt_deg)
    L = analytic_radiance(pts, n, lights, rho).reshape(cam.height, cam.width)
    rel = rad[..., 0] / L - 1
    assert np.abs(rel).max() < RADIOMETRY_RTOL, np.abs(rel).max()
    np.testing.assert_allclose(rad[..., 1], rad[..., 0], rtol=1e-6)
    np.testing.assert_allclose(direct, rad, rtol=1e-5)  # the GT pass's direct light is the same quantity
    assert spec.max() == 0.0  # film off: no specular part


def test_ring_of_leds_box_filtered_pixels(variant):
    """Default ring of 4 LEDs at 2 mm, antialiased render vs the analytic radiance averaged over each pixel."""
    lights = Lights.ring(4, 2.0, 60.0, 1.0)
    cam = small_camera("naneye", 40 if variant == "scalar_rgb" else 100, lights)
    rho, z0, tilt = 0.5, 15.0, 20.0
    v, f, _ = plane_mesh(z0, 500.0, tilt)
    r = ViewRenderer([(v, f, None, Material(np.array([rho] * 3), film=False))], cam,
                     spp=16 if variant == "scalar_rgb" else 64, variant=variant, all_lights=True)
    rad = r.scene.render_radiance(np.eye(4), seed=3)
    # the default estimator (one LED chosen per sample, weighted by the LED count) is unbiased
    r1 = ViewRenderer([(v, f, None, Material(np.array([rho] * 3), film=False))], cam,
                      spp=16 if variant == "scalar_rgb" else 64, variant=variant)
    rad1 = r1.scene.render_radiance(np.eye(4), seed=3)
    assert abs(rad1.mean() / rad.mean() - 1) < 0.1 * RADIOMETRY_RTOL
    # the pixel's mean of the analytic radiance over a 6x6 sub-pixel grid
    o = (np.arange(6) + 0.5) / 6 - 0.5
    ou, ov = np.meshgrid(o, o)
    uu, vv = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    uv = np.stack([(uu[..., None] + ou.ravel()).ravel(), (vv[..., None] + ov.ravel()).ravel()], 1)
    pts, n = plane_points(cam, z0, tilt, uv)
    L = analytic_radiance(pts, n, lights, rho).reshape(cam.height, cam.width, 36).mean(-1)
    rel = rad[..., 0] / L - 1
    assert abs(rel.mean()) < 0.2 * RADIOMETRY_RTOL, rel.mean()
    if variant == "scalar_rgb":  # 40 px frames: huge pixels, few samples: the sampling noise is large per pixel
        assert np.sqrt(np.mean(rel ** 2)) < RADIOMETRY_RTOL, np.sqrt(np.mean(rel ** 2))
    else:
        assert np.abs(rel).max() < RADIOMETRY_RTOL, np.abs(rel).max()


def test_led_shadow(fast_variant):
    """A small occluder between an LED and the wall casts a shadow with zero direct light."""
    variant = fast_variant
    lights = Lights(((0.0, 0.0, 0.0),), 50.0, 0.0)
    cam = small_camera("naneye", 64, lights)
    wall = plane_mesh(20.0, 200.0)
    occ = plane_mesh(10.0, 1.0)
    mat = Material(np.array([0.5] * 3), film=False)
    r = ViewRenderer([wall[:2] + (None, mat), occ[:2] + (None, mat)], cam, spp=1, variant=variant)
    out = r.render_raw(np.eye(4))
    rad = r.scene.render_radiance(np.eye(4), 0, center=True)
    c = cam.width // 2
    assert out.depth_mm[c, c] == pytest.approx(10.0, abs=1e-4)
    # with the LED at the eye the occluder hides exactly its own shadow; move the LED 3 mm sideways
    lights2 = Lights(((3.0, 0.0, 0.0),), 50.0, 0.0)
    r2 = ViewRenderer([wall[:2] + (None, mat), occ[:2] + (None, mat)],
                      dataclasses.replace(cam, lights=lights2), spp=1, variant=variant)
    rad2 = r2.scene.render_radiance(np.eye(4), 0, center=True)
    d2 = r2.render_raw(np.eye(4)).depth_mm
    # wall points whose segment to the LED crosses the occluder square |x|,|y| <= 1 at z = 10
    pts = cam.backproject(d2)
    wall_px = np.abs(d2 - 20.0) < 1e-3
    mid = (pts + np.array([3.0, 0, 0])) / 2  # segment midpoint at z = 10 for wall points at z = 20
    shadowed = wall_px & (np.abs(mid[..., 0]) < 0.9) & (np.abs(mid[..., 1]) < 0.9)
    lit = wall_px & ((np.abs(mid[..., 0]) > 1.1) | (np.abs(mid[..., 1]) > 1.1))
    assert shadowed.sum() > 5
    assert rad2[shadowed].max() == 0.0
    assert rad2[lit].min() > 0.0
    assert rad[c, c, 0] > 0  # the occluder itself is lit
