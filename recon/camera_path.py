"""The camera path of a reconstruction: estimated from the frames by structure from motion (scaled by the
metric SfS depth), the dataset's true poses (an oracle input) or a TUM file; written as ``OUT/poses.txt``
and, when estimated, ``OUT/sparse/``.

Apart from :mod:`recon.pipeline` because it is one step with its own inputs (the preprocessed frames and the
per-frame depth) and outputs; the pipeline calls :func:`camera_path` between depth and map.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np

from recon.run_config import RunConfig

#: The points that anchor a frame's depth (recon.sfs.anchors) are those seen by this many frames before and after
#: it too: neighbouring frames then fit their corrections to nearly the same points.
ANCHOR_NEIGHBOURS = 3
#: A given camera path farther than this from its origin (mm) is refused (a capsule path spans centimetres).
MAX_POSE_MM = 1e6


def camera_path(ds, cfg: RunConfig, frames: list[int], depths: dict, images: list, masks: list, ids: list,
                out: Path, metric: bool, left_out: dict) -> tuple[dict | None, dict, dict]:
    """The poses of the map and what run.json says of them (``cfg.poses``: estimate / gt / TUM file).

    Parameters
    ----------
    ds : simgi.dataset.Dataset, the dataset being reconstructed.
    cfg : RunConfig, the run's options (``poses``, ``features``, ``sfm``, ``quiet``).
    frames : list of int, the run's frames.
    depths : dict, frame -> (h, w) float32 depth, mm (metric SfS) or 0 where none; scales the SfM path.
    images : list of (h, w, 3) uint8, the preprocessed frames for the features.
    masks : list of (h, w) bool, pixels the features may use (specular highlights masked out).
    ids : list of int, the frame of each of ``images``.
    out : Path, the run folder (``poses.txt``, ``sparse/``).
    metric : bool, whether ``depths`` are metric (then the estimated path gets their scale).
    left_out : dict, frame -> reason; frames SfM does not register are added to it.

    Returns
    -------
    (poses, meta, points): frame -> (4, 4) float64 ``T_wc`` (mm, or model units when not metric), or None when
    fewer than 2 frames registered; the ``run.json`` ``path`` entry; and, for a metric estimated path, frame ->
    (uv, z mm) of the triangulated points it observes (:func:`recon.sfm.point_depths`; else empty).
    """
    from simgi.poses import read_tum, write_tum

    times = {i: ds.frame(i).time for i in frames}
    if cfg.poses != "estimate":
        if cfg.poses == "gt":
            poses = {i: ds.frame(i).pose for i in frames}
            meta = {"source": "gt", "oracle": True, "metric": True, "units": "mm", "origin_frame": None}
        else:
            _, P = read_tum(cfg.poses)
            if len(P) < max(frames) + 1:
                raise ValueError(f"{cfg.poses}: {len(P)} poses, need {max(frames) + 1} for the frames selected")
            poses = {i: P[i] for i in frames}
            far = [i for i in frames if not np.abs(P[i][:3, 3]).max() < MAX_POSE_MM]
            if far:
                raise ValueError(f"{cfg.poses}: the pose of frame {far[0]} is {P[far[0]][:3, 3].tolist()} mm from the "
                                 f"origin; expected less than {MAX_POSE_MM:g} mm")
            meta = {"source": str(cfg.poses), "metric": True, "units": "mm (as given)", "origin_frame": None}
        write_tum(out / "poses.txt", np.array([times[f] for f in frames]), np.array([poses[f] for f in frames]))
        return poses, meta, {}
    if len(ids) <= 1 and len([f for f in frames if f not in left_out]) <= 1:
        # one usable frame: its camera is the world frame, there is no path to estimate
        only = [f for f in frames if f not in left_out]
        poses = {only[0]: np.eye(4)} if only else {}
        meta = {"source": "estimate", "method": "none (one frame: its camera is the world frame)",
                "registered": len(poses), "of": len(frames), "metric": metric, "scale": 1.0,
                "origin_frame": only[0] if only else None}
        if poses:
            write_tum(out / "poses.txt", np.array([times[f] for f in poses]), np.array(list(poses.values())))
        return poses, meta, {}
    from recon.sfm import estimate_path, metric_scale, point_depths, scaled_poses

    work = out / ".sfm-work"
    if work.exists():
        shutil.rmtree(work)
    imgs, K, dist = images, ds.camera.K_array, ds.camera.dist_array
    undist = None
    if cfg.features == "undistorted":
        imgs, masks, K, undist = _undistort_for_features(images, masks, ds.camera)
        dist = np.zeros(5)
    if not cfg.quiet:
        print(f"camera path: structure from motion on {len(ids)} frames (pycolmap, "
              f"{'1 thread, deterministic' if cfg.sfm.deterministic else 'all threads'}) ...", flush=True)
    try:
        res = estimate_path(imgs, masks, K, dist, ids, work, cfg.sfm)
        if undist is not None:
            res.observations = {f: (undist(uv), idx) for f, (uv, idx) in res.observations.items()}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    for f, why in res.left_out.items():
        left_out.setdefault(f, f"not registered: {why}")
    meta: dict = {"source": "estimate", "method": "pycolmap incremental SfM", "registered": len(res.poses),
                  "of": len(frames), "model_sizes": res.model_sizes, "points3D": int(len(res.points)),
                  "sfm": res.options, "metric": False, "scale": None,
                  "left_out": {f"{k:06d}": v for k, v in sorted(res.left_out.items())}}
    if len(res.poses) < 2:
        return None, meta, {}
    scale = 1.0
    if metric:
        sc = metric_scale(depths, res)
        meta["scale_fit"] = {k: v for k, v in sc.items() if k != "frame_scales"}
        meta["frame_scales"] = {f"{k:06d}": v for k, v in sc["frame_scales"].items()}
        if np.isfinite(sc["scale"]):
            scale = float(sc["scale"])
            meta["metric"] = True
            meta["scale"] = scale
        else:
            meta["note"] = (f"too few triangulated points with SfS depth ({sc['n_samples']}) for a metric scale: "
                            "the path is in model units")
    origin = min(res.poses)
    poses = scaled_poses(res.poses, scale, origin)
    meta["origin_frame"] = int(origin)
    meta["units"] = "mm" if meta["metric"] else "model units (up to scale)"
    order = sorted(poses)
    write_tum(out / "poses.txt", np.array([times[f] for f in order]), np.array([poses[f] for f in order]))
    _write_sparse(res.reconstruction, out / "sparse")
    return poses, meta, (point_depths(res, scale, ANCHOR_NEIGHBOURS, ds.camera.K_array, ds.camera.dist_array)
                         if meta["metric"] else {})


def _undistort_for_features(images: list, masks: list, camera):
    """Frames remapped to a pinhole camera with the same K, and the map of keypoints back to raw pixels."""
    from simgi.camera import distort_normalized

    K = np.asarray(camera.K_array, np.float64)
    dist = np.asarray(camera.dist_array, np.float64)
    h, w = images[0].shape[:2]
    m1, m2 = cv2.initUndistortRectifyMap(K, dist, None, K, (w, h), cv2.CV_32FC1)
    imgs = [cv2.remap(im, m1, m2, cv2.INTER_LINEAR) for im in images]
    msk = [cv2.remap(m.astype(np.uint8), m1, m2, cv2.INTER_NEAREST) > 0 for m in masks]

    def to_raw(uv: np.ndarray) -> np.ndarray:
        xy = (uv - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
        xd = distort_normalized(xy, dist)
        return xd * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]

    return imgs, msk, K, to_raw


def _write_sparse(rec, folder: Path) -> None:
    """The kept COLMAP model in COLMAP's text format (cameras.txt, images.txt, points3D.txt; model units)."""
    if rec is None:
        return
    tmp = folder.with_name(folder.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    rec.write_text(str(tmp))
    if folder.exists():
        shutil.rmtree(folder)
    tmp.rename(folder)
