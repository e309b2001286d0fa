"""An exact analytic scene: a camera flying over a textured plane, ray-cast in closed form (no Mitsuba).

It has the interfaces of :class:`simgi.sequence.Sequence` (``camera``, ``anatomy.mesh``, ``wave``, ``times``,
``poses``, ``mesh_at``, ``n_frames``) and of :class:`simgi.render.Renderer` (``variant``, ``render(i)`` ->
FrameTruth-like), so the dataset writer, reader, verifier, exporters and viewers can be tested end to end
with ground truth that is exact by construction: every depth pixel back-projected with ``K`` and ``dist``
lies on the plane ``z = plane_z(i)`` (world frame), every normal is the plane's normal seen from the camera.

It is deliberately not a capsule simulation (no cavity, no interreflections): use ``simgi render`` for that.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import trimesh

from simgi.camera import CameraModel
from simgi.rng import stream


def small_camera(width: int = 40, height: int = 30, fps: float = 10.0) -> CameraModel:
    """A tiny distorted, vignetted camera (fast to render in tests), principal point at the centre."""
    f = 0.75 * width
    return CameraModel(name="analytic", width=width, height=height, fps=fps, pixel_size_um=3.0,
                       K=((f, 0.0, (width - 1) / 2), (0.0, f, (height - 1) / 2), (0.0, 0.0, 1.0)),
                       dist=(-0.2, 0.05, 3e-4, -2e-4, 0.0), vignetting=(-0.4, 0.1, 0.0), full_well_e=2000.0,
                       read_noise_e=5.0)


@dataclass(frozen=True)
class PlaneAnatomy:
    kind: str
    mesh: trimesh.Trimesh
    """Rest mesh: a square of side ``size_mm`` at z = 0 (world), normal +z."""


def _plane_mesh(size_mm: float, offset_z: float = 0.0, n: int = 4) -> trimesh.Trimesh:
    s = np.linspace(-size_mm / 2, size_mm / 2, n + 1)
    x, y = np.meshgrid(s, s)
    v = np.stack([x.ravel(), y.ravel(), np.full(x.size, offset_z)], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return trimesh.Trimesh(v, faces, process=False)


class PlaneSequence:
    """A camera at ``height_mm`` above the plane, looking down with a small tilt, moving along +x.

    Parameters
    ----------
    camera : CameraModel
    n_frames : number of frames (``times = i / fps``).
    seed : scene seed (noise streams).
    height_mm : camera height above the rest plane (mm).
    speed_mm_s : speed along +x (mm/s).
    moving_plane : if true the plane rises by ``0.05 mm`` per frame (``wave`` is then not ``None`` and each
        frame has its own mesh, like peristalsis).
    """

    def __init__(self, camera: CameraModel, n_frames: int, seed: int = 0, height_mm: float = 20.0,
                 speed_mm_s: float = 10.0, moving_plane: bool = False):
        self.camera = camera
        self.n_frames = int(n_frames)
        self.seed = int(seed)
        self.size_mm = 120.0
        self.anatomy = PlaneAnatomy("open", _plane_mesh(self.size_mm))
        self.wave = "rising plane" if moving_plane else None
        self.times = np.arange(self.n_frames) / camera.fps
        self.poses = np.array([self._pose(t, height_mm, speed_mm_s, k) for k, t in enumerate(self.times)])
        self.poses = self.poses.reshape(-1, 4, 4)

    @staticmethod
    def _pose(t: float, h: float, v: float, k: int) -> np.ndarray:
        # camera z = world -z (looking down), x = world x, y = world -y; then tilt about the camera x axis
        base = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
        a = np.radians(10.0 + 3.0 * np.sin(0.7 * k))
        tilt = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
        T = np.eye(4)
        T[:3, :3] = base @ tilt
        T[:3, 3] = [v * t, 2.0 * np.sin(t), h]
        return T

    @property
    def deforming(self) -> bool:
        """Whether the plane moves (then every frame has its own mesh)."""
        return self.wave is not None

    def plane_z(self, i: int) -> float:
        """Height of the plane at frame ``i`` (mm, world z)."""
        return 0.05 * i if self.wave is not None else 0.0

    def mesh_at(self, i: int) -> trimesh.Trimesh:
        """The plane at frame ``i`` (world frame, mm)."""
        return _plane_mesh(self.size_mm, self.plane_z(i))


@dataclass(frozen=True)
class Truth:
    """FrameTruth-like result of :meth:`PlaneRenderer.render`."""

    radiance: np.ndarray
    rgb: np.ndarray
    clean: np.ndarray
    depth_mm: np.ndarray
    normals: np.ndarray
    specular: np.ndarray
    albedo: np.ndarray


class PlaneRenderer:
    """Closed-form ray casting of :class:`PlaneSequence` with a co-located point light and a checker albedo.

    ``render(i)`` is deterministic per frame (noise from ``simgi.rng.stream(seed, "noise", i)``).
    ``delay_s`` sleeps that long per frame (to test interrupted renders).
    """

    variant = "analytic"

    def __init__(self, seq: PlaneSequence, delay_s: float = 0.0):
        self.seq = seq
        self.delay_s = float(delay_s)
        self._rays = seq.camera.pixel_rays()

    def describe(self) -> dict:
        """What is rendered, for the manifest."""
        return {"variant": self.variant, "light_transport": "closed-form: one co-located point light, no "
                "interreflections", "scene": "textured plane", "gt": "exact ray-plane intersection"}

    def render(self, i: int) -> Truth:
        seq, cam = self.seq, self.seq.camera
        T = seq.poses[i]
        R, c = T[:3, :3], T[:3, 3]
        d = self._rays @ R.T  # world directions with camera-frame z = 1
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (seq.plane_z(i) - c[2]) / d[..., 2]
        hit = np.isfinite(z) & (z > 0)
        z = np.where(hit, z, 0.0)
        p = c + d * z[..., None]
        half = seq.size_mm / 2
        hit &= (np.abs(p[..., 0]) <= half) & (np.abs(p[..., 1]) <= half)
        z = np.where(hit, z, 0.0)
        n_cam = R.T @ np.array([0.0, 0.0, 1.0])
        normals = np.where(hit[..., None], n_cam, 0.0)
        checker = ((np.floor(p[..., 0] / 2.0) + np.floor(p[..., 1] / 2.0)) % 2).astype(np.float64)
        albedo = np.where(hit[..., None], np.array([0.75, 0.35, 0.30]) * (0.6 + 0.4 * checker)[..., None], 0.0)
        ray_len = z * np.linalg.norm(self._rays, axis=2)
        cos = np.abs(np.sum(self._rays * n_cam, axis=2)) / np.linalg.norm(self._rays, axis=2)
        radiance = albedo * np.where(hit, cos / np.maximum(ray_len, 1e-9) ** 2 * 250.0, 0.0)[..., None]
        specular = hit & (cos > 0.995)
        radiance = np.where(specular[..., None], 1.0, radiance)
        V = cam.vignetting_field()[..., None]
        rng = stream(seq.seed, "noise", i)
        s = np.clip(radiance * V, 0, 1)
        e = rng.poisson(s * cam.full_well_e) + rng.normal(0, cam.read_noise_e, s.shape)
        top = 2 ** cam.bit_depth - 1

        def code(y):
            return np.rint(np.clip(y, 0, 1) ** (1 / cam.gamma) * top).astype(np.uint16)

        if self.delay_s:
            time.sleep(self.delay_s)
        return Truth(radiance.astype(np.float32), code(e / cam.full_well_e), code(np.clip(radiance, 0, 1)),
                     z.astype(np.float32), normals.astype(np.float32), specular, albedo.astype(np.float32))


def factories(camera: CameraModel | None = None, *, moving_plane: bool = False, delay_s: float = 0.0):
    """``(sequence_factory, renderer_factory)`` for :func:`simgi.dataset.writer.render_dataset`.

    The frame count is ``frames`` or ``round(cfg.trajectory.duration_s * fps)``; the seed is ``cfg.seed``.
    """
    cam = camera or small_camera()

    def seq_factory(cfg, frames):
        n = frames if frames is not None else int(round(cfg.trajectory.duration_s * cam.fps))
        return PlaneSequence(cam, n, seed=cfg.seed, moving_plane=moving_plane)

    return seq_factory, (lambda seq: PlaneRenderer(seq, delay_s=delay_s))
