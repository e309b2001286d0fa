"""Feature detectors/descriptors and the seed paper's feature-matching benchmark (its Algorithm 1).

For each method: detect and describe in both frames, match (brute force, Lowe ratio test), estimate a
homography with RANSAC, and report the number of matches, the number of inliers, the paper's
reprojection error (RMS distance of the inliers to their partner mapped by the estimated homography),
the TRUE error of the matches (distance to the correspondence given by ground-truth depth and poses, see
:mod:`recon.correspondence`) and the time taken.

Methods available in the installed OpenCV (opencv-python-headless 5.1 here; checked at import time by
:func:`available_methods`):

- ``SIFT`` (Lowe), ``ORB`` (FAST + rotated BRIEF);
- ``DenseSIFT``: SIFT descriptors on a regular grid of keypoints. It stands in for the paper's
  **dense SURF**: SURF is patented/non-free and absent from the OpenCV wheels;
- ``FAST+SIFT``, ``GFTT+SIFT`` (Shi-Tomasi corners), ``MSER+SIFT``: classic detectors with SIFT
  descriptors (OpenCV 5 dropped AKAZE, KAZE and BRISK from the main module; they are not available);
- ``ASIFT`` (``cv2.AffineFeature`` around SIFT), when present (slow: many simulated views).

Learned detectors in OpenCV 5 (``XFeat``, ``DISK``, ``ALIKED``) need model weights that are not shipped;
they are not used.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from recon.correspondence import Correspondences, true_correspondences

#: Lowe ratio test threshold.
RATIO = 0.8
#: RANSAC reprojection threshold (px) for the homography.
RANSAC_PX = 3.0
#: A match whose true error is below this (px) counts as correct.
CORRECT_PX = 3.0


@dataclass(frozen=True)
class Method:
    """A detector/descriptor pair.

    Attributes
    ----------
    name : str, label.
    make : callable returning ``(detector, extractor)`` (same object for combined methods; detector None =
        dense grid).
    norm : int, ``cv2.NORM_L2`` or ``cv2.NORM_HAMMING``.
    note : str, free text: how the method is set up or what it stands in for.
    """

    name: str
    make: Callable
    norm: int
    note: str = ""


def _dense_keypoints(gray: np.ndarray, step: int, size: float, mask: np.ndarray | None) -> list:
    h, w = gray.shape
    m = int(size)
    kps = []
    for y in range(m, h - m, step):
        for x in range(m, w - m, step):
            if mask is None or mask[y, x]:
                kps.append(cv2.KeyPoint(float(x), float(y), size))
    return kps


def _all_methods() -> list[Method]:
    ms = [
        Method("SIFT", lambda: (cv2.SIFT_create(),) * 2, cv2.NORM_L2),
        Method("SIFT-lowc", lambda: (cv2.SIFT_create(contrastThreshold=0.01),) * 2, cv2.NORM_L2,
               "SIFT with contrast threshold 0.01 (OpenCV default 0.04): dark, vignetted capsule frames"),
        Method("ORB", lambda: (cv2.ORB_create(nfeatures=2000),) * 2, cv2.NORM_HAMMING),
        Method("DenseSIFT", lambda: (None, cv2.SIFT_create()), cv2.NORM_L2,
               "dense SIFT on a grid: stands in for the paper's dense SURF (SURF is non-free, not in the wheels)"),
        Method("FAST+SIFT", lambda: (cv2.FastFeatureDetector_create(threshold=12), cv2.SIFT_create()),
               cv2.NORM_L2),
        Method("GFTT+SIFT", lambda: (cv2.GFTTDetector_create(maxCorners=1500, qualityLevel=0.005, minDistance=4),
                                     cv2.SIFT_create()), cv2.NORM_L2),
        Method("MSER+SIFT", lambda: (cv2.MSER_create(), cv2.SIFT_create()), cv2.NORM_L2),
    ]
    if hasattr(cv2, "AffineFeature_create"):
        ms.append(Method("ASIFT", lambda: (cv2.AffineFeature_create(cv2.SIFT_create(), 3),) * 2, cv2.NORM_L2,
                         "affine-simulated SIFT (cv2.AffineFeature, maxTilt 3)"))
    return ms


def available_methods() -> dict[str, Method]:
    """The methods that the installed OpenCV can run, by name (see the module docstring)."""
    out = {}
    for m in _all_methods():
        try:
            m.make()
        except (AttributeError, cv2.error):
            continue
        out[m.name] = m
    return out


def to_gray(image: np.ndarray) -> np.ndarray:
    """BGR/gray uint8 (or uint16) image to uint8 gray."""
    im = np.asarray(image)
    if im.dtype == np.uint16:
        im = (im >> 8).astype(np.uint8)
    if im.ndim == 3:
        im = cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
    return im


def strongest_spread(points: np.ndarray, response: np.ndarray, k: int, size: tuple[int, int], cells: int
                     ) -> np.ndarray:
    """Indices of at most ``k`` keypoints, the strongest of every cell of a ``cells x cells`` grid over the
    image first, then the second strongest of every cell, and so on (``cells`` 0: the ``k`` strongest).

    A plain strongest-first cap keeps the bright, sharp centre of a vignetted capsule frame and drops the
    rim; spreading the cap keeps features (and so the constraints of a mosaic) over the whole frame.

    Parameters
    ----------
    points : (n, 2) float, px, keypoint positions.
    response : (n,) float, detector response (larger = stronger).
    k : int, most keypoints kept.
    size : (width, height), px, of the image.
    cells : int, grid cells per side (0: no grid).

    Returns
    -------
    (min(n, k),) int indices, strongest first within each round.
    """
    n = len(points)
    if n <= k:
        return np.argsort(-np.asarray(response), kind="stable")
    if cells <= 0:
        return np.argsort(-np.asarray(response), kind="stable")[:k]
    w, h = size
    cx = np.clip((points[:, 0] / w * cells).astype(int), 0, cells - 1)
    cy = np.clip((points[:, 1] / h * cells).astype(int), 0, cells - 1)
    cell = cy * cells + cx
    order = np.lexsort((-np.asarray(response), cell))  # by cell, strongest first inside a cell
    c_sorted = cell[order]
    starts = np.searchsorted(c_sorted, c_sorted, side="left")
    rank = np.empty(n, int)
    rank[order] = np.arange(n) - starts
    return np.lexsort((-np.asarray(response), rank))[:k]


def shrink_to(image: np.ndarray, mask: np.ndarray | None, max_side: int
              ) -> tuple[np.ndarray, np.ndarray | None, float]:
    """``image`` (and ``mask``) scaled down so that the longer side is at most ``max_side`` px.

    Parameters
    ----------
    image : (h, w[, c]) array.
    mask : (h, w) uint8 or None.
    max_side : int, px; 0 or at least the longer side: unchanged.

    Returns
    -------
    image, mask : the scaled arrays (area interpolation; the mask by nearest neighbour).
    factor : float, full-image px per scaled px (>= 1): ``x_full = (x + 0.5) * factor - 0.5``.
    """
    h, w = image.shape[:2]
    if max_side <= 0 or max(h, w) <= max_side:
        return image, mask, 1.0
    f = max(h, w) / float(max_side)
    size = (max(1, round(w / f)), max(1, round(h / f)))
    small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
    m = None if mask is None else cv2.resize(mask, size, interpolation=cv2.INTER_NEAREST)
    return small, m, w / size[0]


def detect_and_describe(image: np.ndarray, method: Method | str, mask: np.ndarray | None = None,
                        dense_step: int = 6, max_features: int | None = None, spread_cells: int = 0,
                        max_side: int = 0) -> tuple[np.ndarray, np.ndarray | None]:
    """Keypoints and descriptors of one image.

    Parameters
    ----------
    image : (h, w[, 3]) uint8.
    method : :class:`Method` or its name.
    mask : (h, w) uint8 or None, where keypoints may be found (nonzero).
    dense_step : int, px, grid spacing for ``DenseSIFT`` (of the detection image).
    max_features : int or None, keep at most this many, the strongest (detector response) first.
    spread_cells : int, when capping, spread the kept features over a ``spread_cells`` square grid
        (:func:`strongest_spread`); 0: the globally strongest.
    max_side : int, px, detect on the image shrunk to this longer side (:func:`shrink_to`), positions
        scaled back to the full image; 0: at full size. OpenCV's SIFT doubles its input first, so on large
        frames this mostly drops the finest, most expensive octave.

    Returns
    -------
    points : (n, 2) float32
        Keypoint positions, px of the full image.
    descriptors : (n, d) array or None
        None when no keypoint was found.
    """
    image, mask, factor = shrink_to(np.asarray(image), mask, max_side)
    pts, des = _detect_and_describe(image, method, mask, dense_step, max_features, spread_cells)
    if factor != 1.0:
        pts = ((pts + 0.5) * factor - 0.5).astype(np.float32)
    return pts, des


def _detect_and_describe(image, method, mask, dense_step, max_features, spread_cells):
    """:func:`detect_and_describe` at the given image's own size."""
    if isinstance(method, str):
        method = available_methods()[method]
    gray = to_gray(image)
    det, ext = method.make()
    if det is None:
        kps = _dense_keypoints(gray, dense_step, 2.0 * dense_step, mask)
        kps, des = ext.compute(gray, kps)
    elif det is ext:
        kps, des = det.detectAndCompute(gray, mask)
        if max_features is not None and des is not None and len(kps) > max_features:
            keep = strongest_spread(np.array([k.pt for k in kps]), np.array([k.response for k in kps]),
                                    max_features, gray.shape[::-1], spread_cells)
            kps, des = [kps[i] for i in keep], des[keep]
    else:
        kps = det.detect(gray, mask)
        if kps:
            keep = strongest_spread(np.array([k.pt for k in kps]), np.array([k.response for k in kps]),
                                    max_features or 4000, gray.shape[::-1], spread_cells)
            kps = [kps[i] for i in keep]
        kps, des = ext.compute(gray, kps) if kps else ((), None)
    pts = np.array([k.pt for k in kps], np.float32).reshape(-1, 2)
    if des is None or len(pts) == 0:
        return np.zeros((0, 2), np.float32), None
    return pts, des


def match_descriptors(des_a: np.ndarray | None, des_b: np.ndarray | None, norm: int,
                      ratio: float = RATIO, approximate: bool = False) -> np.ndarray:
    """2-NN matching with Lowe's ratio test: brute force (the paper's), or FLANN k-d trees
    (``approximate``, float descriptors only; used by the stitcher for speed).

    Returns
    -------
    (m, 2) int indices ``(i_a, i_b)``.
    """
    if des_a is None or des_b is None or len(des_a) < 2 or len(des_b) < 2:
        return np.zeros((0, 2), int)
    if approximate and norm == cv2.NORM_L2:
        matcher = cv2.FlannBasedMatcher(dict(algorithm=1, trees=4), dict(checks=64))
        knn = matcher.knnMatch(np.float32(des_a), np.float32(des_b), k=2)
    else:
        knn = cv2.BFMatcher(norm).knnMatch(des_a, des_b, k=2)
    out = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    return np.array(out, int).reshape(-1, 2)


def ransac_homography(pa: np.ndarray, pb: np.ndarray, thresh_px: float = RANSAC_PX,
                      rng: np.random.Generator | int | None = 0) -> tuple[np.ndarray | None, np.ndarray]:
    """Homography from matched points with RANSAC (``cv2.USAC_MAGSAC`` falls back to ``cv2.RANSAC``).

    Parameters
    ----------
    pa : (m, 2) float, px, matched points in image a.
    pb : (m, 2) float, px, their matches in image b.
    thresh_px : float, px, inlier threshold.
    rng : numpy Generator, int seed or None; seeds OpenCV's RNG for repeatability.

    Returns
    -------
    H : (3, 3) float64 or None
        Maps ``pa`` to ``pb``; None with fewer than 4 matches or on failure.
    inliers : (m,) bool
    """
    if len(pa) < 4:
        return None, np.zeros(len(pa), bool)
    cv2.setRNGSeed(int(np.random.default_rng(rng).integers(2 ** 31)))
    H, mask = cv2.findHomography(np.float32(pa), np.float32(pb), cv2.RANSAC, thresh_px, maxIters=4000,
                                 confidence=0.999)
    if H is None:
        return None, np.zeros(len(pa), bool)
    return H, mask.ravel().astype(bool)


def reprojection_errors(H: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Distance (px) of ``pb`` to ``H pa``: (m,) float64."""
    p = np.column_stack([pa, np.ones(len(pa))]) @ np.asarray(H, np.float64).T
    return np.linalg.norm(p[:, :2] / p[:, 2:3] - pb, axis=1)


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if x.size else float("nan")


def evaluate_pair(img_a: np.ndarray, img_b: np.ndarray, method: Method | str, truth: Callable | None = None,
                  rng: np.random.Generator | int | None = 0) -> dict:
    """Algorithm 1 on one frame pair and one method.

    Parameters
    ----------
    img_a : (h, w[, 3]) uint8, frame a (same pixel space as ``truth``).
    img_b : (h, w[, 3]) uint8, frame b.
    method : :class:`Method` or its name.
    truth : callable or None, ``uv_a (n, 2) -> Correspondences`` giving the true positions in b
        (e.g. a closure over :func:`recon.correspondence.true_correspondences`).
    rng : numpy Generator, int seed or None, for RANSAC.

    Returns
    -------
    dict: ``method, kp_a, kp_b, matches, inliers, reproj_px`` (RMS over inliers under the RANSAC
    homography), ``true_px`` (RMS true error of all matches with ground truth), ``true_inlier_px``,
    ``true_median_px``, ``correct_frac`` (matches within :data:`CORRECT_PX` of the truth), ``time_s``.
    """
    if isinstance(method, str):
        method = available_methods()[method]
    t0 = time.perf_counter()
    pa, da = detect_and_describe(img_a, method)
    pb, db = detect_and_describe(img_b, method)
    m = match_descriptors(da, db, method.norm)
    qa, qb = pa[m[:, 0]].astype(np.float64), pb[m[:, 1]].astype(np.float64)
    H, inl = ransac_homography(qa, qb, rng=rng)
    dt = time.perf_counter() - t0
    out = {"method": method.name, "kp_a": int(len(pa)), "kp_b": int(len(pb)), "matches": int(len(m)),
           "inliers": int(inl.sum()), "reproj_px": float("nan"), "true_px": float("nan"),
           "true_inlier_px": float("nan"), "true_median_px": float("nan"), "correct_frac": float("nan"),
           "time_s": dt}
    if H is not None and inl.any():
        out["reproj_px"] = _rms(reprojection_errors(H, qa[inl], qb[inl]))
    if truth is not None and len(qa):
        c: Correspondences = truth(qa)
        e = np.linalg.norm(c.uv_b - qb, axis=1)
        e[~c.valid] = np.nan
        if np.isfinite(e).any():
            out["true_px"] = _rms(e)
            out["true_median_px"] = float(np.nanmedian(e))
            out["correct_frac"] = float(np.mean(e[np.isfinite(e)] < CORRECT_PX))
            if inl.any():
                out["true_inlier_px"] = _rms(e[inl])
    return out


def benchmark(frames: list, pairs: list[tuple[int, int]], depths: list | None = None,
              poses: np.ndarray | None = None, K: np.ndarray | None = None, dist: np.ndarray | None = None,
              methods: list[str] | None = None, undistort: bool = True,
              rng: np.random.Generator | int | None = 0, progress: bool = False) -> list[dict]:
    """Algorithm 1 over several frame pairs and methods, with true errors when ground truth is given.

    Parameters
    ----------
    frames : list of (h, w[, 3]) uint8 images, in the raw (distorted by ``dist``) pixel space of the depth.
    pairs : list of (a, b) indices into ``frames``.
    depths : list of (h, w) float z-depth, mm (0 = none), or None: ground truth of each frame.
    poses : (n, 4, 4) float ``T_wc``, mm, or None: the true camera-to-world poses.
    K : (3, 3) float, px, or None: intrinsics of the raw raster.
    dist : (5,) float or None: its distortion (see :func:`recon.correspondence.true_correspondences`).
    methods : list of str or None, method names (default all available).
    undistort : bool, match on ``cv2.undistort(frame, K, dist)`` (pinhole pixels, ``K`` kept) and measure
        the true error in that space; False: match on the raw distorted frames, true error in raw pixels.
    rng : numpy Generator, int seed or None, for RANSAC.
    progress : bool, show a progress bar.

    Returns
    -------
    One row per (method, pair) (see :func:`evaluate_pair`) with ``a`` and ``b`` added.
    """
    from tqdm import tqdm

    rng = np.random.default_rng(rng)
    avail = available_methods()
    names = list(avail) if methods is None else methods
    for n in names:
        if n not in avail:
            raise ValueError(f"unknown feature method '{n}': expected one of {', '.join(avail)}")
    rows = []
    if undistort and K is not None and dist is not None and np.any(np.asarray(dist) != 0):
        used = sorted({i for p in pairs for i in p})
        frames = {i: cv2.undistort(frames[i], K, dist) for i in used}
        dist_out = None
    else:
        dist_out = dist
    jobs = [(n, a, b) for n in names for a, b in pairs]
    for n, a, b in tqdm(jobs, disable=not progress, desc="features"):
        truth = None
        if depths is not None and poses is not None and K is not None:
            size = (frames[a].shape[1], frames[a].shape[0])

            def truth(uv, a=a, b=b, size=size):
                return _truth_in_space(uv, depths[a], depths[b], K, dist, dist_out, poses[a], poses[b], size)

        r = evaluate_pair(frames[a], frames[b], avail[n], truth, rng=rng)
        r.update(a=int(a), b=int(b))
        rows.append(r)
    return rows


#: A method is ranked only if RANSAC found at least 8 inliers on this fraction of the pairs.
MIN_REGISTERED_FRAC = 0.9


def _truth_in_space(uv: np.ndarray, depth_a: np.ndarray, depth_b: np.ndarray, K: np.ndarray,
                    dist: np.ndarray | None, dist_out: np.ndarray | None, T_a: np.ndarray, T_b: np.ndarray,
                    size: tuple[int, int]) -> Correspondences:
    """True positions in b of pixels ``uv`` of a given in the matching space (raw or undistorted)."""
    if dist_out is None and dist is not None and np.any(np.asarray(dist) != 0):
        from recon.correspondence import pixels_to_normalized, project_points

        xy = pixels_to_normalized(uv, K, None)  # undistorted pixel -> ray -> raw pixel for the depth lookup
        uv_raw = project_points(np.column_stack([xy, np.ones(len(xy))]), K, dist)
        c = true_correspondences(uv_raw, depth_a, K, dist, T_a, T_b, size, depth_b, K, None)
        return Correspondences(np.asarray(uv, np.float64), c.uv_b, c.z_a, c.z_b)
    return true_correspondences(uv, depth_a, K, dist, T_a, T_b, size, depth_b)


def summarize(rows: list[dict]) -> list[dict]:
    """Per-method means over pairs (nan-aware), sorted best first.

    Ranking: methods that registered (>= 8 RANSAC inliers) at least :data:`MIN_REGISTERED_FRAC` of the
    pairs come first, ordered by the mean RMS TRUE error of their RANSAC inliers (the matches a stitcher
    would use); then the others; methods without ground truth are ordered by reprojection error.
    """
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["method"], []).append(r)
    keys = ["kp_a", "matches", "inliers", "reproj_px", "true_px", "true_inlier_px", "true_median_px",
            "correct_frac", "time_s"]
    out = []
    for name, rs in by.items():
        s = {"method": name, "pairs": len(rs)}
        for k in keys:
            v = np.array([r[k] for r in rs], np.float64)
            s[k] = float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
        s["failed_pairs"] = int(sum(r["inliers"] < 8 for r in rs))
        out.append(s)

    def key(s):
        t = s["true_inlier_px"]
        reliable = s["failed_pairs"] <= (1 - MIN_REGISTERED_FRAC) * s["pairs"]
        return (0 if reliable else 1, 0 if np.isfinite(t) else 1, t if np.isfinite(t) else s["reproj_px"])

    return sorted(out, key=key)


def best_method(summary: list[dict]) -> str | None:
    """Name of the best method by true error (first of :func:`summarize`'s order; None when no method
    has ground truth)."""
    ok = [s for s in summary if np.isfinite(s["true_inlier_px"])]
    return summarize_order(ok)[0]["method"] if ok else None


def summarize_order(summary: list[dict]) -> list[dict]:
    """Re-apply the ranking of :func:`summarize` to already summarised rows."""
    def key(s):
        reliable = s["failed_pairs"] <= (1 - MIN_REGISTERED_FRAC) * s["pairs"]
        return (0 if reliable else 1, s["true_inlier_px"])

    return sorted(summary, key=key)
