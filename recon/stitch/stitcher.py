"""The stitcher's driver: :func:`stitch` runs the steps of :mod:`recon.stitch` in order, one function each."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial.transform import Rotation

from recon.stitch.adjust import Adjustment, adjust, holdout_px, initial_parameters
from recon.stitch.blend import blend_mosaic
from recon.stitch.match import FrameMatches, Pair, loop_pairs, match_frames, rematch_pairs, valid_mask
from recon.stitch.models import MODELS, frame_corners
from recon.stitch.params import StitchParams


@dataclass
class StitchResult:
    """What :func:`stitch` found."""

    homographies: dict[int, np.ndarray]
    """{frame index: (3, 3)} undistorted pixels of the frame -> mosaic pixels."""
    registered: list[int]
    """Frame indices in the mosaic, sorted."""
    unregistered: dict[int, str]
    """{frame index: reason} for every frame left out."""
    components: list[list[int]] = field(default_factory=list)
    """The other connected components of the pair graph (lists of frame indices), left out."""
    mosaic: np.ndarray | None = None
    """(H, W, 3) uint8 blended mosaic, or None (``blend=False`` or nothing registered)."""
    mosaic_mask: np.ndarray | None = None
    """(H, W) uint8, 255 where a frame covers the mosaic."""
    plane_poses: dict[int, np.ndarray] = field(default_factory=dict)
    """{frame: (4, 4)} camera-from-plane pose (``plane`` model; plane units = the reference's height)."""
    pairs: list[Pair] = field(default_factory=list)
    """The pairs of the final adjustment."""
    metrics: dict = field(default_factory=dict)
    """Counts, residuals (px) before and after the adjustment, timings (s)."""


@dataclass
class _Loops:
    """Outcome of the loop rounds."""

    adj: Adjustment
    pairs: list[Pair]
    added: int = 0
    used: bool = False
    holdout: list[float] = field(default_factory=list)


def _largest_component(fm: FrameMatches, pairs: list[Pair], unregistered: dict[int, str]
                       ) -> tuple[list[int], list[list[int]]]:
    """Step 4: the largest connected component of the accepted-pair graph, and the others.

    Only one mosaic is built: frames in no accepted pair or in a smaller component get their reason in
    ``unregistered``.

    Parameters
    ----------
    fm : FrameMatches
        Frames with features (``fm.pts``).
    pairs : list of Pair
        Accepted pairs.
    unregistered : dict of int to str
        Reasons of frames left out; updated.

    Returns
    -------
    comp : list of int
        Frames of the largest component, sorted (empty when no pair was accepted).
    others : list of list of int
        The other components.
    """
    for i in sorted(fm.pts):
        if not any(i in (q.a, q.b) for q in pairs):
            unregistered[i] = "no frame pair passed the RANSAC check (too few consistent matches)"
    linked = sorted({q.a for q in pairs} | {q.b for q in pairs})
    if not linked:
        return [], []
    pos = {f: k for k, f in enumerate(linked)}
    W = sparse.coo_matrix(([q.inliers for q in pairs], ([pos[q.a] for q in pairs], [pos[q.b] for q in pairs])),
                          shape=(len(linked), len(linked))).tocsr()
    ncomp, labels = connected_components(W, directed=False)
    keep_label = int(np.argmax(np.bincount(labels)))
    comp = [linked[k] for k in range(len(linked)) if labels[k] == keep_label]
    others = [[linked[k] for k in range(len(linked)) if labels[k] == c] for c in range(ncomp) if c != keep_label]
    for c in others:
        for f in c:
            unregistered[f] = f"in a smaller connected component ({len(c)} frames) than the mosaic's"
    return comp, others


def _loop_rounds(fm: FrameMatches, comp: list[int], ref: int, pairs: list[Pair], adj: Adjustment, K: np.ndarray,
                 p: StitchParams, size: tuple[int, int], rng: np.random.Generator, timings: dict,
                 progress: bool) -> _Loops:
    """Step 6b: loop pairs from the adjusted mosaic, the accepted pairs re-matched around it, re-adjust.

    With ``loop_holdout`` the loop pairs are kept only when a mosaic adjusted with half of them predicts
    the other half better (by ``loop_holdout_gain``) than the mosaic without them.

    Parameters
    ----------
    fm : FrameMatches
        Features and tested pairs; loop pairs are appended to ``fm.pairs``.
    comp : list of int
        The mosaic's frames.
    ref : int
        Gauge frame (row).
    pairs : list of Pair
        Pairs of the first adjustment.
    adj : Adjustment
        The first adjustment.
    K : (3, 3) float
        Intrinsics (px).
    p : StitchParams
        ``loop_*`` parameters and those of the adjustment.
    size : (int, int)
        (width, height) of the frames (px).
    rng : numpy.random.Generator
        Matching randomness.
    timings : dict
        ``loop_matching_s`` and ``adjustment_s`` are added to.
    progress : bool
        A progress bar.

    Returns
    -------
    _Loops
        The last adjustment, its pairs, the loop pairs added and the hold-out errors (px).
    """
    loc = {f: k for k, f in enumerate(comp)}
    out = _Loops(adj, pairs)
    for _ in range(p.loop_rounds):
        t3 = time.perf_counter()
        G = out.adj.problem.G(out.adj.P, K)
        new = loop_pairs(fm, G, comp, size, p, rng, progress)
        base_pairs = out.pairs
        n_rematched = 0
        if p.loop_rematch and p.loop_guided:
            out.pairs, n_rematched = rematch_pairs(fm, out.pairs, G, loc, size, p, rng)
        timings["loop_matching_s"] = timings.get("loop_matching_s", 0.0) + time.perf_counter() - t3
        if not new and not n_rematched:
            break
        t4 = time.perf_counter()
        if p.loop_holdout and len(new) >= 2:
            # adjust with every other loop pair, predict the other half; the mosaic without loop pairs
            # predicts them as it found them (a bias towards keeping it)
            train, test = new[0::2], new[1::2]
            at = adjust(p.model, K, len(comp), ref, out.pairs + train, loc, out.adj.P, p, size)
            out.holdout = [holdout_px(G, test, loc, p.outlier_px),
                           holdout_px(at.problem.G(at.P, K), test, loc, p.outlier_px)]
            timings["adjustment_s"] += time.perf_counter() - t4
            if not out.holdout[1] < (1.0 - p.loop_holdout_gain) * out.holdout[0]:
                out.pairs, out.used = base_pairs, False
                break
        out.added += len(new)
        out.pairs = out.pairs + new
        out.used = True
        t4 = time.perf_counter()
        out.adj = adjust(p.model, K, len(comp), ref, out.pairs, loc, out.adj.P, p, size)
        timings["adjustment_s"] += time.perf_counter() - t4
    return out


def _place_in_mosaic(adj: Adjustment, comp: list[int], K: np.ndarray, p: StitchParams, size: tuple[int, int],
                     result: StitchResult) -> tuple[float, tuple[int, int]] | None:
    """Step 7: plane coordinates to mosaic pixels; fills ``result.homographies`` and ``plane_poses``.

    A frame whose adjusted pose would see the horizon (a corner behind the camera) is left out. The
    mosaic has ``mosaic_scale`` pixels per reference pixel, reduced to fit ``mosaic_max_px``.

    Parameters
    ----------
    adj : Adjustment
        The final adjustment.
    comp : list of int
        The mosaic's frames (rows of ``adj.P``).
    K : (3, 3) float
        Intrinsics (px).
    p : StitchParams
        ``model``, ``mosaic_scale``, ``mosaic_max_px``.
    size : (int, int)
        (width, height) of the frames (px).
    result : StitchResult
        Filled in: ``homographies``, ``plane_poses``, ``registered``, ``unregistered``.

    Returns
    -------
    (mosaic pixels per plane unit, (width, height) of the mosaic), or None when no frame is left.
    """
    w, h = size
    Ginv = np.linalg.inv(adj.problem.G(adj.P, K))
    good, corners_plane = [], []
    for k, f in enumerate(comp):
        c = np.column_stack([frame_corners(w, h), np.ones(4)]) @ Ginv[k].T
        if np.any(c[:, 2] * np.sign(Ginv[k][2, 2] if Ginv[k][2, 2] != 0 else 1) <= 0) or \
                not np.all(np.isfinite(c)):
            result.unregistered[f] = "degenerate pose after adjustment (frame would reach the horizon)"
            continue
        good.append(k)
        corners_plane.append(c[:, :2] / c[:, 2:3])
    if not good:
        return None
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
            T[:3, :3] = Rotation.from_rotvec(adj.P[k, :3]).as_matrix()
            T[:3, 3] = adj.P[k, 3:]
            result.plane_poses[comp[k]] = T
    result.registered = sorted(result.homographies)
    return s, (int(np.ceil(s * span[0])) + 1, int(np.ceil(s * span[1])) + 1)


def _rms_rows(r: np.ndarray) -> float:
    """RMS length (px) of the 2D residuals in the rows of ``r`` ((m, 4): two per match)."""
    return float(np.sqrt(np.mean(np.sum(r.reshape(-1, 2) ** 2, 1)))) if r.size else float("nan")


def _metrics(n: int, n_tested: int, loops: _Loops, comp: list[int], ref: int, p: StitchParams, scale: float,
             mosaic_size: tuple[int, int], result: StitchResult, timings: dict) -> dict:
    """Counts, residuals (px) and timings (s) of a run that registered frames.

    Parameters
    ----------
    n : int
        Frames given.
    n_tested : int
        Pairs matched before the loop rounds.
    loops : _Loops
        Outcome of the loop rounds (the final adjustment).
    comp : list of int
        The mosaic's frames.
    ref : int
        Gauge frame (row).
    p : StitchParams
        ``model``, ``method``.
    scale : float
        Mosaic pixels per plane unit.
    mosaic_size : (int, int)
        (width, height) of the mosaic (px).
    result : StitchResult
        The registration.
    timings : dict
        Seconds per stage.

    Returns
    -------
    dict
    """
    adj = loops.adj
    return {
        "frames": n, "registered": len(result.registered), "unregistered": len(result.unregistered),
        "pairs_tested": n_tested, "pairs_accepted": len(result.pairs), "loop_pairs_added": loops.added,
        "loop_pairs_used": loops.used, "loop_holdout_px": loops.holdout,
        "reference_frame": comp[ref], "model": p.model, "method": p.method,
        "matches_in_adjustment": int(len(adj.problem.pidx)), "matches_dropped_as_outliers": int((~adj.keep).sum()),
        "transfer_rms_px_initial": _rms_rows(adj.r_init), "transfer_rms_px_after_ba": _rms_rows(adj.r_robust),
        "transfer_rms_px_final": _rms_rows(adj.r_final), "ba_robust": adj.info["robust"],
        "ba_final": adj.info["final"], "mosaic_size": list(mosaic_size), "mosaic_px_per_plane_unit": scale,
        "timings": timings,
    }


def stitch(images: list, K: np.ndarray, params: StitchParams | None = None, masks: list | None = None,
           rng: np.random.Generator | int | None = 0, progress: bool = False,
           matches: FrameMatches | None = None) -> StitchResult:
    """Stitch undistorted frames of a wall into a mosaic (the steps of :mod:`recon.stitch`).

    Parameters
    ----------
    images : list of (h, w, 3) uint8
        Undistorted frames (pinhole, intrinsics ``K``).
    K : (3, 3) float
        Intrinsics of the undistorted frames (px).
    params : StitchParams or None
        Defaults when None.
    masks : list of (h, w) uint8 or None
        Valid-pixel masks (default: the non-black pixels).
    rng : numpy.random.Generator, int or None
        RANSAC and match subsampling.
    progress : bool
        Progress bars.
    matches : FrameMatches or None
        Stages 1-3 already run (:func:`recon.stitch.match.match_frames` with the same images and params);
        loop pairs found here are added to it.

    Returns
    -------
    StitchResult
        Frames that cannot be registered are reported in it, never raised.

    Raises
    ------
    ValueError
        An unknown camera model or feature method.
    """
    p = params or StitchParams()
    if p.model not in MODELS:
        raise ValueError(f"unknown stitching model '{p.model}': expected one of {', '.join(MODELS)}")
    rng = np.random.default_rng(rng)
    K = np.asarray(K, np.float64)
    n = len(images)
    t0 = time.perf_counter()
    masks = masks if masks is not None else [valid_mask(im) for im in images]
    fm = matches if matches is not None else match_frames(images, p, masks, rng, progress)
    timings: dict[str, float] = dict(fm.timings)
    n_tested = len(fm.tested)  # before the loop rounds add theirs
    result = StitchResult({}, [], dict(fm.unregistered))
    failed = {"frames": n, "registered": 0, "timings": timings, "model": p.model}
    comp, result.components = _largest_component(fm, fm.pairs, result.unregistered)
    if not comp:
        result.metrics = failed
        return result
    cset = set(comp)
    pairs = [q for q in fm.pairs if q.a in cset]
    t2 = time.perf_counter()
    P0, ref = initial_parameters(pairs, comp, K, p.model, p.reference)
    size = images[comp[0]].shape[1::-1]
    loc = {f: k for k, f in enumerate(comp)}
    adj = adjust(p.model, K, len(comp), ref, pairs, loc, P0, p, size)
    timings["adjustment_s"] = time.perf_counter() - t2
    loops = _loop_rounds(fm, comp, ref, pairs, adj, K, p, size, rng, timings, progress)
    result.pairs = loops.pairs
    placed = _place_in_mosaic(loops.adj, comp, K, p, size, result)
    if placed is None:
        result.metrics = failed
        return result
    scale, mosaic_size = placed
    result.metrics = _metrics(n, n_tested, loops, comp, ref, p, scale, mosaic_size, result, timings)
    if p.blend:
        t3 = time.perf_counter()
        reg = result.registered
        result.mosaic, result.mosaic_mask = blend_mosaic([images[f] for f in reg], [masks[f] for f in reg],
                                                         [result.homographies[f] for f in reg], mosaic_size,
                                                         p.bands)
        timings["blending_s"] = time.perf_counter() - t3
    timings["total_s"] = time.perf_counter() - t0
    return result
