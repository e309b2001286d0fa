"""Matching frames for the stitcher: features, candidate pairs, RANSAC-checked pairs and loop pairs.

1. Features per frame (any method of :mod:`recon.features`); frames with too few are reported and left out.
2. Candidate pairs (Brown & Lowe): every descriptor votes for the frames holding its nearest neighbours
   (FLANN over all frames); each frame keeps the ``candidates`` frames with most votes, plus its successor
   in the sequence (consecutive frames of a capsule video nearly always overlap).
3. RANSAC homography per candidate pair; the pair is accepted when its inliers exceed
   ``alpha + beta * matches`` (Brown & Lowe's probabilistic check) and ``min_inliers``.

Loop pairs come later, once an adjusted mosaic says which registered frames overlap: guided matching
compares each feature only with the features near where the mosaic puts it (:func:`guided_pair`), which
finds the matches of far-apart frames that the candidate search, mostly sequence neighbours, missed.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from recon.features import RATIO, available_methods, detect_and_describe, match_descriptors, ransac_homography
from recon.stitch.models import hom_apply, overlap_fraction
from recon.stitch.params import StitchParams


@dataclass
class Pair:
    """An accepted pair of frames and the matches it gives the adjustment."""

    a: int
    """First frame (index into the stitched frames), ``a < b`` for pairs of the candidate search."""
    b: int
    """Second frame."""
    matches: int
    """Descriptor matches before RANSAC (or within the guided radius)."""
    inliers: int
    """Matches consistent with ``H``."""
    H: np.ndarray
    """(3, 3) map from frame-a to frame-b pixels: RANSAC's, or the mosaic's for a guided pair."""
    pa: np.ndarray
    """(m, 2) float64 px in frame a of the matches kept for the adjustment."""
    pb: np.ndarray
    """(m, 2) float64 px in frame b of the same matches."""
    guided: bool = False
    """Matched around the mosaic's prediction (loop pair or re-matched pair) rather than by RANSAC."""


@dataclass
class FrameMatches:
    """Stages 1-3 of the stitcher (features, candidate pairs, RANSAC-checked pairs), reusable across runs."""

    pts: dict[int, np.ndarray]
    """{frame: (k, 2) float64 px} feature positions."""
    descs: dict[int, np.ndarray]
    """{frame: (k, d) descriptors}."""
    norm: int
    """Descriptor norm (``cv2.NORM_L2`` or ``cv2.NORM_HAMMING``)."""
    pairs: list[Pair]
    """Accepted pairs (loop pairs found later are appended)."""
    tested: set[tuple[int, int]]
    """Every frame pair matched so far, ``(a, b)``."""
    unregistered: dict[int, str]
    """{frame: reason} for frames left out here (too few features)."""
    timings: dict[str, float]
    """Seconds per stage."""
    trees: dict = field(default_factory=dict)
    """k-d trees of feature positions per frame (guided matching), built on demand."""
    sq_norms: dict = field(default_factory=dict)
    """{frame: (k,) float32 squared descriptor norms, or None} for exact distances by dot products
    (:func:`exact_sq_norms`), computed on demand."""


#: Integer-valued float descriptors are compared by dot products when every squared norm stays below
#: this: sums of two such norms are then integers below 2 ** 24, exact in float32.
EXACT_NORM_BOUND = 2.0 ** 23


def exact_sq_norms(descs: np.ndarray) -> np.ndarray | None:
    """Squared norms of descriptors whose distances are exact by dot products in float32, else None.

    SIFT's float descriptors hold small non-negative integers (0-255): their squared distances
    ``|a|^2 + |b|^2 - 2 a.b`` are integers below ``2 ** 24`` and so exact in float32, the same values as
    the sums of squared differences (which are exact too); the dot products cost one batched product
    instead of a difference array.

    Parameters
    ----------
    descs : (k, d) array
        Descriptors of one frame.

    Returns
    -------
    (k,) float32 or None
        None unless the descriptors are float32, non-negative, integer-valued and
        ``d * max ** 2 < EXACT_NORM_BOUND``.
    """
    if descs.dtype != np.float32 or not len(descs):
        return None
    hi = float(descs.max())
    if float(descs.min()) < 0 or descs.shape[1] * hi * hi >= EXACT_NORM_BOUND or \
            not np.array_equal(descs, np.rint(descs)):
        return None
    return np.einsum("ij,ij->i", descs, descs)


def thread_count(p: StitchParams) -> int:
    """Threads of the stitcher's parallel steps: ``p.threads``, or OpenCV's thread count when 0.

    Parameters
    ----------
    p : StitchParams
        ``threads``.

    Returns
    -------
    int
        At least 1.

    Raises
    ------
    ValueError
        A negative ``threads``.
    """
    if p.threads < 0:
        raise ValueError(f"threads {p.threads}: expected 0 (as OpenCV) or a positive count")
    return p.threads or max(1, cv2.getNumThreads())


def thread_map(fn: Callable, items: list, threads: int) -> list:
    """``[fn(x) for x in items]``, on ``threads`` threads (OpenCV, NumPy and SciPy release the GIL).

    Only for work that draws no random numbers: the results, in the order of ``items``, are the same as
    from the loop.

    Parameters
    ----------
    fn : callable
        Applied to every item.
    items : list
        The items.
    threads : int
        Threads; 1: the plain loop.

    Returns
    -------
    list
    """
    if threads <= 1 or len(items) < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(min(threads, len(items))) as ex:
        return list(ex.map(fn, items))


def valid_mask(image: np.ndarray, erode_px: int = 3) -> np.ndarray:
    """Pixels carrying image content (not the black fill of undistortion or of a missing texture).

    The mask is eroded so that features on the border of the fill, whose descriptors see the edge, are
    not detected.

    Parameters
    ----------
    image : (h, w) or (h, w, 3) uint8
        A frame.
    erode_px : int
        Erosion radius (px).

    Returns
    -------
    (h, w) uint8 0/255.
    """
    g = image if image.ndim == 2 else image.max(axis=2)
    m = (g > 0).astype(np.uint8) * 255
    if erode_px > 0:
        m = cv2.erode(m, np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8))
    return m


def vote_subset(d: np.ndarray, k: int) -> np.ndarray:
    """At most ``k`` of one frame's descriptors, evenly strided through them, for the candidate vote.

    Parameters
    ----------
    d : (n, d) array
        Descriptors of one frame.
    k : int
        Most kept; 0: all.

    Returns
    -------
    (min(n, k), d) array
        A copy when strided, ``d`` itself when ``n <= k`` or ``k`` is 0.
    """
    n = len(d)
    if k <= 0 or n <= k:
        return d
    return d[np.linspace(0, n - 1, k).round().astype(int)]


def candidate_pairs(descs: dict[int, np.ndarray], norm: int, candidates: int, threads: int = 1,
                    vote_features: int = 0) -> set[tuple[int, int]]:
    """Frames with most nearest-neighbour votes for each frame (Brown & Lowe), plus sequence successors.

    Parameters
    ----------
    descs : dict of int to (k, d) array
        Descriptors per frame.
    norm : int
        Descriptor norm (Hamming descriptors use an LSH index).
    candidates : int
        Frames kept per frame.
    threads : int
        Threads querying the trained index (its search draws no random numbers: the same votes).
    vote_features : int
        Descriptors per frame in the vote, in the index and as queries (:func:`vote_subset`); 0: all.
        The vote only ranks frames, so a few hundred per frame rank them nearly as all do (the loop pairs
        find the overlaps it misses), at a fraction of the cost of an index that grows with the total count.

    Returns
    -------
    set of (a, b) with ``a < b``.
    """
    ids = sorted(descs)
    pairs = {(a, b) for a, b in zip(ids[:-1], ids[1:], strict=True)}
    if len(ids) < 3:
        return pairs
    if norm == cv2.NORM_HAMMING:
        matcher = cv2.FlannBasedMatcher(dict(algorithm=6, table_number=6, key_size=12, multi_probe_level=1),
                                        dict(checks=32))
    else:
        matcher = cv2.FlannBasedMatcher(dict(algorithm=1, trees=4), dict(checks=48))
    sub = {i: vote_subset(descs[i], vote_features) for i in ids}
    matcher.add([sub[i] for i in ids])
    matcher.train()
    k = min(5, len(ids))
    knn = thread_map(lambda i: matcher.knnMatch(sub[i], k=k), ids, threads)
    for qi, i in enumerate(ids):
        votes = np.zeros(len(ids))
        for ms in knn[qi]:
            for m in ms:
                if m.imgIdx != qi:
                    votes[m.imgIdx] += 1
        for b in np.argsort(-votes)[:candidates]:
            if votes[b] > 0:
                j = ids[int(b)]
                pairs.add((min(i, j), max(i, j)))
    return pairs


def spread_subset(pts: np.ndarray, idx: np.ndarray, k: int, cells: int, rng: np.random.Generator) -> np.ndarray:
    """At most ``k`` of the indices ``idx``, spread over a ``cells x cells`` grid of the points' bounding box.

    Round robin over the cells (random within a cell), so that a textured corner does not outvote the rest
    of the overlap in the adjustment.

    Parameters
    ----------
    pts : (n, 2) float
        Points (px).
    idx : (j,) int
        Candidate indices into ``pts``.
    k : int
        How many to keep.
    cells : int
        Grid cells per side; 0: a uniformly random subset.
    rng : numpy.random.Generator
        Random choice within cells.

    Returns
    -------
    (min(j, k),) int, sorted.
    """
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


def _sq_norms(fm: FrameMatches, f: int) -> np.ndarray | None:
    """Frame ``f``'s squared descriptor norms for exact dot-product distances (cached), or None.

    Parameters
    ----------
    fm : FrameMatches
        Features; the norms are cached in ``fm.sq_norms``.
    f : int
        Frame.

    Returns
    -------
    (k,) float32 or None
        See :func:`exact_sq_norms`; None for binary descriptors.
    """
    if f not in fm.sq_norms:
        fm.sq_norms[f] = exact_sq_norms(fm.descs[f]) if fm.norm == cv2.NORM_L2 else None
    return fm.sq_norms[f]


def exact_matches(fm: FrameMatches, a: int, b: int) -> np.ndarray:
    """Exact 2-NN matching of frame ``a``'s descriptors against ``b``'s, with Lowe's ratio test.

    Integer-valued descriptors (SIFT's, :func:`exact_sq_norms`) are compared through one matrix product
    of the two frames' descriptors, exact in float32; others by ``cv2.BFMatcher``
    (:func:`recon.features.match_descriptors`), the same nearest neighbours.

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames.
    a : int
        Query frame.
    b : int
        Train frame.

    Returns
    -------
    (m, 2) int
        Indices ``(i_a, i_b)`` of the matches, in the order of ``a``'s features.
    """
    da, db = fm.descs[a], fm.descs[b]
    na, nb = _sq_norms(fm, a), _sq_norms(fm, b)
    if na is None or nb is None or len(da) < 2 or len(db) < 2:
        return match_descriptors(da, db, fm.norm)
    d2 = na[:, None] + nb[None, :] - 2 * (da @ db.T)
    rows = np.arange(len(da))
    j = np.argmin(d2, axis=1)
    best = d2[rows, j]
    d2[rows, j] = np.inf
    second = d2.min(axis=1)
    good = np.sqrt(np.maximum(best, 0)) < RATIO * np.sqrt(np.maximum(second, 0))
    return np.column_stack([rows[good], j[good]])


def match_pair(fm: FrameMatches, a: int, b: int, p: StitchParams, rng: np.random.Generator) -> Pair | None:
    """Descriptor matching, RANSAC and the Brown-Lowe check of frames ``a`` and ``b``.

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames; the pair is added to ``fm.tested``.
    a : int
        First frame.
    b : int
        Second frame.
    p : StitchParams
        ``pair_matcher``, ``ransac_px``, ``min_inliers``, ``alpha``, ``beta``, ``max_matches_per_pair``,
        ``match_cells``.
    rng : numpy.random.Generator
        RANSAC and match subsampling.

    Returns
    -------
    Pair or None
        The accepted pair, None when it fails the check.
    """
    m = match_descriptors(fm.descs[a], fm.descs[b], fm.norm, approximate=True) if p.pair_matcher == "flann" \
        else exact_matches(fm, a, b)
    return check_pair(fm, a, b, m, p, rng)


def check_pair(fm: FrameMatches, a: int, b: int, m: np.ndarray, p: StitchParams, rng: np.random.Generator
               ) -> Pair | None:
    """RANSAC and the Brown-Lowe check of frames ``a`` and ``b`` given their descriptor matches ``m``.

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames; the pair is added to ``fm.tested``.
    a : int
        First frame.
    b : int
        Second frame.
    m : (k, 2) int
        Matched feature indices ``(i_a, i_b)``.
    p : StitchParams
        ``ransac_px``, ``min_inliers``, ``alpha``, ``beta``, ``max_matches_per_pair``, ``match_cells``.
    rng : numpy.random.Generator
        RANSAC and match subsampling.

    Returns
    -------
    Pair or None
        The accepted pair, None when it fails the check.
    """
    fm.tested.add((a, b))
    if len(m) < 4:
        return None
    qa, qb = fm.pts[a][m[:, 0]], fm.pts[b][m[:, 1]]
    H, inl = ransac_homography(qa, qb, p.ransac_px, rng)
    ni = int(inl.sum())
    if H is None or ni < p.min_inliers or ni <= p.alpha + p.beta * len(m):
        return None
    sel = spread_subset(qa, np.flatnonzero(inl), p.max_matches_per_pair, p.match_cells, rng)
    return Pair(a, b, int(len(m)), ni, H, qa[sel], qb[sel])


def _nearest_by_descriptor(fm: FrameMatches, a: int, b: int, inside: np.ndarray, pred: np.ndarray, r: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Lowe's ratio test among the features of ``b`` within ``r`` px of where frame a's features land.

    Parameters
    ----------
    fm : FrameMatches
        Features; a k-d tree of ``b``'s positions is cached in ``fm.trees``.
    a : int
        First frame.
    b : int
        Second frame.
    inside : (k,) int
        Features of ``a`` predicted inside ``b``.
    pred : (n, 2) float
        Predicted positions in ``b`` of all of ``a``'s features (px).
    r : float
        Search radius (px).

    Returns
    -------
    ia : (j,) int
        Matched features of ``a``.
    ib : (j,) int
        Their matches in ``b``.
    """
    from scipy.spatial import cKDTree

    qb_all = fm.pts[b]
    if b not in fm.trees:
        fm.trees[b] = cKDTree(qb_all)
    k = min(8, len(qb_all))
    dist, nb = fm.trees[b].query(pred[inside], k=k, distance_upper_bound=r)
    ok = np.isfinite(dist)
    nb = np.where(ok, nb, 0)
    na, nbn = _sq_norms(fm, a), _sq_norms(fm, b)
    if na is not None and nbn is not None:
        # exact integer squared distances (see exact_sq_norms): the same values as the difference norms
        ab = np.matmul(fm.descs[b][nb], fm.descs[a][inside][:, :, None])[:, :, 0]
        dd = np.sqrt(np.maximum(na[inside][:, None] + nbn[nb] - 2 * ab, 0))
    elif fm.norm == cv2.NORM_L2:
        da = fm.descs[a][inside].astype(np.float32)
        dd = np.linalg.norm(fm.descs[b][nb].astype(np.float32) - da[:, None, :], axis=2)
    else:
        x = np.bitwise_xor(fm.descs[b][nb], fm.descs[a][inside][:, None, :])
        dd = np.unpackbits(x, axis=2).sum(axis=2).astype(np.float32)
    dd = np.where(ok, dd, np.inf)
    o = np.argsort(dd, axis=1)
    best = np.take_along_axis(dd, o[:, :1], 1)[:, 0]
    second = np.take_along_axis(dd, o[:, 1:2], 1)[:, 0] if k > 1 else np.full(len(best), np.inf)
    good = np.isfinite(best) & (best < RATIO * second)
    return inside[good], np.take_along_axis(nb, o[:, :1], 1)[:, 0][good]


def guided_pair(fm: FrameMatches, a: int, b: int, Hm: np.ndarray, size: tuple[int, int], p: StitchParams,
                rng: np.random.Generator, cap: int | None = None) -> Pair | None:
    """Guided matching of frames ``a`` and ``b`` around the mosaic's map ``Hm``.

    Each feature of ``a`` is compared only with the features of ``b`` within ``loop_radius_px`` of where
    ``Hm`` puts it (Lowe's ratio test among those); a RANSAC homography at the loose ``loop_ransac_px``
    then removes wrong matches but keeps the parallax of a long baseline (a 3-px RANSAC keeps one depth
    layer of a wall with relief, which biases the mosaic against the pair's whole overlap).

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames; the pair is added to ``fm.tested``.
    a : int
        First frame.
    b : int
        Second frame.
    Hm : (3, 3) float
        The mosaic's map from frame-a to frame-b pixels.
    size : (int, int)
        (width, height) of the frames (px).
    p : StitchParams
        ``loop_radius_px``, ``loop_ransac_px``, ``min_inliers``, ``loop_matches_per_pair``.
    rng : numpy.random.Generator
        RANSAC seed and match subsampling.
    cap : int or None
        Matches kept (default ``loop_matches_per_pair``).

    Returns
    -------
    Pair or None
        With ``guided=True`` and ``H = Hm``; None with fewer than ``min_inliers`` matches.
    """
    return finish_guided(fm, a, b, Hm, guided_matches(fm, a, b, Hm, size, p), p, rng, cap)


def guided_matches(fm: FrameMatches, a: int, b: int, Hm: np.ndarray, size: tuple[int, int], p: StitchParams
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """The matches of :func:`guided_pair` before its RANSAC: no random numbers, so threads may run it.

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames (``b``'s k-d tree and squared norms are cached in it).
    a : int
        First frame.
    b : int
        Second frame.
    Hm : (3, 3) float
        The mosaic's map from frame-a to frame-b pixels.
    size : (int, int)
        (width, height) of the frames (px).
    p : StitchParams
        ``loop_radius_px``, ``min_inliers``.

    Returns
    -------
    (ia, ib) : two (j,) int arrays, or None
        Matched features of ``a`` and of ``b``; None with fewer than ``min_inliers``.
    """
    qa_all, qb_all = fm.pts[a], fm.pts[b]
    pred = hom_apply(np.repeat(Hm[None], len(qa_all), 0), qa_all)
    w, h = size
    r = p.loop_radius_px
    inside = np.flatnonzero((pred[:, 0] > -r) & (pred[:, 0] < w + r) & (pred[:, 1] > -r) & (pred[:, 1] < h + r))
    if len(inside) < p.min_inliers or len(qb_all) < 2:
        return None
    ia, ib = _nearest_by_descriptor(fm, a, b, inside, pred, r)
    return (ia, ib) if len(ia) >= p.min_inliers else None


def finish_guided(fm: FrameMatches, a: int, b: int, Hm: np.ndarray,
                  found: tuple[np.ndarray, np.ndarray] | None, p: StitchParams, rng: np.random.Generator,
                  cap: int | None = None) -> Pair | None:
    """The loose RANSAC and the subset of :func:`guided_pair` on the matches of :func:`guided_matches`.

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames; the pair is added to ``fm.tested``.
    a : int
        First frame.
    b : int
        Second frame.
    Hm : (3, 3) float
        The mosaic's map from frame-a to frame-b pixels.
    found : (ia, ib) or None
        The guided matches.
    p : StitchParams
        ``loop_ransac_px``, ``min_inliers``, ``loop_matches_per_pair``.
    rng : numpy.random.Generator
        RANSAC seed and match subsampling.
    cap : int or None
        Matches kept (default ``loop_matches_per_pair``).

    Returns
    -------
    Pair or None
    """
    fm.tested.add((a, b))
    if found is None:
        return None
    ia, ib = found
    qa_all, qb_all = fm.pts[a], fm.pts[b]
    n_m = len(ia)
    if p.loop_ransac_px > 0:
        # plain RANSAC: guided matches are mostly right, so it stops after a few iterations
        cv2.setRNGSeed(int(rng.integers(2 ** 31)))
        H, inl = cv2.findHomography(qa_all[ia], qb_all[ib], cv2.RANSAC, p.loop_ransac_px, maxIters=500)
        if H is None or inl is None or inl.sum() < p.min_inliers:
            return None
        inl = inl.ravel() > 0
        ia, ib = ia[inl], ib[inl]
    sel = spread_subset(qa_all, np.arange(len(ia)), cap or p.loop_matches_per_pair, 0, rng)
    return Pair(a, b, int(n_m), int(len(ia)), Hm, qa_all[ia[sel]], qb_all[ib[sel]], guided=True)


def match_frames(images: list, params: StitchParams | None = None, masks: list | None = None,
                 rng: np.random.Generator | int | None = 0, progress: bool = False) -> FrameMatches:
    """Stages 1-3 of the stitcher: features per frame, candidate pairs, RANSAC and the pair check.

    OpenCV's global random number generator, which FLANN's randomised k-d trees draw from, is reset first
    (to the state a new process starts with): otherwise the matches, and the mosaic, would depend on what
    ran before in the same process.

    Parameters
    ----------
    images : list of (h, w, 3) uint8
        Undistorted frames.
    params : StitchParams or None
        Defaults when None.
    masks : list of (h, w) uint8 or None
        Valid-pixel masks (default: :func:`valid_mask`, the non-black pixels).
    rng : numpy.random.Generator, int or None
        RANSAC and match subsampling.
    progress : bool
        Progress bars.

    Returns
    -------
    FrameMatches

    Raises
    ------
    ValueError
        An unknown feature method or pair matcher, or a negative thread count.
    """
    from tqdm import tqdm

    p = params or StitchParams()
    rng = np.random.default_rng(rng)
    t0 = time.perf_counter()
    methods = available_methods()
    if p.method not in methods:
        raise ValueError(f"unknown feature method '{p.method}': expected one of {', '.join(methods)}")
    if p.pair_matcher not in ("exact", "flann"):
        raise ValueError(f"unknown pair matcher '{p.pair_matcher}': expected exact or flann")
    method = methods[p.method]
    cv2.setRNGSeed(0)  # seed 0 is OpenCV's initial state
    masks = masks if masks is not None else [valid_mask(im) for im in images]
    unregistered: dict[int, str] = {}
    pts, descs = {}, {}
    threads = thread_count(p)
    if p.feature_max_side < 0:
        raise ValueError(f"feature_max_side must be 0 (full size) or a positive side in px, got {p.feature_max_side}")
    feats = thread_map(lambda i: detect_and_describe(images[i], method, masks[i], max_features=p.max_features,
                                                     spread_cells=p.feature_cells, max_side=p.feature_max_side),
                       range(len(images)), threads)
    for i in tqdm(range(len(images)), disable=not progress, desc="features"):
        q, d = feats[i]
        if d is None or len(q) < p.min_features:
            unregistered[i] = f"too few features ({len(q)} < {p.min_features}: no texture or blur)"
            continue
        pts[i], descs[i] = q.astype(np.float64), d
    fm = FrameMatches(pts, descs, method.norm, [], set(), unregistered, {})
    fm.timings["features_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    cand = sorted(candidate_pairs(descs, method.norm, p.candidates, threads, p.vote_features) if descs else set())
    if p.pair_matcher == "flann":  # FLANN's trees draw from OpenCV's RNG: one pair after the other
        found = [None] * len(cand)
    else:
        for f in descs:
            _sq_norms(fm, f)
        found = thread_map(lambda ab: exact_matches(fm, *ab), cand, threads)
    for (a, b), m in zip(tqdm(cand, disable=not progress, desc="pairs"), found, strict=True):
        q = match_pair(fm, a, b, p, rng) if m is None else check_pair(fm, a, b, m, p, rng)
        if q is not None:
            fm.pairs.append(q)
    fm.timings["matching_s"] = time.perf_counter() - t1
    return fm


def _guided_all(fm: FrameMatches, ab: list[tuple[int, int]], Hms: list[np.ndarray], size: tuple[int, int],
                p: StitchParams) -> list:
    """:func:`guided_matches` of every pair ``ab[t]`` around ``Hms[t]``, on the stitcher's threads.

    The k-d trees and squared norms the threads read are built first.

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames.
    ab : list of (int, int)
        The pairs (first frame, second frame).
    Hms : list of (3, 3) float
        The mosaic's map of each pair, frame-a to frame-b pixels.
    size : (int, int)
        (width, height) of the frames (px).
    p : StitchParams
        Guided-matching parameters and ``threads``.

    Returns
    -------
    list
        Per pair the ``(ia, ib)`` of :func:`guided_matches`, or None.
    """
    from scipy.spatial import cKDTree

    for f in {b for _, b in ab}:
        if f not in fm.trees:
            fm.trees[f] = cKDTree(fm.pts[f])
    for f in {x for pair in ab for x in pair}:
        _sq_norms(fm, f)
    return thread_map(lambda t: guided_matches(fm, ab[t][0], ab[t][1], Hms[t], size, p), list(range(len(ab))),
                      thread_count(p))


def loop_pairs(fm: FrameMatches, G: np.ndarray, comp: list[int], size: tuple[int, int], p: StitchParams,
               rng: np.random.Generator, progress: bool = False) -> list[Pair]:
    """Pairs of registered frames that the adjusted mosaic says overlap and that were never matched.

    Found by guided matching (``loop_guided``) or by full matching whose RANSAC map must agree with the
    mosaic's (a guard against repeated texture); every pair found is also appended to ``fm.pairs``.

    Parameters
    ----------
    fm : FrameMatches
        Features and the pairs tested so far.
    G : (nc, 3, 3) float
        Plane-to-pixel matrices of the mosaic's frames, in the order of ``comp``.
    comp : list of int
        The mosaic's frames.
    size : (int, int)
        (width, height) of the frames (px).
    p : StitchParams
        ``loop_min_overlap``, ``loop_guided``, ``loop_radius_px`` and the matching parameters.
    rng : numpy.random.Generator
        Matching randomness.
    progress : bool
        A progress bar.

    Returns
    -------
    list of Pair
        The new pairs.
    """
    from tqdm import tqdm

    w, h = size
    nc = len(comp)
    ia, ib = np.triu_indices(nc, 1)
    ov = overlap_fraction(G[ib] @ np.linalg.inv(G[ia]), w, h)
    todo = [(a, b) for a, b, o in zip(ia, ib, ov, strict=True)
            if o >= p.loop_min_overlap and (comp[a], comp[b]) not in fm.tested]
    new = []
    Hms = [G[kb] @ np.linalg.inv(G[ka]) for ka, kb in todo]
    found = _guided_all(fm, [(comp[ka], comp[kb]) for ka, kb in todo], Hms, size, p) if p.loop_guided else None
    for t, (ka, kb) in enumerate(tqdm(todo, disable=not progress, desc="loop pairs")):
        a, b = comp[ka], comp[kb]
        Hm = Hms[t]
        if p.loop_guided:
            q = finish_guided(fm, a, b, Hm, found[t], p, rng)
        else:
            q = match_pair(fm, a, b, p, rng)
            if q is not None:
                pred = hom_apply(np.repeat(Hm[None], len(q.pa), 0), q.pa)
                if np.median(np.linalg.norm(pred - q.pb, axis=1)) > p.loop_radius_px:
                    q = None
        if q is not None:
            new.append(q)
            fm.pairs.append(q)
    return new


def rematch_pairs(fm: FrameMatches, pairs: list[Pair], G: np.ndarray, loc: dict[int, int], size: tuple[int, int],
                  p: StitchParams, rng: np.random.Generator) -> tuple[list[Pair], int]:
    """The RANSAC pairs again, by guided matching around the mosaic.

    Their 3-px RANSAC inliers keep one depth layer of a wide baseline; the guided matches keep the whole
    overlap, parallax included.

    Parameters
    ----------
    fm : FrameMatches
        Features of the frames.
    pairs : list of Pair
        The pairs of the adjustment (not changed).
    G : (nc, 3, 3) float
        Plane-to-pixel matrices of the mosaic's frames.
    loc : dict of int to int
        Frame -> row of ``G``.
    size : (int, int)
        (width, height) of the frames (px).
    p : StitchParams
        ``max_matches_per_pair`` caps the matches kept; the guided-matching parameters.
    rng : numpy.random.Generator
        Matching randomness.

    Returns
    -------
    pairs : list of Pair
        ``pairs`` with every re-matched pair replaced (``guided=True``).
    n : int
        How many were re-matched.
    """
    out, n = list(pairs), 0
    todo = [k for k, q in enumerate(pairs) if not q.guided]
    Hms = [G[loc[pairs[k].b]] @ np.linalg.inv(G[loc[pairs[k].a]]) for k in todo]
    found = _guided_all(fm, [(pairs[k].a, pairs[k].b) for k in todo], Hms, size, p)
    for k, Hm, f in zip(todo, Hms, found, strict=True):
        q = pairs[k]
        g = finish_guided(fm, q.a, q.b, Hm, f, p, rng, p.max_matches_per_pair)
        if g is not None:
            out[k] = dataclasses.replace(q, pa=g.pa, pb=g.pb, guided=True)
            n += 1
    return out, n
