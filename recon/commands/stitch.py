"""``recon stitch DATASET -o OUT``: stitch undistorted frames into a mosaic (Algorithm 2), score it.

Writes ``mosaic.png``, ``transforms.json`` (per frame: the 3x3 homography from its UNDISTORTED pixels to
mosaic pixels, plus the undistorted ``K`` used) and ``metrics.json`` (registration counts, residuals,
timings, frames left out and why; with ground-truth depth and poses the true RMS error in px and mm;
with ``--peer`` the same for OpenCV's Stitcher in SCANS mode on the same frames).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2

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


def run(args: argparse.Namespace) -> int:
    from simgi.io import output_lock

    with output_lock(args.out, "output"):  # a second writer into the same folder fails before any work
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from recon.correspondence import score_homographies
    from recon.frames import read_frames
    from recon.stitch import StitchParams, prepare_frames, stitch
    from simgi.errors import UserError
    from simgi.io import atomic_write_bytes, atomic_write_text, json_text

    out = Path(args.out)
    seq = read_frames(args.dataset, args.frames, with_depth=not args.no_score)
    t0 = time.perf_counter()
    frames, masks, K_new = prepare_frames(seq.images, seq.K, seq.dist, args.alpha, args.preprocess, seq.gamma)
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
        from recon.stitch import opencv_stitch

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
