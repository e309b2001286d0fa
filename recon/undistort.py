"""Undistortion of capsule images: the new camera matrix, the remap tables, and the remap itself.

The distorted camera is OpenCV's pinhole ``K`` + Brown-Conrady ``dist``; the undistorted one is a pinhole
``K_new`` with ``dist = 0``. ``alpha`` chooses the field of view as in ``cv2.getOptimalNewCameraMatrix``:

- ``alpha = 1``: full field of view, every pixel of the distorted image lands inside the output (black
  corners where the output sees beyond the lens' image);
- ``alpha = 0``: cropped, every output pixel is valid (no black);
- in between: linear interpolation of focal length and principal point.

Unlike ``cv2.getOptimalNewCameraMatrix`` (which undistorts the border with OpenCV's 5 fixed-point
iterations and stalls near the corners of a strongly distorted capsule lens, DESIGN.md) the border here is
inverted by Newton's method to ~1e-15, and the pixel aspect ``fy / fx`` of ``K`` is kept. The output
pixel (0, 0) is the centre of the top-left pixel (DESIGN.md), so the box spans ``size - 1`` pixels.
The remap tables come from ``cv2.initUndistortRectifyMap`` (a forward distortion of every output pixel,
exact) and are applied by ``cv2.remap``.
"""

from __future__ import annotations

import cv2
import numpy as np

from simgi.camera import undistort_normalized


def _border_pixels(width: int, height: int) -> dict[str, np.ndarray]:
    """Every pixel centre along each image edge (corners included), (n, 2) per edge."""
    xs = np.arange(width, dtype=np.float64)
    ys = np.arange(height, dtype=np.float64)
    return {"left": np.stack([np.zeros(height), ys], 1), "right": np.stack([np.full(height, width - 1.0), ys], 1),
            "top": np.stack([xs, np.zeros(width)], 1), "bottom": np.stack([xs, np.full(width, height - 1.0)], 1)}


def _to_normalized(K: np.ndarray, dist: np.ndarray, uv: np.ndarray) -> np.ndarray:
    yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xn = (uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    return undistort_normalized(np.stack([xn, yn], 1), dist)


def undistorted_camera(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int], alpha: float = 1.0,
                       new_size: tuple[int, int] | None = None) -> np.ndarray:
    """The intrinsic matrix of the undistorted image.

    Parameters
    ----------
    K : (3, 3) float, distorted camera, px.
    dist : (5,) float, ``[k1, k2, p1, p2, k3]``.
    image_size : (width, height) of the distorted image, px.
    alpha : float in [0, 1]; 1 keeps the full field of view, 0 crops to valid pixels only.
    new_size : (width, height) of the undistorted image (default ``image_size``).

    Returns
    -------
    (3, 3) float64 ``K_new`` (zero skew, same ``fy / fx`` as ``K``); its distortion is zero.
    """
    if not 0.0 <= float(alpha) <= 1.0:
        raise ValueError(f"undistortion alpha {alpha}: expected a value in [0, 1] (1 = full view, 0 = cropped)")
    K = np.asarray(K, np.float64)
    dist = np.asarray(dist, np.float64).ravel()
    w, h = image_size
    nw, nh = new_size or image_size
    edges = {k: _to_normalized(K, dist, v) for k, v in _border_pixels(w, h).items()}
    allp = np.concatenate(list(edges.values()))
    aspect = K[1, 1] / K[0, 0]
    # outer box (all of the distorted image) and inner box (only valid pixels), normalised coordinates
    X0, Y0 = allp.min(0)
    X1, Y1 = allp.max(0)
    x0, x1 = edges["left"][:, 0].max(), edges["right"][:, 0].min()
    y0, y1 = edges["top"][:, 1].max(), edges["bottom"][:, 1].min()
    s_out = min((nw - 1) / (X1 - X0), (nh - 1) / ((Y1 - Y0) * aspect))
    s_in = max((nw - 1) / (x1 - x0), (nh - 1) / ((y1 - y0) * aspect))

    def centre(s, xa, xb, ya, yb):
        return (nw - 1) / 2 - s * (xa + xb) / 2, (nh - 1) / 2 - s * aspect * (ya + yb) / 2

    cx_out, cy_out = centre(s_out, X0, X1, Y0, Y1)
    cx_in, cy_in = centre(s_in, x0, x1, y0, y1)
    a = float(alpha)
    s = (1 - a) * s_in + a * s_out
    cx = (1 - a) * cx_in + a * cx_out
    cy = (1 - a) * cy_in + a * cy_out
    return np.array([[s, 0.0, cx], [0.0, s * aspect, cy], [0.0, 0.0, 1.0]])


def undistort_maps(K: np.ndarray, dist: np.ndarray, K_new: np.ndarray,
                   new_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Remap tables: for every undistorted pixel, where to sample the distorted image.

    Parameters
    ----------
    K : (3, 3) float, px, intrinsics of the distorted image.
    dist : (5,) float, its OpenCV distortion coefficients.
    K_new : (3, 3) float, px, the undistorted (pinhole) camera.
    new_size : (width, height), px, of the undistorted image.

    Returns
    -------
    map_x : (height, width) float32
        Source column (px) in the distorted image of each undistorted pixel.
    map_y : (height, width) float32
        Source row (px) in the distorted image.
    """
    return cv2.initUndistortRectifyMap(np.asarray(K, np.float64), np.asarray(dist, np.float64), None,
                                       np.asarray(K_new, np.float64), tuple(int(v) for v in new_size),
                                       cv2.CV_32FC1)


def remap(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], nearest: bool = False) -> np.ndarray:
    """Apply remap tables (outside the source image: 0).

    Parameters
    ----------
    image : (h, w) or (h, w, c) array (uint8, uint16 or float32; float64 is computed in float32).
    maps : from :func:`undistort_maps`.
    nearest : nearest-neighbour sampling (for masks) instead of bilinear.

    Returns
    -------
    array of the maps' shape (+ channels), same dtype as ``image``.
    """
    img = np.asarray(image)
    src = img.astype(np.float32) if img.dtype in (np.float64, np.bool_) else img
    out = cv2.remap(src, maps[0], maps[1], cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    if img.dtype == np.bool_:
        return out > 0.5
    return out.astype(img.dtype, copy=False)


def undistort_image(image: np.ndarray, K: np.ndarray, dist: np.ndarray, alpha: float = 1.0,
                    new_size: tuple[int, int] | None = None, nearest: bool = False
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Undistort one image.

    Parameters
    ----------
    image : (h, w) or (h, w, c) array.
    K : (3, 3) float, px, intrinsics.
    dist : (5,) float, OpenCV distortion coefficients.
    alpha : float in [0, 1], see :func:`undistorted_camera`.
    new_size : (width, height), px, of the output (default the input's).
    nearest : bool, nearest-neighbour sampling (masks).

    Returns
    -------
    undistorted : array, the output image.
    K_new : (3, 3) float64, its camera (distortion zero).
    """
    h, w = image.shape[:2]
    size = new_size or (w, h)
    K_new = undistorted_camera(K, dist, (w, h), alpha, size)
    return remap(image, undistort_maps(K, dist, K_new, size), nearest), K_new


def valid_mask(K: np.ndarray, dist: np.ndarray, K_new: np.ndarray, image_size: tuple[int, int],
               new_size: tuple[int, int] | None = None) -> np.ndarray:
    """Pixels of the undistorted image whose source lies inside the distorted image.

    Parameters
    ----------
    K : (3, 3) float, px, intrinsics of the distorted image.
    dist : (5,) float, its OpenCV distortion coefficients.
    K_new : (3, 3) float, px, the undistorted (pinhole) camera.
    image_size : (width, height), px, of the distorted image.
    new_size : (width, height), px, of the undistorted image (default ``image_size``).

    Returns
    -------
    (new_height, new_width) bool.
    """
    w, h = image_size
    mx, my = undistort_maps(K, dist, K_new, new_size or image_size)
    return (mx >= -0.5) & (mx <= w - 0.5) & (my >= -0.5) & (my <= h - 0.5)
