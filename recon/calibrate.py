"""Chessboard calibration of a capsule camera: corner detection, ``cv2.calibrateCamera``, reprojection error.

Pure functions over arrays (8-bit or 16-bit grey/colour images as numpy arrays); reading files and writing
``camera.json`` happen in :mod:`recon.commands.calibrate`.

Corner detection (``method``):

- ``"classic"``: ``cv2.findChessboardCorners`` (adaptive threshold, normalised image) refined by
  ``cv2.cornerSubPix``: OpenCV's own calibration regression procedure, which reproduces its published
  figures on its sample images.
- ``"sb"``: ``cv2.findChessboardCornersSB`` (exhaustive, accuracy mode): more robust on small, blurred,
  strongly distorted and unevenly lit capsule images.
- ``"auto"`` (default): ``sb`` to find the board, its corners refined by ``cornerSubPix``; ``classic`` for
  the views where ``sb`` finds no board. On rendered NanEye boards (20 views, simgi calib) the refinement
  brings the worst corner error from 0.58 px to 0.31 px and the distortion-field error from 0.68 px to
  0.12 px; ``classic`` alone misses the most distorted views. On OpenCV's sample images ``classic``
  reproduces OpenCV's regression figures exactly (its test's procedure) and ``sb`` misses one view.

The camera model is OpenCV's pinhole + Brown-Conrady ``dist = [k1, k2, p1, p2, k3]`` (DESIGN.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import cv2
import numpy as np

from simgi.camera import undistort_normalized

#: Corner-detection methods understood by :func:`find_chessboard`.
METHODS = ("auto", "classic", "sb")


def parse_pattern(text: str) -> tuple[int, int]:
    """Parse a ``COLSxROWS`` inner-corner count such as ``"9x6"``.

    Parameters
    ----------
    text : str, e.g. ``"9x6"`` (columns x rows of inner corners, both >= 2).

    Returns
    -------
    (cols, rows) : tuple of int.

    Raises
    ------
    ValueError
        When ``text`` is not two integers >= 2 separated by ``x``.
    """
    m = re.fullmatch(r"\s*(\d+)\s*[xX*,]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise ValueError(f"--pattern '{text}': expected COLSxROWS inner corners, two integers >= 2, e.g. 9x6")
    return int(m.group(1)), int(m.group(2))


def board_points(pattern: tuple[int, int], square_mm: float) -> np.ndarray:
    """Object points of the inner corners in the board frame, row by row (OpenCV's order).

    Parameters
    ----------
    pattern : (cols, rows) inner corners.
    square_mm : float, mm, side of one square.

    Returns
    -------
    (cols * rows, 3) float32, mm, z = 0.
    """
    cols, rows = pattern
    pts = np.zeros((cols * rows, 3), np.float32)
    pts[:, :2] = np.indices((cols, rows)).T.reshape(-1, 2) * float(square_mm)
    return pts


def to_gray8(image: np.ndarray) -> np.ndarray:
    """Any grey/colour image (uint8, uint16 or float in [0, 1]) as 8-bit grey, for the corner detectors.

    Parameters
    ----------
    image : (h, w) or (h, w, 3|4) array; colour is BGR(A) as OpenCV reads it.

    Returns
    -------
    (h, w) uint8.
    """
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        return np.round(img.astype(np.float32) / 257.0).astype(np.uint8)
    f = np.nan_to_num(img.astype(np.float32))
    return np.clip(np.round(f * 255.0), 0, 255).astype(np.uint8)


def _subpix_window(corners: np.ndarray, pattern: tuple[int, int], window: int) -> int:
    """Half-size of the cornerSubPix window: ``window`` but at most 40 % of the smallest corner spacing."""
    cols, rows = pattern
    c = corners.reshape(rows, cols, 2)
    d = min(np.linalg.norm(np.diff(c, axis=1), axis=2).min(), np.linalg.norm(np.diff(c, axis=0), axis=2).min())
    return int(max(2, min(window, np.floor(0.4 * d))))


def find_chessboard(image: np.ndarray, pattern: tuple[int, int], method: str = "auto",
                    subpix_window: int = 5) -> np.ndarray | None:
    """Detect the inner corners of a chessboard.

    Parameters
    ----------
    image : (h, w) or (h, w, 3) array, uint8/uint16/float.
    pattern : (cols, rows) inner corners.
    method : ``"auto"``, ``"classic"`` or ``"sb"`` (see the module docstring).
    subpix_window : half-size (px) of the ``cornerSubPix`` window for ``classic`` (OpenCV's test uses 5);
        reduced automatically where the squares are small.

    Returns
    -------
    (cols * rows, 2) float32 pixel coordinates in OpenCV's order, or None when no board is found.
    """
    if method not in METHODS:
        raise ValueError(f"corner method '{method}': expected one of {', '.join(METHODS)}")
    gray = to_gray8(image)
    term = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.1)
    if method in ("auto", "sb"):
        ok, c = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if ok:
            c = c.reshape(-1, 1, 2).astype(np.float32)
            if method == "auto":
                w = _subpix_window(c, pattern, subpix_window)
                fine = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-3)
                c = cv2.cornerSubPix(gray, c, (w, w), (-1, -1), fine)
            return c.reshape(-1, 2)
        if method == "sb":
            return None
    ok, c = cv2.findChessboardCorners(gray, pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                      | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    w = _subpix_window(c, pattern, subpix_window)
    c = cv2.cornerSubPix(gray, c, (w, w), (-1, -1), term)
    return c.reshape(-1, 2).astype(np.float32)


@dataclass(frozen=True)
class CalibrationResult:
    """What :func:`calibrate` found.

    Reprojection figures, both in px: ``rms_px`` is OpenCV's (root mean square of the per-coordinate-pair
    error norms over all points) and ``mean_error_px`` is the mean of the per-point error norms (MATLAB's
    "mean reprojection error", which the EndoSLAM / PillCam calibrations publish).
    """

    K: np.ndarray
    """(3, 3) float64 intrinsic matrix, px."""
    dist: np.ndarray
    """(5,) float64 ``[k1, k2, p1, p2, k3]``."""
    image_size: tuple[int, int]
    """(width, height) px."""
    rms_px: float
    """OpenCV's RMS reprojection error over all points (px)."""
    mean_error_px: float
    """Mean per-point reprojection error norm (px)."""
    per_view_rms_px: np.ndarray
    """(n_views,) RMS reprojection error of each used view (px)."""
    image_points: list[np.ndarray]
    """Detected corners of each used view, (n_corners, 2) float32 px."""
    object_points: np.ndarray
    """(n_corners, 3) float32 board points, mm."""
    rvecs: list[np.ndarray] = field(repr=False)
    """Board-to-camera rotation (Rodrigues, (3,) float64) of each used view."""
    tvecs: list[np.ndarray] = field(repr=False)
    """Board-to-camera translation ((3,) float64, mm) of each used view."""
    intrinsics_std: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    """(4,) float64 standard deviations of fx, fy, cx, cy (px) estimated by ``cv2.calibrateCameraExtended``:
    large values (a few % of fx) mean the views do not constrain the camera (too few tilted views, board
    never near the image corners) and the coefficients trade off against the focal length."""
    dist_std: np.ndarray = field(default_factory=lambda: np.full(5, np.nan))
    """(5,) float64 standard deviations of k1, k2, p1, p2, k3 (0 for fixed coefficients)."""
    used: tuple[str, ...] = ()
    """Names of the views that were used (a board was found)."""
    failed: tuple[str, ...] = ()
    """Names of the views where no board was found."""


def reprojection_errors(object_points: np.ndarray, image_points: list[np.ndarray], rvecs, tvecs,
                        K: np.ndarray, dist: np.ndarray) -> list[np.ndarray]:
    """Per-point reprojection error norms of each view.

    Parameters
    ----------
    object_points : (n, 3) float, mm.
    image_points : list of (n, 2) float px.
    rvecs : list of (3,) float, Rodrigues rotation of each view (board -> camera).
    tvecs : list of (3,) float, mm, translation of each view (board -> camera).
    K : (3, 3) float, px, intrinsics.
    dist : (5,) float, OpenCV distortion coefficients.

    Returns
    -------
    list of (n,) float64 error norms, px.
    """
    out = []
    for ip, r, t in zip(image_points, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(np.asarray(object_points, np.float64), r, t, K, dist)
        out.append(np.linalg.norm(proj.reshape(-1, 2) - np.asarray(ip, np.float64).reshape(-1, 2), axis=1))
    return out


def calibrate(images: list[np.ndarray], pattern: tuple[int, int], square_mm: float, *,
              names: list[str] | None = None, method: str = "auto", flags: int = 0,
              subpix_window: int = 5) -> CalibrationResult:
    """Calibrate a camera from chessboard views.

    Parameters
    ----------
    images : list of (h, w) or (h, w, 3) arrays, all the same size.
    pattern : (cols, rows) inner corners.
    square_mm : float, mm, square side (the unit of the recovered translations).
    names : names of the views for messages (default ``view0``, ``view1``...).
    method : corner detector, see :func:`find_chessboard`.
    flags : ``cv2.calibrateCamera`` flags (0 = 5 distortion terms, as OpenCV's test; e.g.
        ``cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3`` for MATLAB's two-coefficient radial model).
    subpix_window : see :func:`find_chessboard`.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    ValueError
        No images, images of different sizes, or no board in enough views (the message lists the views
        where the board was not found).
    """
    if not images:
        raise ValueError("no calibration images given")
    names = list(names) if names is not None else [f"view{i}" for i in range(len(images))]
    sizes = {(im.shape[1], im.shape[0]) for im in images}
    if len(sizes) != 1:
        raise ValueError(f"calibration images differ in size: {sorted(sizes)}; expected one camera's views")
    size = sizes.pop()
    if not square_mm > 0:
        raise ValueError(f"--square {square_mm}: expected a positive square size in mm")
    obj = board_points(pattern, square_mm)
    used, failed, ips = [], [], []
    for name, im in zip(names, images, strict=True):
        c = find_chessboard(im, pattern, method, subpix_window)
        (failed if c is None else used).append(name)
        if c is not None:
            ips.append(c)
    if len(ips) < 3:
        raise ValueError(f"chessboard {pattern[0]}x{pattern[1]} found in {len(ips)} of {len(images)} images "
                        f"(need at least 3); not found in: {', '.join(failed)}. Check --pattern (inner corners, "
                        "COLSxROWS) and the images")
    rms, K, dist, rvecs, tvecs, std_in, _std_ex, _ = cv2.calibrateCameraExtended(
        [obj] * len(ips), ips, size, None, None, flags=flags)
    std_in = np.asarray(std_in, np.float64).ravel()
    dist = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    dist = np.concatenate([dist, np.zeros(5)])[:5]
    rvecs = [np.asarray(r, np.float64).ravel() for r in rvecs]
    tvecs = [np.asarray(t, np.float64).ravel() for t in tvecs]
    errs = reprojection_errors(obj, ips, rvecs, tvecs, K, dist)
    return CalibrationResult(
        K=np.asarray(K, np.float64), dist=dist, image_size=size, rms_px=float(rms),
        mean_error_px=float(np.concatenate(errs).mean()),
        per_view_rms_px=np.array([np.sqrt(np.mean(e ** 2)) for e in errs]), image_points=ips,
        object_points=obj, rvecs=rvecs, tvecs=tvecs, intrinsics_std=std_in[:4].copy(),
        dist_std=np.concatenate([std_in[4:9], np.zeros(5)])[:5], used=tuple(used), failed=tuple(failed))


def distortion_displacement(K: np.ndarray, dist: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Pixel displacement caused by the lens distortion at distorted pixels ``uv``.

    ``D(u) = u - K [x_u; 1]`` with ``x_u`` the undistorted normalised coordinates of ``u`` (Newton-inverted
    to ~1e-15, not OpenCV's 5 iterations). Coefficients trade off against each other and against K, so two
    calibrations are compared by this field, not by their coefficients.

    Parameters
    ----------
    K : (3, 3) float, px, intrinsics.
    dist : (5,) float, OpenCV distortion coefficients.
    uv : (n, 2) float, px, distorted pixel coordinates.

    Returns
    -------
    (n, 2) float64 displacement, px.
    """
    K = np.asarray(K, np.float64)
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
    xn = (uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0]
    xu = undistort_normalized(np.stack([xn, yn], 1), np.asarray(dist, np.float64))
    pu = np.stack([K[0, 0] * xu[:, 0] + K[0, 1] * xu[:, 1] + K[0, 2], K[1, 1] * xu[:, 1] + K[1, 2]], 1)
    return uv - pu


def corner_hull_mask(image_points: list[np.ndarray], image_size: tuple[int, int]) -> np.ndarray:
    """The calibrated area: pixels inside the convex hull of all detected corners.

    Parameters
    ----------
    image_points : list of (n, 2) float px.
    image_size : (width, height).

    Returns
    -------
    (height, width) bool.
    """
    w, h = image_size
    pts = np.concatenate([np.asarray(p, np.float32).reshape(-1, 2) for p in image_points])
    hull = cv2.convexHull(pts)
    # rasterise the hull with sub-pixel precision (shift 8) so pixel centres on its edge are decided exactly
    mask = np.zeros((h, w), np.uint8)
    cv2.fillConvexPoly(mask, np.round(hull.reshape(-1, 2) * 256).astype(np.int32), 1, cv2.LINE_8, 8)
    return mask.astype(bool)


def distortion_field_error(K_est: np.ndarray, dist_est: np.ndarray, K_true: np.ndarray, dist_true: np.ndarray,
                           mask: np.ndarray) -> np.ndarray:
    """Norm of the difference of two calibrations' distortion displacement fields at every masked pixel.

    Parameters
    ----------
    K_est : (3, 3) float, px, the estimated intrinsics.
    dist_est : (5,) float, the estimated distortion coefficients.
    K_true : (3, 3) float, px, the true intrinsics.
    dist_true : (5,) float, the true distortion coefficients.
    mask : (h, w) bool, the pixels to compare (e.g. :func:`corner_hull_mask`).

    Returns
    -------
    (m,) float64, px, one value per masked pixel.
    """
    v, u = np.nonzero(mask)
    uv = np.stack([u, v], 1).astype(np.float64)
    d = distortion_displacement(K_est, dist_est, uv) - distortion_displacement(K_true, dist_true, uv)
    return np.linalg.norm(d, axis=1)
