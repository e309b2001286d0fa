"""``recon stitch DATASET -o OUT``: stitch undistorted frames into a mosaic (Algorithm 2), score it.

Writes ``mosaic.png``, ``transforms.json`` (per frame: the 3x3 homography from its UNDISTORTED pixels to
mosaic pixels, plus the undistorted ``K`` used) and ``metrics.json`` (registration counts, residuals,
timings, frames left out and why; with ground-truth depth and poses the true RMS error in px and mm;
with ``--peer`` the same for OpenCV's Stitcher in SCANS mode on the same frames).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from recon.frames import frame_range_arg
from simgi.commands._common import path_arg

NAME = "stitch"
HELP = "stitch frames of an (open-scene) dataset into a mosaic; score it against ground truth"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (format v1)")
    p.add_argument("-o", "--out", type=path_arg, required=True, help="output folder")
    p.add_argument("--frames", type=frame_range_arg, default=None, metavar="A:B",
                   help="frame range (Python slice, end exclusive)")
    p.add_argument("--method", default="SIFT-lowc",
                   help="feature method (see `recon features`), default SIFT-lowc")
    p.add_argument("--model", default="plane", choices=("plane", "homography"),
                   help="camera model: plane pose with known K (default) or a free homography per frame")
    p.add_argument("--preprocess", default="undistort", choices=("undistort", "full"),
                   help="undistort only (default), or the full recon.preprocess chain (specular, vignetting, "
                        "undistortion, unsharp masking)")
    p.add_argument("--alpha", type=float, default=0.5,
                   help="undistortion field of view in [0, 1] (1 = full view, 0 = cropped); default 0.5")
    p.add_argument("--peer", action="store_true", help="also run cv2.Stitcher (SCANS) and score it the same way")
    p.add_argument("--no-blend", action="store_true", help="registration only, no mosaic image")
    p.add_argument("--no-score", action="store_true", help="do not score against ground truth")
    p.add_argument("--seed", type=int, default=0, help="random seed (RANSAC, match subsampling)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def prepare_frames(images: list, K: np.ndarray, dist: np.ndarray, alpha: float = 0.5, mode: str = "undistort",
                   gamma: float = 2.2) -> tuple[list, list, np.ndarray]:
    """Undistort (and optionally fully preprocess) frames for the stitcher.

    Parameters
    ----------
    images : list of (h, w, 3) uint8 BGR raw frames; K, dist : the raw camera.
    alpha : undistortion field of view (see :func:`recon.undistort.undistorted_camera`).
    mode : ``undistort`` or ``full`` (:mod:`recon.preprocess`); gamma : response exponent for ``full``.

    Returns
    -------
    frames : list of (h, w, 3) uint8 undistorted; masks : list of (h, w) uint8 valid pixels;
    K_new : (3, 3) float64 camera of the undistorted frames.
    """
    from recon import undistort as und
    from simgi.errors import UserError

    if not 0.0 <= alpha <= 1.0:
        raise UserError(f"--alpha {alpha}: expected a value in [0, 1]")
    h, w = images[0].shape[:2]
    K_new = und.undistorted_camera(K, dist, (w, h), alpha)
    maps = und.undistort_maps(K, dist, K_new, (w, h))
    valid = und.valid_mask(K, dist, K_new, (w, h))
    mask = cv2.erode(valid.astype(np.uint8) * 255, np.ones((5, 5), np.uint8))
    if mode == "full":
        try:
            from recon import preprocess as pre
        except ImportError as e:
            raise UserError(f"--preprocess full needs recon.preprocess ({e})") from None
        params = pre.PreprocessParams(alpha=alpha, channel_order="bgr")
        u = pre.make_undistorter(K, dist, (w, h), alpha)
        f32 = [im.astype(np.float32) / 255 for im in images]
        field = pre.estimate_vignetting(f32[:: max(1, len(f32) // 10)], K, gamma, params=params).field
        frames = [pre.to_uint8(pre.preprocess_frame(im, K, dist, gamma, params, field, u).frame) for im in f32]
        K_new = u.K_new
    else:
        frames = [und.remap(im, maps) for im in images]
    return frames, [mask] * len(frames), K_new


def run(args: argparse.Namespace) -> int:
    from simgi.io import output_lock

    with output_lock(args.out, "output"):  # a second writer into the same folder fails before any work
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from recon.correspondence import load_sequence, score_homographies
    from recon.stitch import StitchParams, stitch
    from simgi.errors import UserError
    from simgi.io import atomic_write_bytes, atomic_write_text, json_text

    out = Path(args.out)
    seq = load_sequence(args.dataset, args.frames, with_depth=not args.no_score)
    gamma = 2.2
    try:
        gamma = float(json.loads((Path(args.dataset) / "camera.json").read_text())["response"]["gamma"])
    except (KeyError, TypeError, ValueError, OSError):
        pass
    t0 = time.perf_counter()
    frames, masks, K_new = prepare_frames(seq.images, seq.K, seq.dist, args.alpha, args.preprocess, gamma)
    t_pre = time.perf_counter() - t0
    params = StitchParams(method=args.method, model=args.model, blend=not args.no_blend)
    res = stitch(frames, K_new, params, masks, rng=args.seed, progress=not args.quiet)
    ids = seq.frames
    if not res.registered:  # nothing to write but the reasons: say so, exit 2
        why = {f"{ids[i]:06d}": r for i, r in sorted(res.unregistered.items())}
        reasons = sorted(set(why.values()))
        atomic_write_text(out / "metrics.json", json_text({
            "dataset": str(args.dataset), "n_frames": len(ids), "registered": 0, "status": "failed",
            "reason": "no frame could be registered: " + "; ".join(reasons), "stitch": res.metrics,
            "unregistered": why}))
        raise UserError(f"{args.dataset}: no frame of {len(ids)} could be registered ({'; '.join(reasons[:3])}); "
                        f"{out / 'metrics.json'} lists the reason for each frame")
    if res.mosaic is not None:
        ok, buf = cv2.imencode(".png", res.mosaic)
        atomic_write_bytes(out / "mosaic.png", buf.tobytes())
    transforms = {
        "description": "per frame: H maps UNDISTORTED pixels (camera K_undistorted, zero distortion, pixel (0,0) = "
                       "centre of the top-left pixel) to mosaic pixels",
        "K_undistorted": K_new.tolist(), "K_raw": seq.K.tolist(), "dist_raw": seq.dist.tolist(),
        "undistort_alpha": args.alpha, "preprocess": args.preprocess,
        "mosaic_size": res.metrics.get("mosaic_size"),
        "frames": {f"{ids[i]:06d}": {"H": res.homographies[i].tolist()} for i in res.registered},
        "unregistered": {f"{ids[i]:06d}": why for i, why in sorted(res.unregistered.items())},
    }
    atomic_write_text(out / "transforms.json", json_text(transforms))
    metrics = {"dataset": str(args.dataset), "frames": [int(ids[0]), int(ids[-1]) + 1], "n_frames": len(ids),
               "preprocess_s": t_pre, "stitch": res.metrics,
               "unregistered": {f"{ids[i]:06d}": why for i, why in sorted(res.unregistered.items())},
               "other_components": [[int(ids[i]) for i in c] for c in res.components]}
    if not args.no_score and seq.depths:
        sc = score_homographies(res.homographies, seq.depths, seq.poses, seq.K, seq.dist, seq.size, K_new)
        sc.pop("pair_table")
        metrics["truth"] = sc
    if args.peer:
        from recon.stitch_peer import opencv_stitch

        pr = opencv_stitch(frames)
        pm = {"ok": pr.ok, "status": pr.status, "time_s": pr.time_s, "registered": len(pr.homographies),
              "notes": pr.notes}
        if pr.ok and not args.no_score and seq.depths:
            sc = score_homographies(pr.homographies, seq.depths, seq.poses, seq.K, seq.dist, seq.size, K_new)
            sc.pop("pair_table")
            pm["truth"] = sc
            sc = score_homographies(pr.composed, seq.depths, seq.poses, seq.K, seq.dist, seq.size, K_new)
            sc.pop("pair_table")
            pm["truth_as_composed"] = sc
        if pr.panorama is not None:
            ok, buf = cv2.imencode(".png", pr.panorama)
            atomic_write_bytes(out / "peer_panorama.png", buf.tobytes())
        metrics["peer_opencv_stitcher_scans"] = pm
    atomic_write_text(out / "metrics.json", json_text(metrics))
    if not args.quiet:
        t = metrics.get("truth", {})
        print(f"registered {len(res.registered)}/{len(ids)} frames; left out {len(res.unregistered)}"
              + (f"; true RMS {t['rms_px']:.3f} px ({t['rms_mm']:.4f} mm) over {t['pairs']} pairs" if t else "")
              + f"; wrote {out}")
    return 0
