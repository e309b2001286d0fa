"""True pixel correspondences from ground-truth depth and poses, and errors of estimated ones.

A pixel ``p`` of frame ``a`` with z-depth ``z`` is back-projected (undistorting it exactly, Newton
iteration of :func:`simgi.camera.undistort_normalized`), moved into frame ``b`` with the relative pose
``T_cb_ca = inv(T_wc_b) @ T_wc_a`` and projected with ``b``'s intrinsics (and distortion, when the pixel
space is distorted). Depth images live on the *distorted* raster the renderer wrote; the output pixel
space can be the distorted one (``dist_out = dist``) or the undistorted pinhole one (``dist_out = None``,
what ``cv2.undistort(image, K, dist)`` produces with ``K_out = K``); the two spaces are never mixed.

Occlusion: when frame ``b``'s depth is given, a correspondence counts only where ``b`` sees the same
surface (its depth at the projected pixel agrees within :data:`OCCLUSION_REL`).

Errors of homographies (the stitcher's output): frame ``a``'s pixels are mapped to frame ``b`` through the
mosaic, ``H_b^-1 H_a``, and compared with the true correspondences: RMS in pixels and in mm on the wall
(pixel error times the true depth in ``b`` divided by the focal length).

Nothing here reads files: datasets are read by :func:`recon.frames.read_frames` (through
:func:`simgi.dataset.open`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from simgi.camera import distort_normalized, undistort_normalized

#: Depth images: a bilinear sample is rejected where its 4 neighbours differ by more than this fraction.
DEPTH_JUMP_REL = 0.02
#: Occlusion test: frame b's depth must agree with the transferred point's z to this fraction.
OCCLUSION_REL = 0.03


def pixels_to_normalized(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Pixels (distorted by ``dist``, or pinhole when ``dist`` is None/zero) to normalised ``(x/z, y/z)``.

    Parameters
    ----------
    uv : (n, 2) float
        Pixels (px).
    K : (3, 3) float
        Intrinsics (px).
    dist : (5,) float or None
        Brown-Conrady distortion of the pixels; None or zero: pinhole.

    Returns
    -------
    (n, 2) float64.
    """
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    K = np.asarray(K, np.float64)
    yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xn = (uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    xy = np.stack([xn, yn], 1)
    if dist is not None and np.any(np.asarray(dist) != 0):
        xy = undistort_normalized(xy, np.asarray(dist, np.float64))
    return xy


def project_points(X: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """Camera-frame points to pixels (OpenCV model; pinhole when ``dist`` is None/zero).

    Parameters
    ----------
    X : (n, 3) float
        Points in the camera frame (mm).
    K : (3, 3) float
        Intrinsics (px).
    dist : (5,) float or None
        Brown-Conrady distortion; None or zero: pinhole.

    Returns
    -------
    (n, 2) float64 px (nan where ``z <= 0``).
    """
    X = np.asarray(X, np.float64).reshape(-1, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = X[:, :2] / X[:, 2:3]
    if dist is not None and np.any(np.asarray(dist) != 0):
        xy = distort_normalized(np.nan_to_num(xy), np.asarray(dist, np.float64))
    K = np.asarray(K, np.float64)
    uv = np.stack([K[0, 0] * xy[:, 0] + K[0, 1] * xy[:, 1] + K[0, 2], K[1, 1] * xy[:, 1] + K[1, 2]], 1)
    uv[~(X[:, 2] > 0)] = np.nan
    return uv


def sample_depth(depth: np.ndarray, uv: np.ndarray, jump_rel: float = DEPTH_JUMP_REL) -> np.ndarray:
    """Bilinear sample of a z-depth image, nan where any neighbour is missing or depth jumps.

    Parameters
    ----------
    depth : (h, w) float
        z-depth (mm), 0 = no surface.
    uv : (n, 2) float
        Pixels (px) on the same raster.
    jump_rel : float
        Largest relative spread of the 4 neighbours (a larger one is a depth edge).

    Returns
    -------
    (n,) float64 mm (nan where invalid or outside).
    """
    d = np.asarray(depth, np.float64)
    h, w = d.shape
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    out = np.full(len(uv), np.nan)
    fin = np.isfinite(uv).all(1)
    u, v = uv[:, 0], uv[:, 1]
    ok = fin & (u >= 0) & (v >= 0) & (u <= w - 1) & (v <= h - 1)
    if not ok.any():
        return out
    u0 = np.minimum(np.floor(u[ok]).astype(int), w - 2)
    v0 = np.minimum(np.floor(v[ok]).astype(int), h - 2)
    fu, fv = u[ok] - u0, v[ok] - v0
    n = np.stack([d[v0, u0], d[v0, u0 + 1], d[v0 + 1, u0], d[v0 + 1, u0 + 1]], 1)
    z = (n[:, 0] * (1 - fu) * (1 - fv) + n[:, 1] * fu * (1 - fv) + n[:, 2] * (1 - fu) * fv + n[:, 3] * fu * fv)
    bad = (n <= 0).any(1) | ((n.max(1) - n.min(1)) > jump_rel * n.max(1))
    z[bad] = np.nan
    out[ok] = z
    return out


def relative_pose(T_wc_a: np.ndarray, T_wc_b: np.ndarray) -> np.ndarray:
    """``T_cb_ca``: frame-a camera coordinates to frame-b camera coordinates, (4, 4)."""
    return np.linalg.inv(np.asarray(T_wc_b, np.float64)) @ np.asarray(T_wc_a, np.float64)


@dataclass
class Correspondences:
    """True correspondences of pixels of frame a in frame b.

    """

    uv_a: np.ndarray
    """(n, 2) float64 px in the output pixel space of frame a."""
    uv_b: np.ndarray
    """(n, 2) float64 px in the output pixel space of frame b (nan where not visible in b)."""
    z_a: np.ndarray
    """(n,) float64 z-depth (mm) of the surface point in frame a."""
    z_b: np.ndarray
    """(n,) float64 z-depth (mm) of the same point in frame b (nan where not visible)."""

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool: the point is seen in b (inside, in front, not occluded)."""
        return np.isfinite(self.uv_b).all(1) & np.isfinite(self.z_b)

    def subset(self, mask: np.ndarray) -> Correspondences:
        """The correspondences selected by ``mask`` ((n,) bool or indices)."""
        return Correspondences(self.uv_a[mask], self.uv_b[mask], self.z_a[mask], self.z_b[mask])


def true_correspondences(uv_a: np.ndarray, depth_a: np.ndarray, K: np.ndarray, dist: np.ndarray | None,
                         T_wc_a: np.ndarray, T_wc_b: np.ndarray, size: tuple[int, int],
                         depth_b: np.ndarray | None = None, K_out: np.ndarray | None = None,
                         dist_out: np.ndarray | None | str = "same",
                         occlusion_rel: float = OCCLUSION_REL) -> Correspondences:
    """Where the surface seen at pixels ``uv_a`` of frame a appears in frame b.

    Parameters
    ----------
    uv_a : (n, 2) float
        Pixels (px) on the depth raster of frame a (distorted by ``dist``).
    depth_a : (h, w) float
        z-depth of frame a (mm, 0 = none).
    K : (3, 3) float
        Intrinsics of the raw (depth) raster (px).
    dist : (5,) float or None
        Distortion of the raw raster; None: pinhole.
    T_wc_a : (4, 4) float
        Camera-to-world pose of frame a (mm).
    T_wc_b : (4, 4) float
        Camera-to-world pose of frame b (mm).
    size : (int, int)
        (width, height) of the images (points projected outside are invalid).
    depth_b : (h, w) float or None
        z-depth of frame b (mm); given, it enables the occlusion test.
    K_out : (3, 3) float or None
        Intrinsics of the result's pixel space (default ``K``).
    dist_out : (5,) float, None or "same"
        Distortion of the result's pixel space: ``"same"`` (default) is ``dist``; None gives undistorted
        pinhole pixels.
    occlusion_rel : float
        Relative depth agreement in b for a point to count as seen.

    Returns
    -------
    :class:`Correspondences` (``uv_a`` converted to the output space too).
    """
    K = np.asarray(K, np.float64)
    K_out = K if K_out is None else np.asarray(K_out, np.float64)
    if isinstance(dist_out, str):
        dist_out = dist
    uv_a = np.asarray(uv_a, np.float64).reshape(-1, 2)
    z_a = sample_depth(depth_a, uv_a)
    X_a = np.column_stack([pixels_to_normalized(uv_a, K, dist), np.ones(len(uv_a))]) * z_a[:, None]
    T = relative_pose(T_wc_a, T_wc_b)
    X_b = X_a @ T[:3, :3].T + T[:3, 3]
    w, h = size
    uv_b = project_points(X_b, K_out, dist_out)
    inside = np.isfinite(uv_b).all(1) & (uv_b[:, 0] >= 0) & (uv_b[:, 1] >= 0) & \
        (uv_b[:, 0] <= w - 1) & (uv_b[:, 1] <= h - 1)
    z_b = np.where(inside, X_b[:, 2], np.nan)
    if depth_b is not None:
        uv_b_raw = uv_b if (K_out is K and dist_out is dist) else project_points(X_b, K, dist)
        zb_img = sample_depth(depth_b, uv_b_raw)
        visible = np.abs(zb_img - X_b[:, 2]) <= occlusion_rel * X_b[:, 2]
        z_b = np.where(visible, z_b, np.nan)
    uv_b[~np.isfinite(z_b)] = np.nan
    uv_a_out = uv_a if (K_out is K and dist_out is dist) else project_points(X_a, K_out, dist_out)
    return Correspondences(uv_a_out, uv_b, z_a, z_b)


def grid_pixels(size: tuple[int, int], step: int, margin: int = 2) -> np.ndarray:
    """Pixel centres of a regular grid, ``(n, 2)`` float64, every ``step`` px inside ``margin``."""
    w, h = size
    u, v = np.meshgrid(np.arange(margin, w - margin, step, dtype=np.float64),
                       np.arange(margin, h - margin, step, dtype=np.float64))
    return np.column_stack([u.ravel(), v.ravel()])


def transfer(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Apply a homography to pixels: (3, 3) and (n, 2) -> (n, 2) float64."""
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    p = np.column_stack([uv, np.ones(len(uv))]) @ np.asarray(H, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        return p[:, :2] / p[:, 2:3]


def homography_errors(H_a: np.ndarray, H_b: np.ndarray, corr: Correspondences, f_px: float
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Per-point error of the pair map ``H_b^-1 H_a`` (frame a -> mosaic -> frame b) against the truth.

    Parameters
    ----------
    H_a : (3, 3) float
        Frame-a pixels -> mosaic pixels (same pixel space as ``corr``).
    H_b : (3, 3) float
        Frame-b pixels -> mosaic pixels.
    corr : Correspondences
        Valid true correspondences.
    f_px : float
        Focal length of the pixel space (px).

    Returns
    -------
    err_px : (n,) float64
        px.
    err_mm : (n,) float64
        mm on the wall (``err_px * z_b / f_px``).
    """
    M = np.linalg.inv(np.asarray(H_b, np.float64)) @ np.asarray(H_a, np.float64)
    pred = transfer(M, corr.uv_a)
    e = np.linalg.norm(pred - corr.uv_b, axis=1)
    return e, e * corr.z_b / f_px


def rms(x: np.ndarray) -> float:
    """Root mean square of the finite values (nan when there are none)."""
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def score_homographies(homographies: dict[int, np.ndarray], depths: list, poses: np.ndarray, K: np.ndarray,
                       dist: np.ndarray | None, size: tuple[int, int], K_out: np.ndarray | None = None,
                       step: int = 16, min_points: int = 20, max_pairs: int | None = None,
                       rng: np.random.Generator | int | None = 0) -> dict:
    """Score frame-to-mosaic homographies (from UNDISTORTED pixels) against depth + pose ground truth.

    Every pair (a, b) of registered frames that truly overlap (at least ``min_points`` grid pixels of a
    seen in b) is scored; optionally a random subset of ``max_pairs`` pairs.

    Parameters
    ----------
    homographies : dict of int to (3, 3) float
        Undistorted pixels of each frame -> mosaic pixels.
    depths : list of (h, w) float
        z-depth (mm) on the distorted raster, indexed like ``poses``.
    poses : (n, 4, 4) float
        ``T_wc`` (mm).
    K : (3, 3) float
        Raw camera intrinsics (px).
    dist : (5,) float or None
        Raw camera distortion.
    size : (int, int)
        (width, height) of the frames (px).
    K_out : (3, 3) float or None
        The undistorted camera (default ``K``).
    step : int
        Grid spacing (px) of the sampled pixels.
    min_points : int
        Grid pixels of a seen in b for a pair to count as overlapping.
    max_pairs : int or None
        Score a random subset of this many pairs.
    rng : numpy.random.Generator, int or None
        The subset's randomness.

    Returns
    -------
    dict with ``rms_px``, ``rms_mm``, ``median_px``, ``max_pair_rms_px``, ``pairs``, ``points``, and
    ``pair_table`` (list of ``[a, b, n, rms_px, rms_mm]``).
    """
    rng = np.random.default_rng(rng)
    K_out = np.asarray(K if K_out is None else K_out, np.float64)
    idx = sorted(homographies)
    pairs = [(a, b) for i, a in enumerate(idx) for b in idx[i + 1:]]
    if max_pairs is not None and len(pairs) > max_pairs:
        pairs = [pairs[i] for i in sorted(rng.choice(len(pairs), max_pairs, replace=False))]
    grid = grid_pixels(size, step)
    all_px, all_mm, table = [], [], []
    for a, b in pairs:
        c = true_correspondences(grid, depths[a], K, dist, poses[a], poses[b], size, depths[b], K_out, None)
        c = c.subset(c.valid)
        if len(c.uv_a) < min_points:
            continue
        ep, em = homography_errors(homographies[a], homographies[b], c, K_out[0, 0])
        all_px.append(ep)
        all_mm.append(em)
        table.append([int(a), int(b), int(len(ep)), rms(ep), rms(em)])
    if not table:
        return {"rms_px": float("nan"), "rms_mm": float("nan"), "median_px": float("nan"),
                "max_pair_rms_px": float("nan"), "pairs": 0, "points": 0, "pair_table": []}
    ep, em = np.concatenate(all_px), np.concatenate(all_mm)
    return {"rms_px": rms(ep), "rms_mm": rms(em), "median_px": float(np.median(ep)),
            "max_pair_rms_px": float(max(t[3] for t in table)), "pairs": len(table), "points": int(len(ep)),
            "pair_table": table}


def homography_floor(frames: list[int], depths: list, poses: np.ndarray, K: np.ndarray, dist: np.ndarray | None,
                     size: tuple[int, int], K_out: np.ndarray | None = None, step: int = 16,
                     min_points: int = 20) -> dict:
    """The smallest pairwise error any frame-to-mosaic homographies could reach: for every overlapping
    pair, the least-squares homography fitted to the TRUE correspondences (undistorted pixels); its RMS
    residual is parallax from the wall's relief, which no 2D mosaic removes.

    Parameters
    ----------
    frames : list of int
        Frames to pair.
    depths : list of (h, w) float
        z-depth (mm) on the distorted raster.
    poses : (n, 4, 4) float
        ``T_wc`` (mm).
    K : (3, 3) float
        Raw camera intrinsics (px).
    dist : (5,) float or None
        Raw camera distortion.
    size : (int, int)
        (width, height) of the frames (px).
    K_out : (3, 3) float or None
        The undistorted camera (default ``K``).
    step : int
        Grid spacing (px).
    min_points : int
        Grid pixels seen in both for a pair to count.

    Returns
    -------
    dict with ``floor_rms_px``, ``floor_rms_mm``, ``pairs``, ``pair_table`` (``[a, b, n, rms_px]``).
    """
    K_out = np.asarray(K if K_out is None else K_out, np.float64)
    grid = grid_pixels(size, step)
    px, mm, table = [], [], []
    for i, a in enumerate(frames):
        for b in frames[i + 1:]:
            c = true_correspondences(grid, depths[a], K, dist, poses[a], poses[b], size, depths[b], K_out, None)
            c = c.subset(c.valid)
            if len(c.uv_a) < min_points:
                continue
            H, _ = cv2.findHomography(c.uv_a, c.uv_b, 0)
            if H is None:
                continue
            e = np.linalg.norm(transfer(H, c.uv_a) - c.uv_b, axis=1)
            px.append(e)
            mm.append(e * c.z_b / K_out[0, 0])
            table.append([int(a), int(b), int(len(e)), rms(e)])
    if not table:
        return {"floor_rms_px": float("nan"), "floor_rms_mm": float("nan"), "pairs": 0, "pair_table": []}
    return {"floor_rms_px": rms(np.concatenate(px)), "floor_rms_mm": rms(np.concatenate(mm)), "pairs": len(table),
            "pair_table": table}
