"""A sequence: the integration contract between geometry/motion and the renderer / dataset writer.

``Sequence.from_config(cfg)`` builds everything geometric a sequence needs, deterministically:

- ``anatomy``: the rest geometry, from ``cfg.anatomy`` and the stream ``simgi.rng.stream(cfg.anatomy.seed,
  "anatomy")`` (``anatomy.seed`` alone drives the shape; a scene file that leaves it unset gets the top-level
  ``seed`` there, see :func:`simgi.config.scene_from_dict`);
- ``wave``: the sampled peristalsis parameters (``None`` when ``peristalsis.enabled`` is false), from
  ``stream(cfg.seed, "wave")``;
- ``times``: frame ``i`` at ``i / fps`` with ``fps`` of :func:`simgi.camera.camera_from_config`;
  ``frames = round(duration_s * fps)``;
- ``poses``: ``(n, 4, 4)`` camera-to-world ``T_wc`` (OpenCV camera axes, mm), from
  ``stream(cfg.seed, "trajectory")``, every one at least ``trajectory.clearance_mm`` from the wall at its
  frame's time.

Then per frame: :meth:`Sequence.mesh_at` (the deformed watertight mesh), :meth:`Sequence.render_vertices_at`
(positions of the seam-split render arrays) and :meth:`Sequence.displacement_at` (scene flow from rest).

Example
-------
>>> from simgi.config import load_scene
>>> seq = Sequence.from_config(load_scene("scenes/stomach.toml"), frames=3)   # doctest: +SKIP
>>> seq.poses.shape, seq.mesh_at(0).is_watertight                               # doctest: +SKIP
((3, 4, 4), True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from simgi.anatomy import Anatomy, build_anatomy
from simgi.camera import CameraModel, camera_from_config
from simgi.config import MAX_FRAMES, SceneConfig
from simgi.errors import ConfigError
from simgi.peristalsis import WaveParams, deform, displacement, sample_wave
from simgi.rng import stream
from simgi.trajectory import closed_trajectory, open_trajectory


def frame_count(duration_s: float, fps: float) -> int:
    """``round(duration_s * fps)``, at least 1."""
    return max(1, int(round(float(duration_s) * float(fps))))


def build_wave(cfg: SceneConfig, anatomy: Anatomy) -> WaveParams | None:
    """The sampled wave of ``cfg`` (None when peristalsis is off); ConfigError for the open patch."""
    if not cfg.peristalsis.enabled:
        return None
    if anatomy.kind == "open":
        raise ConfigError(cfg.source, "peristalsis.enabled", True,
                          "false when anatomy.kind = 'open' (a flat wall patch has no lumen to contract)")
    return sample_wave(cfg.peristalsis, anatomy.length_mm, stream(cfg.seed, "wave"), anatomy.kind)


@dataclass(frozen=True, eq=False)
class Sequence:
    """Geometry and motion of one sequence (see the module docstring).

    Attributes
    ----------
    config : SceneConfig, the resolved scene.
    camera : CameraModel
    anatomy : Anatomy, rest geometry.
    wave : WaveParams or None
    times : (n,) float64, s; frame i at i / fps.
    poses : (n, 4, 4) float64, ``T_wc``, mm.
    """

    config: SceneConfig
    camera: CameraModel
    anatomy: Anatomy
    wave: WaveParams | None
    times: np.ndarray
    poses: np.ndarray

    @classmethod
    def from_config(cls, cfg: SceneConfig, frames: int | None = None, duration_s: float | None = None) -> Sequence:
        """Build the sequence of ``cfg``.

        Parameters
        ----------
        cfg : SceneConfig
        frames : int, optional; overrides the frame count (``round(duration * fps)`` otherwise).
        duration_s : float, optional; overrides ``trajectory.duration_s``.

        Raises
        ------
        ValueError
            Unusable mesh files, clearance that cannot be kept, peristalsis on an open patch.
        """
        camera = camera_from_config(cfg)
        anatomy = build_anatomy(cfg.anatomy, stream(cfg.anatomy.seed, "anatomy"))
        wave = build_wave(cfg, anatomy)
        if frames is None:
            frames = frame_count(cfg.trajectory.duration_s if duration_s is None else duration_s, camera.fps)
        if not 1 <= int(frames) <= MAX_FRAMES:
            raise ConfigError(cfg.source, "frames", frames, f"between 1 and {MAX_FRAMES} frames")
        times = np.arange(int(frames), dtype=np.float64) / camera.fps
        rng = stream(cfg.seed, "trajectory")
        if anatomy.kind == "open":
            poses = open_trajectory(anatomy, cfg.trajectory, camera, times, rng)
        else:
            rest = np.asarray(anatomy.mesh.vertices)

            def vertices_at(t: float) -> np.ndarray:
                return deform(rest, anatomy.vertex_arclength, anatomy.vertex_axis_point, t, wave)

            poses = closed_trajectory(anatomy, cfg.trajectory, times, rng,
                                      vertices_at if wave is not None and wave.amplitude > 0 else None)
        times.setflags(write=False)
        poses.setflags(write=False)
        return cls(config=cfg, camera=camera, anatomy=anatomy, wave=wave, times=times, poses=poses)

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return len(self.times)

    @property
    def fps(self) -> float:
        return float(self.camera.fps)

    @property
    def deforming(self) -> bool:
        """Whether the mesh changes over time (peristalsis on with a non-zero amplitude)."""
        return self.wave is not None and self.wave.amplitude > 0

    def _check(self, i: int) -> int:
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise IndexError(f"frame {i} out of range 0..{self.n_frames - 1}")
        return i

    def vertices_at(self, i: int) -> np.ndarray:
        """Watertight-mesh vertex positions at frame ``i``, ``(n, 3)`` float64, mm."""
        i = self._check(i)
        a = self.anatomy
        return deform(a.mesh.vertices, a.vertex_arclength, a.vertex_axis_point, float(self.times[i]), self.wave)

    def mesh_at(self, i: int) -> trimesh.Trimesh:
        """The mesh at frame ``i`` (deformed at ``times[i]``; the rest shape when static), a new Trimesh."""
        return trimesh.Trimesh(self.vertices_at(i), self.anatomy.mesh.faces.copy(), process=False)

    def render_vertices_at(self, i: int) -> np.ndarray:
        """Positions of the render arrays at frame ``i``, ``(m, 3)`` float64, mm (faces: ``anatomy.render_faces``)."""
        return self.vertices_at(i)[self.anatomy.render_to_mesh]

    def displacement_at(self, i: int) -> np.ndarray:
        """Per-watertight-vertex displacement from rest at frame ``i``, ``(n, 3)`` float64, mm."""
        i = self._check(i)
        a = self.anatomy
        return displacement(a.mesh.vertices, a.vertex_arclength, a.vertex_axis_point, float(self.times[i]), self.wave)

    def pose(self, i: int) -> np.ndarray:
        """``T_wc`` of frame ``i``, ``(4, 4)``."""
        return self.poses[self._check(i)]
