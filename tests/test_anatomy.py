"""Anatomy: procedural stomach, open patch, user mesh (known answers: topology, sizes, winding, files)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from simgi.anatomy import build_anatomy
from simgi.anatomy.centreline import read_polyline
from simgi.anatomy.usermesh import load_mesh_file
from simgi.config import AnatomyConfig
from simgi.rng import stream
from simgi.trajectory import WallQuery

#: Documented ranges of the default procedural stomach (module docstring of simgi.anatomy.stomach).
GREATER_CURVATURE_MM = (310.0, 370.0)
VOLUME_ML = (800.0, 1500.0)
SEEDS = range(5)


def stomach(**kw):
    cfg = AnatomyConfig(**kw)
    return build_anatomy(cfg, stream(cfg.seed, "anatomy"))


@pytest.fixture(scope="module")
def stomachs():
    return {s: stomach(seed=s) for s in SEEDS}


@pytest.fixture(scope="module")
def ct_path(shared_data):
    p = shared_data / "meshes" / "stomach_ct_mm.obj"
    if not p.is_file():
        pytest.skip("CT stomach mesh not available")
    return p


@pytest.mark.parametrize("seed", SEEDS)
def test_stomach_closed_inward_and_sized(stomachs, seed):
    a = stomachs[seed]
    m = a.mesh
    assert a.kind == "stomach" and a.closed
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume < 0  # inward normals: the divergence-theorem volume is negative
    # every face normal points towards the centreline point of its vertices (into the lumen)
    to_axis = a.vertex_axis_point[m.faces].mean(1) - m.triangles_center
    assert np.mean(np.einsum("ij,ij->i", m.face_normals, to_axis) > 0) > 0.99
    assert GREATER_CURVATURE_MM[0] <= a.info["greater_curvature_mm"] <= GREATER_CURVATURE_MM[1]
    assert VOLUME_ML[0] <= -m.volume / 1000 <= VOLUME_ML[1]
    assert a.info["greater_curvature_mm"] > a.length_mm + 100  # the outer side of the J is much longer
    assert 40_000 <= len(m.faces) <= 150_000
    # centreline length agrees with its polyline
    assert np.isclose(a.length_mm, np.linalg.norm(np.diff(a.centreline, axis=0), axis=1).sum(), rtol=1e-3)


def test_stomach_interior_points_are_inside(stomachs):
    """Independent of our winding: ray-parity containment and trimesh's own closest point."""
    a = stomachs[0]
    s = a.centreline_arclength
    mid = a.centreline[(s > 0.1 * s[-1]) & (s < 0.9 * s[-1])][::10]
    assert np.all(a.mesh.contains(mid))
    q, d, tri = trimesh.proximity.closest_point(a.mesh, mid)
    assert d.min() > 5.0
    # trimesh's area-weighted vertex normals (from our winding) at the nearest vertex face the point
    near = a.mesh.kdtree.query(mid)[1]
    assert np.all(np.einsum("ij,ij->i", mid - a.mesh.vertices[near], a.mesh.vertex_normals[near]) > 0)


@pytest.mark.parametrize("seed", [0, 3])
def test_stomach_no_self_intersection(stomachs, seed):
    """From points well inside the lumen the nearest wall always shows its front (inward) face.

    A fold or an arm of the J reaching into another would show its back face (negative signed distance
    by the exact point-to-triangle query) to some of these points.
    """
    a = stomachs[seed]
    rng = np.random.default_rng(seed)
    s = a.centreline_arclength
    keep = (s > 0.04 * s[-1]) & (s < 0.96 * s[-1])
    C = a.centreline[keep][::2]
    # points between the centreline and the wall: centre + f * (random rest vertex of that ring - centre)
    pts = []
    for c, si in zip(C, s[keep][::2], strict=True):
        verts = np.flatnonzero(np.abs(a.vertex_arclength - si) < 1e-9)
        v = a.mesh.vertices[rng.choice(verts, 4)]
        pts.append(c + rng.uniform(0.2, 0.7, (4, 1)) * (v - c))
    pts = np.concatenate(pts)
    d = WallQuery(a.mesh.faces, a.mesh.vertices).signed_distance(a.mesh.vertices, pts)
    assert d.min() > 0


def test_stomach_deterministic_and_seeded(stomachs):
    again = stomach(seed=0)
    assert np.array_equal(again.mesh.vertices, stomachs[0].mesh.vertices)
    assert np.array_equal(again.mesh.faces, stomachs[0].mesh.faces)
    assert np.array_equal(again.render_uv, stomachs[0].render_uv)
    v0, v1 = stomachs[0].mesh.vertices, stomachs[1].mesh.vertices
    assert v0.shape != v1.shape or not np.allclose(v0, v1)


def test_stomach_render_arrays(stomachs):
    a = stomachs[2]
    n = len(a.mesh.vertices)
    assert np.array_equal(a.render_to_mesh[a.render_faces], a.mesh.faces)  # same faces, same order
    assert np.array_equal(a.render_vertices, a.mesh.vertices[a.render_to_mesh])
    assert len(a.render_vertices) > n and set(np.unique(a.render_to_mesh)) == set(range(n))
    uv = a.render_uv
    assert uv.min() >= 0 and uv.max() <= 1
    span = uv[a.render_faces].max(1) - uv[a.render_faces].min(1)
    caps = np.any(a.render_to_mesh[a.render_faces] >= n - 2, axis=1)  # fans to the two cap centres
    assert span[~caps, 1].max() < 0.05  # no face jumps across the seam in v
    # u is the normalised arc length; v agrees with the watertight vertex UV except on the seam copies
    assert np.allclose(uv[:, 0] * a.length_mm, a.vertex_arclength[a.render_to_mesh])
    seam = uv[:, 1] == 1.0
    assert np.allclose(uv[~seam], a.vertex_uv[a.render_to_mesh][~seam])
    assert np.allclose(a.vertex_uv[a.render_to_mesh][seam, 1], 0.0)
    assert a.uv_extent_mm[0] == pytest.approx(a.length_mm)
    assert 2 * np.pi * 40 < a.uv_extent_mm[1] < 2 * np.pi * 90


def test_stomach_rugae_height_follows_distension():
    """Rugae protrude by about rugae_height_mm * (1 - 0.8 distension): compare with/without rugae."""
    for dist, expected in ((0.0, 3.0), (1.0, 0.6)):
        with_r = stomach(seed=3, distension=dist, relief_mm=0.0, rugae_height_mm=3.0, resolution_mm=3.0)
        without = stomach(seed=3, distension=dist, relief_mm=0.0, rugae_height_mm=0.0, resolution_mm=3.0)
        r1 = np.linalg.norm(with_r.mesh.vertices - with_r.vertex_axis_point, axis=1)
        r0 = np.linalg.norm(without.mesh.vertices - without.vertex_axis_point, axis=1)
        depth = r0 - r1
        assert depth.min() > -1e-9  # folds only protrude into the lumen
        assert 0.6 * expected <= depth.max() <= expected + 1e-9


def test_stomach_relief_scale():
    a = stomach(seed=1, relief_mm=1.0, rugae_height_mm=0.0, resolution_mm=3.0)
    b = stomach(seed=1, relief_mm=0.0, rugae_height_mm=0.0, resolution_mm=3.0)
    dr = np.linalg.norm(a.mesh.vertices - a.vertex_axis_point, axis=1) - np.linalg.norm(
        b.mesh.vertices - b.vertex_axis_point, axis=1)
    assert np.abs(dr).max() <= 0.5 + 1e-9  # relief in [-0.5, 0.5] * relief_mm
    assert dr.std() > 0.1


def test_resolution_controls_face_count():
    coarse = stomach(seed=0, resolution_mm=3.0)
    assert coarse.mesh.is_watertight
    edges = coarse.mesh.edges_unique_length
    assert 1.5 < np.median(edges) < 4.5


# ---- open patch --------------------------------------------------------------------------------------

def test_open_patch():
    cfg = AnatomyConfig(kind="open", patch_size_mm=(60.0, 40.0), resolution_mm=1.0, distension=0.0,
                        rugae_height_mm=2.0, relief_mm=0.0)
    a = build_anatomy(cfg, stream(0, "anatomy"))
    m = a.mesh
    assert a.kind == "open" and not a.closed and not m.is_watertight
    assert np.all(m.face_normals[:, 2] > 0)  # towards the camera side (+z)
    assert np.allclose(m.bounds[:, :2], [[-30, -20], [30, 20]])
    assert len(m.vertices) == 61 * 41
    assert 0.0 <= m.vertices[:, 2].min() and 1.2 <= m.vertices[:, 2].max() <= 2.0 + 1e-9
    assert np.allclose(a.render_uv.min(0), 0) and np.allclose(a.render_uv.max(0), 1)
    assert a.uv_extent_mm == (60.0, 40.0)
    assert np.array_equal(a.render_to_mesh[a.render_faces], m.faces)
    flat = build_anatomy(dataclasses.replace(cfg, distension=1.0), stream(0, "anatomy"))
    assert flat.mesh.vertices[:, 2].max() <= 0.4 + 1e-9  # 2 mm * (1 - 0.8) = 0.4 mm


# ---- user mesh ---------------------------------------------------------------------------------------

def test_user_mesh_ct(ct_path):
    a = build_anatomy(AnatomyConfig(kind="mesh", path=str(ct_path)))
    m = a.mesh
    raw = trimesh.load(ct_path, force="mesh")
    assert raw.volume > 0  # the file is outward ...
    assert m.volume == pytest.approx(-raw.volume)  # ... and we flipped it inward
    assert m.is_watertight and m.is_winding_consistent
    assert 100 < a.length_mm < 300
    inner = a.centreline[len(a.centreline) // 10: -len(a.centreline) // 10: 8]
    assert np.all(m.contains(inner))
    # the medial path keeps off the wall
    _, d, _ = trimesh.proximity.closest_point(m, inner)
    assert np.median(d) > 8.0
    assert np.array_equal(a.render_to_mesh[a.render_faces], m.faces)
    span = a.render_uv[a.render_faces].max(1) - a.render_uv[a.render_faces].min(1)
    assert np.percentile(span[:, 1], 99) < 0.2  # only faces at the centreline's two ends span widely
    assert np.mean(span[:, 1] > 0.25) < 0.005


def test_user_mesh_inward_file_kept_inward(ct_path, tmp_path):
    m = trimesh.load(ct_path, force="mesh")
    m.invert()
    p = tmp_path / "inward.ply"
    m.export(p)
    assert load_mesh_file(str(p)).volume < 0


def test_user_mesh_centreline_file(ct_path, tmp_path):
    auto = build_anatomy(AnatomyConfig(kind="mesh", path=str(ct_path)))
    p = tmp_path / "cl.txt"
    pts = auto.centreline[::4]
    p.write_text("# x y z\n" + "\n".join(" ".join(repr(float(c)) for c in r) for r in pts) + "\n")
    a = build_anatomy(AnatomyConfig(kind="mesh", path=str(ct_path), centreline_path=str(p)))
    assert np.allclose(a.centreline[0], pts[0]) and np.allclose(a.centreline[-1], pts[-1])
    assert a.info["centreline_source"] == str(p)
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n4 5\n")
    with pytest.raises(ValueError, match=r"bad.txt:2"):
        read_polyline(str(bad))
    with pytest.raises(ValueError, match="not found"):
        read_polyline(str(tmp_path / "none.txt"))


def test_user_mesh_errors(ct_path, tmp_path):
    with pytest.raises(ValueError, match="not found"):
        load_mesh_file(str(tmp_path / "missing.obj"))
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00\x01 not a mesh at all" * 3)
    with pytest.raises(ValueError, match="garbage.stl"):
        load_mesh_file(str(garbage))
    m = trimesh.load(ct_path, force="mesh")
    holed = trimesh.Trimesh(m.vertices, m.faces[10:], process=False)
    p = tmp_path / "holed.ply"
    holed.export(p)
    with pytest.raises(ValueError, match="not watertight"):
        load_mesh_file(str(p))
    # a flat, doubly-covered square: closed but encloses nothing
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [0, 2, 1], [0, 3, 2]])
    flat = tmp_path / "flat.obj"
    trimesh.Trimesh(v, f, process=False).export(flat)
    with pytest.raises(ValueError, match="flat.obj"):
        load_mesh_file(str(flat))
    with pytest.raises(ValueError, match="anatomy.path"):
        build_anatomy(AnatomyConfig(kind="mesh", path=""))


def test_estimated_centreline_of_a_bent_tube(tmp_path):
    """Known answer: a closed quarter-torus tube (STL, so vertices must be merged) has its centreline on the
    torus' core circle (radius 60 mm); the estimate lies on it within a voxel or two away from the caps."""
    from simgi.anatomy import tube_faces

    R, r, n_rings, n_around = 60.0, 12.0, 60, 48
    phi = np.linspace(0, np.pi / 2, n_rings)
    th = 2 * np.pi * np.arange(n_around) / n_around
    core = np.stack([R * np.cos(phi), R * np.sin(phi), np.zeros_like(phi)], 1)
    radial = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], 1)
    ring = (core[:, None] + r * (np.cos(th)[None, :, None] * radial[:, None] + np.sin(th)[None, :, None]
                                 * np.array([0.0, 0.0, 1.0])))
    v = np.concatenate([ring.reshape(-1, 3), core[:1], core[-1:]])
    mesh = trimesh.Trimesh(v, tube_faces(n_rings, n_around), process=False)
    p = tmp_path / "tube.stl"
    mesh.export(p)
    a = build_anatomy(AnatomyConfig(kind="mesh", path=str(p), resolution_mm=1.0))
    assert a.mesh.is_watertight and a.mesh.volume < 0
    assert a.mesh.volume == pytest.approx(-np.pi * r * r * R * np.pi / 2, rel=0.02)
    c = a.centreline
    rad = np.hypot(c[:, 0], c[:, 1])
    ang = np.arctan2(c[:, 1], c[:, 0])
    mid = (ang > 0.25) & (ang < np.pi / 2 - 0.25)
    assert np.abs(rad[mid] - R).max() < 1.2 and np.abs(c[mid, 2]).max() < 1.2  # measured 0.63, 0.16 mm
    # it spans the tube from end to end (short of the caps by about the tube radius)
    assert a.length_mm == pytest.approx(R * np.pi / 2, abs=2.5 * r)
