"""Camera models of the stitcher: per-frame parameters to plane-to-pixel matrices, and their residuals.

Every model maps a frame's parameter vector to ``G``, the (3, 3) matrix that takes plane coordinates
``(x, y, 1)`` to the frame's undistorted pixels; the map from frame ``a`` to frame ``b`` is then
``G_b G_a^-1``. The plane is the wall for ``plane`` (``G = K [r1 r2 t]``, a camera pose over it) and the
reference frame's K-normalised image plane for the other models. Parametrising ``G`` around ``K``
(``G = K A`` with ``A`` near the identity) keeps all parameters of the same order, so a single step size
fits all of them.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation


def plane_model(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera poses over the wall plane to plane-to-pixel matrices ``K [r1 r2 t]``.

    Parameters
    ----------
    P : (m, 6) float
        Per frame ``[rotation vector (rad), translation]``, camera-from-plane (plane units).
    K : (3, 3) float
        Intrinsics of the undistorted frames (px).

    Returns
    -------
    (m, 3, 3) float64
    """
    R = Rotation.from_rotvec(P[:, :3]).as_matrix()
    M = np.stack([R[:, :, 0], R[:, :, 1], P[:, 3:6]], axis=2)
    return K[None] @ M


def homography_model(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Free homographies ``K [[1+p0, p1, p2], [p3, 1+p4, p5], [p6, p7, 1]]``.

    Parameters
    ----------
    P : (m, 8) float
        Per frame the eight free entries, in K-normalised coordinates.
    K : (3, 3) float
        Intrinsics (px).

    Returns
    -------
    (m, 3, 3) float64
    """
    A = np.empty((len(P), 3, 3))
    A[:, 0, 0] = 1 + P[:, 0]
    A[:, 0, 1] = P[:, 1]
    A[:, 0, 2] = P[:, 2]
    A[:, 1, 0] = P[:, 3]
    A[:, 1, 1] = 1 + P[:, 4]
    A[:, 1, 2] = P[:, 5]
    A[:, 2, 0] = P[:, 6]
    A[:, 2, 1] = P[:, 7]
    A[:, 2, 2] = 1.0
    return K[None] @ A


def affine_model(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Affine maps in K-normalised coordinates: :func:`homography_model` with ``p6 = p7 = 0``.

    Parameters
    ----------
    P : (m, 6) float
        Per frame ``[a00 - 1, a01, a02, a10, a11 - 1, a12]``.
    K : (3, 3) float
        Intrinsics (px).

    Returns
    -------
    (m, 3, 3) float64
    """
    return homography_model(np.hstack([P, np.zeros((len(P), 2))]), K)


def similarity_model(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Similarities ``K [[1+a, -b, tx], [b, 1+a, ty], [0, 0, 1]]`` (the model of OpenCV's SCANS stitcher).

    Parameters
    ----------
    P : (m, 4) float
        Per frame ``[a, b, tx, ty]`` in K-normalised coordinates.
    K : (3, 3) float
        Intrinsics (px).

    Returns
    -------
    (m, 3, 3) float64
    """
    A = np.zeros((len(P), 3, 3))
    A[:, 0, 0] = A[:, 1, 1] = 1 + P[:, 0]
    A[:, 1, 0] = P[:, 1]
    A[:, 0, 1] = -P[:, 1]
    A[:, 0, 2] = P[:, 2]
    A[:, 1, 2] = P[:, 3]
    A[:, 2, 2] = 1.0
    return K[None] @ A


#: Camera models: name -> (parameters to plane-to-pixel matrices, parameters per frame).
MODELS: dict[str, tuple[Callable[[np.ndarray, np.ndarray], np.ndarray], int]] = {
    "plane": (plane_model, 6), "homography": (homography_model, 8), "affine": (affine_model, 6),
    "similarity": (similarity_model, 4)}


def decompose_plane(G: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The camera pose over the plane of a plane-to-pixel matrix ``G ~ K [r1 r2 t]`` (Zhang's decomposition).

    The rotation is orthonormalised (nearest rotation by SVD) and the sign chosen so that ``t_z > 0``
    (the plane in front of the camera).

    Parameters
    ----------
    G : (3, 3) float
        Plane-to-pixel matrix, any scale.
    K : (3, 3) float
        Intrinsics (px).

    Returns
    -------
    (6,) float64
        ``[rotation vector (rad), translation]``.
    """
    B = np.linalg.inv(K) @ G
    lam = 2.0 / (np.linalg.norm(B[:, 0]) + np.linalg.norm(B[:, 1]))
    if B[2, 2] * lam < 0:
        lam = -lam
    r1, r2, t = lam * B[:, 0], lam * B[:, 1], lam * B[:, 2]
    R = np.column_stack([r1, r2, np.cross(r1, r2)])
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        R = U @ np.diag([1, 1, -1]) @ Vt
    return np.concatenate([Rotation.from_matrix(R).as_rotvec(), t])


def params_from_G(G: np.ndarray, K: np.ndarray, model: str) -> np.ndarray:
    """Initial parameters of ``model`` nearest to a plane-to-pixel matrix.

    Parameters
    ----------
    G : (3, 3) float
        Plane-to-pixel matrix (any scale).
    K : (3, 3) float
        Intrinsics (px).
    model : str
        A key of :data:`MODELS`.

    Returns
    -------
    (d,) float64
        The model's parameters (``d`` from :data:`MODELS`).
    """
    if model == "plane":
        return decompose_plane(G, K)
    A = np.linalg.inv(K) @ G
    A = A / A[2, 2]
    if model == "homography":
        return np.array([A[0, 0] - 1, A[0, 1], A[0, 2], A[1, 0], A[1, 1] - 1, A[1, 2], A[2, 0], A[2, 1]])
    if model == "affine":
        return np.array([A[0, 0] - 1, A[0, 1], A[0, 2], A[1, 0], A[1, 1] - 1, A[1, 2]])
    return np.array([0.5 * (A[0, 0] + A[1, 1]) - 1, 0.5 * (A[1, 0] - A[0, 1]), A[0, 2], A[1, 2]])


def hom_apply(G: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply one homography per point.

    Parameters
    ----------
    G : (m, 3, 3) float
        Homographies.
    p : (m, 2) float
        Points (px).

    Returns
    -------
    (m, 2) float64
    """
    out = np.empty((len(p), 2))
    _hom_into(np.asarray(G, np.float64).reshape(-1, 9), np.asarray(p, np.float64), out)
    return out


def _hom_into(g: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """``out = hom_apply(G, p)`` with ``g = G.reshape(-1, 9)``, written out per element: no homogeneous (m, 3)
    copy and no batched (m, 3, 3) product, which cost more than the arithmetic in the adjustment's inner loop."""
    x, y = p[:, 0], p[:, 1]
    den = g[:, 6] * x + g[:, 7] * y + g[:, 8]
    np.divide(g[:, 0] * x + g[:, 1] * y + g[:, 2], den, out=out[:, 0])
    np.divide(g[:, 3] * x + g[:, 4] * y + g[:, 5], den, out=out[:, 1])


def pair_residuals(Ga: np.ndarray, Gb: np.ndarray, pidx: np.ndarray, pi: np.ndarray, pj: np.ndarray,
                   w: np.ndarray | None = None) -> np.ndarray:
    """Symmetric transfer residuals of matches, ``G_b G_a^-1 p_i - p_j`` and ``G_a G_b^-1 p_j - p_i``.

    Both directions count, so that neither frame of a pair is privileged (a one-way error lets the
    adjustment shrink the frame it maps into).

    Parameters
    ----------
    Ga : (npairs, 3, 3) float
        Plane-to-pixel matrices of each pair's first frame.
    Gb : (npairs, 3, 3) float
        Plane-to-pixel matrices of each pair's second frame.
    pidx : (m,) int
        The pair of every match.
    pi : (m, 2) float
        Match pixels in the pair's first frame (px).
    pj : (m, 2) float
        Match pixels in the pair's second frame (px).
    w : (m,) float or None
        Match weights multiplying the residuals.

    Returns
    -------
    (m, 4) float64
        px: the first two columns in frame b, the last two in frame a.
    """
    Hab = (Gb @ np.linalg.inv(Ga)).reshape(-1, 9)
    Hba = (Ga @ np.linalg.inv(Gb)).reshape(-1, 9)
    r = np.empty((len(pidx), 4))
    _hom_into(Hab[pidx], pi, r[:, :2])
    _hom_into(Hba[pidx], pj, r[:, 2:])
    r[:, :2] -= pj
    r[:, 2:] -= pi
    if w is not None:
        r *= w[:, None]
    return r


def frame_corners(w: int, h: int) -> np.ndarray:
    """Corner pixel centres of a ``w x h`` frame, (4, 2) float64, clockwise from the top left."""
    return np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)


def overlap_fraction(Hab: np.ndarray, w: int, h: int, n: int = 9) -> np.ndarray:
    """Fraction of an ``n x n`` grid of frame a that lands inside frame b.

    Parameters
    ----------
    Hab : (k, 3, 3) float
        Maps from frame-a pixels to frame-b pixels.
    w : int
        Frame width (px).
    h : int
        Frame height (px).
    n : int
        Grid points per side.

    Returns
    -------
    (k,) float64 in [0, 1].
    """
    u, v = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    g = np.column_stack([u.ravel(), v.ravel(), np.ones(n * n)])
    q = np.einsum("kij,nj->kni", Hab, g)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = q[..., 0] / q[..., 2], q[..., 1] / q[..., 2]
    inside = (q[..., 2] > 0) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    return inside.mean(axis=1)
