"""Frames: specular mask, determinism, interreflections, the Renderer on sequences, features for matching."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import trimesh

from simgi.camera import Lights, preset
from simgi.config import SceneConfig
from simgi.material import Material
from simgi.render import Renderer, ViewRenderer, box_cavity, plane_mesh
from tests.tolerances import DEPTH_ON_MESH_MM, NORMAL_DEG


def test_specular_mask_film_on_off(variant):
    cam = preset("naneye").resized(48 if variant == "scalar_rgb" else 128)
    v, f, uv = plane_mesh(15.0, 300.0, 10.0)
    out = {}
    for film in (False, True):
        mat = Material(np.array([0.5, 0.25, 0.2]), film=film, film_roughness=0.08)
        r = ViewRenderer([(v, f, uv, mat)], cam, spp=4, variant=variant)
        out[film] = r.render(np.eye(4), seed=1, noise_rng=0)
    assert not out[False].specular.any()
    assert out[False].specular_radiance.max() == 0
    m = out[True].specular
    assert 0 < m.sum() < 0.2 * m.size
    # the highlight is where the LEDs' mirror reflection is: the plane is tilted 10 deg about x, so the
    # mirror point of the optical centre is at y = -z tan(20 deg) (above the centre in the image)
    ys, xs = np.nonzero(m)
    p_mirror = np.array([[0.0, -15.0 * np.tan(np.radians(20.0)) * np.cos(np.radians(10)) / np.cos(np.radians(20)),
                          15.0]])
    p_mirror[0, 2] = 15.0 + p_mirror[0, 1] * np.tan(np.radians(10))  # on the plane
    uv_m = cam.project(p_mirror)[0]
    d = np.hypot(xs - uv_m[0], ys - uv_m[1])
    assert d.min() < 0.05 * cam.width
    # specular pixels are brighter than the film-off render at the same place
    assert (out[True].radiance[m].sum(-1) > out[False].radiance[m].sum(-1)).all()


def test_same_seed_same_bytes(variant):
    cam = preset("naneye").resized(40 if variant == "scalar_rgb" else 100)
    v, f, uv = box_cavity((40.0, 40.0, 60.0), 1)
    mat = Material(np.array([0.6, 0.3, 0.3]), film=True)
    T = np.eye(4)
    T[:3, 3] = [2.0, 1.0, -10.0]
    r1 = ViewRenderer([(v, f, uv, mat)], cam, spp=2, variant=variant)
    a = r1.render(T, seed=5, noise_rng=np.random.default_rng(9))
    T_other = T.copy()
    T_other[:3, 3] = [-3.0, 2.0, 5.0]
    r1.render(T_other, seed=6, noise_rng=1)  # another view in between
    b = r1.render(T, seed=5, noise_rng=np.random.default_rng(9))
    r2 = ViewRenderer([(v, f, uv, mat)], cam, spp=2, variant=variant)
    c = r2.render(T, seed=5, noise_rng=np.random.default_rng(9))
    for x in (b, c):
        for name in ("radiance", "rgb", "clean", "depth_mm", "normals", "specular", "albedo"):
            assert getattr(a, name).tobytes() == getattr(x, name).tobytes(), name
    d = r2.render(T, seed=6, noise_rng=np.random.default_rng(10))
    assert a.rgb.tobytes() != d.rgb.tobytes()


def test_production_adds_interreflections(fast_variant):
    """Closed cavity: path-traced radiance exceeds direct light; both agree where nothing bounces (open plane)."""
    cam = preset("naneye").resized(64)
    v, f, uv = box_cavity((30.0, 30.0, 40.0), 1)
    mat = Material(np.array([0.7, 0.7, 0.7]), film=False)
    T = np.eye(4)
    T[2, 3] = -10.0
    pre = ViewRenderer([(v, f, uv, mat)], cam, spp=16, variant=fast_variant).render_raw(T, 1)
    pro = ViewRenderer([(v, f, uv, mat)], cam, spp=16, quality="production", max_depth=6,
                       variant=fast_variant).render_raw(T, 1)
    ratio = pro.radiance.mean() / pre.radiance.mean()
    assert ratio > 1.5, ratio  # albedo 0.7 closed box: indirect light is comparable to direct
    pv, pf, _ = plane_mesh(20.0, 300.0)
    a = ViewRenderer([(pv, pf, None, mat)], cam, spp=8, variant=fast_variant).render_raw(np.eye(4), 1)
    b = ViewRenderer([(pv, pf, None, mat)], cam, spp=8, quality="production",
                     variant=fast_variant).render_raw(np.eye(4), 1)
    np.testing.assert_allclose(b.radiance.mean(), a.radiance.mean(), rtol=0.01)


def _fake_sequence(deforming: bool, variant: str, n: int = 3):
    """A Sequence look-alike: a box cavity, camera moving forward, optional rigid 'deformation' in z."""
    v, f, uv = box_cavity((50.0, 50.0, 120.0), 2)
    cfg = SceneConfig()
    cfg = dataclasses.replace(cfg, render=dataclasses.replace(cfg.render, spp=2, variant=variant),
                              material=dataclasses.replace(cfg.material, texture_px_per_mm=4.0))
    poses = np.repeat(np.eye(4)[None], n, 0)
    poses[:, 2, 3] = np.linspace(-30.0, -20.0, n)
    anat = SimpleNamespace(render_vertices=v, render_faces=f, render_uv=uv, uv_extent_mm=(60.0, 60.0), kind="box")
    seq = SimpleNamespace(config=cfg, camera=preset("naneye").resized(100), anatomy=anat, poses=poses,
                          times=np.arange(n) / 44.0, n_frames=n, deforming=deforming,
                          render_vertices_at=lambda i: v + np.array([0.0, 0.0, 2.0 * i]))
    return seq, trimesh.Trimesh(v, f, process=False)


def test_renderer_frame_order_does_not_matter(fast_variant):
    seq, _ = _fake_sequence(False, fast_variant)
    r = Renderer(seq)
    assert r.variant == fast_variant
    f2 = r.render(2)
    r.render(0)
    f2b = r.render(2)
    f2c = Renderer(seq).render(2)
    for x in (f2b, f2c):
        assert x.rgb.tobytes() == f2.rgb.tobytes() and x.depth_mm.tobytes() == f2.depth_mm.tobytes()
    assert f2.rgb.dtype == np.uint16 and f2.rgb.max() <= 1023 and f2.rgb.shape == (100, 100, 3)
    with pytest.raises(IndexError):
        r.render(3)


def test_renderer_updates_vertices_when_deforming(fast_variant):
    seq, mesh = _fake_sequence(True, fast_variant)
    r = Renderer(seq)
    for i in (2, 0, 1):
        fr = r.render(i)
        c = fr.depth_mm[50, 50]  # far wall at z = 60 + 2 i, camera at z = poses[i]
        assert c == pytest.approx(60.0 + 2.0 * i - seq.poses[i][2, 3], abs=1e-3)
        P = seq.camera.backproject(fr.depth_mm)[fr.depth_mm > 0] + seq.poses[i][:3, 3]
        moved = trimesh.Trimesh(seq.render_vertices_at(i), mesh.faces, process=False)
        _, dist, _ = trimesh.proximity.closest_point(moved, P[::7])
        assert dist.max() < DEPTH_ON_MESH_MM


def test_stomach_scene_frame(fast_variant):
    """The default stomach: GT depth on the mesh; enough SIFT features on the sensor image for matching."""
    from simgi.config import load_scene
    from simgi.sequence import Sequence

    # normal/ as the face normals (render.gt_normal = geometric): checked against the mesh's face normals
    # below; the shading normals have their own known answers (tests/test_render_shading.py)
    cfg = load_scene("scenes/stomach.toml", ["render.spp=4", "material.texture_px_per_mm=6.0",
                                             f"render.variant={fast_variant}", "render.gt_normal=geometric",
                                             # the view down the lumen this test's SIFT floor was set for: the
                                             # default near-wall view of frame 0 gives about 25 keypoints
                                             "trajectory.look=lumen", "lights.intensity=600"])
    seq = Sequence.from_config(cfg, frames=2)
    r = Renderer(seq)
    fr = r.render(1)
    hit = fr.depth_mm > 0
    assert hit.mean() > 0.99
    P = seq.camera.backproject(fr.depth_mm)[hit]
    T = seq.poses[1]
    step = max(1, hit.sum() // 4000)
    Pw = (P @ T[:3, :3].T + T[:3, 3])[::step]
    mesh = seq.mesh_at(1)
    _, dist, tri = trimesh.proximity.closest_point(mesh, Pw)
    assert dist.max() < DEPTH_ON_MESH_MM, dist.max()
    n_mesh = mesh.face_normals[tri] @ T[:3, :3]
    n_mesh *= -np.sign((n_mesh * P[::step]).sum(1))[:, None]
    ang = np.degrees(np.arccos(np.clip((fr.normals[hit][::step] * n_mesh).sum(1), -1, 1)))
    assert np.percentile(ang, 99) < NORMAL_DEG  # (pixels within 0.02 mm of an edge may pick its neighbour)
    # feature matching needs texture: SIFT on the (contrast-normalised) 8-bit sensor image
    g = cv2.cvtColor((fr.rgb >> 2).astype(np.uint8), cv2.COLOR_RGB2GRAY)
    g = cv2.normalize(g, None, 0, 255, cv2.NORM_MINMAX)
    kp = cv2.SIFT_create().detect(g, None)
    assert len(kp) >= 100, len(kp)


def test_lights_follow_the_camera(fast_variant):
    """Moving camera and LEDs together towards a wall by d changes the centre radiance as 1/z^2 (mu = 0)."""
    cam = dataclasses.replace(preset("naneye").resized(32), lights=Lights(((0.0, 0.0, 0.0),), 10.0, 0.0))
    v, f, _ = plane_mesh(30.0, 300.0)
    mat = Material(np.array([0.5] * 3), film=False)
    r = ViewRenderer([(v, f, None, mat)], cam, spp=1, variant=fast_variant)
    vals = []
    for z in (0.0, 10.0):
        T = np.eye(4)
        T[2, 3] = z
        rad = r.scene.render_radiance(T, 0, center=True)
        c = (cam.height - 1) // 2
        vals.append(rad[c, c, 0])
    np.testing.assert_allclose(vals[1] / vals[0], (30.0 / 20.0) ** 2, rtol=1e-3)


def _bilinear_repeat(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Mitsuba's bilinear bitmap lookup with repeat wrapping: u along columns, v along rows."""
    h, w = tex.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = uv[:, 1] * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    g = lambda yy, xx: tex[yy % h, xx % w]  # noqa: E731
    return ((1 - fy) * ((1 - fx) * g(y0, x0) + fx * g(y0, x0 + 1)) + fy * ((1 - fx) * g(y0 + 1, x0)
                                                                         + fx * g(y0 + 1, x0 + 1)))


def test_triplanar_albedo_known_answer_and_sticks_to_tissue(fast_variant):
    """A z-facing plane: albedo = the tile at (x, y) / tile + offset; moving mesh and camera together
    (a deformation that is a translation) leaves the albedo image unchanged."""
    from simgi.texture import mucosa_albedo

    tile = 16.0
    tex = mucosa_albedo((tile, tile), px_per_mm=8.0, rng=0)
    mat = Material(tex, film=False, triplanar_tile_mm=tile)
    cam = preset("naneye").resized(64)
    v, f, uv = plane_mesh(12.0, 40.0)
    r = ViewRenderer([(v, f, uv, mat)], cam, spp=1, variant=fast_variant)
    depth, _, alb, _, _ = r.scene.render_gt(np.eye(4))
    P = cam.backproject(depth).reshape(-1, 3)
    expect = _bilinear_repeat(tex, np.stack([P[:, 0] / tile + 0.71, P[:, 1] / tile + 0.23], 1))
    np.testing.assert_allclose(alb.reshape(-1, 3), expect, atol=2e-3)
    shift = np.array([3.0, -2.0, 1.0])
    r.scene.set_vertices(v + shift)
    T = np.eye(4)
    T[:3, 3] = shift
    alb2 = r.scene.render_gt(T)[2]
    np.testing.assert_allclose(alb2, alb, atol=2e-4)  # float32 barycentrics of the moved triangles


def test_scenes_of_two_variants_interleave(fast_variant):
    if fast_variant == "scalar_rgb":
        pytest.skip("needs scalar_rgb and a JIT variant")
    cam = preset("naneye").resized(32)
    v, f, uv = plane_mesh(20.0, 100.0)
    m = Material(np.array([0.5] * 3), film=False)
    a = ViewRenderer([(v, f, uv, m)], cam, spp=2, variant=fast_variant)
    b = ViewRenderer([(v, f, uv, m)], cam, spp=2, variant="scalar_rgb")
    ra, rb, ra2 = a.render_raw(np.eye(4)), b.render_raw(np.eye(4)), a.render_raw(np.eye(4))
    assert a.variant != b.variant
    np.testing.assert_allclose(ra.depth_mm, rb.depth_mm, atol=1e-4)
    assert ra.radiance.tobytes() == ra2.radiance.tobytes()
    np.testing.assert_allclose(ra.radiance.mean(), rb.radiance.mean(), rtol=0.02)


def test_frozen_frames_replay_bit_identical_to_traced_frames(fast_variant):
    """JIT variants freeze the two render passes (dr.freeze): after the first frames they are replayed, not
    re-traced, and every output equals the traced (unfrozen) render of the same pose and seed, bit for bit;
    the GT pass without mi.render equals the mi.render GT pass through the centre-only camera."""
    seq, mesh = _fake_sequence(False, fast_variant, n=6)
    sc = Renderer(seq).view.scene
    if sc._frozen is None:
        pytest.skip("no JIT variant")
    names = ("radiance", "specular", "depth_mm", "normals", "albedo", "direct")
    for i in range(6):
        a = sc.render(seq.poses[i], 10 + i)
        b = sc.render(seq.poses[i], 10 + i, frozen=False)
        for name in names:
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), (i, name)
    n_rec = sc._frozen.n_recordings
    for i in range(3):
        sc.render(seq.poses[i], 20 + i)
    assert sc._frozen.n_recordings == n_rec  # replayed
    assert a.depth_mm.max() > 0 and a.radiance.max() > 0
    # the direct GT arrays vs Mitsuba's film path (mi.render with the centre-only sensor)
    import mitsuba as mi

    sc._set_pose(seq.poses[5])
    img = np.array(mi.render(sc.scene, sensor=sc.gt_sensor, integrator=sc.gt_integrator, seed=0, spp=1), np.float32)
    for got, want in zip(sc.render_gt(seq.poses[5]), sc._gt_unpack(img), strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-6)  # normals normalised in float32 either side
