"""The 3D map the seed paper's way: mosaic -> shape from shading -> height map -> point cloud / mesh.

The stitched mosaic of a wall (:mod:`recon.stitch`) is a 2D image in the wall's plane; Tsai-Shah SfS on it
gives a height ``Z`` (mosaic pixels) towards the camera. Each mosaic pixel ``(u, v)`` becomes the point
``A (u, v, 1)`` of the plane (``A``: mosaic pixels -> plane coordinates, from a registered frame's
homography and pose) lifted by ``Z`` times the plane's length per mosaic pixel along the plane normal on
the camera's side. The result is in the stitcher's plane units (the reference camera's height above the
wall = 1), i.e. up to scale: score it after a similarity alignment.
"""

from __future__ import annotations

import numpy as np


def mosaic_to_plane(H: np.ndarray, T_cp: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Affine map from mosaic pixels to plane coordinates through one registered frame.

    Parameters
    ----------
    H : (3, 3) float, undistorted frame pixels -> mosaic pixels.
    T_cp : (4, 4) float, camera-from-plane pose of that frame (plane z = 0 is the wall).
    K : (3, 3) float, intrinsics of the undistorted frames.

    Returns
    -------
    (3, 3) float64 homography, mosaic pixels -> plane ``(x, y, 1)``.
    """
    G = K @ np.column_stack([T_cp[:3, 0], T_cp[:3, 1], T_cp[:3, 3]])
    A = np.linalg.inv(G) @ np.linalg.inv(H)
    return A / A[2, 2]


def height_map_points(Z: np.ndarray, mask: np.ndarray, A: np.ndarray | None = None, up: float = 1.0,
                      stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Points of a height map over the plane.

    Parameters
    ----------
    Z : (h, w) float, height in mosaic pixels (towards the viewer).
    mask : (h, w) bool, pixels with a height.
    A : (3, 3) float or None, mosaic pixels -> plane coordinates (None: identity, 1 unit per pixel).
    up : +1 or -1, the plane's z direction that points towards the camera.
    stride : int, use every ``stride``-th pixel.

    Returns
    -------
    points : (n, 3) float64
        Plane coordinates.
    index : (n, 2) int
        (row, col) of each point in the height map.
    """
    A = np.eye(3) if A is None else np.asarray(A, np.float64)
    m = np.zeros_like(np.asarray(mask, bool))
    m[::stride, ::stride] = np.asarray(mask, bool)[::stride, ::stride]
    r, c = np.nonzero(m)
    uv1 = np.stack([c, r, np.ones_like(c)], 1).astype(np.float64)
    xy = uv1 @ A.T
    xy = xy[:, :2] / xy[:, 2:3]
    # plane length per mosaic pixel at each point (local scale of A)
    du = np.stack([c + 1, r, np.ones_like(c)], 1).astype(np.float64) @ A.T
    du = du[:, :2] / du[:, 2:3]
    s = np.linalg.norm(du - xy, axis=1)
    z = up * np.asarray(Z, np.float64)[r, c] * s
    return np.column_stack([xy, z]), np.stack([r, c], 1)


def grid_mesh(index: np.ndarray, shape: tuple[int, int], stride: int = 1) -> np.ndarray:
    """Triangles of a height-map grid: two per square of four present neighbouring samples.

    Parameters
    ----------
    index : (n, 2) int (row, col) of the points, as from :func:`height_map_points`.
    shape : (h, w), px, of the height map.
    stride : int, the sampling step used by :func:`height_map_points`.

    Returns
    -------
    (m, 3) int64 vertex indices.
    """
    lut = -np.ones(shape, np.int64)
    lut[index[:, 0], index[:, 1]] = np.arange(len(index))
    g = lut[::stride, ::stride]
    a, b, c, d = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    ok = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    return np.concatenate([np.stack([a[ok], b[ok], d[ok]], 1), np.stack([a[ok], d[ok], c[ok]], 1)])


def to_frame(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform (e.g. camera-from-plane) to (n, 3) points."""
    return np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]
