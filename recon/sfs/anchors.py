"""Near-light SfS depth corrected by the triangulated points of the camera path (anchors).

Per-frame near-light SfS gets the shading's detail right and its low frequencies wrong: its smoothness prior
and the albedo prior bend the whole depth map where rugae occlude or the wall turns away. The points that
structure from motion triangulates are consistent across many views and, once the path has its metric
scale, metric. Each frame's depth is therefore multiplied by a smooth field ``exp(g(u, v))`` fitted to the
log ratios ``log(z_point / z_sfs)`` at the points it observes: ``g`` is bilinear on a coarse grid of nodes
(``cells`` along the longer image side), fitted by robust least squares (Huber weights, iterated) with a
first-difference smoothness penalty between neighbouring nodes, so cells without points follow their
neighbours and single wrong points barely count. The shading's detail stays; the points set the shape.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.linalg import spsolve


@dataclass(frozen=True)
class AnchorOptions:
    """How the anchor field is fitted (:func:`anchor_field`)."""

    cells: int = 0
    """Grid cells along the longer image side (nodes: one more per axis); 0: from the number of points, so
    that there are about ``points_per_node`` of them per node (at most ``max_cells``)."""
    points_per_node: float = 3.0
    """Points per grid node the automatic ``cells`` aims at."""
    max_cells: int = 32
    """Most cells along the longer side (automatic ``cells``)."""
    smoothness: float | None = None
    """Weight of the squared first differences between neighbouring nodes, relative to the data term
    (which is normalised by the number of points); None: chosen per frame from ``smoothness_choices`` by
    two-fold cross-validation on the points (fit on one half, mean absolute residual on the other), because
    how noisy the points are differs between cameras and paths."""
    smoothness_choices: tuple[float, ...] = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
    """Candidates of the cross-validated ``smoothness``."""
    huber: float = 1.5
    """Huber threshold in robust standard deviations of the log-ratio residuals."""
    iterations: int = 5
    """Reweighting rounds of the robust fit."""
    min_points: int = 30
    """Frames with fewer valid points are left uncorrected."""
    pull: float = 1e-6
    """Weight of the pull of every node towards the frame's median log ratio (relative to the data term):
    where no point is near, the field tends to the frame's median correction instead of carrying the value
    of the nearest supported nodes outwards."""


def _interp_matrix(n_px: int, n_nodes: int, cell_px: float) -> sparse.csr_matrix:
    """(n_px, n_nodes) linear interpolation from nodes at ``k * cell_px`` to pixel centres ``0 .. n_px - 1``."""
    x = np.clip(np.arange(n_px) / cell_px, 0, n_nodes - 1 - 1e-9)
    k = np.floor(x).astype(int)
    t = x - k
    rows = np.repeat(np.arange(n_px), 2)
    cols = np.stack([k, np.minimum(k + 1, n_nodes - 1)], 1).ravel()
    vals = np.stack([1 - t, t], 1).ravel()
    return sparse.csr_matrix((vals, (rows, cols)), shape=(n_px, n_nodes))


def _difference_operator(ny: int, nx: int) -> sparse.csr_matrix:
    """First differences between horizontally and vertically neighbouring nodes of an (ny, nx) grid."""
    idx = np.arange(ny * nx).reshape(ny, nx)
    pairs = [(idx[:, :-1].ravel(), idx[:, 1:].ravel()), (idx[:-1, :].ravel(), idx[1:, :].ravel())]
    a = np.concatenate([p[0] for p in pairs])
    b = np.concatenate([p[1] for p in pairs])
    m = len(a)
    rows = np.repeat(np.arange(m), 2)
    return sparse.csr_matrix((np.tile([1.0, -1.0], m), (rows, np.stack([a, b], 1).ravel())), shape=(m, ny * nx))


def _robust_fit(A: sparse.csr_matrix, r: np.ndarray, DtD: sparse.csr_matrix, lam: float, med: float,
                o: AnchorOptions) -> np.ndarray:
    """Node values ``g`` minimising ``sum_i w_i (A g - r)_i^2 / n + lam |D g|^2 + pull |g - med|^2``,
    the Huber weights ``w`` iterated ``o.iterations`` times."""
    n_nodes = A.shape[1]
    reg = lam * DtD + o.pull * sparse.identity(n_nodes)
    wts = np.ones(len(r))
    g = np.full(n_nodes, med)
    for _ in range(max(1, o.iterations)):
        W = sparse.diags(wts / len(r))
        g = spsolve((A.T @ W @ A + reg).tocsc(), A.T @ (W @ r) + o.pull * med)
        e = r - A @ g
        s = 1.4826 * float(np.median(np.abs(e - np.median(e)))) + 1e-9
        a = np.abs(e) / (o.huber * s)
        wts = np.where(a <= 1, 1.0, 1.0 / np.maximum(a, 1e-12))
    return g


def _log_ratios(z: np.ndarray, uv: np.ndarray, z_points: np.ndarray, z_at_points: np.ndarray | None
                ) -> np.ndarray:
    """``log(z_point / z_sfs)`` at ``uv`` (nan where either depth is missing or across a depth edge)."""
    from recon.correspondence import sample_depth

    zs = sample_depth(z, uv) if z_at_points is None else np.asarray(z_at_points, np.float64)
    zp = np.asarray(z_points, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((zs > 0) & (zp > 0), np.log(zp / zs), np.nan)


@dataclass
class _Grid:
    """The points of one frame on the node grid: bilinear weights ``A`` (n, nodes), ``DtD`` of the node
    differences, the usable log ratios ``r`` and the grid's geometry."""

    A: sparse.csr_matrix
    DtD: sparse.csr_matrix
    r: np.ndarray
    med: float
    cells: int
    cell: float
    nx: int
    ny: int


def _grid(shape: tuple[int, int], uv: np.ndarray, log_ratio: np.ndarray, o: AnchorOptions
          ) -> tuple[_Grid | None, int]:
    """:class:`_Grid` of the usable points (inside the image, finite ratio), None below ``o.min_points``;
    and how many points are usable."""
    h, w = shape
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    r = np.asarray(log_ratio, np.float64).ravel()
    ok = np.isfinite(r) & np.isfinite(uv).all(1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & \
        (uv[:, 0] <= w - 1) & (uv[:, 1] <= h - 1)
    if ok.sum() < o.min_points:
        return None, int(ok.sum())
    uv, r = uv[ok], r[ok]
    cells = o.cells or int(np.clip(round(np.sqrt(len(r) / o.points_per_node * max(h, w) / min(h, w))) - 1, 2,
                                   o.max_cells))
    cell = max(h, w) / float(cells)
    nx, ny = int(np.ceil((w - 1) / cell)) + 1, int(np.ceil((h - 1) / cell)) + 1
    # bilinear weights of each point on its 4 nodes
    x, y = np.minimum(uv[:, 0] / cell, nx - 1 - 1e-9), np.minimum(uv[:, 1] / cell, ny - 1 - 1e-9)
    i0, j0 = np.floor(x).astype(int), np.floor(y).astype(int)
    tx, ty = x - i0, y - j0
    cols = np.stack([j0 * nx + i0, j0 * nx + i0 + 1, (j0 + 1) * nx + i0, (j0 + 1) * nx + i0 + 1], 1)
    vals = np.stack([(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty], 1)
    A = sparse.csr_matrix((vals.ravel(), (np.repeat(np.arange(len(r)), 4), cols.ravel())), shape=(len(r), nx * ny))
    D = _difference_operator(ny, nx)
    return _Grid(A, (D.T @ D).tocsr(), r, float(np.median(r)), cells, cell, nx, ny), len(r)


def _cv_scores(g: _Grid, o: AnchorOptions) -> list[float]:
    """Two-fold cross-validation of each of ``o.smoothness_choices``: the held-out absolute residuals (L1:
    robust to the wrong points), summed over both halves."""
    half = np.random.default_rng(0).random(len(g.r)) < 0.5
    scores = []
    for cand in o.smoothness_choices:
        sc = 0.0
        for fit_on in (half, ~half):
            nodes = _robust_fit(g.A[fit_on], g.r[fit_on], g.DtD, cand, g.med, o)
            sc += float(np.sum(np.abs(g.r[~fit_on] - g.A[~fit_on] @ nodes)))
        scores.append(sc)
    return scores


def _clipped_rms(e: np.ndarray) -> float:
    """RMS of ``e`` with each value clipped at 3 robust standard deviations (about the median's spread)."""
    return float(np.sqrt(np.mean(np.minimum(e ** 2, (3 * 1.4826 * np.median(np.abs(e))) ** 2))))


def anchor_field(shape: tuple[int, int], uv: np.ndarray, log_ratio: np.ndarray,
                 options: AnchorOptions | None = None) -> tuple[np.ndarray | None, dict]:
    """The smooth log-correction field of one frame (module docstring).

    Parameters
    ----------
    shape : (h, w), px, the depth map's size.
    uv : (n, 2) float, px, where the points are observed (pixel centres at integer coordinates).
    log_ratio : (n,) float, ``log(z_point / z_sfs)`` at ``uv`` (dimensionless; nan = not usable).
    options : AnchorOptions or None (defaults).

    Returns
    -------
    field : (h, w) float64 or None
        ``g``: the depth is to be multiplied by ``exp(g)``; None when fewer than ``min_points`` are usable.
    info : dict
        ``points`` (usable), ``cells``, ``smoothness`` (used), ``cv_scores`` (summed held-out absolute
        residuals per ``smoothness_choices``, when chosen here), ``median`` (of the log ratios), ``rms_before``
        / ``rms_after`` (robust RMS of the log-ratio residuals at the points before and after the correction).
    """
    o = options or AnchorOptions()
    h, w = shape
    g, n = _grid(shape, uv, log_ratio, o)
    info: dict = {"points": n}
    if g is None:
        return None, info
    info.update(cells=g.cells, median=g.med)
    lam = o.smoothness
    if lam is None:
        info["cv_scores"] = _cv_scores(g, o)
        lam = o.smoothness_choices[int(np.argmin(info["cv_scores"]))]
    info["smoothness"] = float(lam)
    nodes = _robust_fit(g.A, g.r, g.DtD, lam, g.med, o)
    info["rms_before"] = _clipped_rms(g.r - g.med)
    info["rms_after"] = _clipped_rms(g.r - g.A @ nodes)
    G = nodes.reshape(g.ny, g.nx)
    field = _interp_matrix(h, g.ny, g.cell) @ (_interp_matrix(w, g.nx, g.cell) @ G.T).T
    return np.asarray(field), info


def smoothness_scores(z: np.ndarray, uv: np.ndarray, z_points: np.ndarray, options: AnchorOptions | None = None
                      ) -> list[float] | None:
    """One frame's cross-validation scores of ``smoothness_choices`` (for :func:`run_smoothness`), without
    the final fit; None with too few usable points. Arguments as :func:`anchored_depth`'s."""
    o = options or AnchorOptions()
    g, _ = _grid(np.shape(z), uv, _log_ratios(np.asarray(z, np.float64), uv, z_points, None), o)
    return None if g is None else _cv_scores(g, o)


def run_smoothness(scores: list[list[float] | None], options: AnchorOptions | None = None) -> float | None:
    """One ``smoothness`` for every frame of a run: the choice with the least held-out residual summed over
    the frames' cross-validations (:func:`smoothness_scores`), so that neighbouring frames get equally smooth
    corrections (a fused map needs them consistent); None when no frame has scores."""
    o = options or AnchorOptions()
    scores = [s for s in scores if s]
    if not scores:
        return None
    return float(o.smoothness_choices[int(np.argmin(np.sum(np.array(scores), axis=0)))])


def anchored_depth(z: np.ndarray, uv: np.ndarray, z_points: np.ndarray, options: AnchorOptions | None = None,
                   z_at_points: np.ndarray | None = None) -> tuple[np.ndarray, dict]:
    """One frame's SfS depth multiplied by the anchor field of its points.

    Parameters
    ----------
    z : (h, w) float, mm, the SfS z-depth (0 = none).
    uv : (n, 2) float, px, the points' observations in this frame.
    z_points : (n,) float, mm, the points' z-depth in this camera (metric path).
    options : AnchorOptions or None.
    z_at_points : (n,) float or None, mm, ``z`` sampled at ``uv`` (nan across depth edges); default: bilinear
        :func:`recon.correspondence.sample_depth`.

    Returns
    -------
    z' : (h, w) float64, mm (0 where ``z`` is 0); ``z`` itself (as float64) when too few points.
    info : dict, :func:`anchor_field`'s, plus ``applied`` (bool).
    """
    z = np.asarray(z, np.float64)
    field, info = anchor_field(z.shape, uv, _log_ratios(z, uv, z_points, z_at_points), options)
    info["applied"] = field is not None
    if field is None:
        return z, info
    return np.where(z > 0, z * np.exp(field), 0.0), info
