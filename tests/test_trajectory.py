"""Capsule trajectories: clearance at every frame (rest and deformed mesh), speed, orientation, serpentine."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from simgi.camera import camera_from_config
from simgi.config import load_scene
from simgi.sequence import Sequence
from simgi.trajectory import WallQuery, camera_footprint, path_parameter, serpentine_path
from tests.tolerances import TRAJECTORY_SPEED_RTOL

COARSE = ["anatomy.resolution_mm=3.0"]


def seq_of(*overrides, scene="scenes/stomach.toml", frames=None):
    return Sequence.from_config(load_scene(scene, [*COARSE, *overrides]), frames=frames)


@pytest.fixture(scope="module")
def rest_seq():
    return seq_of("peristalsis.enabled=false")


def test_clearance_rest_mesh_trimesh_reference(rest_seq):
    """Checked with trimesh's own closest-point query and ray-parity containment (independent of ours)."""
    seq = rest_seq
    pos = seq.poses[:, :3, 3]
    assert seq.n_frames == 44
    _, d, _ = trimesh.proximity.closest_point(seq.anatomy.mesh, pos)
    assert d.min() >= seq.config.trajectory.clearance_mm
    assert np.all(seq.anatomy.mesh.contains(pos))
    ours = WallQuery(seq.anatomy.mesh.faces, seq.anatomy.mesh.vertices).signed_distance(seq.anatomy.mesh.vertices, pos)
    assert np.allclose(ours, d, atol=1e-9)  # same distances, and positive = inside


def test_clearance_with_strong_peristalsis_and_wander():
    """Large wander in a strongly contracting antrum: the path is pulled in and every frame keeps clearance."""
    seq = seq_of("peristalsis.enabled=true", "peristalsis.amplitude=0.5", "peristalsis.jitter=0",
                 "trajectory.start=0.75", "trajectory.jitter_mm=12", "trajectory.clearance_mm=4",
                 "trajectory.duration_s=1.0")
    assert seq.deforming
    pos = seq.poses[:, :3, 3]
    wall = WallQuery(seq.anatomy.mesh.faces, seq.anatomy.mesh.vertices)
    d = np.array([wall.signed_distance(seq.vertices_at(i), pos[i:i + 1])[0] for i in range(seq.n_frames)])
    assert d.min() >= 4.0
    for i in (0, seq.n_frames // 2, seq.n_frames - 1):  # trimesh reference on the deformed mesh
        m = seq.mesh_at(i)
        _, dt, _ = trimesh.proximity.closest_point(m, pos[i:i + 1])
        assert dt[0] >= 4.0 and m.contains(pos[i:i + 1])[0]
        assert dt[0] == pytest.approx(d[i], abs=1e-9)
    # the wall really moved near the camera, and the wander was not simply switched off
    assert np.abs(seq.displacement_at(seq.n_frames - 1)).max() > 5.0
    foot = cKDTree(seq.anatomy.centreline).query(pos)[0]
    assert foot.max() > 1.0


def test_impossible_clearance_is_a_user_error():
    with pytest.raises(ValueError, match="clearance_mm"):
        seq_of("peristalsis.enabled=false", "trajectory.clearance_mm=49", "trajectory.jitter_mm=5", frames=3)


def test_speed_and_lumen_orientation():
    seq = seq_of("peristalsis.enabled=false", "trajectory.jitter_mm=0", "trajectory.tumble_deg_s=0",
                 "trajectory.speed_mm_s=8", "trajectory.look=lumen")
    pos = seq.poses[:, :3, 3]
    v = np.linalg.norm(np.diff(pos, axis=0), axis=1) * seq.fps
    assert np.allclose(v, 8.0, rtol=TRAJECTORY_SPEED_RTOL)
    C = seq.anatomy.centreline
    _, k = cKDTree(C).query(pos)
    tang = np.gradient(C, axis=0)[k]
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    R = seq.poses[:, :3, :3]
    assert np.einsum("ij,ij->i", R[:, :, 2], tang).min() > 0.999
    assert np.allclose(np.linalg.det(R), 1.0) and np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-12)


def test_wall_look_and_tumble_rate():
    seq = seq_of("peristalsis.enabled=false", "trajectory.look=wall", "trajectory.tumble_deg_s=0",
                 "trajectory.jitter_mm=0", frames=20)
    C = seq.anatomy.centreline
    _, k = cKDTree(C).query(seq.poses[:, :3, 3])
    tang = np.gradient(C, axis=0)[k]
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    assert np.abs(np.einsum("ij,ij->i", seq.poses[:, :3, 2], tang)).max() < 0.02
    tum = seq_of("peristalsis.enabled=false", "trajectory.tumble_deg_s=30", "trajectory.jitter_mm=0")
    R = tum.poses[:, :3, :3]
    rel = Rotation.from_matrix(np.einsum("nji,njk->nik", R[:-1], R[1:]))  # R_i^T R_{i+1}
    rate = np.degrees(rel.magnitude()) * tum.fps
    base = seq_of("peristalsis.enabled=false", "trajectory.tumble_deg_s=0", "trajectory.jitter_mm=0")
    base_rate = np.degrees(Rotation.from_matrix(np.einsum("nji,njk->nik", base.poses[:-1, :3, :3],
                                                          base.poses[1:, :3, :3])).magnitude()) * base.fps
    assert rate.max() <= 30.0 + base_rate.max() + 1e-6  # tumbling adds at most its peak rate
    assert rate.max() > 5.0


def test_positions_are_smooth(rest_seq):
    """C2 in practice: acceleration small and changing slowly between frames (finite differences)."""
    p = rest_seq.poses[:, :3, 3]
    fps = rest_seq.fps
    acc = np.diff(p, 2, axis=0) * fps ** 2
    jerk = np.diff(p, 3, axis=0) * fps ** 3
    assert np.linalg.norm(acc, axis=1).max() < 20.0  # mm/s^2
    assert np.linalg.norm(jerk, axis=1).max() < 50.0  # mm/s^3


def test_path_parameter_ping_pong():
    t = np.linspace(0, 10, 1001)
    s = path_parameter(t, 5.0, 0.0, 10.0, 4.0)
    assert s.min() >= 0.0 - 1e-12 and s.max() <= 10.0 + 1e-12 and s[0] == pytest.approx(5.0)
    assert np.abs(np.diff(s)).max() / (t[1] - t[0]) <= 4.0 * np.pi / 2 + 1e-6
    lin = path_parameter(t, 1.0, 0.0, 100.0, 4.0)
    assert np.allclose(lin, 1.0 + 4.0 * t)


# ---- open patch --------------------------------------------------------------------------------------

def test_serpentine_geometry():
    fp = (40.0, 40.0)
    poly = serpentine_path((120.0, 80.0), fp, 0.6)
    ys = np.unique(np.round(poly[:, 1], 6))
    rows = [y for y in ys if np.sum(np.isclose(poly[:, 1], y)) > 20]
    spacing = np.diff(rows)
    assert len(rows) >= 3 and spacing.max() <= (1 - 0.6) * fp[1] + 1e-9
    assert np.abs(poly[:, 0]).max() <= 60.0 and np.abs(poly[:, 1]).max() <= 40.0
    step = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    assert step.max() < 1.0  # continuous


def test_open_trajectory():
    seq = seq_of("trajectory.jitter_mm=0", "trajectory.speed_mm_s=30", scene="scenes/open_stomach.toml")
    cfg = seq.config
    assert seq.anatomy.kind == "open" and seq.n_frames == round(cfg.trajectory.duration_s * seq.fps)
    pos = seq.poses[:, :3, 3]
    assert np.allclose(pos[:, 2], cfg.trajectory.working_distance_mm)
    assert np.allclose(seq.poses[:, :3, 2], [0, 0, -1])  # looking down at the wall
    _, d, _ = trimesh.proximity.closest_point(seq.anatomy.mesh, pos)
    assert d.min() >= cfg.trajectory.clearance_mm
    cam = camera_from_config(cfg)
    poly = serpentine_path(cfg.anatomy.patch_size_mm, camera_footprint(cam, cfg.trajectory.working_distance_mm),
                           cfg.trajectory.overlap)
    off, _ = cKDTree(poly).query(pos[:, :2])
    assert off.max() < 0.5  # on the serpentine
    v = np.linalg.norm(np.diff(pos, axis=0), axis=1) * seq.fps
    assert np.median(v) == pytest.approx(30.0, rel=0.03)
    # it leaves the first row within the sequence (2 s at 30 mm/s is longer than a row)
    assert np.ptp(pos[:, 1]) > 5.0


def test_mixed_look_swings_between_lumen_and_wall():
    """look = mixed: the axis-to-tangent angle stays in look_angle_deg and covers it over one period; the
    camera lies near the wall (wall_distance_mm, from the smoothed reach) and keeps the clearance."""
    seq = seq_of("peristalsis.enabled=false", "trajectory.look=mixed", "trajectory.tumble_deg_s=0",
                 "trajectory.jitter_mm=0", "trajectory.look_period_s=1.0", "trajectory.look_angle_deg=[5.0, 70.0]",
                 "trajectory.wall_distance_mm=10.0")
    C = seq.anatomy.centreline
    pos = seq.poses[:, :3, 3]
    _, k = cKDTree(C).query(pos)
    tang = np.gradient(C, axis=0)[k]
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", seq.poses[:, :3, 2], tang), -1, 1)))
    # the nearest centreline sample's tangent is not the path's exactly (the camera is off the centreline)
    assert ang.min() > 5.0 - 3.0 and ang.max() < 70.0 + 3.0
    assert ang.min() < 12.0 and ang.max() > 63.0  # one period of 44 frames covers the range
    _, d, _ = trimesh.proximity.closest_point(seq.anatomy.mesh, pos)
    assert d.min() >= seq.config.trajectory.clearance_mm
    assert np.median(d) < 12.0  # near the wall (10 mm along the offset direction; the closest point is nearer)
    assert np.linalg.norm(pos - C[k], axis=1).min() > 10.0  # far off the centreline of a ~50 mm lumen


def test_wall_reach_is_the_first_hit_of_the_ray():
    """Rays from inside an icosphere cavity (inward normals): the reach is the exact ray-triangle distance to
    the first face hit (trimesh's intersector), within the sphere tracing's tolerance; an origin outside gets 0."""
    from simgi.trajectory import REACH_TOL_MM, _wall_reach

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    faces = sphere.faces[:, ::-1]  # normals towards the inside: the lumen side is positive
    wall = WallQuery(faces, sphere.vertices)
    rng = np.random.default_rng(4)
    origins = rng.uniform(-12, 12, (40, 3))
    dirs = rng.normal(size=(40, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    reach = _wall_reach(wall, sphere.vertices, origins, dirs)
    hit, ray, _ = sphere.ray.intersects_location(origins, dirs, multiple_hits=False)
    exact = np.full(40, np.nan)
    exact[ray] = np.linalg.norm(hit - origins[ray], axis=1)
    assert np.isfinite(exact).all()
    np.testing.assert_allclose(reach, exact, atol=2 * REACH_TOL_MM)
    assert _wall_reach(wall, sphere.vertices, np.array([[0.0, 0.0, 45.0]]), np.array([[0.0, 0.0, 1.0]]))[0] == 0.0
