"""Synthetic planar-wall sequences with exact ground truth, for testing the stitcher and its scoring.

A large textured image (blobs at several scales plus vessel-like curves) is laid on the world plane
``z = 0`` (world units mm); a pinhole camera (optionally with Brown-Conrady distortion) looks down at it
from a height of 10-40 mm along a serpentine path. Every frame comes with its exact z-depth and its
camera-to-world pose, so the true homography between two undistorted frames is known in closed form:
``G_i = K [r1 r2 t]`` maps plane coordinates ``(x, y, 1)`` (mm) to undistorted pixels of frame ``i``
(``R, t`` world-to-camera) and the true map from frame ``a`` to frame ``b`` is ``G_b G_a^-1``.

This is test data, not a renderer: the radiometry is a plain texture lookup (no lights, no film). The
real sequences come from ``simgi render``. :func:`write_dataset` stores a sequence as a dataset of
format v1, so that the commands under test read it through the one dataset reader.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from simgi.camera import undistort_normalized


def wall_texture(size_px: tuple[int, int] = (1600, 1600), rng: np.random.Generator | int | None = None,
                 vessels: int = 120) -> np.ndarray:
    """A mucosa-like texture: reddish base, multi-scale blobs, dark branching vessel curves.

    Parameters
    ----------
    size_px : (height, width) of the texture.
    rng : seed or generator.
    vessels : number of vessel polylines.

    Returns
    -------
    (height, width, 3) uint8 BGR image.
    """
    rng = np.random.default_rng(rng)
    h, w = size_px
    lum = np.zeros((h, w), np.float32)
    for sigma, amp in ((40.0, 0.5), (12.0, 0.35), (4.0, 0.25), (1.5, 0.12)):
        n = rng.standard_normal((h, w)).astype(np.float32)
        n = cv2.GaussianBlur(n, (0, 0), sigma)
        lum += amp * n / (n.std() + 1e-9)
    lum = 0.55 + 0.12 * lum
    vessel = np.zeros((h, w), np.float32)
    for _ in range(vessels):
        p = rng.uniform([0, 0], [w, h])
        ang = rng.uniform(0, 2 * np.pi)
        pts = [p.copy()]
        for _ in range(int(rng.integers(8, 30))):
            ang += rng.normal(0, 0.35)
            p = p + rng.uniform(8, 25) * np.array([np.cos(ang), np.sin(ang)])
            pts.append(p.copy())
        thick = int(rng.integers(1, 5))
        cv2.polylines(vessel, [np.round(np.array(pts) * 4).astype(np.int32)], False,
                      float(rng.uniform(0.3, 1.0)), thick * 4, cv2.LINE_AA, shift=2)
    vessel = cv2.GaussianBlur(vessel, (0, 0), 1.0)
    lum = np.clip(lum * (1 - 0.5 * np.clip(vessel, 0, 1)), 0.02, 1.0)
    bgr = np.stack([lum * 0.55, lum * 0.62, lum * 1.0 + 0.1 * vessel * 0], -1)
    bgr[..., 0] *= 1 - 0.3 * np.clip(vessel, 0, 1)  # vessels bluish-dark
    return np.clip(bgr * 255, 0, 255).astype(np.uint8)


def look_down_pose(x_mm: float, y_mm: float, height_mm: float, yaw: float = 0.0, tilt_x: float = 0.0,
                   tilt_y: float = 0.0) -> np.ndarray:
    """Camera-to-world pose of a camera at ``(x, y, height)`` looking down at the plane ``z = 0``.

    Parameters
    ----------
    x_mm : float
        Camera centre, world x (mm).
    y_mm : float
        Camera centre, world y (mm).
    height_mm : float
        Camera centre, world z (mm).
    yaw : float
        Rotation (rad) about the camera's z axis, applied to the straight-down orientation (camera x =
        world x, camera y = world -y, camera z = world -z).
    tilt_x : float
        Rotation (rad) about the camera's x axis.
    tilt_y : float
        Rotation (rad) about the camera's y axis.

    Returns
    -------
    (4, 4) float64 ``T_wc``.
    """
    R0 = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])
    Rz = cv2.Rodrigues(np.array([0.0, 0.0, yaw]))[0]
    Rx = cv2.Rodrigues(np.array([tilt_x, 0.0, 0.0]))[0]
    Ry = cv2.Rodrigues(np.array([0.0, tilt_y, 0.0]))[0]
    T = np.eye(4)
    T[:3, :3] = R0 @ Rz @ Rx @ Ry
    T[:3, 3] = (x_mm, y_mm, height_mm)
    return T


def plane_to_pixel_homography(K: np.ndarray, T_wc: np.ndarray) -> np.ndarray:
    """``G = K [r1 r2 t]``: plane coordinates ``(x, y, 1)`` (mm, world ``z = 0``) to undistorted pixels.

    Parameters
    ----------
    K : (3, 3) float intrinsics.
    T_wc : (4, 4) float camera-to-world pose.

    Returns
    -------
    (3, 3) float64 homography.
    """
    T_cw = np.linalg.inv(T_wc)
    R, t = T_cw[:3, :3], T_cw[:3, 3]
    return np.asarray(K, np.float64) @ np.column_stack([R[:, 0], R[:, 1], t])


def render_plane_view(texture: np.ndarray, mm_per_texel: float, origin_mm: tuple[float, float],
                      K: np.ndarray, dist: np.ndarray | None, T_wc: np.ndarray,
                      size: tuple[int, int], prefilter: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The image and exact z-depth of the textured plane ``z = 0`` seen by a (distorted) pinhole camera.

    Parameters
    ----------
    texture : (H, W, 3) uint8
        Texel ``(row, col)`` covers world ``x = x0 + col * s``, ``y = y0 + row * s`` with
        ``s = mm_per_texel`` and ``(x0, y0) = origin_mm``.
    mm_per_texel : float
        Texel size (mm).
    origin_mm : (float, float)
        World position of texel (0, 0) (mm).
    K : (3, 3) float
        Intrinsics (px).
    dist : (5,) float or None
        Brown-Conrady distortion; None: pinhole.
    T_wc : (4, 4) float
        Camera-to-world pose (camera above the plane, looking at it).
    size : (int, int)
        (width, height) of the image (px).
    prefilter : bool
        Blur the texture to the pixel footprint first (False when it was blurred already).

    Returns
    -------
    image : (height, width, 3) uint8 (black outside the texture).
    depth : (height, width) float64 z-depth in mm (0 where the ray misses the plane or the texture).
    """
    w, h = size
    K = np.asarray(K, np.float64)
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xn = np.stack([(u.ravel() - K[0, 2]) / K[0, 0], (v.ravel() - K[1, 2]) / K[1, 1]], 1)
    if dist is not None and np.any(np.asarray(dist) != 0):
        xn = undistort_normalized(xn, np.asarray(dist, np.float64))
    rays = np.column_stack([xn, np.ones(len(xn))])  # camera frame, z = 1
    d = rays @ T_wc[:3, :3].T
    C = T_wc[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -C[2] / d[:, 2]
    X = C + s[:, None] * d
    col = (X[:, 0] - origin_mm[0]) / mm_per_texel
    row = (X[:, 1] - origin_mm[1]) / mm_per_texel
    H, W = texture.shape[:2]
    ok = (s > 0) & (col >= 0) & (col <= W - 1) & (row >= 0) & (row <= H - 1)
    # pre-filter the texture to the footprint of one camera pixel (avoid aliasing)
    footprint = float(np.median(s[ok])) / K[0, 0] / mm_per_texel if ok.any() else 1.0
    tex = cv2.GaussianBlur(texture, (0, 0), 0.5 * footprint) if (prefilter and footprint > 1.2) else texture
    mapx = col.reshape(h, w).astype(np.float32)
    mapy = row.reshape(h, w).astype(np.float32)
    img = cv2.remap(tex, mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    depth = np.where(ok, s, 0.0).reshape(h, w)
    img[~ok.reshape(h, w)] = 0
    return img, depth


@dataclass
class SyntheticSequence:
    """Frames of a textured plane with exact ground truth (see the module docstring)."""

    images: list
    """(height, width, 3) uint8 frames, B, G, R, distorted by ``dist`` (if not zero)."""
    depths: list
    """(height, width) float64 z-depth (mm) per frame."""
    poses: np.ndarray
    """(n, 4, 4) float64 ``T_wc`` (mm)."""
    K: np.ndarray
    """(3, 3) float64 intrinsics (px)."""
    dist: np.ndarray
    """(5,) float64 Brown-Conrady distortion."""
    fps: float = 10.0
    """Frame rate (Hz)."""
    meta: dict = field(default_factory=dict)
    """How the sequence was made (height, step, row length)."""

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames."""
        return self.images[0].shape[1], self.images[0].shape[0]

    def true_homography(self, a: int, b: int) -> np.ndarray:
        """The exact map from UNDISTORTED pixels of frame ``a`` to those of frame ``b`` (3, 3)."""
        Ga = plane_to_pixel_homography(self.K, self.poses[a])
        Gb = plane_to_pixel_homography(self.K, self.poses[b])
        H = Gb @ np.linalg.inv(Ga)
        return H / H[2, 2]


def serpentine_sequence(n_frames: int = 30, size: tuple[int, int] = (250, 250), f_px: float = 120.0,
                        dist: tuple[float, ...] = (0, 0, 0, 0, 0), height_mm: float = 20.0,
                        step_mm: float = 1.5, row_len: int = 20, wobble_rad: float = 0.05,
                        height_jitter_mm: float = 2.0, texture_size_px: int | None = None,
                        mm_per_texel: float = 0.06, rng: np.random.Generator | int | None = None
                        ) -> SyntheticSequence:
    """A camera sweeping a textured plane in serpentine rows (like the ``open`` scene's trajectory).

    Parameters
    ----------
    n_frames : int
        Number of frames.
    size : (int, int)
        (width, height) of the frames (px).
    f_px : float
        Focal length (px); the principal point is the image centre.
    dist : tuple of 5 float
        Brown-Conrady coefficients of the frames (0 = pinhole).
    height_mm : float
        Mean camera height above the wall (mm).
    step_mm : float
        Camera displacement between frames (mm).
    row_len : int
        Frames per serpentine row.
    wobble_rad : float
        Amplitude of the smooth tilt and yaw wobble (rad).
    height_jitter_mm : float
        Amplitude of the smooth height variation (mm).
    texture_size_px : int or None
        Side of the wall texture (texels); default: large enough for the whole path plus a margin.
    mm_per_texel : float
        Texel size (mm): the wall is ``texture_size_px * mm_per_texel`` mm wide.
    rng : numpy.random.Generator, int or None
        Texture and wobble phases.

    Returns
    -------
    SyntheticSequence
    """
    rng = np.random.default_rng(rng)
    w, h = size
    K = np.array([[f_px, 0, (w - 1) / 2], [0, f_px, (h - 1) / 2], [0, 0, 1]], np.float64)
    row_gap = 0.4 * max(w, h) / f_px * height_mm  # neighbouring rows overlap by about 60 %
    footprint = max(w, h) / f_px * (height_mm + height_jitter_mm) * 1.3  # wobble and distortion margin
    n_rows = -(-n_frames // row_len)
    need = max((row_len - 1) * step_mm, (n_rows - 1) * row_gap) + footprint + 4.0
    if texture_size_px is None:
        texture_size_px = int(np.ceil(need / mm_per_texel))
    tex = wall_texture((texture_size_px, texture_size_px), rng,
                       vessels=int(120 * (texture_size_px / 1600) ** 2))
    extent = texture_size_px * mm_per_texel
    x_start = extent / 2 - (row_len - 1) * step_mm / 2
    y_start = extent / 2 - (n_rows - 1) * row_gap / 2
    ph = rng.uniform(0, 2 * np.pi, 4)
    footprint_texel = height_mm / f_px / mm_per_texel
    if footprint_texel > 1.2:
        tex = cv2.GaussianBlur(tex, (0, 0), 0.5 * footprint_texel)
    poses, images, depths = [], [], []
    for i in range(n_frames):
        r, k = divmod(i, row_len)
        x = x_start + (k if r % 2 == 0 else row_len - 1 - k) * step_mm
        y = y_start + r * row_gap
        t = i / max(row_len, 1)
        T = look_down_pose(x, y, height_mm + height_jitter_mm * np.sin(1.3 * t + ph[0]),
                           yaw=wobble_rad * np.sin(0.9 * t + ph[1]),
                           tilt_x=wobble_rad * np.sin(1.7 * t + ph[2]),
                           tilt_y=wobble_rad * np.cos(1.1 * t + ph[3]))
        img, dep = render_plane_view(tex, mm_per_texel, (0.0, 0.0), K, np.asarray(dist, float), T, size,
                                     prefilter=False)
        poses.append(T)
        images.append(img)
        depths.append(dep)
    return SyntheticSequence(images, depths, np.array(poses), K, np.asarray(dist, np.float64),
                             meta={"height_mm": height_mm, "step_mm": step_mm, "row_len": row_len})


class _PlaneFrames:
    """A :class:`SyntheticSequence` with the interfaces the dataset writer takes (sequence and renderer).

    The frames are already rendered: ``render(i)`` hands out frame ``i`` as sensor codes, its depth and
    the plane's normal; the renderer's variant is ``synthetic-plane`` (no Mitsuba).
    """

    variant = "synthetic-plane"

    def __init__(self, seq: SyntheticSequence, bit_depth: int):
        from types import SimpleNamespace

        import trimesh

        from simgi.camera import CameraModel

        w, h = seq.size
        self.seq = seq
        self.camera = CameraModel(name="synthetic_plane", width=w, height=h, fps=seq.fps, pixel_size_um=3.0,
                                  K=tuple(tuple(float(v) for v in row) for row in seq.K),
                                  dist=tuple(float(v) for v in seq.dist), vignetting=(0.0, 0.0, 0.0),
                                  noise=False, bit_depth=bit_depth)
        self.n_frames = len(seq.images)
        self.times = np.arange(self.n_frames) / seq.fps
        self.poses = np.asarray(seq.poses, np.float64)
        self.wave = None
        quad = np.array([[-500.0, -500, 0], [500, -500, 0], [500, 500, 0], [-500, 500, 0]])  # the wall, mm
        self.anatomy = SimpleNamespace(kind="open", mesh=trimesh.Trimesh(quad, [[0, 1, 2], [0, 2, 3]], process=False))

    def describe(self) -> dict:
        """What is rendered, for the manifest."""
        return {"variant": self.variant, "scene": "textured plane z = 0, texture lookup (test data)"}

    def render(self, i: int):
        """Frame ``i`` as the writer's FrameTruth-like record (codes, depth, normals, no specular)."""
        from types import SimpleNamespace

        top = 2 ** self.camera.bit_depth - 1
        bgr = self.seq.images[i]
        codes = np.round(bgr[..., ::-1].astype(np.float64) / 255 * top).astype(np.uint16)
        depth = np.asarray(self.seq.depths[i], np.float64)
        n_cam = np.linalg.inv(self.poses[i])[:3, :3] @ np.array([0.0, 0.0, 1.0])
        normals = np.where((depth > 0)[..., None], n_cam, 0.0).astype(np.float32)
        return SimpleNamespace(rgb=codes, clean=codes, depth_mm=depth.astype(np.float32), normals=normals,
                               specular=np.zeros(depth.shape, bool), albedo=None)


def write_dataset(seq: SyntheticSequence, root: str | Path, bit_depth: int = 10) -> Path:
    """Write a synthetic sequence as a dataset (format v1) with :func:`simgi.dataset.render_dataset`.

    The images become ``bit_depth``-bit sensor codes (``round(value / 255 * (2**bit_depth - 1))``, which
    :func:`recon.frames.codes_to_bgr8` maps back to the same 8-bit values), the depth is quantised to
    the format's 0.01 mm, the camera has no vignetting and no noise.

    Parameters
    ----------
    seq : SyntheticSequence
        The frames and their ground truth.
    root : str or Path
        Output folder (absent or empty).
    bit_depth : int
        Sensor bit depth of the stored codes.

    Returns
    -------
    Path
        The folder, readable by :func:`simgi.dataset.open`.
    """
    from simgi.config import load_scene
    from simgi.dataset import render_dataset

    root = Path(root)
    frames = _PlaneFrames(seq, bit_depth)
    render_dataset(load_scene(None, ["seed=0"]), root, frames=frames.n_frames, quiet=True, albedo=False,
                   overlap=False, sequence_factory=lambda cfg, n: frames, renderer_factory=lambda s: s)
    return root
