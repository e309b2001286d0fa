"""Evaluation of stitchers against ground truth: ours (Algorithm 2) vs OpenCV's Stitcher (SCANS), and the
growth of the error with the number of frames stitched (drift).

For a group of the first ``N`` frames, both stitchers run on the same undistorted frames; every pair of
frames that truly overlaps is scored (:func:`recon.correspondence.score_homographies`): RMS of the
difference between the pair map through the mosaic, ``H_b^-1 H_a``, and the true correspondences from
depth + poses, in px and in mm on the wall. ``N = 1`` is meaningless (a frame with itself); the smallest
group is a single pair (``N = 2``), reported as "1 pair".
"""

from __future__ import annotations

import time

import numpy as np

from recon.correspondence import score_homographies
from recon.stitch.params import StitchParams
from recon.stitch.peer import opencv_stitch
from recon.stitch.stitcher import stitch


def _score(H: dict, depths: list, poses: np.ndarray, K: np.ndarray, dist: np.ndarray, size, K_new) -> dict:
    """:func:`recon.correspondence.score_homographies` without its per-pair table."""
    sc = score_homographies(H, depths, poses, K, dist, size, K_new)
    sc.pop("pair_table", None)
    return sc


def compare_on_group(frames: list, masks: list, K_new: np.ndarray, depths: list, poses: np.ndarray,
                     K: np.ndarray, dist: np.ndarray | None, n: int, params: StitchParams | None = None,
                     peer: bool = True, rng: int = 0) -> dict:
    """Run both stitchers on the first ``n`` frames and score them.

    Parameters
    ----------
    frames : list of (h, w, 3) uint8
        Undistorted frames.
    masks : list of (h, w) uint8
        Their valid-pixel masks.
    K_new : (3, 3) float
        Camera of the undistorted frames (px).
    depths : list of (h, w) float
        True z-depth (mm) on the raw raster.
    poses : (n, 4, 4) float
        True ``T_wc`` (mm).
    K : (3, 3) float
        Raw camera intrinsics (px).
    dist : (5,) float or None
        Raw camera distortion.
    n : int
        Frames of the group (the first ``n``).
    params : StitchParams or None
        Our stitcher's parameters (default: with blending).
    peer : bool
        Also run OpenCV's stitcher.
    rng : int
        Seed of our stitcher.

    Returns
    -------
    dict
        ``n``, ``ours`` and ``peer`` (each: ok, registered, time_s, rms_px, rms_mm, pairs, ...).
    Where the two register different frames, ``ours["common"]`` holds our error over the pairs among the
    frames both registered (``frames``, ``rms_px``, ``rms_mm``, ``pairs``: the same full-sequence maps,
    fewer pairs scored), and ``peer["common"]`` the peer's there when it registered frames we did not.
    """
    size = (frames[0].shape[1], frames[0].shape[0])
    p = params or StitchParams(blend=True)
    t0 = time.perf_counter()
    r = stitch(frames[:n], K_new, p, masks[:n], rng=rng)
    t_ours = time.perf_counter() - t0
    ours = {"ok": len(r.registered) >= 2, "registered": len(r.registered), "time_s": t_ours,
            "unregistered": {int(k): v for k, v in r.unregistered.items()}}
    ours.update(_score(r.homographies, depths[:n], poses[:n], K, dist, size, K_new))
    out = {"n": n, "ours": ours}
    if peer:
        pr = opencv_stitch(frames[:n])
        pe = {"ok": pr.ok, "status": pr.status, "registered": len(pr.homographies), "time_s": pr.time_s,
              "frames": sorted(int(f) for f in pr.homographies)}
        if pr.ok:
            pe.update(_score(pr.homographies, depths[:n], poses[:n], K, dist, size, K_new))
            comp = _score(pr.composed, depths[:n], poses[:n], K, dist, size, K_new)
            pe["rms_px_as_composed"] = comp["rms_px"]
            common = set(pr.homographies) & set(r.homographies)
            if set(pr.homographies) != set(r.homographies):
                # the same mosaic (our full-sequence maps), scored only over pairs of frames both registered
                sc = _score({f: H for f, H in r.homographies.items() if f in common}, depths[:n], poses[:n], K,
                            dist, size, K_new)
                ours["common"] = {"frames": len(common), "rms_px": sc["rms_px"], "rms_mm": sc["rms_mm"],
                                  "pairs": sc["pairs"]}
                if common != set(pr.homographies):  # we missed some of the peer's frames: score it there too
                    sp = _score({f: H for f, H in pr.homographies.items() if f in common}, depths[:n], poses[:n],
                                K, dist, size, K_new)
                    pe["common"] = {"frames": len(common), "rms_px": sp["rms_px"], "rms_mm": sp["rms_mm"],
                                    "pairs": sp["pairs"]}
        else:
            pe.update(rms_px=float("nan"), rms_mm=float("nan"), pairs=0)
        out["peer"] = pe
    return out
