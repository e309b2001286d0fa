"""Algorithm 1 (feature-matching benchmark): true errors against depth + poses on a synthetic plane."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import pytest

from recon.cli import main as recon_main
from recon.commands.features import choose_pairs
from recon.correspondence import true_correspondences
from recon.features import (
    available_methods,
    benchmark,
    best_method,
    detect_and_describe,
    evaluate_pair,
    match_descriptors,
    strongest_spread,
    summarize,
)
from tests import tolerances as tol
from tests.synth_plane import serpentine_sequence, write_dataset

DIST = (-0.30, 0.08, 4e-4, -3e-4, 0.0)


@pytest.fixture(scope="module")
def seq():
    return serpentine_sequence(8, size=(200, 200), f_px=100.0, dist=DIST, step_mm=2.0, rng=11)


def test_methods_available():
    m = available_methods()
    for name in ("SIFT", "ORB", "DenseSIFT"):
        assert name in m
    assert "SURF" not in m  # non-free: DenseSIFT stands in (documented)
    assert "dense SURF" in m["DenseSIFT"].note


def test_strongest_spread_keeps_every_region():
    """A strongest-first cap keeps only the high-contrast half of a frame; the spread cap keeps both halves
    and, inside each cell, the strongest."""
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(0, 200, 400), rng.uniform(0, 100, 400)])
    resp = np.where(pts[:, 0] < 100, 10.0, 1.0) + rng.uniform(0, 0.5, 400)  # left half is stronger
    plain = strongest_spread(pts, resp, 100, (200, 100), 0)
    assert np.all(pts[plain, 0] < 100)
    spread = strongest_spread(pts, resp, 100, (200, 100), 2)
    assert len(spread) == 100 and len(set(spread.tolist())) == 100
    right = pts[spread, 0] >= 100
    assert 40 <= right.sum() <= 60
    # within the right half the kept ones are its strongest
    r_all = np.flatnonzero(pts[:, 0] >= 100)
    assert resp[spread[right]].min() >= np.sort(resp[r_all])[::-1][right.sum() + 10]
    assert strongest_spread(pts[:5], resp[:5], 100, (200, 100), 4).tolist() == np.argsort(-resp[:5]).tolist()


def test_features_detected_on_a_shrunk_frame_are_placed_in_full_frame_pixels():
    """A frame and its copy shifted by a known whole-pixel offset, detected at 0.4x their size: the matched
    keypoints, scaled back, differ by that offset (and lie inside the full frame)."""
    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (700, 1000)).astype(np.float32), (0, 0), 6.0)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    dx, dy = 37, -21
    a = base[100:500, 100:900]
    b = base[100 - dy:500 - dy, 100 - dx:900 - dx]  # b(x, y) = a(x - dx, y - dy): a point x of a is at x + d in b
    pa, da = detect_and_describe(a, "SIFT", max_side=320)
    pb, db = detect_and_describe(b, "SIFT", max_side=320)
    assert len(pa) > 50 and pa.max(axis=0)[0] < 800 and pa.max(axis=0)[1] < 400 and pa.min() > -1
    m = match_descriptors(da, db, cv2.NORM_L2)
    shift = pb[m[:, 1]] - pa[m[:, 0]]
    assert np.median(shift, axis=0) == pytest.approx([dx, dy], abs=tol.SHRUNK_FEATURE_SHIFT_PX)
    full, _ = detect_and_describe(a, "SIFT")
    assert len(pa) < len(full)  # the shrunk frame's finest octave is gone


def test_blank_image_has_no_features():
    pts, des = detect_and_describe(np.zeros((100, 100, 3), np.uint8), "SIFT")
    assert len(pts) == 0 and des is None


def test_true_error_sees_what_reprojection_error_cannot(seq):
    """Shift frame b by 4 px (content moves, ground truth doesn't): the homography still fits the
    matches (small reprojection error) but the true error reports the 4 px."""
    a, b = 0, 1

    def truth(uv):
        return true_correspondences(uv, seq.depths[a], seq.K, seq.dist, seq.poses[a], seq.poses[b], seq.size,
                                    seq.depths[b])

    good = evaluate_pair(seq.images[a], seq.images[b], "SIFT", truth)
    assert good["inliers"] > 50
    assert good["true_inlier_px"] < 1.5  # raw distorted frames: the homography cannot model the lens
    shifted = np.roll(seq.images[b], 4, axis=1)
    bad = evaluate_pair(seq.images[a], shifted, "SIFT", truth)
    assert bad["reproj_px"] < 1.5
    assert abs(bad["true_median_px"] - 4.0) < 0.5


def test_benchmark_table_names_best_by_true_error(seq):
    rows = benchmark(seq.images, [(0, 1), (2, 4)], seq.depths, seq.poses, seq.K, seq.dist,
                     methods=["SIFT", "ORB", "DenseSIFT"], undistort=True)
    assert len(rows) == 6
    summ = summarize(rows)
    best = best_method(summ)
    assert best == summ[0]["method"]
    ranked = [s for s in summ if s["failed_pairs"] == 0]
    assert [s["true_inlier_px"] for s in ranked] == sorted(s["true_inlier_px"] for s in ranked)
    sift = next(s for s in summ if s["method"] == "SIFT")
    assert sift["true_inlier_px"] < tol.FEATURES_BEST_TRUE_PX
    # undistorted frames: the homography model is exact on a plane, reprojection ~ true error
    assert sift["reproj_px"] < tol.FEATURES_BEST_TRUE_PX


def test_choose_pairs():
    assert choose_pairs(10, [1, 3, 20], 3) == [(0, 1), (4, 5), (8, 9), (0, 3), (3, 6), (6, 9)]


def test_features_command(tmp_path, seq):
    root = write_dataset(seq, tmp_path / "ds")
    out = tmp_path / "out"
    rc = recon_main(["features", str(root), "-o", str(out), "--gaps", "1,3", "--pairs-per-gap", "2",
                     "--methods", "SIFT,ORB", "-q"])
    assert rc == 0
    md = (out / "features.md").read_text()
    assert "Best method by true error" in md and "dense SURF" in md
    with open(out / "features.csv") as f:
        table = list(csv.DictReader(f))
    assert {r["method"] for r in table} == {"SIFT", "ORB"}
    best = md.split("Best method by true error: ")[1].split("**")[0]
    assert best == table[0]["method"]
    assert (out / "features.png").stat().st_size > 1000


def test_features_command_user_errors(tmp_path, seq, capsys):
    root = write_dataset(seq, tmp_path / "ds")
    assert recon_main(["features", str(root), "-o", str(tmp_path / "o"), "--methods", "SURF", "-q"]) == 2
    assert "unknown feature method 'SURF'" in capsys.readouterr().err
    assert recon_main(["features", str(root), "-o", str(tmp_path / "o"), "--gaps", "x", "-q"]) == 2
    assert recon_main(["features", str(tmp_path / "missing"), "-o", str(tmp_path / "o"), "-q"]) == 2
