"""``recon features DATASET -o OUT``: the feature-matching benchmark (the seed paper's Algorithm 1).

For every detector/descriptor of the installed OpenCV (see :mod:`recon.features`; dense SIFT stands in
for the paper's dense SURF, which is non-free) on frame pairs at several gaps: matches, RANSAC inliers,
the paper's reprojection error, the TRUE error from depth + poses, time. Writes ``features.csv`` (per
method), ``features_pairs.csv`` (per method and pair), ``features.md`` (table naming the best method by
true error) and ``features.png``.
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np

from recon.frames import frame_range_arg
from simgi.commands._common import path_arg, positive_int

NAME = "features"
HELP = "benchmark feature detectors/descriptors on frame pairs (matches, inliers, reprojection and true error)"

COLUMNS = [("method", "method"), ("pairs", "pairs"), ("kp_a", "keypoints"), ("matches", "matches"),
           ("inliers", "inliers"), ("reproj_px", "reproj. err (px)"), ("true_inlier_px", "true err inliers (px)"),
           ("true_px", "true err all matches (px)"), ("true_median_px", "true err median (px)"),
           ("correct_frac", "correct (<3 px)"), ("failed_pairs", "failed pairs"), ("time_s", "time/pair (s)")]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (format v1)")
    p.add_argument("-o", "--out", type=path_arg, required=True, help="output folder")
    p.add_argument("--frames", type=frame_range_arg, default=None, metavar="A:B",
                   help="frame range (Python slice, end exclusive)")
    p.add_argument("--gaps", default="1,3,6", help="frame gaps of the pairs (comma list), default 1,3,6")
    p.add_argument("--pairs-per-gap", type=positive_int, default=5, help="pairs per gap, spread over the range")
    p.add_argument("--methods", default=None, help="comma list of methods (default: all available)")
    p.add_argument("--raw", action="store_true",
                   help="match the raw distorted frames (default: undistorted with K kept)")
    p.add_argument("--seed", type=int, default=0, help="random seed (RANSAC)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def choose_pairs(n: int, gaps: list[int], per_gap: int) -> list[tuple[int, int]]:
    """Up to ``per_gap`` pairs ``(i, i + g)`` per gap, spread evenly over ``n`` frames."""
    out = []
    for g in gaps:
        if g <= 0 or g >= n:
            continue
        starts = np.unique(np.linspace(0, n - 1 - g, min(per_gap, n - g)).round().astype(int))
        out += [(int(s), int(s + g)) for s in starts]
    return out


def markdown_table(summary: list[dict], best: str | None, title: str) -> str:
    """The per-method summary as a markdown table (best first) with a line naming the best method."""
    head = "| " + " | ".join(h for _, h in COLUMNS) + " |\n|" + "---|" * len(COLUMNS) + "\n"
    rows = []
    for s in summary:
        cells = []
        for k, _ in COLUMNS:
            v = s[k]
            cells.append(v if isinstance(v, str) else (f"{v:.3g}" if isinstance(v, float) else str(v)))
        rows.append("| " + " | ".join(cells) + " |")
    best_line = (f"**Best method by true error: {best}** (lowest RMS true error of its RANSAC inliers among the "
                 "methods that registered >= 90 % of the pairs)." if best else "No ground truth: no best method.")
    return (f"# {title}\n\n{best_line}\n\n{head}" + "\n".join(rows) + "\n\n"
            "Reprojection error: RMS distance of RANSAC inliers to their partner under the estimated homography "
            "(the paper's figure). True error: distance of the matched point to where depth + poses put it. "
            "DenseSIFT (SIFT descriptors on a 6 px grid) stands in for the paper's dense SURF: SURF is non-free "
            "and not in the OpenCV wheels; AKAZE/KAZE/BRISK are not in OpenCV 5's main module.\n")


def write_plot(summary: list[dict], path: Path, title: str) -> None:
    """Bar charts of true/reprojection error, inliers and time per method (matplotlib PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s["method"] for s in summary]
    x = np.arange(len(names))
    fig, ax = plt.subplots(1, 3, figsize=(13, 4))
    ax[0].bar(x - 0.2, [s["true_inlier_px"] for s in summary], 0.4, label="true (inliers)")
    ax[0].bar(x + 0.2, [s["reproj_px"] for s in summary], 0.4, label="reprojection")
    ax[0].set_ylabel("RMS error (px)")
    ax[0].legend()
    ax[1].bar(x, [s["inliers"] for s in summary])
    ax[1].set_ylabel("RANSAC inliers per pair")
    ax[2].bar(x, [s["time_s"] * 1000 for s in summary])
    ax[2].set_ylabel("time per pair (ms)")
    for a in ax:
        a.set_xticks(x, names, rotation=40, ha="right")
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    from simgi.io import atomic_write_bytes

    atomic_write_bytes(path, buf.getvalue())


def _csv(rows: list[dict], keys: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def run(args: argparse.Namespace) -> int:
    from simgi.io import output_lock

    with output_lock(args.out, "output"):  # a second writer into the same folder fails before any work
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from recon.features import benchmark, best_method, summarize
    from recon.frames import read_frames
    from simgi.errors import UserError
    from simgi.io import atomic_write_text, json_text

    try:
        gaps = [int(g) for g in args.gaps.split(",") if g.strip()]
    except ValueError:
        raise UserError(f"--gaps {args.gaps!r}: expected a comma list of integers, e.g. 1,3,6") from None
    seq = read_frames(args.dataset, args.frames)
    pairs = choose_pairs(len(seq.images), gaps, args.pairs_per_gap)
    if not pairs:
        raise UserError(f"--gaps {args.gaps}: no pair fits in {len(seq.images)} frames")
    methods = [m.strip() for m in args.methods.split(",")] if args.methods else None
    rows = benchmark(seq.images, pairs, seq.depths, seq.poses, seq.K, seq.dist, methods, undistort=not args.raw,
                     rng=args.seed, progress=not args.quiet)
    for r in rows:
        r["a"], r["b"] = seq.frames[r["a"]], seq.frames[r["b"]]
    summary = summarize(rows)
    best = best_method(summary)
    out = Path(args.out)
    space = "raw distorted pixels" if args.raw else "undistorted pixels (K kept)"
    title = f"Feature matching on {seq.name} ({len(pairs)} pairs, gaps {args.gaps}; {space})"
    atomic_write_text(out / "features.csv", _csv(summary, [k for k, _ in COLUMNS]))
    atomic_write_text(out / "features_pairs.csv", _csv(rows, ["method", "a", "b"] + [k for k, _ in COLUMNS[2:]
                                                                                    if k not in ("failed_pairs",)]))
    atomic_write_text(out / "features.md", markdown_table(summary, best, title))
    atomic_write_text(out / "features.json", json_text({"best_method": best, "summary": summary, "pairs": pairs,
                                                        "space": space}))
    write_plot(summary, out / "features.png", title)
    if not args.quiet:
        print(f"best method by true error: {best}; wrote {out}")
    return 0
