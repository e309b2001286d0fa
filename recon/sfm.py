"""The camera path from the frames alone: structure from motion with pycolmap (COLMAP's Python package).

COLMAP's SIFT features, matching and incremental mapping with Ceres bundle adjustment do this job better
than anything we would write; this module only prepares its inputs and reads its answer:

- the frames (8-bit, preprocessed) and their feature masks (specular highlights and unlit pixels left out)
  are written to a work folder, one camera shared by all frames, its intrinsics held fixed from camera.json
  (COLMAP's ``OPENCV`` model, or ``FULL_OPENCV`` when k3 is not zero; COLMAP puts pixel centres at +0.5);
- pairs: all pairs of a short sequence; for a long one each frame with its ``overlap`` successors plus
  loop pairs, the frames most alike in a small blurred thumbnail at least ``overlap`` frames away
  (COLMAP's own loop detection needs a vocabulary tree file, which cannot be fetched at run time);
- the largest model is kept; every frame outside it is listed with the reason read back from the database
  (too few features, no verified pair, in a smaller model, or rejected by the mapper).

Poses come back camera-to-world in the model's own frame and unit (up to a similarity);
:func:`metric_scale` gives the unit from metric depth at the triangulated points.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

MATCHING = ("auto", "exhaustive", "sequential")
#: Thumbnail side (px) of the loop-pair similarity.
THUMB_PX = 32
#: A frame with fewer features than this is reported as "too few features".
MIN_FEATURES = 30
#: COLMAP two-view configurations that carry no parallax (PLANAR, PANORAMIC, PLANAR_OR_PANORAMIC).
NO_PARALLAX_CONFIGS = {4, 5, 6}
#: COLMAP's glog level shown on stderr (2 = errors only).
LOG_LEVEL = 2
#: Frames whose longer side (after ``SfmOptions.max_image_size``) is below this get SIFT's upsampled first
#: octave (NanEye's 250 px); larger ones start at their own size (bench/results/sfm_speed.md).
UPSAMPLE_BELOW_PX = 500


@dataclass(frozen=True)
class SfmOptions:
    """How the camera path is estimated."""

    matching: str = "auto"
    """``exhaustive`` (every pair), ``sequential`` (successors and loop pairs) or ``auto`` (exhaustive up to
    ``exhaustive_max_frames`` frames, sequential beyond)."""
    exhaustive_max_frames: int = 60
    """Largest sequence ``auto`` matches exhaustively."""
    overlap: int = 10
    """Sequential matching: each frame is matched with this many successors."""
    loop_pairs: int = 3
    """Sequential matching: loop pairs per frame (most similar thumbnails at least ``overlap`` frames away)."""
    quadratic: bool = True
    """Sequential matching: also pair frames ``2^k`` apart (the parallax to start a model: neighbouring capsule
    frames differ by a fraction of a millimetre)."""
    init_min_tri_angle_deg: float = 2.0
    """Smallest triangulation angle of the pair that starts a model. COLMAP's default is 16 deg, more parallax
    than a capsule's slow forward motion gives (100 NanEye closed-stomach frames registered 2 at 16 deg);
    when no pair passes, COLMAP halves the inlier count and then this angle and searches again. 2 deg and
    :attr:`init_min_inliers` 50 are where that relaxation from 4 deg and 100 ended on our sequences, so the
    two failing searches are skipped (figures: docs/results.md, "Structure-from-motion speed")."""
    init_min_inliers: int = 50
    """Inlier matches the pair that starts a model needs at least (COLMAP's default 100, see above)."""
    max_features: int = 8192
    """SIFT features per frame at most."""
    max_image_size: int = 720
    """Frames whose longer side exceeds this many pixels are downscaled for the features (COLMAP scales the
    keypoints back to the full frame, so the intrinsics stay those of the full frame); 0 = never."""
    first_octave: int | None = None
    """SIFT's first octave: -1 doubles the image first (COLMAP's default, for small frames), 0 starts at the
    frame's own size; None = -1 when the frame's longer side (after :attr:`max_image_size`) is below
    :data:`UPSAMPLE_BELOW_PX`, else 0. Figures: bench/results/sfm_speed.md."""
    peak_threshold: float = 0.004
    """SIFT peak (contrast) threshold; COLMAP's default 0.0067 finds few features on smooth mucosa."""
    deterministic: bool = False
    """One thread and a fixed seed everywhere: the same frames give the same poses bit for bit."""
    seed: int = 0
    """Random seed of COLMAP's RANSAC and mapper."""
    threads: int = -1
    """Threads (-1 = all cores); ignored (1) when ``deterministic``."""

    @property
    def num_threads(self) -> int:
        return 1 if self.deterministic else int(self.threads)


@dataclass
class SfmResult:
    """What structure from motion recovered.

    Poses and points are in the model's own frame and unit (a similarity away from the world).
    """

    poses: dict[int, np.ndarray]
    """Frame id -> (4, 4) camera-to-world ``T_wc`` (model units)."""
    points: np.ndarray
    """(n, 3) triangulated points (model frame and units)."""
    observations: dict[int, tuple[np.ndarray, np.ndarray]]
    """Frame id -> ``(uv, idx)``: (m, 2) pixel positions (origin at the first pixel's centre) and (m,) indices
    into ``points`` of the points seen there."""
    left_out: dict[int, str]
    """Frame id -> why it has no pose."""
    model_sizes: list[int]
    """Registered frames of every model COLMAP built, largest first."""
    options: dict = field(default_factory=dict)
    """The options used (``SfmOptions`` as a dict, with the resolved matching and thread count)."""
    reconstruction: object | None = None
    """The kept ``pycolmap.Reconstruction`` (for writing the sparse model), or None."""


def colmap_camera(K: np.ndarray, dist: np.ndarray) -> tuple[str, list[float]]:
    """COLMAP camera model name and parameters of an OpenCV camera.

    Parameters
    ----------
    K : (3, 3) float, intrinsics with pixel centres at integer coordinates (OpenCV).
    dist : (5,) float, ``[k1, k2, p1, p2, k3]``.

    Returns
    -------
    ``("OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2])`` or, when k3 is not zero, ``"FULL_OPENCV"`` with
    ``[..., k3, 0, 0, 0]``; ``cx, cy`` shifted by +0.5 (COLMAP's pixel centres).
    """
    K = np.asarray(K, np.float64)
    d = np.zeros(5) if dist is None else np.asarray(dist, np.float64).ravel()
    base = [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5, d[0], d[1], d[2], d[3]]
    if len(d) > 4 and d[4] != 0.0:
        return "FULL_OPENCV", [float(x) for x in base] + [float(d[4]), 0.0, 0.0, 0.0]
    return "OPENCV", [float(x) for x in base]


def thumbnails(images: list[np.ndarray], side: int = THUMB_PX) -> np.ndarray:
    """Zero-mean, unit-norm grey thumbnails (the loop-pair similarity).

    Parameters
    ----------
    images : list of (h, w) or (h, w, 3) uint8 frames.
    side : int, thumbnail side (px).

    Returns
    -------
    (n, side * side) float64, rows of unit norm.
    """
    out = []
    for im in images:
        g = im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_RGB2GRAY)
        t = cv2.resize(cv2.GaussianBlur(g.astype(np.float32), (0, 0), max(g.shape) / (2.0 * side)), (side, side),
                       interpolation=cv2.INTER_AREA).ravel().astype(np.float64)
        t -= t.mean()
        out.append(t / max(np.linalg.norm(t), 1e-12))
    return np.array(out).reshape(len(images), side * side)


def sequential_pairs(n: int, overlap: int, loop_pairs: int = 0, thumbs: np.ndarray | None = None,
                     quadratic: bool = False) -> list[tuple[int, int]]:
    """Image pairs (indices ``i < j``) of sequential matching with loop pairs.

    Parameters
    ----------
    n : int, number of frames.
    overlap : int, each frame is paired with this many successors.
    loop_pairs : int, per frame, this many more pairs with the most similar thumbnails at least ``overlap``
        frames away (0: none).
    thumbs : (n, d) float or None, :func:`thumbnails` of the frames (needed when ``loop_pairs`` > 0).
    quadratic : bool, also pair each frame with the frames ``2^k`` after it (k >= 0, gaps beyond ``overlap``).

    Returns
    -------
    Sorted list of unique ``(i, j)`` pairs.
    """
    pairs = {(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + overlap))}
    if quadratic:
        # gaps 2^k beyond the overlap (COLMAP's quadratic overlap): pairs far enough apart in time to have the
        # parallax a model needs to start, in a capsule video whose neighbours differ by a fraction of a mm
        for i in range(n):
            k = 1
            while i + k < n:
                if k > overlap:
                    pairs.add((i, i + k))
                k *= 2
    if loop_pairs > 0 and thumbs is not None and n > overlap + 1:
        S = thumbs @ thumbs.T
        idx = np.arange(n)
        S[np.abs(idx[:, None] - idx[None, :]) <= overlap] = -np.inf
        for i in range(n):
            for j in np.argsort(-S[i])[:loop_pairs]:
                if np.isfinite(S[i, j]):
                    pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def _names(ids: list[int]) -> list[str]:
    return [f"{i:06d}.png" for i in ids]


def estimate_path(images: list[np.ndarray], masks: list[np.ndarray] | None, K: np.ndarray, dist: np.ndarray,
                  frame_ids: list[int], work_dir: str | Path, options: SfmOptions = SfmOptions()) -> SfmResult:
    """Estimate the camera path of a sequence with pycolmap.

    Parameters
    ----------
    images : list of (h, w, 3) uint8 RGB (or (h, w) grey) frames, as given to the feature extractor.
    masks : list of (h, w) bool (True = features allowed) or None.
    K : (3, 3) float intrinsics of these images (OpenCV pixel convention).
    dist : (5,) float distortion ``[k1, k2, p1, p2, k3]`` of these images (zeros for undistorted frames).
    frame_ids : list of int, the frame number of each image.
    work_dir : folder for COLMAP's images, masks and database (created; the caller removes it).
    options : SfmOptions.

    Returns
    -------
    SfmResult (never raises for frames that cannot be registered: they are listed in ``left_out``).
    """
    import pycolmap

    if len(images) != len(frame_ids):
        raise ValueError(f"estimate_path: {len(images)} images for {len(frame_ids)} frame ids")
    if options.matching not in MATCHING:
        raise ValueError(f"matching '{options.matching}': expected one of {', '.join(MATCHING)}")
    work = Path(work_dir)
    # COLMAP logs every step at INFO to stderr; its errors still show, the reasons go to metrics.json
    pycolmap.logging.minloglevel = max(int(pycolmap.logging.minloglevel), int(LOG_LEVEL))
    (work / "images").mkdir(parents=True, exist_ok=True)
    (work / "masks").mkdir(exist_ok=True)
    names = _names(frame_ids)
    for k, (name, im) in enumerate(zip(names, images, strict=True)):
        im = np.asarray(im, np.uint8)
        cv2.imwrite(str(work / "images" / name), im if im.ndim == 2 else im[..., ::-1])
        if masks is not None:
            cv2.imwrite(str(work / "masks" / f"{name}.png"), np.where(masks[k], 255, 0).astype(np.uint8))
    db_path = work / "database.db"
    if db_path.exists():
        db_path.unlink()
    threads = options.num_threads
    pycolmap.set_random_seed(int(options.seed))
    model, params = colmap_camera(K, dist)
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = model
    reader.camera_params = ",".join(f"{p:.17g}" for p in params)
    if masks is not None:
        reader.mask_path = str(work / "masks")
    extract = pycolmap.FeatureExtractionOptions()
    extract.num_threads = threads
    extract.use_gpu = False
    extract.sift.max_num_features = int(options.max_features)
    side = max(images[0].shape[:2]) if images else 0
    if options.max_image_size > 0:
        extract.max_image_size = int(options.max_image_size)
        side = min(side, int(options.max_image_size))
    octave = options.first_octave
    extract.sift.first_octave = int(octave if octave is not None else (-1 if side < UPSAMPLE_BELOW_PX else 0))
    extract.sift.peak_threshold = float(options.peak_threshold)
    pycolmap.extract_features(db_path, work / "images", image_names=names, camera_mode=pycolmap.CameraMode.SINGLE,
                              reader_options=reader, extraction_options=extract, device=pycolmap.Device.cpu)
    match = pycolmap.FeatureMatchingOptions()
    match.num_threads = threads
    match.use_gpu = False
    n = len(images)
    matching = options.matching
    if matching == "auto":
        matching = "exhaustive" if n <= options.exhaustive_max_frames else "sequential"
    if matching == "exhaustive":
        pycolmap.match_exhaustive(db_path, matching_options=match, device=pycolmap.Device.cpu)
    else:
        pairs = sequential_pairs(n, options.overlap, options.loop_pairs, thumbnails(images), options.quadratic)
        pairs_path = work / "pairs.txt"
        pairs_path.write_text("".join(f"{names[i]} {names[j]}\n" for i, j in pairs))
        imported = pycolmap.ImportedPairingOptions()
        imported.match_list_path = pairs_path
        pycolmap.match_image_pairs(db_path, matching_options=match, pairing_options=imported,
                                   device=pycolmap.Device.cpu)
    mapper = pycolmap.IncrementalPipelineOptions()
    mapper.num_threads = threads
    mapper.random_seed = int(options.seed)
    mapper.mapper.init_min_tri_angle = float(options.init_min_tri_angle_deg)
    mapper.mapper.init_min_num_inliers = int(options.init_min_inliers)
    mapper.ba_refine_focal_length = False
    mapper.ba_refine_principal_point = False
    mapper.ba_refine_extra_params = False
    (work / "models").mkdir(exist_ok=True)
    models = pycolmap.incremental_mapping(db_path, work / "images", work / "models", options=mapper)
    used = {**dataclasses.asdict(options), "matching": matching, "num_threads": threads,
            "camera_model": model, "camera_params": params}
    return _read_result(models, db_path, names, frame_ids, used)


def _read_result(models: dict, db_path: Path, names: list[str], frame_ids: list[int], used: dict) -> SfmResult:

    recs = sorted(models.values(), key=lambda r: r.num_reg_images(), reverse=True)
    best = recs[0] if recs else None
    by_name = dict(zip(names, frame_ids, strict=True))
    poses: dict[int, np.ndarray] = {}
    obs: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    pts = np.zeros((0, 3))
    if best is not None:
        pid = sorted(best.point3D_ids())
        index = {p: k for k, p in enumerate(pid)}
        pts = np.array([best.points3D[p].xyz for p in pid], np.float64).reshape(-1, 3)
        for im in best.images.values():
            if not im.has_pose:
                continue
            f = by_name[im.name]
            T_cw = np.eye(4)
            T_cw[:3] = im.cam_from_world().matrix()
            poses[f] = np.linalg.inv(T_cw)
            uv, idx = [], []
            for p2 in im.points2D:
                if p2.has_point3D():
                    uv.append(np.asarray(p2.xy, np.float64) - 0.5)
                    idx.append(index[p2.point3D_id])
            obs[f] = (np.array(uv).reshape(-1, 2), np.array(idx, np.int64))
    left_out = _reasons(db_path, names, frame_ids, set(poses), recs)
    return SfmResult(poses=poses, points=pts, observations=obs, left_out=left_out,
                     model_sizes=[int(r.num_reg_images()) for r in recs], options=used, reconstruction=best)


def _reasons(db_path: Path, names: list[str], frame_ids: list[int], registered: set[int], recs: list
             ) -> dict[int, str]:
    """Why each unregistered frame has no pose, from the database and the other models."""
    import pycolmap

    in_other: dict[str, int] = {}
    for r in recs[1:]:
        for im in r.images.values():
            if im.has_pose:
                in_other.setdefault(im.name, int(r.num_reg_images()))
    reasons: dict[int, str] = {}
    missing = [(nm, f) for nm, f in zip(names, frame_ids, strict=True) if f not in registered]
    if not missing:
        return reasons
    db = pycolmap.Database.open(db_path)
    try:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        verified: dict[int, int] = {}
        configs = set()
        pair_ids, geoms = db.read_two_view_geometries()
        for pid, g in zip(pair_ids, geoms, strict=True):
            n_in = int(len(g.inlier_matches))
            if n_in == 0:
                continue
            configs.add(int(g.config))
            a, b = pycolmap.pair_id_to_image_pair(pid)
            verified[a] = verified.get(a, 0) + 1
            verified[b] = verified.get(b, 0) + 1
        # every verified pair explained by a homography (planar or panoramic, COLMAP configs 4-6): too little
        # parallax to start a model, e.g. a short group in which the camera barely moved
        no_parallax = bool(configs) and configs <= NO_PARALLAX_CONFIGS and not recs
        for nm, f in missing:
            iid = ids.get(nm)
            nk = int(db.num_keypoints_for_image(iid)) if iid is not None else 0
            if nk < MIN_FEATURES:
                reasons[f] = f"too few features ({nk} SIFT keypoints, fewer than {MIN_FEATURES})"
            elif not verified.get(iid):
                reasons[f] = f"no verified two-view geometry with any other frame ({nk} keypoints)"
            elif nm in in_other:
                reasons[f] = f"registered in a smaller model ({in_other[nm]} frames) than the one kept"
            elif no_parallax:
                reasons[f] = ("no model could start: every verified pair is planar or panoramic (too little "
                              "parallax; the camera barely moved)")
            else:
                reasons[f] = (f"not registered by the incremental mapper ({verified[iid]} verified pairs, "
                              f"{nk} keypoints)")
    finally:
        db.close()
    return reasons


def metric_scale(sfs_depth: dict[int, np.ndarray], result: SfmResult, min_samples: int = 20
                 ) -> dict:
    """The metric unit of an SfM model: robust ratio of metric depth to model depth at its points.

    At every observation of a triangulated point in frame ``f``, the model depth is the point's z in that
    camera; the metric depth is the frame's depth map (e.g. near-light SfS, mm) sampled at the observation
    (bilinear, nan across depth jumps). The scale is the median of all ratios (a robust fit of
    ``z_metric = s z_model``); its spread is the median absolute deviation of the log ratio, and of the
    per-frame medians.

    Parameters
    ----------
    sfs_depth : dict frame id -> (h, w) float, mm, metric z-depth (0 = none).
    result : SfmResult.
    min_samples : int, fewest valid ratios to give a scale.

    Returns
    -------
    dict: ``scale`` (mm per model unit, nan when too few samples), ``n_samples``, ``n_frames``,
    ``log_mad`` (relative spread of single ratios), ``frame_spread`` (relative spread of per-frame medians),
    ``frame_scales`` ({frame: median ratio}).
    """
    from recon.correspondence import sample_depth

    ratios, per_frame = [], {}
    for f, (uv, z_model) in point_depths(result, 1.0).items():
        if f not in sfs_depth:
            continue
        z = sample_depth(sfs_depth[f], uv)
        ok = np.isfinite(z) & (z > 0) & (z_model > 0)
        if ok.sum() >= 3:
            r = z[ok] / z_model[ok]
            ratios.append(r)
            per_frame[int(f)] = float(np.median(r))
    allr = np.concatenate(ratios) if ratios else np.zeros(0)
    if len(allr) < min_samples:
        return {"scale": float("nan"), "n_samples": int(len(allr)), "n_frames": len(per_frame), "log_mad": None,
                "frame_spread": None, "frame_scales": per_frame}
    s = float(np.median(allr))
    lr = np.log(allr / s)
    fs = np.log(np.array(list(per_frame.values())) / s)
    return {"scale": s, "n_samples": int(len(allr)), "n_frames": len(per_frame),
            "log_mad": float(np.median(np.abs(lr))), "frame_spread": float(np.median(np.abs(fs))),
            "frame_scales": per_frame}


def point_depths(result: SfmResult, scale: float, neighbours: int = 0, K: np.ndarray | None = None,
                 dist: np.ndarray | None = None) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Where each frame sees the model's triangulated points and their z-depth in its camera.

    Parameters
    ----------
    result : SfmResult.
    scale : float, mm per model unit (:func:`metric_scale`).
    neighbours : int, also the points observed by the ``neighbours`` registered frames before and after
        (projected into this frame with ``K`` and ``dist``: points behind the camera get nan uv, points
        outside the image keep their uv); 0: only this frame's own observations.
    K : (3, 3) float or None, px, intrinsics (needed with ``neighbours``).
    dist : (5,) float or None, OpenCV distortion.

    Returns
    -------
    dict frame id -> ((n, 2) float uv, px, pixel centres at integer coordinates; (n,) float z, mm).
    """
    from recon.correspondence import project_points

    order = sorted(f for f in result.observations if f in result.poses and len(result.observations[f][1]))
    out = {}
    for k, f in enumerate(order):
        T_cw = np.linalg.inv(result.poses[f])
        uv, idx = result.observations[f]
        if neighbours > 0:
            near = order[max(0, k - neighbours):k + neighbours + 1]
            idx = np.unique(np.concatenate([result.observations[g][1] for g in near]))
        Xc = result.points[idx] @ T_cw[:3, :3].T + T_cw[:3, 3]
        if neighbours > 0:
            uv = project_points(Xc, K, dist)
        out[int(f)] = (np.asarray(uv, np.float64), float(scale) * Xc[:, 2])
    return out


def scaled_poses(poses: dict[int, np.ndarray], scale: float, origin: int | None = None) -> dict[int, np.ndarray]:
    """Poses in mm, expressed in the camera frame of frame ``origin`` (its pose becomes the identity).

    Parameters
    ----------
    poses : dict frame id -> (4, 4) ``T_wc`` in model units.
    scale : float, mm per model unit (:func:`metric_scale`).
    origin : int or None, the frame whose camera becomes the world frame (default: the first frame).

    Returns
    -------
    dict frame id -> (4, 4) float64 ``T_wc`` (mm).
    """
    if not poses:
        return {}
    o = min(poses) if origin is None else origin
    T0 = np.linalg.inv(poses[o])
    out = {}
    for f, T in poses.items():
        Q = T0 @ T
        Q[:3, 3] *= scale
        out[f] = Q
    return out
