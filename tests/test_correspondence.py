"""True correspondences from depth + poses, homography scoring, and reading a dataset into arrays (known answers)."""

from __future__ import annotations

import numpy as np
import pytest

from recon.correspondence import (
    Correspondences,
    grid_pixels,
    homography_errors,
    pixels_to_normalized,
    project_points,
    sample_depth,
    score_homographies,
    transfer,
    true_correspondences,
)
from recon.frames import parse_frame_range, read_frames
from tests import tolerances as tol
from tests.synth_plane import serpentine_sequence, write_dataset

NANEYE_DIST = (-0.30, 0.08, 4e-4, -3e-4, 0.0)


@pytest.fixture(scope="module")
def seq():
    return serpentine_sequence(6, size=(160, 140), f_px=80.0, dist=NANEYE_DIST, step_mm=3.0, rng=4)


def _undist(uv, K, dist):
    xy = pixels_to_normalized(uv, K, dist)
    return project_points(np.column_stack([xy, np.ones(len(xy))]), K, None)


def test_plane_correspondences_match_closed_form_homography(seq):
    g = grid_pixels(seq.size, 7)
    for a, b in [(0, 1), (0, 3), (4, 2)]:
        c = true_correspondences(g, seq.depths[a], seq.K, seq.dist, seq.poses[a], seq.poses[b], seq.size,
                                 seq.depths[b], dist_out=None)
        v = c.valid
        assert v.sum() > 50
        H = seq.true_homography(a, b)
        assert np.abs(transfer(H, c.uv_a[v]) - c.uv_b[v]).max() < tol.CORR_PLANE_PX
        # the same correspondences in the raw (distorted) pixel space, undistorted afterwards
        d = true_correspondences(g, seq.depths[a], seq.K, seq.dist, seq.poses[a], seq.poses[b], seq.size,
                                 seq.depths[b])
        w = d.valid
        assert np.abs(d.uv_a - g).max() == 0  # raw space in = raw space out
        ua, ub = _undist(d.uv_a[w], seq.K, seq.dist), _undist(d.uv_b[w], seq.K, seq.dist)
        assert np.abs(transfer(H, ua) - ub).max() < tol.CORR_PLANE_PX


def test_same_frame_is_identity_and_depth_is_carried(seq):
    g = grid_pixels(seq.size, 9)
    c = true_correspondences(g, seq.depths[2], seq.K, seq.dist, seq.poses[2], seq.poses[2], seq.size,
                             seq.depths[2])
    v = c.valid
    assert v.mean() > 0.9
    assert np.abs(c.uv_b[v] - g[v]).max() < 1e-9
    assert np.allclose(c.z_a[v], c.z_b[v])


def test_occluded_points_are_invalid(seq):
    g = grid_pixels(seq.size, 7)
    a, b = 0, 1
    base = true_correspondences(g, seq.depths[a], seq.K, seq.dist, seq.poses[a], seq.poses[b], seq.size,
                                seq.depths[b])
    occl = seq.depths[b].copy()
    occl[:, : seq.size[0] // 2] *= 0.7  # something 30 % closer covers the left half of frame b
    c = true_correspondences(g, seq.depths[a], seq.K, seq.dist, seq.poses[a], seq.poses[b], seq.size, occl)
    left = base.valid & (base.uv_b[:, 0] < seq.size[0] // 2 - 2)
    right = base.valid & (base.uv_b[:, 0] > seq.size[0] // 2 + 2)
    assert left.sum() > 20 and right.sum() > 20
    assert not c.valid[left].any()
    assert c.valid[right].all()


def test_sample_depth_rejects_holes_and_jumps():
    d = np.full((10, 10), 20.0)
    d[2, 2] = 0.0
    d[7, 7] = 30.0
    z = sample_depth(d, np.array([[5.5, 5.5], [2.5, 2.5], [6.5, 6.5], [-1, 3], [9.0, 9.0]]))
    assert z[0] == pytest.approx(20.0)
    assert np.isnan(z[1]) and np.isnan(z[2]) and np.isnan(z[3])
    assert z[4] == pytest.approx(20.0)


def test_homography_errors_known_shift(seq):
    """Mosaic = frame 0; a 1 px shift of frame b's map gives exactly 1 px error, in mm z_b / f."""
    g = grid_pixels(seq.size, 8)
    a, b = 1, 2
    c = true_correspondences(g, seq.depths[a], seq.K, seq.dist, seq.poses[a], seq.poses[b], seq.size,
                             seq.depths[b], dist_out=None)
    c = c.subset(c.valid)
    Ha, Hb = seq.true_homography(a, 0), seq.true_homography(b, 0)
    e0, _ = homography_errors(Ha, Hb, c, seq.K[0, 0])
    assert e0.max() < 1e-6
    T = np.array([[1, 0, 1.0], [0, 1, 0], [0, 0, 1]])
    e1, mm = homography_errors(Ha, Hb @ T, c, seq.K[0, 0])
    assert np.allclose(e1, 1.0, atol=1e-6)
    assert np.allclose(mm, c.z_b / seq.K[0, 0], atol=1e-6)


def test_score_homographies_exact_and_perturbed(seq):
    exact = {i: seq.true_homography(i, 0) for i in range(len(seq.images))}
    s = score_homographies(exact, seq.depths, seq.poses, seq.K, seq.dist, seq.size, step=10)
    assert s["pairs"] >= 10 and s["rms_px"] < 1e-6
    bad = dict(exact)
    bad[3] = exact[3] @ np.array([[1, 0, 0], [0, 1, 2.0], [0, 0, 1]])  # frame 3 off by 2 px
    s2 = score_homographies(bad, seq.depths, seq.poses, seq.K, seq.dist, seq.size, step=10)
    as_b = [t for t in s2["pair_table"] if t[1] == 3]  # error measured in frame 3: exactly the shift
    as_a = [t for t in s2["pair_table"] if t[0] == 3]  # the shift seen through the pair map
    without = [t for t in s2["pair_table"] if 3 not in t[:2]]
    assert as_b and as_a and without
    assert all(abs(t[3] - 2.0) < 1e-6 for t in as_b)
    assert all(1.0 < t[3] < 4.0 for t in as_a)
    assert all(t[3] < 1e-6 for t in without)


def test_correspondences_subset_and_validity():
    c = Correspondences(np.zeros((3, 2)), np.array([[1, 1], [np.nan, 1], [2, 2.0]]), np.ones(3),
                        np.array([1.0, 1.0, np.nan]))
    assert c.valid.tolist() == [True, False, False]
    assert len(c.subset(c.valid).uv_a) == 1


def test_dataset_roundtrip(tmp_path, seq):
    root = write_dataset(seq, tmp_path / "ds")
    s = read_frames(root, "1:4")
    assert s.frames == [1, 2, 3]
    assert np.allclose(s.poses, seq.poses[1:4], atol=1e-8)
    assert np.allclose(s.K, seq.K) and np.allclose(s.dist, seq.dist)
    assert np.abs(s.depths[0] - seq.depths[1]).max() <= 0.005 + 1e-9  # 0.01 mm quantisation
    assert np.abs(s.images[1].astype(int) - seq.images[2].astype(int)).max() <= 1  # 10-bit round trip


def test_user_errors(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        read_frames(tmp_path / "nope")
    (tmp_path / "x").mkdir()
    with pytest.raises(ValueError, match="manifest.json"):
        read_frames(tmp_path / "x")
    with pytest.raises(ValueError, match="A:B"):
        parse_frame_range("a:b", 10)
    with pytest.raises(ValueError, match="selects no frame"):
        parse_frame_range("20:30", 10)
    assert parse_frame_range(":3", 10) == [0, 1, 2] and parse_frame_range("5:", 7) == [5, 6]


def test_homography_floor_is_zero_on_a_plane_and_positive_with_relief(seq):
    from recon.correspondence import homography_floor

    f = homography_floor([0, 1, 2], seq.depths, seq.poses, seq.K, seq.dist, seq.size, step=10)
    assert f["pairs"] == 3 and f["floor_rms_px"] < 1e-6
    bumpy = [d.copy() for d in seq.depths]
    yy, xx = np.mgrid[: seq.size[1], : seq.size[0]]
    bumpy[0] = bumpy[0] * (1 - 0.05 * np.sin(xx / 9.0))  # relief seen by frame 0 only: parallax for pairs (0, b)
    g = homography_floor([0, 1], bumpy, seq.poses, seq.K, seq.dist, seq.size, step=10)
    assert g["floor_rms_px"] > 0.05
