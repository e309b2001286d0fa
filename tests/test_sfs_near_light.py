"""Near-light SfS known answers: exact ray-traced sphere and tilted plane under point LEDs, no fit."""

from __future__ import annotations

import numpy as np
import pytest

from recon.sfs.near_light import DEFAULT_EDGE_MIN_SIDE, near_light_sfs
from recon.sfs.near_light_model import fronto_parallel_depth, radiance_from_codes, render_radiance, surface_normals
from tests import tolerances as tol

RING = np.array([[1.414, 1.414, 0.0], [-1.414, 1.414, 0.0], [-1.414, -1.414, 0.0], [1.414, -1.414, 0.0]])
CENTRE = np.zeros((1, 3))
I0, MU, RHO = 60.0, 1.0, 0.7


def pinhole_rays(n: int, f: float) -> np.ndarray:
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    c = (n - 1) / 2
    return np.dstack([(u - c) / f, (v - c) / f, np.ones((n, n))])


def sphere(rays, centre, radius):
    """Exact ray-sphere intersection: z-depth, outward unit normal, hit mask."""
    d = rays / np.linalg.norm(rays, axis=2, keepdims=True)
    b = d @ centre
    disc = b * b - (centre @ centre - radius ** 2)
    hit = disc > 0
    t = b - np.sqrt(np.maximum(disc, 0))
    X = d * t[..., None]
    return np.where(hit, X[..., 2], np.nan), (X - centre) / radius, hit


def plane(rays, normal, point):
    t = (normal @ point) / (rays @ normal)
    X = rays * t[..., None]
    return X[..., 2], np.broadcast_to(normal, X.shape).copy()


def exact_radiance(depth, normals, rays, lights):
    """Radiance of the exact geometry: I = rho/pi sum_k I0 cos^mu(theta_k) cos(inc_k) / r_k^2."""
    X = rays * depth[..., None]
    L = np.zeros(depth.shape)
    for P in lights:
        d = P - X
        r = np.linalg.norm(d, axis=2)
        cos_inc = np.maximum(np.sum(normals * d, 2) / r, 0)
        cos_led = np.maximum(-d[..., 2] / r, 0)
        L += I0 * cos_led ** MU * cos_inc / r ** 2
    return RHO / np.pi * L


@pytest.mark.parametrize("lights", [CENTRE, RING], ids=["colocated", "ring4"])
def test_sphere_metric_depth_no_fit(lights):
    rays = pinhole_rays(64, 40.0)
    z, n, hit = sphere(rays, np.array([1.0, -0.5, 30.0]), 12.0)
    L = exact_radiance(np.where(hit, z, 30.0), n, rays, lights)
    facing = np.sum(-n * rays, 2) / np.linalg.norm(rays, axis=2)
    mask = hit & (facing > 0.2)  # leave out the grazing rim (< 0.2 = beyond 78 deg incidence)
    L[~hit] = 0.0
    ze = near_light_sfs(L, rays, lights, I0, MU, RHO, mask=mask)
    err = (ze - z)[mask]
    rel = np.sqrt(np.mean(err ** 2)) / z[mask].mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, rel


@pytest.mark.parametrize("lights", [CENTRE, RING], ids=["colocated", "ring4"])
def test_tilted_plane_metric_depth_no_fit(lights):
    rays = pinhole_rays(64, 40.0)
    nrm = np.array([np.sin(np.radians(35)), np.sin(np.radians(10)), -1.0])
    nrm /= np.linalg.norm(nrm)
    z, n = plane(rays, nrm, np.array([0.0, 0.0, 25.0]))
    L = exact_radiance(z, n, rays, lights)
    ze = near_light_sfs(L, rays, lights, I0, MU, RHO)
    rel = np.sqrt(np.mean((ze - z) ** 2)) / z.mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, rel


def test_conjugate_gradients_solve_the_sphere_like_the_factorisation():
    """``solver="cg"`` meets the same known answer, and its depth is the factorisation's to a fraction of it."""
    rays = pinhole_rays(64, 40.0)
    z, n, hit = sphere(rays, np.array([1.0, -0.5, 30.0]), 12.0)
    L = np.where(hit, exact_radiance(np.where(hit, z, 30.0), n, rays, CENTRE), 0.0)
    mask = hit & (np.sum(-n * rays, 2) / np.linalg.norm(rays, axis=2) > 0.2)
    z_lu = near_light_sfs(L, rays, CENTRE, I0, MU, RHO, mask=mask)
    z_cg = near_light_sfs(L, rays, CENTRE, I0, MU, RHO, mask=mask, solver="cg")
    rel = np.sqrt(np.mean((z_cg - z)[mask] ** 2)) / z[mask].mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, rel
    assert np.sqrt(np.mean((z_cg - z_lu)[mask] ** 2)) / z[mask].mean() < tol.SFS_SOLVER_AGREEMENT_REL
    with pytest.raises(ValueError, match="solver 'qr'"):
        near_light_sfs(L, rays, CENTRE, I0, MU, RHO, mask=mask, solver="qr")


def test_warm_start_from_the_previous_frame_meets_the_known_answer():
    """Video SfS: the sphere 1 mm nearer and shifted in the next frame, solved from the previous frame's
    depth (holes included) with the finest level's iterations only, is as exact as the cold solve."""
    rays = pinhole_rays(64, 40.0)
    z0, n0, hit0 = sphere(rays, np.array([1.0, -0.5, 30.0]), 12.0)
    z1, n1, hit1 = sphere(rays, np.array([1.3, -0.3, 29.0]), 12.0)
    L1 = np.where(hit1, exact_radiance(np.where(hit1, z1, 30.0), n1, rays, CENTRE), 0.0)
    mask1 = hit1 & (np.sum(-n1 * rays, 2) / np.linalg.norm(rays, axis=2) > 0.2)
    prev = np.where(hit0, z0, np.nan)
    prev[30:34, 30:34] = np.nan  # a highlight's hole in the previous depth
    zw = near_light_sfs(L1, rays, CENTRE, I0, MU, RHO, mask=mask1, z_init=prev)
    rel = np.sqrt(np.mean((zw - z1)[mask1] ** 2)) / z1[mask1].mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, rel
    with pytest.raises(ValueError, match="z_init"):
        near_light_sfs(L1, rays, CENTRE, I0, MU, RHO, mask=mask1, z_init=np.full_like(prev, np.nan))


def test_forward_model_matches_exact_normals_on_plane():
    rays = pinhole_rays(32, 30.0)
    nrm = np.array([0.3, 0.0, -1.0]) / np.hypot(0.3, 1.0)
    z, n = plane(rays, nrm, np.array([0.0, 0.0, 20.0]))
    np.testing.assert_allclose(surface_normals(rays * z[..., None]), n, atol=1e-12)
    np.testing.assert_allclose(render_radiance(z, rays, RING, I0, MU, RHO), exact_radiance(z, n, rays, RING),
                               rtol=1e-10)


def test_fronto_parallel_closed_form_is_exact_on_axis():
    """A wall facing the camera, one LED at the centre: z = sqrt(rho I0 / (pi L)) on the optical axis."""
    rays = pinhole_rays(33, 30.0)
    z = np.full((33, 33), 18.0)
    L = exact_radiance(z, np.broadcast_to([0.0, 0.0, -1.0], rays.shape), rays, CENTRE)
    z0 = fronto_parallel_depth(L, rays, 1, I0, MU, RHO)
    assert z0[16, 16] == pytest.approx(18.0, rel=1e-12)


def test_radiance_from_codes_inverts_the_sensor_response():
    rng = np.random.default_rng(0)
    L = rng.uniform(0.01, 0.5, (20, 20))
    V = rng.uniform(0.5, 1.0, (20, 20))
    gain, gamma, exposure = 1.3, 2.2, 0.9
    y = np.clip(gain * exposure * V * L, 0, 1) ** (1 / gamma)
    png = (np.round(y * 1023).astype(np.uint16) << 6)
    back = radiance_from_codes(png, 10, gain, gamma, exposure, V)
    # quantisation: |dy| <= 0.5/1023, dL/L = gamma dy / y
    assert np.all(np.abs(back / L - 1) <= gamma * 0.5 / 1023 / y + 1e-12)


# ---- Mitsuba-rendered known answers (direct light, Lambertian, exact depth from the renderer) -------------
def _mitsuba_camera(lights, distorted=False):
    from simgi.camera import CameraModel

    n, f = 64, 40.0
    return CameraModel(name="t", width=n, height=n, fps=10, pixel_size_um=3,
                       K=((f, 0, (n - 1) / 2), (0, f, (n - 1) / 2), (0, 0, 1)),
                       dist=(-0.3, 0.08, 4e-4, -3e-4, 0.0) if distorted else (0, 0, 0, 0, 0),
                       vignetting=(-0.55, 0.15, 0.0) if distorted else (0, 0, 0), noise=distorted,
                       full_well_e=20000.0, read_noise_e=5.0, gamma=2.2, exposure=4.0 if distorted else 1.0,
                       lights=lights)


def _lambertian():
    from simgi.material import Material

    return Material(albedo=np.array([RHO, RHO, RHO], np.float32), film=False)


@pytest.fixture(scope="module")
def mitsuba():
    pytest.importorskip("mitsuba")
    from simgi import render

    return render


@pytest.mark.parametrize("ring", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["colocated", "ring4"])
def test_mitsuba_sphere_and_plane_metric_depth_no_fit(mitsuba, ring):
    import trimesh

    from simgi.camera import Lights

    lights = Lights.ring(4, 2.0, I0, MU) if ring else Lights(((0.0, 0.0, 0.0),), I0, MU)
    cam = _mitsuba_camera(lights)
    P = np.asarray(lights.positions_mm)
    rays = cam.pixel_rays()
    s = trimesh.creation.icosphere(subdivisions=6, radius=12.0)
    ft = mitsuba.render_view([(np.asarray(s.vertices) + [1.0, -0.5, 30.0], np.asarray(s.faces), None, _lambertian())],
                             cam, np.eye(4), spp=64, quality="preview", all_lights=True)
    z = ft.depth_mm.astype(float)
    facing = np.sum(-ft.normals * rays, 2) / np.linalg.norm(rays, axis=2)
    mask = (z > 0) & (facing > 0.2)
    ze = near_light_sfs(ft.radiance[..., 0].astype(float), rays, P, I0, MU, RHO, mask=mask)
    rel = np.sqrt(np.mean((ze - z)[mask] ** 2)) / z[mask].mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, f"sphere {rel:.4f}"
    v, f, uv = mitsuba.plane_mesh(25.0, 100.0, 30.0)
    ft = mitsuba.render_view([(v, f, uv, _lambertian())], cam, np.eye(4), spp=64, quality="preview",
                             all_lights=True)
    z = ft.depth_mm.astype(float)
    ze = near_light_sfs(ft.radiance[..., 0].astype(float), rays, P, I0, MU, RHO)
    rel = np.sqrt(np.mean((ze - z) ** 2)) / z.mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, f"plane {rel:.4f}"


@pytest.fixture(scope="module")
def sensor_path_plane(mitsuba):
    """Distorted, vignetted, noisy 10-bit frame of a tilted Lambertian plane (ring of 4 LEDs), decoded back to
    radiance: (radiance (64, 64), rays (64, 64, 3), LED positions (4, 3), true z-depth (64, 64) mm)."""
    from simgi.camera import Lights
    from simgi.dataset import format as fmt

    lights = Lights.ring(4, 2.0, I0, MU)
    cam = _mitsuba_camera(lights, distorted=True)
    v, f, uv = mitsuba.plane_mesh(22.0, 100.0, 25.0)
    ft = mitsuba.render_view([(v, f, uv, _lambertian())], cam, np.eye(4), spp=64, quality="preview",
                             all_lights=True, noise_rng=0)
    png = fmt.encode_rgb(ft.rgb, cam.bit_depth)[..., 2]  # R channel as stored (PNG is B, G, R)
    L = radiance_from_codes(png, cam.bit_depth, cam.gain, cam.gamma, cam.exposure, cam.vignetting_field())
    return L, cam.pixel_rays(), np.asarray(lights.positions_mm), ft.depth_mm.astype(float)


@pytest.mark.parametrize("edge_min_side", [DEFAULT_EDGE_MIN_SIDE, 0], ids=["default", "edge-aware-all-levels"])
def test_mitsuba_plane_through_the_full_sensor_path(sensor_path_plane, edge_min_side):
    """Decode codes -> radiance, distorted rays -> metric depth, with central normals at 64 px (the default) and
    with edge-aware normals at every level. The latter was 2.54 % (two dark corner pixels 25-26 mm too far,
    detached from neighbours whose edge-aware blend ignored them); with the border rule of _masked_diff 0.74 %."""
    L, rays, P, z = sensor_path_plane
    ze = near_light_sfs(L, rays, P, I0, MU, RHO, edge_min_side=edge_min_side)
    ok = np.isfinite(ze)
    assert ok.mean() > 0.97  # the darkest corner (codes near 0) gets no estimate
    rel = np.sqrt(np.mean((ze - z)[ok] ** 2)) / z[ok].mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, rel
    # no pixel detaches: the worst pixel is within 15 % of its depth (measured 4.7 mm at 44 mm, a dark corner)
    assert np.nanmax(np.abs(ze - z) / z) < 0.15


def test_edge_aware_difference_keeps_border_pixels_coupled():
    """A plane whose last column is displaced by 20 mm (a border pixel that ran away): the edge-aware derivative
    of the column before it is the central difference (the border pixel is not treated as beyond a fold),
    while a step of the same size inside the image is still ignored by its neighbours (one-sided)."""
    from recon.sfs.near_light_model import _masked_diff

    rays = pinhole_rays(32, 30.0)
    z = np.full((32, 32), 30.0)
    z_border = z.copy()
    z_border[:, -1] += 20.0
    X = rays * z_border[..., None]
    m = np.ones((32, 32), bool)
    d = _masked_diff(X, m, 1, edge_eps=0.01)
    np.testing.assert_allclose(d[:, -2], 0.5 * (X[:, -1] - X[:, -3]), atol=1e-12)
    z_step = z.copy()
    z_step[:, 20:] += 20.0                                    # an inner fold: pixels continue beyond it
    Xs = rays * z_step[..., None]
    ds = _masked_diff(Xs, m, 1, edge_eps=0.01)
    np.testing.assert_allclose(ds[:, 18], Xs[:, 18] - Xs[:, 17], atol=1e-3)


# ---- depth discontinuities: edge-aware normals, joint bilateral upsampling (known answers) ---------------
def test_edge_aware_normals_exact_beside_a_depth_step():
    """Two walls facing the camera at 30 and 80 mm (an occluding fold): the normals of the pixels on both
    sides of the step are exactly fronto-parallel with edge-aware differences; central ones tilt them."""
    rays = pinhole_rays(32, 30.0)
    z = np.where(np.arange(32)[None, :] < 16, 30.0, 80.0) * np.ones((32, 1))
    X = rays * z[..., None]
    n_edge = surface_normals(X, edge_eps=0.01)
    np.testing.assert_allclose(n_edge[:, 14:18], np.broadcast_to([0, 0, -1.0], (32, 4, 3)), atol=0.02)
    n_central = surface_normals(X)
    assert np.abs(n_central[:, 15:17, 0]).min() > 0.5  # central differences tilt them by > 30 deg


def test_edge_aware_normals_keep_planes_exact():
    rays = pinhole_rays(32, 30.0)
    nrm = np.array([0.4, -0.2, -1.0]) / np.linalg.norm([0.4, -0.2, -1.0])
    z, n = plane(rays, nrm, np.array([0.0, 0.0, 20.0]))
    np.testing.assert_allclose(surface_normals(rays * z[..., None], edge_eps=0.01), n, atol=1e-12)


def test_joint_bilateral_upsampling_keeps_a_guided_step():
    """A step in a coarse map (on a coarse pixel boundary) with the same step in the fine guide: joint
    bilateral upsampling reproduces the step at full resolution, bilinear smears it over 2 coarse pixels."""
    import cv2

    from recon.sfs.near_light import joint_bilateral_upsample

    h = w = 64
    fine = np.where(np.arange(w)[None, :] < 28, 3.4, 4.4) * np.ones((h, 1))  # log depth: 30 and 80 mm
    guide = np.where(fine < 4, 0.0, -2.0)  # the far wall is darker
    coarse = cv2.resize(fine, (16, 16), interpolation=cv2.INTER_AREA)
    guide_c = cv2.resize(guide, (16, 16), interpolation=cv2.INTER_AREA)
    up = joint_bilateral_upsample(coarse, guide_c, guide, sigma_r=0.3)
    bil = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_LINEAR)
    err_jbu = np.abs(up - fine).max()
    assert err_jbu < 1e-3, err_jbu
    assert np.abs(bil - fine).max() > 0.3


def test_interreflections_inside_a_sphere_match_the_form_factor_closed_form():
    """Camera and one isotropic LED at the centre of a sphere of radius R: the wall it sees (a cap of
    half-angle a) is lit uniformly, E_d = I0 / R^2, and every patch's form factor to a patch of a sphere is
    dA / (4 pi R^2), so one bounce gives E_1 = rho E_d (1 - cos a) / 2 and k bounces the geometric series
    E_d (q + ... + q^k), q = rho (1 - cos a) / 2 (Nayar et al. 1991's forward model on a known answer)."""
    from recon.sfs.near_light_model import interreflection_radiance

    R, f, n = 20.0, 20.0, 48
    rays = pinhole_rays(n, f)
    z = R / np.linalg.norm(rays, axis=2)  # sphere around the camera: ray length R
    # the cap of rays inside a cone (half-angle a) so the seen surface is exactly a spherical cap
    cos_a = np.cos(np.arctan(0.9 * (n - 1) / 2 / f))
    inside = 1.0 / np.linalg.norm(rays, axis=2) >= cos_a
    E_d = I0 / R ** 2
    q = RHO * (1 - cos_a) / 2
    for k in (1, 3):
        L_ind = interreflection_radiance(z, rays, CENTRE, I0, 0.0, RHO, mask=inside, bounces=k)
        expect = RHO / np.pi * E_d * sum(q ** j for j in range(1, k + 1))
        rel = np.abs(L_ind[inside] / expect - 1)
        # median 0.9 %, worst 6.6 % (the cap's rim pixels: one-sided normals, partial pixel areas)
        assert np.median(rel) < 0.02 and rel.max() < 0.1, (k, np.median(rel), rel.max())


#: Anchored error over free error on a sphere solved with a 44 % wrong albedo (40 exact anchors, sigma 1 %).
ANCHOR_GAIN = 0.35


def test_depth_anchors_correct_a_wrong_albedo():
    """A wrong albedo scales near-light depth by sqrt(rho_assumed / rho_true); a few exact depth anchors (as
    triangulated points give) pull the solution back to the true depth, warm-started or from scratch."""
    rays = pinhole_rays(64, 40.0)
    z, n, hit = sphere(rays, np.array([1.0, -0.5, 30.0]), 12.0)
    L = exact_radiance(np.where(hit, z, 30.0), n, rays, RING)
    facing = np.sum(-n * rays, 2) / np.linalg.norm(rays, axis=2)
    mask = hit & (facing > 0.2)
    L[~hit] = 0.0
    wrong = RHO * 1.44  # depth comes out 20 % too far without anchors
    free = near_light_sfs(L, rays, RING, I0, MU, wrong, mask=mask)

    def rel(ze):
        return np.sqrt(np.mean((ze - z)[mask] ** 2)) / z[mask].mean()

    rng = np.random.default_rng(0)
    vv, uu = np.nonzero(mask)
    pick = rng.choice(len(uu), 40, replace=False)
    anchors = np.column_stack([uu[pick], vv[pick], z[vv[pick], uu[pick]], np.full(40, 0.01)])
    warm = near_light_sfs(L, rays, RING, I0, MU, wrong, mask=mask, anchors=anchors, z_init=free)
    cold = near_light_sfs(L, rays, RING, I0, MU, wrong, mask=mask, anchors=anchors)
    assert rel(free) > 0.15
    # measured 20.4 % -> 6.0 % (warm) / 5.9 % (cold): the anchors hold the scale, the shading still pulls
    assert rel(warm) < ANCHOR_GAIN * rel(free) and rel(cold) < ANCHOR_GAIN * rel(free), (rel(free), rel(warm),
                                                                                        rel(cold))


def test_forward_model_of_a_stack_of_depth_maps_equals_one_by_one():
    """The batched forward model (the Jacobian's 5 colours in one call) gives each map's radiance exactly as
    a call per map does, with a mask and edge-aware normals."""
    rays = pinhole_rays(24, 20.0)
    rng = np.random.default_rng(0)
    zs = 20.0 + rng.normal(0, 0.5, (3, 24, 24)) + np.linspace(0, 6, 24)[None, None, :]
    zs[1, :, 12:] += 15.0  # a depth step in one of them
    mask = np.ones((24, 24), bool)
    mask[5:8, 5:8] = False
    stack = render_radiance(zs, rays, RING, I0, MU, RHO, mask=mask, edge_eps=0.01)
    for k in range(3):
        assert np.array_equal(stack[k], render_radiance(zs[k], rays, RING, I0, MU, RHO, mask=mask, edge_eps=0.01))


def test_own_conjugate_gradients_match_scipy():
    """recon.sfs.near_light._pcg: the iteration of scipy.sparse.linalg.cg with a Jacobi preconditioner."""
    from scipy import sparse
    from scipy.sparse import linalg as splinalg

    from recon.sfs.near_light import _pcg

    n = 900
    lap = sparse.diags([-1.0, 2.05, -1.0], [-1, 0, 1], shape=(n, n))
    A = sparse.csr_matrix(lap @ lap.T + sparse.diags(np.linspace(0.1, 3.0, n)))
    b = np.random.default_rng(1).normal(size=n)
    x_ref, _ = splinalg.cg(A, b, M=sparse.diags(1.0 / A.diagonal()), rtol=1e-6, maxiter=500)
    np.testing.assert_allclose(_pcg(A, b, 1e-6, 500), x_ref, rtol=1e-10, atol=1e-12)


def _lumen_view():
    """A near wall on the left and a far, grazing wall on the right (a view into the lumen), exact radiance
    under the LED ring."""
    rays = pinhole_rays(64, 40.0)
    n1 = np.array([0.5, 0.0, -1.0]) / np.linalg.norm([0.5, 0.0, -1.0])
    n2 = np.array([-0.95, 0.0, -0.3]) / np.linalg.norm([-0.95, 0.0, -0.3])
    (z1, N1), (z2, N2) = plane(rays, n1, np.array([0.0, 0.0, 15.0])), plane(rays, n2, np.array([0.0, 0.0, 70.0]))
    right = rays[..., 0] > 0.1
    z, N = np.where(right, z2, z1), np.where(right[..., None], N2, N1)
    return rays, z, exact_radiance(z, N, rays, RING)


def test_photometric_depth_bound_holds_and_only_clips_runaways():
    """The fronto-parallel closed form bounds the true depth of a Lambertian surface under the ring (every
    cosine <= 1); on exact images the bounded solve is the unbounded one, and a solve started from a depth
    run off to hundreds of mm (as the dark far lumen does on rendered frames) comes back under the bound."""
    from recon.sfs.near_light import DEPTH_BOUND_FACTOR

    rays, z, L = _lumen_view()
    z0 = fronto_parallel_depth(L, rays, len(RING), I0, MU, RHO)
    assert np.nanmax(z / z0) <= 1.0  # the bound holds on the exact image
    free = near_light_sfs(L, rays, RING, I0, MU, RHO)
    bounded = near_light_sfs(L, rays, RING, I0, MU, RHO, depth_bound=DEPTH_BOUND_FACTOR)
    np.testing.assert_array_equal(bounded, free)  # it never binds where the solve is sound
    runaway = np.where(rays[..., 0] > 0.3, 600.0, z)  # a warm start with a run-off far region
    free = near_light_sfs(L, rays, RING, I0, MU, RHO, z_init=runaway, refine_iter=1)
    bounded = near_light_sfs(L, rays, RING, I0, MU, RHO, z_init=runaway, refine_iter=1,
                             depth_bound=DEPTH_BOUND_FACTOR)
    assert np.nanmax(free) > 200.0  # the run-off survives a short warm-started solve
    assert np.nanmax(bounded / z0) <= DEPTH_BOUND_FACTOR * 1.05  # (the bound uses the 3x3 mean radiance)
    assert np.sqrt(np.nanmean((bounded - z) ** 2)) < 0.5 * np.sqrt(np.nanmean((free - z) ** 2))


def test_unclipped_mean_recovers_the_signal_under_clipped_poisson_gaussian_noise():
    """Pixels of ``mu`` electrons with shot noise and 5 e- read noise, clipped at zero as the response does:
    their mean reads high (up to 4.5x at 0.5 e-); the inverse of the clipped-normal mean recovers ``mu``."""
    from recon.sfs.near_light_model import unclipped_mean

    rng = np.random.default_rng(0)
    mus = np.array([0.5, 2.0, 4.0, 8.0, 20.0, 100.0])
    m = np.array([np.maximum(rng.poisson(mu, 200_000) + rng.normal(0.0, 5.0, 200_000), 0.0).mean() for mu in mus])
    assert m[0] > 4 * mus[0]  # the bias the correction removes
    np.testing.assert_allclose(unclipped_mean(m, 5.0), mus, rtol=tol.UNCLIPPED_MEAN_RTOL,
                               atol=tol.UNCLIPPED_MEAN_ATOL_E)
    np.testing.assert_array_equal(unclipped_mean(m, 0.0), m)  # no read noise: nothing to undo


def test_sensor_noise_model_removes_the_dark_signal_bias():
    """A tilted plane at 40 mm imaged at 6 electrons per pixel (5 e- read noise, clipped at zero), solved at 64
    px as ``recon run`` does: leaving out the zero pixels and averaging the clipped rest makes it look
    brighter, hence nearer (8-11 % here); pooling every pixel with the noise model does not."""
    rays = pinhole_rays(256, 160.0)
    nrm = np.array([0.2, 0.1, -1.0]) / np.linalg.norm([0.2, 0.1, -1.0])
    z, N = plane(rays, nrm, np.array([0.0, 0.0, 40.0]))
    L = exact_radiance(z, N, rays, RING)
    k = 6.0 / np.median(L)  # electrons per radiance unit
    for seed in range(3):
        rng = np.random.default_rng(seed)
        Ln = np.maximum(rng.poisson(L * k) + rng.normal(0.0, 5.0, L.shape), 0.0) / k
        as_read = near_light_sfs(Ln, rays, RING, I0, MU, RHO, mask=Ln > 0, max_side=64)
        modelled = near_light_sfs(Ln, rays, RING, I0, MU, RHO, max_side=64, sensor_noise=(k, 5.0))
        bias_read = abs(float(np.nanmedian(as_read / z)) - 1.0)
        bias = abs(float(np.nanmedian(modelled / z)) - 1.0)
        assert bias < tol.SFS_DARK_SIGNAL_BIAS, (seed, bias)
        assert bias < 0.5 * bias_read, (seed, bias, bias_read)


def test_film_fresnel_terms_known_answers():
    """Normal-incidence reflectance ((n - 1) / (n + 1))^2, total internal reflection beyond the critical angle,
    and the internal diffuse reflectance from the external one (Stokes: 1 - F_int = (1 - F_ext) / n^2)."""
    from recon.sfs.near_light_model import fresnel_reflectance, internal_diffuse_reflectance

    n = 1.47
    assert fresnel_reflectance(1.0, n) == pytest.approx(((n - 1) / (n + 1)) ** 2, rel=1e-12)
    assert fresnel_reflectance(np.cos(np.arcsin(1 / n)) - 1e-6, 1 / n) == 1.0
    mu = (np.arange(20000) + 0.5) / 20000
    f_ext = float(np.mean(fresnel_reflectance(mu, n) * 2 * mu))
    assert internal_diffuse_reflectance(n) == pytest.approx(1 - (1 - f_ext) / n ** 2,
                                                             abs=tol.FILM_DIFFUSE_REFLECTANCE_ATOL)


def test_mitsuba_plastic_sphere_matches_the_film_model(mitsuba):
    """A sphere under a smooth film (Mitsuba's ``plastic``, LED at the optical centre): the film model predicts
    the rendered radiance, also at grazing angles where a bare Lambertian one is 20-60 % too bright, and
    near-light SfS with the film's index recovers the depth that the Lambertian solve gets wrong."""
    import trimesh

    from simgi.camera import Lights
    from simgi.material import Material

    lights = Lights(((0.0, 0.0, 0.0),), I0, MU)
    cam = _mitsuba_camera(lights)
    rays = cam.pixel_rays()
    s = trimesh.creation.icosphere(subdivisions=6, radius=12.0)
    mat = Material(albedo=np.array([RHO, RHO, RHO], np.float32), film=True, film_ior=1.47, film_roughness=0.0)
    ft = mitsuba.render_view([(np.asarray(s.vertices) + [1.0, -0.5, 30.0], np.asarray(s.faces), None, mat)],
                             cam, np.eye(4), spp=64, quality="preview", all_lights=True)
    z = ft.depth_mm.astype(float)
    facing = np.sum(-ft.normals * rays, 2) / np.linalg.norm(rays, axis=2)
    mask = (z > 0) & (facing > 0.2)
    L = ft.radiance[..., 0].astype(float)
    n = ft.normals.astype(float)
    film = render_radiance(np.where(z > 0, z, 30.0), rays, CENTRE, I0, MU, RHO, normals=n, film_ior=1.47)
    bare = render_radiance(np.where(z > 0, z, 30.0), rays, CENTRE, I0, MU, RHO, normals=n)
    grazing = mask & (facing < 0.5)
    assert np.median(np.abs(L[mask] / film[mask] - 1)) < tol.RADIOMETRY_RTOL
    assert np.median(np.abs(L[grazing] / film[grazing] - 1)) < tol.RADIOMETRY_RTOL
    assert np.median(bare[grazing] / L[grazing]) > 1.2
    with_film = near_light_sfs(L, rays, CENTRE, I0, MU, RHO, mask=mask, film_ior=1.47)
    lambert = near_light_sfs(L, rays, CENTRE, I0, MU, RHO, mask=mask)
    rel = np.sqrt(np.mean((with_film - z)[mask] ** 2)) / z[mask].mean()
    rel_bare = np.sqrt(np.mean((lambert - z)[mask] ** 2)) / z[mask].mean()
    assert rel < tol.SFS_NEAR_LIGHT_REL, rel
    assert rel < 0.5 * rel_bare, (rel, rel_bare)


def test_a_known_interreflected_part_is_taken_instead_of_the_estimate():
    """A tilted plane with extra light on half of it that no model of the plane predicts (say, from an unseen
    part of the cavity): told how much (``indirect``), SfS removes it and the depth is the plane's again; where
    ``indirect`` is nan the rounds keep their own estimate (all nan: the same depth as without it)."""
    rays = pinhole_rays(64, 40.0)
    nrm = np.array([np.sin(np.radians(20)), 0.0, -1.0])
    nrm /= np.linalg.norm(nrm)
    z, n = plane(rays, nrm, np.array([0.0, 0.0, 25.0]))
    L = exact_radiance(z, n, rays, RING)
    extra = np.zeros_like(L)
    extra[:, 32:] = 0.3 * np.median(L)
    off = near_light_sfs(L + extra, rays, RING, I0, MU, RHO, interreflections=1)
    back = near_light_sfs(L + extra, rays, RING, I0, MU, RHO, interreflections=1, indirect=extra)
    assert np.sqrt(np.mean((off - z) ** 2)) / z.mean() > 5 * tol.SFS_NEAR_LIGHT_REL  # the extra light misleads
    assert np.sqrt(np.mean((back - z) ** 2)) / z.mean() < tol.SFS_NEAR_LIGHT_REL
    unknown = near_light_sfs(L + extra, rays, RING, I0, MU, RHO, interreflections=1,
                             indirect=np.full_like(L, np.nan))
    np.testing.assert_array_equal(unknown, off)
    with pytest.raises(ValueError, match="indirect"):
        near_light_sfs(L, rays, RING, I0, MU, RHO, interreflections=1, indirect=extra[::2])
