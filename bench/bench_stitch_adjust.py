"""The stitcher's bundle adjustment: its Levenberg-Marquardt against ``scipy.optimize.least_squares``, in
one process, on the same frames.

    .venv/bin/python bench/bench_stitch_adjust.py [--dataset DIR --frames 0:30] [--repeats 2] [--old-rev REV]

Adjusters (``StitchParams.adjuster``): ``lm`` (the default), ``least_squares`` (finite differences on the
Jacobian's sparsity, ``jac_sparsity``, Huber loss, ``x_scale="jac"``) and ``least_squares-jac`` (the same
solver given the stitcher's own forward-difference Jacobian). With ``--old-rev`` the stitcher of that git
revision (the single module ``recon/stitch.py``) runs too, as a check that the package reproduces it.
Registration only (``blend=False``), on the synthetic planes of ``tests/test_stitch.py`` and, with
``--dataset``, on undistorted frames of a rendered dataset. Reported per case and adjuster: registered
frames, the true RMS error over all truly overlapping pairs (``recon.correspondence.score_homographies``, px), the final
transfer RMS of the adjustment (px) and the adjustment's wall time (s, the smallest of ``--repeats``
runs; it includes the re-adjustments of the loop rounds). Prints markdown.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402

from recon.correspondence import score_homographies  # noqa: E402
from recon.stitch import StitchParams, prepare_frames, stitch  # noqa: E402

ADJUSTERS = ("lm", "least_squares", "least_squares-jac")


def _old_module(rev: str):
    src = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:recon/stitch.py"], check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "stitch_lm.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("stitch_lm", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["stitch_lm"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def _cases(dataset: str | None, frames: str, synthetic: bool = True) -> list[dict]:
    from tests.synth_plane import serpentine_sequence

    dist = (-0.30, 0.08, 4e-4, -3e-4, 0.0)
    s = serpentine_sequence(20, size=(200, 200), f_px=100.0, row_len=10, step_mm=2.0, rng=21)
    out = [{"name": "synthetic pinhole, 20 frames, plane", "images": s.images, "K_new": s.K, "masks": None,
            "truth": (s.depths, s.poses, s.K, None, s.size), "model": "plane"},
           {"name": "synthetic pinhole, 10 frames, homography", "images": s.images[:10], "K_new": s.K,
            "masks": None, "truth": (s.depths[:10], s.poses[:10], s.K, None, s.size), "model": "homography"}]
    d = serpentine_sequence(12, size=(200, 200), f_px=100.0, dist=dist, row_len=12, step_mm=2.0, rng=22)
    fr, ms, K_new = prepare_frames(d.images, d.K, d.dist, alpha=0.5)
    out.append({"name": "synthetic distorted, 12 frames, plane", "images": fr, "K_new": K_new, "masks": ms,
                "truth": (d.depths, d.poses, d.K, d.dist, d.size), "model": "plane"})
    if not synthetic:
        out = []
    if dataset:
        from recon.frames import read_frames

        seq = read_frames(dataset, frames)
        fr, ms, K_new = prepare_frames(seq.images, seq.K, seq.dist, alpha=0.5)
        out.append({"name": f"{Path(dataset).name} frames {frames}, plane", "images": fr, "K_new": K_new,
                    "masks": ms, "truth": (seq.depths, seq.poses, seq.K, seq.dist, seq.size), "model": "plane"})
    return out


def _run(fn, params, case: dict, repeats: int) -> dict:
    best = None
    for _ in range(repeats):
        cv2.setRNGSeed(0)  # the revision loaded from git does not reset OpenCV's RNG itself
        r = fn(case["images"], case["K_new"], params, case["masks"], rng=0)
        t = r.metrics["timings"]["adjustment_s"]
        if best is None or t < best[0]:
            best = (t, r)
    t, r = best
    depths, poses, K, dist, size = case["truth"]
    sc = score_homographies(r.homographies, depths, poses, K, dist, size, case["K_new"])
    return {"registered": len(r.registered), "rms_px": sc["rms_px"], "pairs": sc["pairs"],
            "transfer_px": r.metrics["transfer_rms_px_final"], "adjust_s": t}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-rev", default=None, help="also run the single-module stitcher of this git revision")
    ap.add_argument("--dataset", default=None, help="a rendered dataset (format v1) to add as a case")
    ap.add_argument("--frames", default="0:30", help="frames of --dataset (A:B)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--adjusters", default=",".join(ADJUSTERS), help="comma list of adjusters to run")
    ap.add_argument("--no-synthetic", action="store_true", help="only the --dataset case")
    a = ap.parse_args(argv)
    old = _old_module(a.old_rev) if a.old_rev else None
    rows = ["| case | adjuster | registered | true RMS px (pairs) | transfer RMS px | adjustment s |",
            "|---|---|---|---|---|---|"]
    for case in _cases(a.dataset, a.frames, not a.no_synthetic):
        runs = [(f"`{adj}`", stitch, StitchParams(model=case["model"], blend=False, adjuster=adj))
                for adj in a.adjusters.split(",")]
        if old is not None:
            runs.insert(0, (f"{a.old_rev} `recon/stitch.py`", old.stitch,
                            old.StitchParams(model=case["model"], blend=False)))
        for name, fn, params in runs:
            m = _run(fn, params, case, a.repeats)
            rows.append(f"| {case['name']} | {name} | {m['registered']} | {m['rms_px']:.4f} ({m['pairs']}) | "
                        f"{m['transfer_px']:.4f} | {m['adjust_s']:.2f} |")
            print(rows[-1], file=sys.stderr, flush=True)
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
