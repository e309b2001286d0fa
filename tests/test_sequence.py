"""simgi.sequence.Sequence: the contract the renderer and the dataset writer use."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from simgi.camera import camera_from_config
from simgi.config import load_scene
from simgi.errors import ConfigError
from simgi.peristalsis import deform
from simgi.sequence import Sequence, frame_count

COARSE = ["anatomy.resolution_mm=3.0"]


@pytest.fixture(scope="module")
def wavy():
    cfg = load_scene("scenes/stomach.toml", [*COARSE, "peristalsis.amplitude=0.4", "trajectory.duration_s=0.25"])
    return Sequence.from_config(cfg)


def test_shape_of_the_contract(wavy):
    seq = wavy
    cam = camera_from_config(seq.config)
    assert seq.camera == cam and seq.fps == cam.fps == 44.0
    assert seq.n_frames == round(0.25 * 44) == 11
    assert np.array_equal(seq.times, np.arange(11) / 44.0)
    assert seq.poses.shape == (11, 4, 4) and np.allclose(seq.poses[:, 3], [0, 0, 0, 1])
    assert seq.wave is not None and seq.deforming
    a = seq.anatomy
    for name in ("kind", "mesh", "centreline", "centreline_arclength", "vertex_arclength", "render_vertices",
                 "render_faces", "render_uv", "render_to_mesh", "uv_extent_mm"):
        assert hasattr(a, name)
    n, m = len(a.mesh.vertices), len(a.render_vertices)
    assert a.centreline_arclength.shape == (len(a.centreline),) and a.vertex_arclength.shape == (n,)
    assert a.render_uv.shape == (m, 2) and a.render_to_mesh.shape == (m,)
    with pytest.raises(ValueError):
        seq.poses[0, 0, 0] = 1.0  # read-only
    with pytest.raises(IndexError):
        seq.mesh_at(11)


def test_per_frame_geometry_is_consistent(wavy):
    seq = wavy
    a = seq.anatomy
    rest = np.asarray(a.mesh.vertices)
    for i in (0, 5, 10):
        m = seq.mesh_at(i)
        assert m.is_watertight and np.array_equal(m.faces, a.mesh.faces)
        expected = deform(rest, a.vertex_arclength, a.vertex_axis_point, i / 44.0, seq.wave)
        assert np.array_equal(m.vertices, expected)
        assert np.array_equal(seq.render_vertices_at(i), m.vertices[a.render_to_mesh])
        assert np.allclose(seq.displacement_at(i), m.vertices - rest, atol=1e-12)
    assert np.abs(seq.displacement_at(10)).max() > 1.0
    assert not np.array_equal(seq.mesh_at(0).vertices, seq.mesh_at(10).vertices)


def test_static_sequence_is_the_rest_mesh():
    seq = Sequence.from_config(load_scene("scenes/stomach.toml", [*COARSE, "peristalsis.enabled=false"]), frames=3)
    assert seq.wave is None and not seq.deforming and seq.n_frames == 3
    rest = seq.anatomy.mesh.vertices
    assert seq.mesh_at(2).vertices.tobytes() == rest.tobytes()
    assert not seq.displacement_at(1).any()
    assert seq.render_vertices_at(0).tobytes() == seq.anatomy.render_vertices.tobytes()


def test_deterministic_and_seeds_separate(wavy):
    cfg = wavy.config
    again = Sequence.from_config(cfg)
    assert np.array_equal(again.poses, wavy.poses) and again.wave == wavy.wave
    assert np.array_equal(again.anatomy.mesh.vertices, wavy.anatomy.mesh.vertices)
    other_seed = Sequence.from_config(dataclasses.replace(cfg, seed=cfg.seed + 1))
    assert np.array_equal(other_seed.anatomy.mesh.vertices, wavy.anatomy.mesh.vertices)  # shape: anatomy.seed
    assert not np.allclose(other_seed.poses, wavy.poses) and other_seed.wave != wavy.wave
    other_shape = Sequence.from_config(dataclasses.replace(cfg, anatomy=dataclasses.replace(cfg.anatomy, seed=9)))
    assert other_shape.anatomy.mesh.vertices.shape != wavy.anatomy.mesh.vertices.shape or not np.allclose(
        other_shape.anatomy.mesh.vertices, wavy.anatomy.mesh.vertices)


def test_frames_and_duration_overrides():
    cfg = load_scene("scenes/stomach.toml", [*COARSE, "peristalsis.enabled=false"])
    assert Sequence.from_config(cfg, frames=4).n_frames == 4
    assert Sequence.from_config(cfg, duration_s=0.1).n_frames == round(0.1 * 44)
    assert frame_count(1.0, 44.0) == 44 and frame_count(0.001, 15.0) == 1
    with pytest.raises(ConfigError):
        Sequence.from_config(cfg, frames=0)


def test_open_patch_sequence():
    cfg = load_scene("scenes/open_stomach.toml", ["anatomy.resolution_mm=1.5", "trajectory.duration_s=0.1"])
    seq = Sequence.from_config(cfg)
    assert seq.anatomy.kind == "open" and seq.wave is None and seq.n_frames == 4
    assert seq.mesh_at(0).vertices.tobytes() == seq.anatomy.mesh.vertices.tobytes()
    with pytest.raises(ConfigError, match="peristalsis.enabled"):
        Sequence.from_config(load_scene("scenes/open_stomach.toml", ["peristalsis.enabled=true"]))


def test_presets_load():
    for name, kind in (("stomach", "stomach"), ("open_stomach", "open")):
        cfg = load_scene(f"scenes/{name}.toml")
        assert cfg.anatomy.kind == kind and cfg.name == name
    assert load_scene("scenes/stomach.toml").trajectory.duration_s <= 2.0
