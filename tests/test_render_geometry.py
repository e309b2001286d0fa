"""Ground-truth geometry: back-projected depth lies on the mesh, normals are the mesh's face normals."""

from __future__ import annotations

import numpy as np
import trimesh

from simgi.camera import preset
from simgi.material import Material
from simgi.render import ViewRenderer, box_cavity, plane_mesh, sphere_cavity
from tests.tolerances import DEPTH_ON_MESH_MM, NORMAL_DEG


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """T_wc of an OpenCV camera at ``eye`` looking at ``target`` (y down)."""
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], 1)
    T[:3, 3] = eye
    return T


class GT:
    def __init__(self, scene, T):
        self.depth_mm, self.normals, self.albedo = scene.render_gt(T)[:3]




def check_geometry(mesh: trimesh.Trimesh, out, cam, T_wc):
    hit = out.depth_mm > 0
    P = cam.backproject(out.depth_mm)[hit]
    n_cam = out.normals[hit]
    if len(P) > 20000:  # closest-point queries are slow: a fixed random subset of the pixels
        keep = np.random.default_rng(0).choice(len(P), 20000, replace=False)
        P, n_cam = P[keep], n_cam[keep]
    Pw = P @ T_wc[:3, :3].T + T_wc[:3, 3]
    _, dist, tri = trimesh.proximity.closest_point(mesh, Pw)
    assert dist.max() < DEPTH_ON_MESH_MM, dist.max()
    np.testing.assert_allclose(np.linalg.norm(n_cam, axis=1), 1.0, atol=1e-5)
    n_mesh = mesh.face_normals[tri] @ T_wc[:3, :3]  # world -> camera
    n_mesh *= -np.sign((n_mesh * P).sum(1))[:, None]  # towards the camera
    ang = np.degrees(np.arccos(np.clip((n_cam * n_mesh).sum(1), -1, 1)))
    # pixels within DEPTH_ON_MESH_MM of an edge may pick the neighbouring face: compare only unambiguous ones
    assert np.percentile(ang, 99) < NORMAL_DEG, np.percentile(ang, 99)
    assert ((n_cam * P).sum(1) < 0).all()  # facing the camera
    assert (out.normals[~hit] == 0).all() and (out.depth_mm[~hit] == 0).all()
    return hit


def test_box_cavity_depth_on_mesh(variant):
    v, f, uv = box_cavity((60.0, 50.0, 80.0), 2)
    mesh = trimesh.Trimesh(v, f, process=False)
    cam = preset("naneye").resized(80 if variant == "scalar_rgb" else 250)
    T = look_at(np.array([5.0, -7.0, -20.0]), np.array([20.0, 10.0, 40.0]))
    mat = Material(np.array([0.5, 0.3, 0.3]), film=True)
    r = ViewRenderer([(v, f, uv, mat)], cam, spp=1, variant=variant)
    out = GT(r.scene, T)
    hit = check_geometry(mesh, out, cam, T)
    assert hit.all()  # closed cavity: every pixel sees a wall
    np.testing.assert_allclose(out.albedo[hit], np.broadcast_to([0.5, 0.3, 0.3], (hit.sum(), 3)), atol=1e-6)


def test_sphere_cavity_depth_and_normals(fast_variant):
    variant = fast_variant
    R = 30.0
    v, f, uv = sphere_cavity(R, 4)
    mesh = trimesh.Trimesh(v, f, process=False)
    cam = preset("voyager")
    T = look_at(np.array([3.0, 4.0, -10.0]), np.array([-10.0, 0.0, 30.0]), up=(0.0, 1.0, 0.0))
    r = ViewRenderer([(v, f, uv, Material(np.array([0.6] * 3), film=False))], cam, spp=1, variant=variant)
    out = GT(r.scene, T)
    hit = check_geometry(mesh, out, cam, T)
    # points lie on the (polygonal) sphere: between the inscribed and circumscribed radius
    Pw = cam.backproject(out.depth_mm)[hit] @ T[:3, :3].T + T[:3, 3]
    rr = np.linalg.norm(Pw, axis=1)
    assert rr.max() <= R + 1e-3 and rr.min() > R * 0.995


def test_partial_view_has_empty_pixels(variant):
    """A plane covering part of the view: pixels without surface have depth 0 and normal 0."""
    v, f, _ = plane_mesh(20.0, 5.0, 35.0)
    cam = preset("naneye")
    cam = cam.__class__(**{**cam.__dict__, "width": 64, "height": 64,
                           "K": ((30.0, 0, 31.5), (0, 30.0, 31.5), (0, 0, 1))})
    r = ViewRenderer([(v, f, None, Material(np.array([0.5] * 3), film=False))], cam, spp=1, variant=variant)
    out = GT(r.scene, np.eye(4))
    hit = check_geometry(trimesh.Trimesh(v, f, process=False), out, cam, np.eye(4))
    assert 0 < hit.sum() < hit.size
    a = np.radians(35.0)
    np.testing.assert_allclose(out.normals[hit], np.broadcast_to([0, np.sin(a), -np.cos(a)], (hit.sum(), 3)),
                               atol=1e-5)
