"""The endoscopic frame stitcher (the seed paper's Algorithm 2) for a wall seen from above.

Input: undistorted (pinhole) frames of one camera with intrinsics ``K``. Output: for every registered
frame the homography from its undistorted pixels to mosaic pixels, and the blended mosaic.

Steps (Brown & Lowe's automatic stitching, which the paper follows, with a plane instead of a rotating
camera, since a capsule moving over the wall translates):

1. features per frame (SIFT by default, any method of :mod:`recon.features`); frames with too few
   features (no texture, blur) are reported and left out;
2. candidate frames with the most matches: every descriptor votes for the frames holding its nearest
   neighbours (FLANN over all frames), each frame keeps the ``candidates`` frames with most votes (plus
   its successor in the sequence);
3. RANSAC homography per candidate pair; a pair is accepted when its inliers exceed
   ``alpha + beta * matches`` (Brown & Lowe's probabilistic check) and ``min_inliers``;
4. connected components of the accepted-pair graph: the largest is kept, the rest reported;
5. camera parameters from ``K`` and the matches: homographies chained along the maximum spanning tree
   from a reference frame, decomposed with ``K`` into the pose of each camera relative to the wall plane
   (``G_i = K [r1 r2 t]`` maps plane coordinates to pixels; the reference camera's optical axis hits the
   plane origin at unit distance, its tilt to the plane is a free parameter);
6. bundle adjustment of all poses over all inlier matches (symmetric transfer error, Huber-weighted
   Levenberg-Marquardt with the analytic-structure sparse Jacobian), then removal of matches whose
   residual exceeds ``outlier_px`` and a final plain Levenberg-Marquardt refinement;
6b. loop pairs (``loop_rounds``): every pair of registered frames that the adjusted mosaic says overlaps
   by at least ``loop_min_overlap`` and was never matched is matched by guided matching (each feature only
   against the features near where the mosaic puts it, a loose RANSAC against wrong matches), the accepted
   pairs of step 3 are re-matched the same way, and step 6 runs again. Why: the candidates of step 2 are
   mostly sequence neighbours, so far-apart frames that see the same wall were tied together only through
   chains, and the 3-px RANSAC inliers of a wide-baseline pair are the matches of one depth layer of a
   wall with relief; the error over all overlapping pairs (what the ground truth scores) counts both;
7. multi-band blending (``cv2.detail_MultiBandBlender``) with seams where each mosaic pixel goes to the
   frame whose border is farthest (Brown & Lowe's maximum-weight assignment).

``model="homography"`` replaces the 6-parameter pose by a free 8-parameter homography per frame (no use of
K), for comparison.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree
from scipy.spatial.transform import Rotation

from recon.features import RATIO, available_methods, detect_and_describe, match_descriptors, ransac_homography

#: Levenberg-Marquardt stops when a step lowers the cost by less than this per residual (px^2).
LM_ABS_DECREASE_PX2 = 1e-6


@dataclass(frozen=True)
class StitchParams:
    """Parameters of :func:`stitch` (defaults tuned on synthetic planar sequences, see tests)."""

    method: str = "SIFT-lowc"
    """Feature method (see :func:`recon.features.available_methods`); SIFT with a low contrast threshold
    by default: capsule frames are dark and vignetted (the best method of ``recon features`` on rendered
    open-scene NanEye frames)."""
    max_features: int = 1500
    """Keep at most this many features per frame (strongest first, spread by ``feature_cells``)."""
    feature_cells: int = 0
    """The feature cap keeps the strongest of every cell of a ``feature_cells`` square grid first
    (:func:`recon.features.strongest_spread`); 0: the globally strongest."""
    min_features: int = 30
    """Frames with fewer features are left out ("no texture")."""
    candidates: int = 6
    """Candidate frames per frame (most nearest-neighbour votes)."""
    ransac_px: float = 3.0
    """RANSAC inlier threshold (px)."""
    min_inliers: int = 20
    """A pair needs at least this many RANSAC inliers."""
    alpha: float = 8.0
    """Brown-Lowe pair check: inliers > alpha + beta * matches."""
    beta: float = 0.3
    """See ``alpha``."""
    max_matches_per_pair: int = 120
    """Inlier matches per pair kept for bundle adjustment (subset spread over the frame, ``match_cells``)."""
    match_cells: int = 0
    """Kept matches are spread over a ``match_cells x match_cells`` grid (round robin over the cells) so
    that textured regions do not dominate the adjustment; 0: a uniformly random subset."""
    model: str = "plane"
    """``plane``: 6-dof camera pose over the wall plane with known K; ``homography``: free 8-dof;
    ``affine``: 6-dof affine; ``similarity``: 4-dof (OpenCV SCANS' model), both in K-normalised coords."""
    reference: str = "inliers"
    """Gauge frame: ``inliers`` (most inliers over its pairs) or ``middle`` (middle of the registered)."""
    pair_weight: str = "matches"
    """``matches``: every kept match weighs 1; ``overlap``: each pair weighs by its predicted overlap
    fraction (spread over its matches), as the error over all overlapping pairs counts it."""
    loop_rounds: int = 1
    """Rounds of loop-pair search after the adjustment: every untested pair of registered frames whose
    adjusted maps overlap by at least ``loop_min_overlap`` is matched, checked and added; re-adjust."""
    loop_min_overlap: float = 0.5
    """Predicted overlap fraction (of frame a's area inside frame b) for a loop pair to be tried, (0, 1]."""
    loop_holdout: bool = False
    """Keep the loop pairs only when a mosaic adjusted with half of them predicts the other half better
    (by ``loop_holdout_gain``) than the mosaic without them (held-out transfer error); otherwise the
    mosaic of step 6 stays. Off by default: the gain threshold is not validated beyond three sequences.
    Measurements: docs/notes.md#loop-hold-out"""
    loop_holdout_gain: float = 0.02
    """Relative held-out improvement the loop pairs must bring (``loop_holdout``), [0, 1)."""
    loop_rematch: bool = True
    """In a loop round, also re-match the already accepted pairs by guided matching (replacing their
    RANSAC inliers)."""
    loop_guided: bool = True
    """Loop pairs by guided matching around the mosaic's prediction (no RANSAC, fast); False: full
    descriptor matching + RANSAC + the pair check, kept when its inliers agree with the mosaic."""
    loop_ransac_px: float = 4.0
    """Guided loop matches: inliers of a RANSAC homography at this loose threshold (px) are kept, which
    removes wrong matches but keeps the parallax of a long baseline; 0: no RANSAC."""
    loop_matches_per_pair: int = 30
    """Guided loop matches kept per pair for the adjustment (random subset)."""
    loop_radius_px: float = 15.0
    """Guided matching radius (px) around the mosaic's prediction (False: the median agreement needed)."""
    huber_px: float = 3.0
    """Huber threshold (px) of the robust bundle adjustment."""
    outlier_px: float = 10.0
    """Matches with a residual above this after robust BA are dropped before the final refinement."""
    lm_iterations: int = 40
    """Iteration cap of each Levenberg-Marquardt stage."""
    blend: bool = True
    """Build the mosaic (False: registration only)."""
    bands: int = 5
    """Bands of the multi-band blender."""
    mosaic_max_px: int = 4000
    """Longest side of the mosaic; the scale is reduced to fit."""
    mosaic_scale: float = 1.0
    """Mosaic pixels per reference-frame pixel (at the reference's centre)."""


@dataclass
class StitchResult:
    """What :func:`stitch` found.

    homographies : {frame index: (3, 3)} undistorted pixels of the frame -> mosaic pixels.
    registered : frame indices in the mosaic; unregistered : {frame index: reason}.
    components : the other connected components (lists of frame indices), left out.
    mosaic : (H, W, 3) uint8 or None; mosaic_mask : (H, W) uint8 or None.
    plane_poses : {frame: (4, 4)} camera-from-plane pose (plane model; plane units = reference height).
    metrics : counts, residuals (px) before/after refinement, timings (s).
    """

    homographies: dict[int, np.ndarray]
    registered: list[int]
    unregistered: dict[int, str]
    components: list[list[int]] = field(default_factory=list)
    mosaic: np.ndarray | None = None
    mosaic_mask: np.ndarray | None = None
    plane_poses: dict[int, np.ndarray] = field(default_factory=dict)
    pairs: list[dict] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------------------
# camera models: parameters -> plane-to-pixel matrices G (plane coords (x, y, 1) -> pixels)
# ------------------------------------------------------------------------------------------------------
def _G_plane(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(m, 6) [rotvec, t] -> (m, 3, 3) ``K [r1 r2 t]``."""
    R = Rotation.from_rotvec(P[:, :3]).as_matrix()
    M = np.stack([R[:, :, 0], R[:, :, 1], P[:, 3:6]], axis=2)
    return K[None] @ M


def _G_homog(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(m, 8) -> (m, 3, 3) ``K @ [[1+p0, p1, p2], [p3, 1+p4, p5], [p6, p7, 1]]``."""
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


def _G_affine(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(m, 6) -> (m, 3, 3) ``K @ [[1+p0, p1, p2], [p3, 1+p4, p5], [0, 0, 1]]`` (affine in normalised coords):
    the homography parametrisation with ``p6 = p7 = 0``."""
    return _G_homog(np.hstack([P, np.zeros((len(P), 2))]), K)


def _G_similarity(P: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(m, 4) -> (m, 3, 3) ``K @ [[1+a, -b, tx], [b, 1+a, ty], [0, 0, 1]]`` (similarity in normalised coords,
    the model of OpenCV's SCANS stitcher)."""
    A = np.zeros((len(P), 3, 3))
    A[:, 0, 0] = A[:, 1, 1] = 1 + P[:, 0]
    A[:, 1, 0] = P[:, 1]
    A[:, 0, 1] = -P[:, 1]
    A[:, 0, 2] = P[:, 2]
    A[:, 1, 2] = P[:, 3]
    A[:, 2, 2] = 1.0
    return K[None] @ A


#: camera models: name -> (plane-to-pixel function, parameters per frame)
MODELS = {"plane": (_G_plane, 6), "homography": (_G_homog, 8), "affine": (_G_affine, 6),
          "similarity": (_G_similarity, 4)}


def _params_from_G(G: np.ndarray, K: np.ndarray, model: str) -> np.ndarray:
    """Initial parameters of ``model`` nearest to a plane-to-pixel matrix ``G`` (3, 3)."""
    if model == "plane":
        return _decompose_plane(G, K)
    A = np.linalg.inv(K) @ G
    A = A / A[2, 2]
    if model == "homography":
        return np.array([A[0, 0] - 1, A[0, 1], A[0, 2], A[1, 0], A[1, 1] - 1, A[1, 2], A[2, 0], A[2, 1]])
    if model == "affine":
        return np.array([A[0, 0] - 1, A[0, 1], A[0, 2], A[1, 0], A[1, 1] - 1, A[1, 2]])
    return np.array([0.5 * (A[0, 0] + A[1, 1]) - 1, 0.5 * (A[1, 0] - A[0, 1]), A[0, 2], A[1, 2]])


def _hom_apply(G: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(m, 3, 3) applied to (m, 2) points -> (m, 2)."""
    q = np.einsum("mij,mj->mi", G, np.column_stack([p, np.ones(len(p))]))
    return q[:, :2] / q[:, 2:3]


def _pair_residuals(Ga: np.ndarray, Gb: np.ndarray, pidx: np.ndarray, pi: np.ndarray, pj: np.ndarray,
                    w: np.ndarray | None = None) -> np.ndarray:
    """Symmetric transfer residuals (m, 4) of matches ``pi <-> pj`` of the pairs ``pidx``.

    ``Ga, Gb`` : (npairs, 3, 3) plane-to-pixel matrices of each pair's two frames; the residuals are
    ``G_b G_a^-1 p_i - p_j`` and ``G_a G_b^-1 p_j - p_i`` (px), times the match weights ``w`` (m,) if given.
    """
    Hab = Gb @ np.linalg.inv(Ga)
    Hba = Ga @ np.linalg.inv(Gb)
    r = np.column_stack([_hom_apply(Hab[pidx], pi) - pj, _hom_apply(Hba[pidx], pj) - pi])
    return r if w is None else r * w[:, None]


class _Problem:
    """Bundle adjustment over frame parameters (plane poses or homographies) with one fixed gauge.

    Matches are grouped by frame pair: ``pair_a, pair_b`` (npairs,) frame indices, ``pidx`` (m,) the
    pair of every match, ``pi, pj`` (m, 2) its pixels in the pair's first and second frame.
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
        P = P0.copy()
        P[self.free] = x
        return P

    def _sel(self, mask):
        w = self.w
        if mask is None:
            return self.pidx, self.pi, self.pj, w
        return self.pidx[mask], self.pi[mask], self.pj[mask], (None if w is None else w[mask])

    def residuals(self, P: np.ndarray, mask: np.ndarray | None = None, weighted: bool = True) -> np.ndarray:
        pidx, pi, pj, w = self._sel(mask)
        G = self.G(P, self.K)
        return _pair_residuals(G[self.pair_a], G[self.pair_b], pidx, pi, pj, w if weighted else None)

    def jacobian(self, P: np.ndarray, mask: np.ndarray, eps: float = 1e-6) -> sparse.csr_matrix:
        """Sparse Jacobian of the flattened residuals w.r.t. the free parameters (forward differences,
        2 * d vectorised evaluations: every residual depends on its pair's two frames only)."""
        pidx, pi, pj, w = self._sel(mask)
        m = len(pidx)
        G = self.G(P, self.K)
        Ga, Gb = G[self.pair_a], G[self.pair_b]
        r0 = _pair_residuals(Ga, Gb, pidx, pi, pj, w)
        rows, cols, vals = [], [], []
        ridx = np.arange(4 * m).reshape(m, 4)
        for side in (0, 1):
            f = (self.pair_a if side == 0 else self.pair_b)
            for k in range(self.d):
                c = self.col[f, k][pidx]
                use = c >= 0
                if not use.any():
                    continue
                Pk = P[f].copy()
                Pk[:, k] += eps
                Gk = self.G(Pk, self.K)
                r = _pair_residuals(Gk, Gb, pidx, pi, pj, w) if side == 0 else \
                    _pair_residuals(Ga, Gk, pidx, pi, pj, w)
                d = ((r - r0) / eps)[use]
                rows.append(ridx[use].ravel())
                cols.append(np.repeat(c[use], 4))
                vals.append(d.ravel())
        nfree = int(self.free.sum())
        J = sparse.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                              shape=(4 * m, nfree))
        return J.tocsr()


def _levenberg_marquardt(prob: _Problem, P0: np.ndarray, mask: np.ndarray, huber_px: float | None,
                         iterations: int) -> tuple[np.ndarray, dict]:
    """Levenberg-Marquardt on the sparse normal equations; Huber weights (IRLS) when ``huber_px`` is set."""
    P = P0.copy()
    x = P[prob.free].copy()
    lam = 1e-3

    def cost_w(r):
        a = np.abs(r)
        if huber_px is None:
            return 0.5 * float(r @ r), np.ones_like(r)
        w = np.where(a <= huber_px, 1.0, huber_px / np.maximum(a, 1e-12))
        c = np.where(a <= huber_px, 0.5 * r * r, huber_px * (a - 0.5 * huber_px))
        return float(c.sum()), w

    r = prob.residuals(P, mask).ravel()
    cost, w = cost_w(r)
    cost0 = cost
    it = 0
    for it in range(iterations):  # noqa: B007
        J = prob.jacobian(P, mask)
        Jw = J.multiply(w[:, None]).tocsr()
        A = (J.T @ Jw).toarray()
        g = J.T @ (w * r)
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
            cn, wn = cost_w(rn)
            if np.isfinite(cn) and cn < cost:
                x, P, r, w = x + delta, Pn, rn, wn
                rel = (cost - cn) / max(cost, 1e-30)
                if cost - cn < LM_ABS_DECREASE_PX2 * len(r):
                    rel = 0.0  # a negligible absolute gain (exact data: cost -> 0 while rel stays large)
                cost = cn
                lam = max(lam / 3, 1e-9)
                improved = True
                break
            lam *= 4
        if not improved or rel < 1e-9:
            break
    return P, {"cost_start": cost0, "cost_end": cost, "iterations": it + 1}


# ------------------------------------------------------------------------------------------------------
# pieces of the pipeline
# ------------------------------------------------------------------------------------------------------
def valid_mask(image: np.ndarray, erode_px: int = 3) -> np.ndarray:
    """Pixels carrying image content (not the black fill of undistortion or of a missing texture).

    Returns
    -------
    (h, w) uint8 0/255.
    """
    g = image if image.ndim == 2 else image.max(axis=2)
    m = (g > 0).astype(np.uint8) * 255
    if erode_px > 0:
        m = cv2.erode(m, np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8))
    return m


def _candidate_pairs(descs: dict[int, np.ndarray], norm: int, candidates: int) -> set[tuple[int, int]]:
    """Frames with most nearest-neighbour votes for each frame (Brown & Lowe), plus sequence successors."""
    ids = sorted(descs)
    pairs = {(a, b) for a, b in zip(ids[:-1], ids[1:], strict=True)}
    if len(ids) < 3:
        return pairs
    if norm == cv2.NORM_HAMMING:
        matcher = cv2.FlannBasedMatcher(dict(algorithm=6, table_number=6, key_size=12, multi_probe_level=1),
                                        dict(checks=32))
    else:
        matcher = cv2.FlannBasedMatcher(dict(algorithm=1, trees=4), dict(checks=48))
    matcher.add([descs[i] for i in ids])
    matcher.train()
    k = min(5, len(ids))
    for qi, i in enumerate(ids):
        votes = np.zeros(len(ids))
        for ms in matcher.knnMatch(descs[i], k=k):
            for m in ms:
                if m.imgIdx != qi:
                    votes[m.imgIdx] += 1
        best = np.argsort(-votes)[:candidates]
        for b in best:
            if votes[b] > 0:
                j = ids[int(b)]
                pairs.add((min(i, j), max(i, j)))
    return pairs


def _decompose_plane(G: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``G ~ K [r1 r2 t]`` -> [rotvec, t] (6,), t_z > 0 (Zhang's decomposition, R orthonormalised)."""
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


def _corners(w: int, h: int) -> np.ndarray:
    return np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], np.float64)


@dataclass
class FrameMatches:
    """Stages 1-3 of :func:`stitch` (features, candidate pairs, RANSAC-checked pairs), reusable.

    pts : {frame: (k, 2) float64 px}; descs : {frame: (k, d) descriptors}; norm : descriptor norm.
    pairs : accepted pairs, each ``{"a", "b", "matches", "inliers", "H", "pa", "pb"}`` (``pa, pb`` (m, 2) px:
    the kept inlier matches). tested : every frame pair matched so far; unregistered : {frame: reason}.
    """

    pts: dict
    descs: dict
    norm: int
    pairs: list
    tested: set
    unregistered: dict
    timings: dict
    trees: dict = field(default_factory=dict)
    """k-d trees of feature positions per frame (guided matching), built on demand."""


def _spread_subset(pts: np.ndarray, idx: np.ndarray, k: int, cells: int, rng: np.random.Generator
                   ) -> np.ndarray:
    """At most ``k`` of the indices ``idx`` into ``pts`` (n, 2), spread over a ``cells x cells`` grid of
    the points' bounding box (round robin over the cells, random within a cell); ``cells`` 0: uniformly
    random."""
    if len(idx) <= k:
        return idx
    if cells <= 0:
        return rng.choice(idx, k, replace=False)
    q = pts[idx]
    lo, hi = q.min(0), q.max(0)
    c = np.minimum(((q - lo) / np.maximum(hi - lo, 1e-9) * cells).astype(int), cells - 1)
    cell = c[:, 1] * cells + c[:, 0]
    order = rng.permutation(len(idx))
    cell_o = cell[order]
    # rank of each point within its cell (in the random order): take all rank-0 points first, then rank 1...
    srt = np.argsort(cell_o, kind="stable")
    starts = np.searchsorted(cell_o[srt], cell_o[srt], side="left")
    rank = np.empty(len(idx), int)
    rank[srt] = np.arange(len(idx)) - starts
    pick = order[np.lexsort((rng.random(len(idx)), rank))[:k]]
    return idx[np.sort(pick)]


def _match_pair(fm: FrameMatches, a: int, b: int, p: StitchParams, rng: np.random.Generator) -> dict | None:
    """Match frames ``a, b``, RANSAC, Brown-Lowe check; the accepted pair or None."""
    fm.tested.add((a, b))
    m = match_descriptors(fm.descs[a], fm.descs[b], fm.norm, approximate=True)
    if len(m) < 4:
        return None
    qa, qb = fm.pts[a][m[:, 0]], fm.pts[b][m[:, 1]]
    H, inl = ransac_homography(qa, qb, p.ransac_px, rng)
    ni = int(inl.sum())
    if H is None or ni < p.min_inliers or ni <= p.alpha + p.beta * len(m):
        return None
    sel = _spread_subset(qa, np.flatnonzero(inl), p.max_matches_per_pair, p.match_cells, rng)
    return {"a": a, "b": b, "matches": int(len(m)), "inliers": ni, "H": H, "pa": qa[sel], "pb": qb[sel]}


def _guided_pair(fm: FrameMatches, a: int, b: int, Hm: np.ndarray, size: tuple[int, int], p: StitchParams,
                 rng: np.random.Generator, cap: int | None = None) -> dict | None:
    """Guided matching of a loop pair: each feature of ``a`` is compared only with the features of ``b``
    within ``loop_radius_px`` of where the mosaic's map ``Hm`` (a -> b pixels) puts it (Lowe's ratio test
    among those); the pair is kept with at least ``min_inliers`` matches.

    No RANSAC homography: a homography fitted to a long-baseline pair keeps the matches of one depth
    layer and drops the rest as parallax, which biases the mosaic against the pairs scored over their
    whole overlap; gross errors are left to the adjustment's robust loss and outlier removal.
    """
    from scipy.spatial import cKDTree

    fm.tested.add((a, b))
    qa_all, qb_all = fm.pts[a], fm.pts[b]
    pred = _hom_apply(np.repeat(Hm[None], len(qa_all), 0), qa_all)
    w, h = size
    r = p.loop_radius_px
    inside = np.flatnonzero((pred[:, 0] > -r) & (pred[:, 0] < w + r) & (pred[:, 1] > -r) & (pred[:, 1] < h + r))
    if len(inside) < p.min_inliers or len(qb_all) < 2:
        return None
    trees = fm.trees
    if b not in trees:
        trees[b] = cKDTree(qb_all)
    k = min(8, len(qb_all))
    dist, nb = trees[b].query(pred[inside], k=k, distance_upper_bound=r)
    ok = np.isfinite(dist)
    nb = np.where(ok, nb, 0)
    da = fm.descs[a][inside].astype(np.float32)
    db = fm.descs[b][nb].astype(np.float32)  # (n, k, d)
    if fm.norm == cv2.NORM_L2:
        dd = np.linalg.norm(db - da[:, None, :], axis=2)
    else:
        x = np.bitwise_xor(fm.descs[b][nb], fm.descs[a][inside][:, None, :])
        dd = np.unpackbits(x, axis=2).sum(axis=2).astype(np.float32)
    dd = np.where(ok, dd, np.inf)
    o = np.argsort(dd, axis=1)
    best = np.take_along_axis(dd, o[:, :1], 1)[:, 0]
    second = np.take_along_axis(dd, o[:, 1:2], 1)[:, 0] if k > 1 else np.full(len(best), np.inf)
    good = np.isfinite(best) & (best < RATIO * second)
    if good.sum() < p.min_inliers:
        return None
    ia = inside[good]
    ib = np.take_along_axis(nb, o[:, :1], 1)[:, 0][good]
    n_m = len(ia)
    if p.loop_ransac_px > 0:
        # plain RANSAC: guided matches are mostly right, so it stops after a few iterations
        cv2.setRNGSeed(int(rng.integers(2 ** 31)))
        H, inl = cv2.findHomography(qa_all[ia], qb_all[ib], cv2.RANSAC, p.loop_ransac_px, maxIters=500)
        if H is None or inl is None or inl.sum() < p.min_inliers:
            return None
        inl = inl.ravel() > 0
        ia, ib = ia[inl], ib[inl]
    sel = _spread_subset(qa_all, np.arange(len(ia)), cap or p.loop_matches_per_pair, 0, rng)
    return {"a": a, "b": b, "matches": int(n_m), "inliers": int(len(ia)), "H": Hm, "guided": True,
            "pa": qa_all[ia[sel]], "pb": qb_all[ib[sel]]}


def match_frames(images: list, params: StitchParams | None = None, masks: list | None = None,
                 rng: np.random.Generator | int | None = 0, progress: bool = False) -> FrameMatches:
    """Stages 1-3 of :func:`stitch`: features per frame, candidate pairs, RANSAC and the pair check.

    Parameters
    ----------
    images : list of (h, w, 3) uint8 undistorted frames; params : :class:`StitchParams`;
    masks : optional (h, w) uint8 valid-pixel masks (default: non-black); rng : seed or generator.

    Returns
    -------
    :class:`FrameMatches`.
    """
    from tqdm import tqdm

    p = params or StitchParams()
    rng = np.random.default_rng(rng)
    t0 = time.perf_counter()
    methods = available_methods()
    if p.method not in methods:
        from simgi.errors import UserError

        raise UserError(f"unknown feature method '{p.method}': expected one of {', '.join(methods)}")
    method = methods[p.method]
    masks = masks if masks is not None else [valid_mask(im) for im in images]
    unregistered: dict[int, str] = {}
    pts, descs = {}, {}
    for i in tqdm(range(len(images)), disable=not progress, desc="features"):
        q, d = detect_and_describe(images[i], method, masks[i], max_features=p.max_features,
                                   spread_cells=p.feature_cells)
        if d is None or len(q) < p.min_features:
            unregistered[i] = f"too few features ({len(q)} < {p.min_features}: no texture or blur)"
            continue
        pts[i], descs[i] = q.astype(np.float64), d
    fm = FrameMatches(pts, descs, method.norm, [], set(), unregistered, {})
    fm.timings["features_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    cand = _candidate_pairs(descs, method.norm, p.candidates) if descs else set()
    for a, b in tqdm(sorted(cand), disable=not progress, desc="pairs"):
        q = _match_pair(fm, a, b, p, rng)
        if q is not None:
            fm.pairs.append(q)
    fm.timings["matching_s"] = time.perf_counter() - t1
    return fm


def _overlap_fraction(Hab: np.ndarray, w: int, h: int, n: int = 9) -> np.ndarray:
    """Fraction of an ``n x n`` grid of frame a that lands inside frame b under the maps ``Hab`` (k, 3, 3)."""
    u, v = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    g = np.column_stack([u.ravel(), v.ravel(), np.ones(n * n)])
    q = np.einsum("kij,nj->kni", Hab, g)
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = q[..., 0] / q[..., 2], q[..., 1] / q[..., 2]
    inside = (q[..., 2] > 0) & (x >= 0) & (x <= w - 1) & (y >= 0) & (y <= h - 1)
    return inside.mean(axis=1)


def _holdout_px(G: np.ndarray, pairs: list, loc: dict, clip_px: float) -> float:
    """RMS one-way transfer error (px, each match clipped at ``clip_px``) of the matches of ``pairs`` under
    the plane-to-pixel matrices ``G`` (frames indexed through ``loc``)."""
    pa = np.array([loc[q["a"]] for q in pairs])
    pb = np.array([loc[q["b"]] for q in pairs])
    counts = np.array([len(q["pa"]) for q in pairs])
    r = _pair_residuals(G[pa], G[pb], np.repeat(np.arange(len(pairs)), counts),
                        np.concatenate([q["pa"] for q in pairs]), np.concatenate([q["pb"] for q in pairs]))
    e = np.minimum(np.linalg.norm(r[:, :2], axis=1), clip_px)
    return float(np.sqrt(np.mean(e * e)))


def _adjust(model: str, K: np.ndarray, nc: int, ref: int, pairs: list, loc: dict, P0: np.ndarray,
            p: StitchParams, size: tuple[int, int]) -> tuple[np.ndarray, _Problem, np.ndarray, dict]:
    """Robust bundle adjustment, outlier removal and final refinement over the matches of ``pairs``.

    Returns the parameters (nc, d), the problem, the kept-match mask and a dict of diagnostics.
    """
    pair_a = np.array([loc[q["a"]] for q in pairs])
    pair_b = np.array([loc[q["b"]] for q in pairs])
    counts = np.array([len(q["pa"]) for q in pairs])
    pidx = np.repeat(np.arange(len(pairs)), counts)
    pa = np.concatenate([q["pa"] for q in pairs])
    pb = np.concatenate([q["pb"] for q in pairs])
    weights = None
    if p.pair_weight == "overlap":
        # every pair weighs by its overlap (what the error over all overlapping pairs counts), not by its
        # number of kept matches: weight^2 per match = overlap fraction / matches of the pair
        G = MODELS[model][0](P0, K)
        ov = _overlap_fraction(G[pair_b] @ np.linalg.inv(G[pair_a]), *size)
        ov = np.maximum(ov, 0.05)
        wp = ov / counts
        weights = np.sqrt(wp / np.mean(wp[pidx]))[pidx]
    prob = _Problem(model, K, nc, ref, pair_a, pair_b, pidx, pa, pb, weights)
    allm = np.ones(len(pidx), bool)
    r_init = prob.residuals(P0, weighted=False).reshape(-1, 4)
    P1, info1 = _levenberg_marquardt(prob, P0, allm, p.huber_px, p.lm_iterations)
    r1 = prob.residuals(P1, weighted=False).reshape(-1, 4)
    err1 = np.maximum(np.linalg.norm(r1[:, :2], axis=1), np.linalg.norm(r1[:, 2:], axis=1))
    keep = err1 <= p.outlier_px
    P2, info2 = _levenberg_marquardt(prob, P1, keep, None, p.lm_iterations)
    r2 = prob.residuals(P2, keep, weighted=False).reshape(-1, 4)
    return P2, prob, keep, {"r_init": r_init, "r1": r1, "r2": r2, "lm_robust": info1, "lm_final": info2}


def stitch(images: list, K: np.ndarray, params: StitchParams | None = None, masks: list | None = None,
           rng: np.random.Generator | int | None = 0, progress: bool = False,
           matches: FrameMatches | None = None) -> StitchResult:
    """Stitch undistorted frames of a wall into a mosaic (Algorithm 2, see the module docstring).

    Parameters
    ----------
    images : list of (h, w, 3) uint8 undistorted frames (pinhole, intrinsics ``K``).
    K : (3, 3) float intrinsics of the undistorted frames (px).
    params : :class:`StitchParams`; masks : optional (h, w) uint8 valid-pixel masks (default: non-black).
    rng : seed or generator (RANSAC, match subsampling).
    matches : stages 1-3 already run (:func:`match_frames` with the same images and params); loop pairs
        found here are added to it.

    Returns
    -------
    :class:`StitchResult` (never raises for frames that cannot be registered: they are reported).
    """
    from tqdm import tqdm

    p = params or StitchParams()
    if p.model not in MODELS:
        from simgi.errors import UserError

        raise UserError(f"unknown stitching model '{p.model}': expected one of {', '.join(MODELS)}")
    rng = np.random.default_rng(rng)
    K = np.asarray(K, np.float64)
    n = len(images)
    t0 = time.perf_counter()
    masks = masks if masks is not None else [valid_mask(im) for im in images]
    fm = matches if matches is not None else match_frames(images, p, masks, rng, progress)
    timings: dict[str, float] = dict(fm.timings)
    unregistered = dict(fm.unregistered)
    pts = fm.pts
    pairs = [dict(q) for q in fm.pairs]
    n_tested = len(fm.tested)

    # 4. connected components
    nodes = sorted(pts)
    for i in nodes:
        if not any(i in (q["a"], q["b"]) for q in pairs):
            unregistered[i] = "no frame pair passed the RANSAC check (too few consistent matches)"
    linked = sorted({q["a"] for q in pairs} | {q["b"] for q in pairs})
    result = StitchResult({}, [], unregistered)
    if not linked:
        result.metrics = {"frames": n, "registered": 0, "timings": timings, "model": p.model}
        return result
    pos = {f: k for k, f in enumerate(linked)}
    W = sparse.coo_matrix(([q["inliers"] for q in pairs], ([pos[q["a"]] for q in pairs],
                                                          [pos[q["b"]] for q in pairs])),
                          shape=(len(linked), len(linked))).tocsr()
    ncomp, labels = connected_components(W, directed=False)
    sizes = np.bincount(labels)
    keep_label = int(np.argmax(sizes))
    comp = [linked[k] for k in range(len(linked)) if labels[k] == keep_label]
    others = [[linked[k] for k in range(len(linked)) if labels[k] == c] for c in range(ncomp) if c != keep_label]
    for c in others:
        for f in c:
            unregistered[f] = f"in a smaller connected component ({len(c)} frames) than the mosaic's"
    result.components = others
    cset = set(comp)
    pairs = [q for q in pairs if q["a"] in cset]

    # 5. initialisation: maximum spanning tree from the reference
    t2 = time.perf_counter()
    loc = {f: k for k, f in enumerate(comp)}
    nc = len(comp)
    Wc = np.zeros((nc, nc))
    Hpair = {}
    for q in pairs:
        ia, ib = loc[q["a"]], loc[q["b"]]
        Wc[ia, ib] = Wc[ib, ia] = q["inliers"]
        Hpair[(ia, ib)] = q["H"]
        Hpair[(ib, ia)] = np.linalg.inv(q["H"])
    ref = int(np.argmax(Wc.sum(1))) if p.reference == "inliers" else nc // 2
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
    d = MODELS[p.model][1]
    P0 = np.zeros((nc, d))
    for k in range(nc):
        # plane coords of the reference = its normalised coordinates
        P0[k] = _params_from_G(np.linalg.inv(M[k]) @ K, K, p.model)
    if p.model == "plane":
        P0[ref] = [0, 0, 0, 0, 0, 1]
    else:
        P0[ref] = 0.0

    # 6. bundle adjustment + LM refinement
    h, w = images[comp[0]].shape[:2]
    P2, prob, keep, diag = _adjust(p.model, K, nc, ref, pairs, loc, P0, p, (w, h))
    timings["adjustment_s"] = time.perf_counter() - t2
    n_loop = 0
    holdout: list[float] = []
    loops_used = False
    for _ in range(p.loop_rounds):
        # 6b. loop pairs: every untested pair of registered frames that the adjusted mosaic says overlap
        t3 = time.perf_counter()
        G = prob.G(P2, K)
        ia, ib = np.triu_indices(nc, 1)
        ov = _overlap_fraction(G[ib] @ np.linalg.inv(G[ia]), w, h)
        todo = [(comp[a], comp[b]) for a, b, o in zip(ia, ib, ov, strict=True)
                if o >= p.loop_min_overlap and (comp[a], comp[b]) not in fm.tested]
        new = []
        for a, b in tqdm(todo, disable=not progress, desc="loop pairs"):
            Hm = G[loc[b]] @ np.linalg.inv(G[loc[a]])
            if p.loop_guided:
                q = _guided_pair(fm, a, b, Hm, (w, h), p, rng)
            else:
                q = _match_pair(fm, a, b, p, rng)
                # guard against repeated texture: the pair's RANSAC map must agree with the mosaic's
                if q is not None:
                    pred = _hom_apply(np.repeat(Hm[None], len(q["pa"]), 0), q["pa"])
                    if np.median(np.linalg.norm(pred - q["pb"], axis=1)) > p.loop_radius_px:
                        q = None
            if q is not None:
                new.append(q)
                fm.pairs.append(q)
        base_pairs = list(pairs)
        n_rematched = 0
        if p.loop_rematch and p.loop_guided:
            # the RANSAC pairs again, guided by the mosaic: their 3-px RANSAC inliers keep one depth layer
            # of a wide baseline; the guided matches keep the whole overlap, parallax included
            for k, q in enumerate(pairs):
                if q.get("guided"):
                    continue
                Hm = G[loc[q["b"]]] @ np.linalg.inv(G[loc[q["a"]]])
                g = _guided_pair(fm, q["a"], q["b"], Hm, (w, h), p, rng, p.max_matches_per_pair)
                if g is not None:
                    pairs[k] = {**q, "pa": g["pa"], "pb": g["pb"], "guided": True}
                    n_rematched += 1
        timings["loop_matching_s"] = timings.get("loop_matching_s", 0.0) + time.perf_counter() - t3
        if not new and not n_rematched:
            break
        t4 = time.perf_counter()
        if p.loop_holdout and len(new) >= 2:
            # held-out check: adjust with every other loop pair, predict the other half; the mosaic
            # without loop pairs predicts them as it found them (a bias towards keeping it)
            train, test = new[0::2], new[1::2]
            Pt, probt, _, _ = _adjust(p.model, K, nc, ref, pairs + train, loc, P2, p, (w, h))
            e0 = _holdout_px(prob.G(P2, K), test, loc, p.outlier_px)
            e1 = _holdout_px(probt.G(Pt, K), test, loc, p.outlier_px)
            holdout = [e0, e1]
            timings["adjustment_s"] += time.perf_counter() - t4
            if not e1 < (1.0 - p.loop_holdout_gain) * e0:
                pairs = base_pairs
                loops_used = False
                break
        n_loop += len(new)
        pairs = pairs + new
        loops_used = True
        t4 = time.perf_counter()
        P2, prob, keep, diag = _adjust(p.model, K, nc, ref, pairs, loc, P2, p, (w, h))
        timings["adjustment_s"] += time.perf_counter() - t4
    r_init, r1, r2 = diag["r_init"], diag["r1"], diag["r2"]
    result.pairs = [{k: v for k, v in q.items() if k not in ("H", "pa", "pb")} for q in pairs]

    # 7. mosaic frame: plane coords -> mosaic pixels
    G = prob.G(P2, K)
    Ginv = np.linalg.inv(G)
    good = []
    corners_plane = []
    for k, f in enumerate(comp):
        c = np.column_stack([_corners(w, h), np.ones(4)]) @ Ginv[k].T
        if np.any(c[:, 2] * np.sign(Ginv[k][2, 2] if Ginv[k][2, 2] != 0 else 1) <= 0) or \
                not np.all(np.isfinite(c)):
            unregistered[f] = "degenerate pose after adjustment (frame would reach the horizon)"
            continue
        good.append(k)
        corners_plane.append(c[:, :2] / c[:, 2:3])
    if not good:
        result.metrics = {"frames": n, "registered": 0, "timings": timings, "model": p.model}
        return result
    allc = np.concatenate(corners_plane)
    s = K[0, 0] * p.mosaic_scale
    span = allc.max(0) - allc.min(0)
    if s * span.max() > p.mosaic_max_px:
        s = p.mosaic_max_px / span.max()
    S = np.array([[s, 0, -s * allc[:, 0].min()], [0, s, -s * allc[:, 1].min()], [0, 0, 1]])
    for k in good:
        Hk = S @ Ginv[k]
        result.homographies[comp[k]] = Hk / Hk[2, 2]
        if p.model == "plane":
            T = np.eye(4)
            T[:3, :3] = Rotation.from_rotvec(P2[k, :3]).as_matrix()
            T[:3, 3] = P2[k, 3:]
            result.plane_poses[comp[k]] = T
    result.registered = sorted(result.homographies)
    size = (int(np.ceil(s * span[0])) + 1, int(np.ceil(s * span[1])) + 1)

    def _rms_rows(r):
        return float(np.sqrt(np.mean(np.sum(r.reshape(-1, 2) ** 2, 1)))) if r.size else float("nan")

    result.metrics = {
        "frames": n, "registered": len(result.registered), "unregistered": len(unregistered),
        "pairs_tested": n_tested, "pairs_accepted": len(result.pairs), "loop_pairs_added": n_loop,
        "loop_pairs_used": loops_used, "loop_holdout_px": holdout,
        "reference_frame": comp[ref], "model": p.model, "method": p.method,
        "matches_in_adjustment": int(len(prob.pidx)), "matches_dropped_as_outliers": int((~keep).sum()),
        "transfer_rms_px_initial": _rms_rows(r_init), "transfer_rms_px_after_ba": _rms_rows(r1),
        "transfer_rms_px_final": _rms_rows(r2), "lm_robust": diag["lm_robust"], "lm_final": diag["lm_final"],
        "mosaic_size": list(size), "mosaic_px_per_plane_unit": s, "timings": timings,
    }

    # 8. blending
    if p.blend:
        t3 = time.perf_counter()
        result.mosaic, result.mosaic_mask = blend_mosaic(
            [images[f] for f in result.registered], [masks[f] for f in result.registered],
            [result.homographies[f] for f in result.registered], size, p.bands)
        timings["blending_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0
    return result


def blend_mosaic(images: list, masks: list, homographies: list, size: tuple[int, int], bands: int = 5
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Warp frames into the mosaic and blend them with ``cv2.detail_MultiBandBlender``.

    Each mosaic pixel is assigned to the frame whose warped distance-to-border is largest there (seams
    between frames, Brown & Lowe); the multi-band blender smooths each band across the seams.

    Parameters
    ----------
    images : list of (h, w, 3) uint8; masks : list of (h, w) uint8 valid masks.
    homographies : list of (3, 3), frame pixels -> mosaic pixels; size : (width, height) of the mosaic.

    Returns
    -------
    mosaic : (height, width, 3) uint8; mask : (height, width) uint8 (255 where covered).
    """
    W, H = size
    best = np.zeros((H, W), np.float32)
    owner = np.full((H, W), -1, np.int32)
    rois = []
    for k, (im, m, Hk) in enumerate(zip(images, masks, homographies, strict=True)):
        h, w = im.shape[:2]
        c = cv2.perspectiveTransform(_corners(w, h).reshape(-1, 1, 2), Hk).reshape(-1, 2)
        x0, y0 = np.maximum(np.floor(c.min(0)).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(c.max(0)).astype(int) + 1, [W, H])
        if x1 <= x0 or y1 <= y0:
            rois.append(None)
            continue
        T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], np.float64) @ Hk
        dist = cv2.distanceTransform((m > 0).astype(np.uint8), cv2.DIST_L2, 3).astype(np.float32) + 1e-3
        dw = cv2.warpPerspective(dist * (m > 0), T, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR)
        sub = best[y0:y1, x0:x1]
        upd = dw > sub
        sub[upd] = dw[upd]
        owner[y0:y1, x0:x1][upd] = k
        rois.append((x0, y0, x1, y1, T))
    blender = cv2.detail_MultiBandBlender(0, bands)
    blender.prepare((0, 0, W, H))
    for k, roi in enumerate(rois):
        if roi is None:
            continue
        x0, y0, x1, y1, T = roi
        warped = cv2.warpPerspective(images[k], T, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REFLECT)
        seam = (owner[y0:y1, x0:x1] == k).astype(np.uint8) * 255
        if not seam.any():
            continue
        blender.feed(warped.astype(np.int16), seam, (int(x0), int(y0)))
    dst, dmask = blender.blend(None, None)
    out = np.clip(dst, 0, 255).astype(np.uint8)
    return out, dmask
