"""Shading normals: interpolated vertex normals and the triplanar bump map, with exact labels.

The ground truth ``normals`` hold the normal the renderer shaded with (``gt_normal = "shading"``) or the
face normal (``"geometric"``); depth stays on the mesh either way.
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from simgi.anatomy.normals import VertexNormals, rest_normals
from simgi.camera import preset
from simgi.material import Material
from simgi.mitsuba import available_variants
from simgi.presets import STOMACH_FORMER_LOOK as FORMER_LOOK
from simgi.render import ViewRenderer, plane_mesh, sphere_cavity
from tests.test_render_geometry import check_geometry, look_at
from tests.tolerances import (
    BUMP_NORMAL_DEG,
    DEPTH_ON_MESH_MM,
    FACET_PAIR_SHARE_FLAT_MIN,
    FACET_PAIR_SHARE_MAX,
    FACET_SAME_NORMAL_DEG,
    NORMAL_DEG,
    RADIOMETRY_RTOL,
    SMOOTH_SPHERE_NORMAL_DEG,
)

VARIANTS = [v for v in ("scalar_rgb", "llvm_ad_rgb") if v in available_variants()]
JIT = VARIANTS[-1:]


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))


def test_vertex_normals_match_rest_normals_and_trimesh():
    """VertexNormals (grouping computed once) = rest_normals, and radial on an icosphere's vertices."""
    s = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    v, f = np.asarray(s.vertices), np.asarray(s.faces)
    vn = VertexNormals(v, f)
    np.testing.assert_allclose(vn(v), rest_normals(v, f), atol=1e-6)
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)  # icosphere winding: outward
    assert _angles_deg(vn(v), radial).max() < NORMAL_DEG  # area weighting on unequal faces: up to 0.7 deg
    # moved vertices: the same grouping, normals of the new positions (a scaled-in-x ellipsoid)
    w = v * [2.0, 1.0, 1.0]
    np.testing.assert_allclose(vn(w), rest_normals(w, f), atol=1e-6)


def test_vertex_normals_shared_across_seams():
    """Seam-duplicated vertices (same position, different index) get one normal: no shading crease."""
    v, f, _ = plane_mesh(10.0, 5.0)
    # two quads side by side whose shared edge is duplicated, the second folded up by 30 deg
    a = np.radians(30.0)
    v2 = np.array([[5, -5, 10], [5 + 10 * np.cos(a), -5, 10 - 10 * np.sin(a)],
                   [5 + 10 * np.cos(a), 5, 10 - 10 * np.sin(a)], [5, 5, 10]], float)
    V = np.concatenate([v, v2])
    F = np.concatenate([f, f + 4])
    n = VertexNormals(V, F)(V)
    np.testing.assert_allclose(n[1], n[4], atol=1e-7)  # (5, -5, 10) appears as vertex 1 and 4
    np.testing.assert_allclose(n[2], n[7], atol=1e-7)
    assert _angles_deg(n[1], n[0]) > 5  # and it differs from the flat neighbour's


@pytest.mark.parametrize("variant", JIT)
def test_smooth_sphere_normals_follow_the_analytic_normal(variant):
    """A coarse icosphere seen from inside: the interpolated shading normal is the analytic sphere normal to
    SMOOTH_SPHERE_NORMAL_DEG, far closer than the face normal; depth stays on the (polygonal) mesh."""
    R = 30.0
    v, f, uv = sphere_cavity(R, 2)
    mesh = trimesh.Trimesh(v, f, process=False)
    cam = preset("naneye").resized(120)
    T = look_at(np.array([3.0, 4.0, -10.0]), np.array([-10.0, 0.0, 30.0]), up=(0.0, 1.0, 0.0))
    mat = Material(np.array([0.6] * 3), film=False, shading="smooth")
    out = {}
    for gt in ("shading", "geometric"):
        r = ViewRenderer([(v, f, uv, mat)], cam, spp=1, variant=variant, gt_normal=gt)
        depth, normals = r.scene.render_gt(T)[:2]
        out[gt] = (depth, normals)
    d_s, n_s = out["shading"]
    d_g, n_g = out["geometric"]
    np.testing.assert_array_equal(d_s, d_g)  # the same geometry
    hit = d_s > 0
    P = cam.backproject(d_s)[hit]
    Pw = P @ T[:3, :3].T + T[:3, 3]
    n_true = -(Pw / np.linalg.norm(Pw, axis=1, keepdims=True)) @ T[:3, :3]  # inward radial, camera frame
    err_s = _angles_deg(n_s[hit], n_true)
    err_g = _angles_deg(n_g[hit], n_true)
    assert np.percentile(err_s, 99) < SMOOTH_SPHERE_NORMAL_DEG, np.percentile(err_s, 99)
    assert np.median(err_g) > 5 * np.median(err_s), (np.median(err_g), np.median(err_s))

    class Out:
        depth_mm, normals = d_g, n_g

    check_geometry(mesh, Out, cam, T)  # geometric option: the face normals, depth on the mesh


@pytest.mark.parametrize("variant", VARIANTS)
def test_smooth_plane_radiance_equals_flat(variant):
    """On a plane the vertex normals are the face normal: smooth shading changes nothing (radiance, GT)."""
    v, f, uv = plane_mesh(20.0, 60.0, 25.0)
    cam = preset("naneye").resized(48)
    res = {}
    for shading in ("flat", "smooth"):
        mat = Material(np.array([0.6, 0.4, 0.3]), film=True, shading=shading)
        r = ViewRenderer([(v, f, uv, mat)], cam, spp=4, variant=variant, all_lights=True)
        res[shading] = r.render_raw(np.eye(4), seed=3)
    a, b = res["flat"], res["smooth"]
    np.testing.assert_allclose(b.radiance, a.radiance, rtol=RADIOMETRY_RTOL * 0.05, atol=1e-7)
    np.testing.assert_allclose(b.normals, a.normals, atol=1e-6)
    np.testing.assert_array_equal(b.depth_mm, a.depth_mm)


def _bilinear_wrap(tile: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a periodic tile (rows = v, cols = u), texel centres at (i + 0.5) / n."""
    rows, cols = tile.shape[:2]
    x = u * cols - 0.5
    y = v * rows - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    t = lambda yy, xx: tile[yy % rows, xx % cols]  # noqa: E731
    return ((1 - fy) * ((1 - fx) * t(y0, x0) + fx * t(y0, x0 + 1))
            + fy * ((1 - fx) * t(y0 + 1, x0) + fx * t(y0 + 1, x0 + 1)))


@pytest.mark.parametrize("variant", JIT)
def test_bump_map_normal_known_answer(variant):
    """A plane z = 20 mm with a bump tile: the GT normal is normalize(n - a (dh/dx, dh/dy, 0)) with the slopes
    looked up (bilinear, periodic) where the z projection of the triplanar map puts each hit point, flipped
    towards the camera; depth is unchanged and the geometric option gives the face normal."""
    from simgi.texture import relief_tile

    tile_mm, amp = 16.0, 0.3
    bump = relief_tile(tile_mm, cell_mm=2.5, px_per_mm=8.0, rng=5)
    v, f, uv = plane_mesh(20.0, 40.0)
    cam = preset("naneye").resized(64)
    mat = Material(np.array([0.6] * 3), film=True, shading="smooth", bump=bump, bump_mm=amp,
                           triplanar_tile_mm=tile_mm)
    r = ViewRenderer([(v, f, uv, mat)], cam, spp=1, variant=variant)
    depth, normals = r.scene.render_gt(np.eye(4))[:2]
    hit = depth > 0
    assert hit.all()
    P = cam.backproject(depth)[hit]
    assert np.abs(P[:, 2] - 20.0).max() < DEPTH_ON_MESH_MM
    ou, ov = 0.71, 0.23  # the z projection's tile offset (SimgiTriplanar._OFFSETS[2])
    g = _bilinear_wrap(bump, P[:, 0] / tile_mm + ou, P[:, 1] / tile_mm + ov)
    n = np.stack([-amp * g[:, 0], -amp * g[:, 1], np.ones(len(P))], 1)  # plane normal +z (winding)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    n = -n  # towards the camera
    err = _angles_deg(normals[hit], n)
    tilt = _angles_deg(normals[hit], np.array([0.0, 0.0, -1.0]))
    assert np.percentile(tilt, 90) > 5.0  # the bump map does tilt the normals ...
    assert err.max() < BUMP_NORMAL_DEG, err.max()  # ... exactly as documented
    rg = ViewRenderer([(v, f, uv, mat)], cam, spp=1, variant=variant, gt_normal="geometric")
    dg, ng = rg.scene.render_gt(np.eye(4))[:2]
    np.testing.assert_array_equal(dg, depth)
    assert _angles_deg(ng[hit], np.array([0.0, 0.0, -1.0])).max() < NORMAL_DEG


def _same_normal_share(normals: np.ndarray, mask: np.ndarray) -> tuple[float, int]:
    """Share of 4-neighbour pixel pairs, both inside ``mask``, whose normals agree within FACET_SAME_NORMAL_DEG."""
    pairs = []
    for a, b, ma, mb in ((normals[:, 1:], normals[:, :-1], mask[:, 1:], mask[:, :-1]),
                         (normals[1:], normals[:-1], mask[1:], mask[:-1])):
        both = ma & mb
        pairs.append(_angles_deg(a[both], b[both]))
    ang = np.concatenate(pairs)
    return float(np.mean(ang < FACET_SAME_NORMAL_DEG)), int(ang.size)


@pytest.mark.parametrize("variant", JIT)
def test_specular_masks_are_not_made_of_facets(variant):
    """The stomach's lumen view (NanEye, the specular test frame's seeds and former look,
    simgi.presets.STOMACH_FORMER_LOOK: 2 % of the frame specular, where the default near-wall look's compact
    highlights hold 0.5 %): inside the
    ground-truth specular mask, neighbouring pixels of a flat-shaded render share one normal (the mask is a
    set of whole facets, the parallel bars of the earlier look); with the default smooth normals and bump map
    they (almost) never do, so a highlight follows the smooth surface, not the triangles."""
    from simgi.config import load_scene
    from simgi.render import Renderer
    from simgi.sequence import Sequence

    share = {}
    for look in (["material.shading=flat", "material.bump_mm=0"], []):
        cfg = load_scene("scenes/stomach.toml", ["render.spp=4", "seed=7", "anatomy.seed=5",
                                                 "peristalsis.enabled=false", f"render.variant={variant}",
                                                 *FORMER_LOOK, *look])
        fr = Renderer(Sequence.from_config(cfg, frames=1)).render(0)
        assert fr.specular.mean() > 0.01  # highlights to judge
        share["flat" if look else "default"], n = _same_normal_share(fr.normals, fr.specular)
        assert n > 1000
    assert share["flat"] >= FACET_PAIR_SHARE_FLAT_MIN, share  # the measure sees facets where there are some
    print("same-normal share inside the mask", share)
    assert share["default"] <= FACET_PAIR_SHARE_MAX, share
