"""Bundle adjustment of the stitcher: every frame's camera parameters over all inlier matches at once.

1. Initial parameters (:func:`initial_parameters`): the pair homographies chained along the maximum
   spanning tree of the pair graph (weights: inliers) from a reference frame, each chained map turned into
   the camera model's parameters. The reference fixes the gauge: for ``plane`` its optical axis hits the
   plane origin at unit distance with yaw 0 (its tilt to the plane stays free), for the other models its
   map is ``K``.
2. Robust adjustment (:func:`adjust`): the symmetric transfer error of all matches under a Huber loss
   (``huber_px``), minimised by Levenberg-Marquardt on the normal equations (:func:`levenberg_marquardt`;
   the Jacobian by forward differences, 2 evaluations per parameter slot since every residual depends on
   its pair's two frames only). Then matches whose residual exceeds ``outlier_px`` are dropped and a plain
   least-squares refinement runs on the rest: the Huber loss down-weights outliers but still lets them
   pull. :func:`scipy.optimize.least_squares` is the alternative solver (``adjuster``); at the same error it
   was an order of magnitude slower on these problems (docs/notes.md#bundle-adjustment-solver), because
   its trust-region steps go through an iterative solver where the normal equations here are only 6 rows
   per frame.

:func:`holdout_px` scores a mosaic on matches it was not adjusted on (the loop-pair hold-out check).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares
from scipy.sparse.csgraph import minimum_spanning_tree

from recon.stitch.match import Pair
from recon.stitch.models import MODELS, overlap_fraction, pair_residuals, params_from_G
from recon.stitch.params import StitchParams

#: Levenberg-Marquardt stops when a step lowers the cost by less than this per residual (px^2).
LM_ABS_DECREASE_PX2 = 1e-6


class Problem:
    """Matches grouped by frame pair, and the free parameters of the frames, with one fixed gauge.

    Parameters
    ----------
    model : str
        A key of :data:`recon.stitch.models.MODELS`.
    K : (3, 3) float
        Intrinsics of the undistorted frames (px).
    n_frames : int
        Frames in the adjustment.
    ref : int
        The gauge frame (row of the parameters).
    pair_a : (npairs,) int
        First frame of every pair.
    pair_b : (npairs,) int
        Second frame of every pair.
    pidx : (m,) int
        The pair of every match.
    pi : (m, 2) float
        Match pixels in the pair's first frame (px).
    pj : (m, 2) float
        Match pixels in the pair's second frame (px).
    weights : (m,) float or None
        Match weights multiplying the residuals.
    """

    def __init__(self, model: str, K: np.ndarray, n_frames: int, ref: int, pair_a: np.ndarray,
                 pair_b: np.ndarray, pidx: np.ndarray, pi: np.ndarray, pj: np.ndarray,
                 weights: np.ndarray | None = None):
        self.K = K
        self.G, self.d = MODELS[model]
        self.n, self.ref = n_frames, ref
        self.pair_a, self.pair_b, self.pidx, self.pi, self.pj = pair_a, pair_b, pidx, pi, pj
        self.w = weights
        free = np.ones((n_frames, self.d), bool)
        if model == "plane":
            free[ref, 2:] = False  # reference: yaw 0, optical axis through the plane origin at distance 1
        else:
            free[ref, :] = False  # reference: G = K
        self.free = free
        self.col = np.full((n_frames, self.d), -1)
        self.col[free] = np.arange(free.sum())

    def full(self, x: np.ndarray, P0: np.ndarray) -> np.ndarray:
        """(n_frames, d) parameters: ``P0`` with the free ones replaced by ``x``."""
        P = P0.copy()
        P[self.free] = x
        return P

    def residuals(self, P: np.ndarray, mask: np.ndarray | None = None, weighted: bool = True) -> np.ndarray:
        """(k, 4) symmetric transfer residuals (px) of the matches selected by ``mask`` (default all)."""
        sel = slice(None) if mask is None else mask
        w = None if (self.w is None or not weighted) else self.w[sel]
        G = self.G(P, self.K)
        return pair_residuals(G[self.pair_a], G[self.pair_b], self.pidx[sel], self.pi[sel], self.pj[sel], w)

    def jacobian(self, P: np.ndarray, mask: np.ndarray, eps: float = 1e-6) -> sparse.csr_matrix:
        """(4k, n_free) sparse Jacobian of the flattened weighted residuals by forward differences.

        The per-match derivatives of :meth:`derivatives` scattered into their rows and free-parameter
        columns: every residual depends on its pair's two frames only, so ``2 d`` vectorised evaluations
        give every column whatever the frame count.
        """
        D, C = self.derivatives(P, mask, eps)
        k = len(D)
        rows = np.broadcast_to(np.arange(4 * k).reshape(k, 4, 1), D.shape)
        cols = np.broadcast_to(C[:, None, :], D.shape)
        use = cols >= 0
        J = sparse.coo_matrix((D[use], (rows[use], cols[use])), shape=(4 * k, int(self.free.sum())))
        return J.tocsr()

    def derivatives(self, P: np.ndarray, mask: np.ndarray, eps: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
        """Forward-difference derivatives of every selected match's weighted residuals, by match.

        The values of :meth:`jacobian`, kept per match: the 4 residuals of a match depend on the ``d``
        parameters of each of its pair's two frames only.

        Parameters
        ----------
        P : (n_frames, d) float
            Parameters.
        mask : (m,) bool
            Matches that count (k of them).
        eps : float
            Forward-difference step.

        Returns
        -------
        D : (k, 4, 2 d) float64
            Derivatives by the first frame's ``d`` parameters, then by the second's.
        C : (k, 2 d) int
            Their columns of the free parameters, -1 for fixed ones (whose derivatives are not used).
        """
        pidx, pi, pj = self.pidx[mask], self.pi[mask], self.pj[mask]
        w = None if self.w is None else self.w[mask]
        G = self.G(P, self.K)
        Ga, Gb = G[self.pair_a], G[self.pair_b]
        r0 = pair_residuals(Ga, Gb, pidx, pi, pj, w)
        D = np.zeros((len(pidx), 4, 2 * self.d))
        for side, frames in enumerate((self.pair_a, self.pair_b)):
            for k in range(self.d):
                if not (self.col[frames, k] >= 0).any():
                    continue
                Pk = P[frames].copy()
                Pk[:, k] += eps
                Gk = self.G(Pk, self.K)
                r = pair_residuals(Gk, Gb, pidx, pi, pj, w) if side == 0 else pair_residuals(Ga, Gk, pidx, pi, pj, w)
                D[:, :, side * self.d + k] = (r - r0) / eps
        C = np.concatenate([self.col[self.pair_a[pidx]], self.col[self.pair_b[pidx]]], axis=1)
        return D, C

    def normal_equations(self, P: np.ndarray, mask: np.ndarray, w: np.ndarray, r: np.ndarray,
                         chunk: int = 16384) -> tuple[np.ndarray, np.ndarray]:
        """``J^T W J`` and ``J^T W r`` of the selected matches, assembled by frame pair.

        The same sums as from :meth:`jacobian` (up to rounding): each match adds its ``2 d x 2 d`` block,
        the blocks of a pair (whose matches share their columns) are summed first and then scattered
        into the ``n_free x n_free`` matrix, with no sparse matrix built.

        Parameters
        ----------
        P : (n_frames, d) float
            Parameters.
        mask : (m,) bool
            Matches that count (k of them).
        w : (4 k,) float
            Weight of every residual (IRLS).
        r : (4 k,) float
            The residuals at ``P``.
        chunk : int
            Matches whose blocks are held at once (memory).

        Returns
        -------
        A : (n_free, n_free) float64
        g : (n_free,) float64
        """
        D, C = self.derivatives(P, mask)
        nf = int(self.free.sum())
        k = len(D)
        A, g = np.zeros((nf + 1, nf + 1)), np.zeros(nf + 1)
        if k == 0:
            return A[:nf, :nf], g[:nf]
        pidx = self.pidx[mask]
        order = np.argsort(pidx, kind="stable")
        pidx, D, C = pidx[order], D[order], np.where(C[order] >= 0, C[order], nf)  # fixed: a dropped column
        w4, r4 = w.reshape(k, 4)[order], r.reshape(k, 4)[order]
        starts = np.flatnonzero(np.r_[True, pidx[1:] != pidx[:-1]])
        bounds = np.r_[starts, k]
        lo = 0
        while lo < len(starts):
            hi = max(lo + 1, int(np.searchsorted(bounds, bounds[lo] + chunk, side="right")) - 1)
            hi = min(hi, len(starts))
            s0, s1 = bounds[lo], bounds[hi]
            Dc = D[s0:s1]
            blocks = np.matmul((Dc * w4[s0:s1, :, None]).transpose(0, 2, 1), Dc)
            grads = np.einsum("mri,mr->mi", Dc, w4[s0:s1] * r4[s0:s1])
            st = starts[lo:hi] - s0
            Cp = C[starts[lo:hi]]
            np.add.at(A, (Cp[:, :, None], Cp[:, None, :]), np.add.reduceat(blocks, st, axis=0))
            np.add.at(g, Cp, np.add.reduceat(grads, st, axis=0))
            lo = hi
        return A[:nf, :nf], g[:nf]

    def sparsity(self, mask: np.ndarray) -> sparse.csr_matrix:
        """(4k, n_free) 0/1 structure of the Jacobian: each match's 4 residuals against its two frames."""
        pidx = self.pidx[mask]
        k = len(pidx)
        rr = np.broadcast_to((4 * np.arange(k)[:, None, None] + np.arange(4)[None, :, None]), (k, 4, self.d))
        rows, cols = [], []
        for frames in (self.pair_a, self.pair_b):
            cc = np.broadcast_to(self.col[frames[pidx]][:, None, :], (k, 4, self.d))  # -1 where fixed
            use = cc >= 0
            rows.append(rr[use])
            cols.append(cc[use])
        r, c = np.concatenate(rows), np.concatenate(cols)
        S = sparse.coo_matrix((np.ones(len(r)), (r, c)), shape=(4 * k, int(self.free.sum())))
        return (S.tocsr() > 0).astype(np.int8)


def solve(prob: Problem, P0: np.ndarray, mask: np.ndarray, huber_px: float | None, iterations: int,
          adjuster: str = "lm") -> tuple[np.ndarray, dict]:
    """Minimise the (Huber, when ``huber_px`` is set) transfer error of the selected matches.

    Parameters
    ----------
    prob : Problem
        The matches and the gauge.
    P0 : (n_frames, d) float
        Starting parameters (the fixed ones are kept).
    mask : (m,) bool
        Matches that count.
    huber_px : float or None
        Huber threshold (px) per residual component; None: plain least squares.
    iterations : int
        Iteration cap (``lm``), or cap on function evaluations (``least_squares*``).
    adjuster : str
        ``lm`` (:func:`levenberg_marquardt`), ``least_squares`` (:func:`scipy.optimize.least_squares`
        with finite differences on the Jacobian's sparsity, ``jac_sparsity``) or ``least_squares-jac``
        (the same solver given :meth:`Problem.jacobian`).

    Returns
    -------
    P : (n_frames, d) float64
        The adjusted parameters.
    info : dict
        ``cost_start``, ``cost_end`` (px^2: half the sum of the loss) and ``iterations``.
    """
    if adjuster == "lm":
        return levenberg_marquardt(prob, P0, mask, huber_px, iterations)

    def fun(x):
        return prob.residuals(prob.full(x, P0), mask).ravel()

    if adjuster == "least_squares":
        jac = {"jac": "2-point", "jac_sparsity": prob.sparsity(mask)}
    elif adjuster == "least_squares-jac":
        jac = {"jac": lambda x: prob.jacobian(prob.full(x, P0), mask)}
    else:
        raise ValueError(f"unknown adjuster {adjuster!r}: expected lm, least_squares or least_squares-jac")
    x0 = P0[prob.free]
    res = least_squares(fun, x0, **jac, x_scale="jac", loss="linear" if huber_px is None else "huber",
                        f_scale=huber_px or 1.0, method="trf", tr_solver="lsmr", max_nfev=iterations)
    cost0 = _cost_weights(fun(x0), huber_px)[0]
    return prob.full(res.x, P0), {"cost_start": cost0, "cost_end": float(res.cost), "iterations": int(res.nfev)}


def _cost_weights(r: np.ndarray, huber_px: float | None) -> tuple[float, np.ndarray]:
    """Half the summed (Huber) loss of residuals ``r`` (px^2) and the IRLS weights of the Huber loss."""
    if huber_px is None:
        return 0.5 * float(r @ r), np.ones_like(r)
    a = np.abs(r)
    w = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-12))
    c = np.where(a <= huber_px, 0.5 * r * r, huber_px * (a - 0.5 * huber_px))
    return float(c.sum()), w


def levenberg_marquardt(prob: Problem, P0: np.ndarray, mask: np.ndarray, huber_px: float | None,
                        iterations: int) -> tuple[np.ndarray, dict]:
    """Levenberg-Marquardt on the normal equations, with Huber weights (IRLS) when ``huber_px`` is set.

    The normal equations are only ``n_free x n_free`` (6 per frame), so they are solved directly; the
    damping is Marquardt's (scaled by the diagonal), so rotations and translations need no common unit.
    It stops when a step lowers the cost by less than a relative ``1e-9`` or an absolute
    :data:`LM_ABS_DECREASE_PX2` per residual (exact data drive the cost to 0 while the relative gain
    stays large).

    Parameters
    ----------
    prob : Problem
        The matches and the gauge.
    P0 : (n_frames, d) float
        Starting parameters.
    mask : (m,) bool
        Matches that count.
    huber_px : float or None
        Huber threshold (px); None: plain least squares.
    iterations : int
        Iteration cap.

    Returns
    -------
    P : (n_frames, d) float64
        The adjusted parameters.
    info : dict
        ``cost_start``, ``cost_end`` (px^2) and ``iterations``.
    """
    P = P0.copy()
    x = P[prob.free].copy()
    lam = 1e-3
    r = prob.residuals(P, mask).ravel()
    cost, w = _cost_weights(r, huber_px)
    cost0, it, rel = cost, 0, 1.0
    for it in range(iterations):  # noqa: B007
        A, g = prob.normal_equations(P, mask, w, r)
        diag = np.maximum(np.diag(A), 1e-9)
        improved = False
        for _ in range(10):
            try:
                delta = np.linalg.solve(A + lam * np.diag(diag), -g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            Pn = prob.full(x + delta, P0)
            rn = prob.residuals(Pn, mask).ravel()
            cn, wn = _cost_weights(rn, huber_px)
            if np.isfinite(cn) and cn < cost:
                x, P, r, w = x + delta, Pn, rn, wn
                rel = (cost - cn) / max(cost, 1e-30)
                if cost - cn < LM_ABS_DECREASE_PX2 * len(r):
                    rel = 0.0
                cost = cn
                lam = max(lam / 3, 1e-9)
                improved = True
                break
            lam *= 4
        if not improved or rel < 1e-9:
            break
    return P, {"cost_start": cost0, "cost_end": cost, "iterations": it + 1}


@dataclass
class Adjustment:
    """What :func:`adjust` found."""

    P: np.ndarray
    """(n_frames, d) float64 adjusted parameters."""
    problem: Problem
    """The matches and the gauge."""
    keep: np.ndarray
    """(m,) bool: matches kept after the outlier removal."""
    r_init: np.ndarray
    """(m, 4) residuals (px) at the start."""
    r_robust: np.ndarray
    """(m, 4) residuals (px) after the robust stage."""
    r_final: np.ndarray
    """(k, 4) residuals (px) of the kept matches after the refinement."""
    info: dict
    """``robust`` and ``final``: the solver's summary of each stage."""


def _match_weights(model: str, K: np.ndarray, P0: np.ndarray, pair_a: np.ndarray, pair_b: np.ndarray,
                   counts: np.ndarray, pidx: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(m,) match weights giving every pair a total squared weight proportional to its predicted overlap.

    Parameters
    ----------
    model : str
        Camera model.
    K : (3, 3) float
        Intrinsics (px).
    P0 : (nc, d) float
        Parameters the overlap is predicted with.
    pair_a : (npairs,) int
        First frame (row) of every pair.
    pair_b : (npairs,) int
        Second frame (row) of every pair.
    counts : (npairs,) int
        Matches per pair.
    pidx : (m,) int
        The pair of every match.
    size : (int, int)
        (width, height) of the frames (px).
    """
    G = MODELS[model][0](P0, K)
    ov = np.maximum(overlap_fraction(G[pair_b] @ np.linalg.inv(G[pair_a]), *size), 0.05)
    wp = ov / counts
    return np.sqrt(wp / np.mean(wp[pidx]))[pidx]


def adjust(model: str, K: np.ndarray, nc: int, ref: int, pairs: list[Pair], loc: dict[int, int], P0: np.ndarray,
           p: StitchParams, size: tuple[int, int]) -> Adjustment:
    """Robust bundle adjustment, outlier removal and final refinement over the matches of ``pairs``.

    Parameters
    ----------
    model : str
        Camera model.
    K : (3, 3) float
        Intrinsics (px).
    nc : int
        Frames in the mosaic.
    ref : int
        Gauge frame (row of ``P0``).
    pairs : list of Pair
        The pairs and their matches.
    loc : dict of int to int
        Frame -> row of the parameters.
    P0 : (nc, d) float
        Starting parameters.
    p : StitchParams
        ``pair_weight``, ``huber_px``, ``outlier_px``, ``lm_iterations``, ``adjuster``.
    size : (int, int)
        (width, height) of the frames (px).

    Returns
    -------
    Adjustment
    """
    pair_a = np.array([loc[q.a] for q in pairs])
    pair_b = np.array([loc[q.b] for q in pairs])
    counts = np.array([len(q.pa) for q in pairs])
    pidx = np.repeat(np.arange(len(pairs)), counts)
    weights = None
    if p.pair_weight == "overlap":
        # every pair weighs by its overlap (what the error over all overlapping pairs counts), not by its
        # number of kept matches
        weights = _match_weights(model, K, P0, pair_a, pair_b, counts, pidx, size)
    prob = Problem(model, K, nc, ref, pair_a, pair_b, pidx, np.concatenate([q.pa for q in pairs]),
                   np.concatenate([q.pb for q in pairs]), weights)
    r_init = prob.residuals(P0, weighted=False)
    P1, info1 = solve(prob, P0, np.ones(len(pidx), bool), p.huber_px, p.lm_iterations, p.adjuster)
    r1 = prob.residuals(P1, weighted=False)
    err1 = np.maximum(np.linalg.norm(r1[:, :2], axis=1), np.linalg.norm(r1[:, 2:], axis=1))
    keep = err1 <= p.outlier_px
    P2, info2 = solve(prob, P1, keep, None, p.lm_iterations, p.adjuster)
    r2 = prob.residuals(P2, keep, weighted=False)
    return Adjustment(P2, prob, keep, r_init, r1, r2, {"robust": info1, "final": info2})


def initial_parameters(pairs: list[Pair], comp: list[int], K: np.ndarray, model: str, reference: str
                       ) -> tuple[np.ndarray, int]:
    """Camera parameters chained from the pair homographies along the maximum spanning tree.

    Parameters
    ----------
    pairs : list of Pair
        Accepted pairs among the frames of ``comp``.
    comp : list of int
        The mosaic's frames (one connected component).
    K : (3, 3) float
        Intrinsics (px).
    model : str
        Camera model.
    reference : str
        ``inliers`` (the frame with most inliers over its pairs) or ``middle``.

    Returns
    -------
    P0 : (len(comp), d) float64
        Parameters; the reference frame's plane coordinates are its K-normalised coordinates.
    ref : int
        The reference frame's row.
    """
    loc = {f: k for k, f in enumerate(comp)}
    nc = len(comp)
    Wc = np.zeros((nc, nc))
    Hpair = {}
    for q in pairs:
        ia, ib = loc[q.a], loc[q.b]
        Wc[ia, ib] = Wc[ib, ia] = q.inliers
        Hpair[(ia, ib)] = q.H
        Hpair[(ib, ia)] = np.linalg.inv(q.H)
    ref = int(np.argmax(Wc.sum(1))) if reference == "inliers" else nc // 2
    mst = minimum_spanning_tree(sparse.csr_matrix(np.where(Wc > 0, 1.0 / (Wc + 1), 0))).toarray()
    adj = (mst + mst.T) > 0
    M = {ref: np.eye(3)}  # frame pixels -> reference pixels
    stack = [ref]
    while stack:
        u = stack.pop()
        for v in np.flatnonzero(adj[u]):
            if v not in M:
                M[v] = M[u] @ Hpair[(int(v), u)]
                stack.append(int(v))
    P0 = np.zeros((nc, MODELS[model][1]))
    for k in range(nc):
        P0[k] = params_from_G(np.linalg.inv(M[k]) @ K, K, model)
    P0[ref] = [0, 0, 0, 0, 0, 1] if model == "plane" else 0.0
    return P0, ref


def holdout_px(G: np.ndarray, pairs: list[Pair], loc: dict[int, int], clip_px: float) -> float:
    """RMS one-way transfer error of the matches of ``pairs`` under plane-to-pixel matrices ``G``.

    Parameters
    ----------
    G : (nc, 3, 3) float
        Plane-to-pixel matrices.
    pairs : list of Pair
        Held-out pairs.
    loc : dict of int to int
        Frame -> row of ``G``.
    clip_px : float
        Each match's error is clipped at this (px), so that a few wrong matches do not decide.

    Returns
    -------
    float
        px.
    """
    pa = np.array([loc[q.a] for q in pairs])
    pb = np.array([loc[q.b] for q in pairs])
    counts = np.array([len(q.pa) for q in pairs])
    r = pair_residuals(G[pa], G[pb], np.repeat(np.arange(len(pairs)), counts),
                       np.concatenate([q.pa for q in pairs]), np.concatenate([q.pb for q in pairs]))
    e = np.minimum(np.linalg.norm(r[:, :2], axis=1), clip_px)
    return float(np.sqrt(np.mean(e * e)))
