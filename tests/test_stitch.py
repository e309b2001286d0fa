"""Algorithm 2 (the stitcher), its ground-truth scoring, and the OpenCV Stitcher peer, on synthetic planes.

The synthetic wall is the plane z = 0 seen from 18-22 mm by a camera with known poses, so every
homography between undistorted frames is known in closed form (tests.synth_plane).
"""

from __future__ import annotations

import copy
import json

import cv2
import numpy as np
import pytest

from recon.cli import main as recon_main
from recon.correspondence import grid_pixels, score_homographies, transfer
from recon.features import detect_and_describe, match_descriptors, ransac_homography
from recon.stitch import StitchParams, compare_on_group, match_frames, opencv_stitch, prepare_frames, stitch
from tests import tolerances as tol
from tests.synth_plane import look_down_pose, render_plane_view, serpentine_sequence, wall_texture, write_dataset

DIST = (-0.30, 0.08, 4e-4, -3e-4, 0.0)


@pytest.fixture(scope="module")
def pinhole():
    """Two serpentine rows of 10 frames, pinhole camera, tilts and height wobble."""
    return serpentine_sequence(20, size=(200, 200), f_px=100.0, row_len=10, step_mm=2.0, rng=21)


@pytest.fixture(scope="module")
def matched(pinhole):
    """Stages 1-3 kept (the loop pairs the stitcher adds are appended to them) and the stitch result; loop
    pairs from half an overlap (the default 0.7 finds none in 20 frames whose candidates found them all)."""
    p = StitchParams(mosaic_max_px=1500, loop_min_overlap=0.5)
    fm0 = match_frames(pinhole.images, p)
    fm = copy.deepcopy(fm0)
    return fm, stitch(pinhole.images, pinhole.K, p, matches=fm), fm0


@pytest.fixture(scope="module")
def stitched(matched):
    return matched[1]


def test_pinhole_sequence_known_answer(pinhole, stitched):
    r = stitched
    assert r.registered == list(range(20)) and not r.unregistered
    sc = score_homographies(r.homographies, pinhole.depths, pinhole.poses, pinhole.K, None, pinhole.size)
    assert sc["pairs"] > 100
    assert sc["rms_px"] < tol.STITCH_SYNTH_RMS_PX
    # the pair maps through the mosaic agree with the closed-form homographies
    g = grid_pixels(pinhole.size, 25)
    for a, b in [(0, 1), (0, 19), (5, 14)]:
        M = np.linalg.inv(r.homographies[b]) @ r.homographies[a]
        H = pinhole.true_homography(a, b)
        inside = np.all((transfer(H, g) >= 0) & (transfer(H, g) < 200), axis=1)
        assert np.sqrt(np.mean(np.sum((transfer(M, g[inside]) - transfer(H, g[inside])) ** 2, 1))) < 0.5
    # the bundle adjustment improved on the chained initialisation
    m = r.metrics
    assert m["transfer_rms_px_final"] < m["transfer_rms_px_initial"]
    assert r.mosaic is not None and r.mosaic.shape[:2] == tuple(m["mosaic_size"][::-1])
    assert (r.mosaic_mask > 0).mean() > 0.5


def test_loop_pairs_are_true_overlaps(pinhole, matched):
    """Loop pairs (guided matching around the adjusted mosaic) join the two serpentine rows, and every
    match they contribute is where the closed-form homography puts it."""
    fm, r, _ = matched
    loop = [q for q in fm.pairs if q.guided]
    assert r.metrics["loop_pairs_added"] == len(loop) > 0
    assert any(abs(q.a - q.b) > 5 for q in loop)  # across the rows, not only sequence neighbours
    for q in loop:
        e = np.linalg.norm(transfer(pinhole.true_homography(q.a, q.b), q.pa) - q.pb, axis=1)
        assert np.median(e) < 1.0 and np.mean(e < 3.0) > 0.9


def test_loop_holdout_rejects_loops_that_do_not_help(pinhole, matched):
    """With the held-out check on and a gain no loop pairs can bring, the mosaic is the one without them."""
    fm0 = matched[2]
    r = stitch(pinhole.images, pinhole.K, StitchParams(blend=False, loop_holdout=True, loop_holdout_gain=0.99,
                                                       loop_min_overlap=0.5), matches=copy.deepcopy(fm0))
    base = stitch(pinhole.images, pinhole.K, StitchParams(blend=False, loop_rounds=0, loop_min_overlap=0.5),
                  matches=copy.deepcopy(fm0))
    assert not r.metrics["loop_pairs_used"] and r.metrics["loop_pairs_added"] == 0
    e0, e1 = r.metrics["loop_holdout_px"]
    assert e1 > 0.01 * e0  # measured, and not 99 % better
    for f in base.registered:
        assert np.allclose(r.homographies[f], base.homographies[f])


def test_plane_poses_recover_relative_geometry(pinhole, stitched):
    """Plane model: relative camera rotations between frames equal the true ones (K is exact)."""
    P = stitched.plane_poses
    for a, b in [(0, 7), (3, 16)]:
        R_true = (np.linalg.inv(pinhole.poses[b]) @ pinhole.poses[a])[:3, :3]
        R_est = P[b][:3, :3] @ P[a][:3, :3].T
        ang = np.degrees(np.arccos(np.clip((np.trace(R_true.T @ R_est) - 1) / 2, -1, 1)))
        assert ang < 0.5


def test_homography_model_also_works(pinhole):
    r = stitch(pinhole.images[:10], pinhole.K, StitchParams(model="homography", blend=False))
    sc = score_homographies(r.homographies, pinhole.depths, pinhole.poses, pinhole.K, None, pinhole.size)
    assert len(r.registered) == 10 and sc["rms_px"] < tol.STITCH_SYNTH_RMS_PX


def test_distorted_frames_undistorted_first():
    s = serpentine_sequence(12, size=(200, 200), f_px=100.0, dist=DIST, row_len=12, step_mm=2.0, rng=22)
    frames, masks, K_new = prepare_frames(s.images, s.K, s.dist, alpha=0.5)
    r = stitch(frames, K_new, StitchParams(blend=False), masks)
    assert len(r.registered) == 12
    sc = score_homographies(r.homographies, s.depths, s.poses, s.K, s.dist, s.size, K_new)
    assert sc["rms_px"] < tol.STITCH_SYNTH_DISTORTED_RMS_PX
    # scoring in the wrong pixel space (ignoring the distortion) must be visibly worse
    wrong = score_homographies(r.homographies, s.depths, s.poses, s.K, None, s.size, K_new)
    assert wrong["rms_px"] > 3 * sc["rms_px"]


def test_blank_and_blurred_frames_are_reported_not_fatal(pinhole):
    imgs = list(pinhole.images[:10])
    imgs.insert(3, np.zeros_like(imgs[0]))  # no texture
    imgs.insert(7, cv2.GaussianBlur(imgs[6], (0, 0), 12))  # heavy blur
    r = stitch(imgs, pinhole.K, StitchParams(blend=True))
    assert 3 in r.unregistered and "features" in r.unregistered[3]
    assert 7 in r.unregistered
    assert set(r.registered) == set(range(12)) - {3, 7}
    assert r.mosaic is not None


def test_all_blank_frames_register_nothing():
    r = stitch([np.zeros((120, 120, 3), np.uint8)] * 3, np.eye(3))
    assert r.registered == [] and len(r.unregistered) == 3


def test_largest_component_is_kept():
    a = serpentine_sequence(8, size=(160, 160), f_px=80.0, row_len=8, step_mm=2.0, rng=31)
    b = serpentine_sequence(4, size=(160, 160), f_px=80.0, row_len=4, step_mm=2.0, rng=32)  # another wall
    r = stitch(a.images + b.images, a.K, StitchParams(blend=False))
    assert r.registered == list(range(8))
    assert [sorted(c) for c in r.components] == [[8, 9, 10, 11]]
    assert all("component" in r.unregistered[i] for i in range(8, 12))


def _similarity_sequence(n: int = 7, size: tuple[int, int] = (200, 200), f: float = 110.0):
    """Translation, yaw and height changes only: cv2.Stitcher's SCANS (similarity) model is exact here."""
    tex = wall_texture((1100, 1100), 3)
    K = np.array([[f, 0, (size[0] - 1) / 2], [0, f, (size[1] - 1) / 2], [0, 0, 1]])
    imgs, deps, poses = [], [], []
    for i in range(n):
        T = look_down_pose(28 + 1.5 * i, 33, 18 + 0.4 * i, yaw=0.04 * i)
        im, d = render_plane_view(tex, 0.06, (0, 0), K, None, T, size)
        imgs.append(im)
        deps.append(d)
        poses.append(T)
    return imgs, deps, np.array(poses), K


def test_peer_homographies_recovered_exactly():
    """The stitcher's registration (R^-1) is accurate where its similarity model is exact, and the
    'composed' maps are where OpenCV's own affine warper puts each frame's pixels."""
    imgs, deps, poses, K = _similarity_sequence()
    pr = opencv_stitch(imgs)
    assert pr.ok and sorted(pr.homographies) == list(range(7))
    sc = score_homographies(pr.homographies, deps, poses, K, None, (200, 200))
    assert sc["rms_px"] < tol.PEER_RECOVERY_PX  # its model is exact here, so it must be accurate
    st = cv2.Stitcher_create(cv2.Stitcher_SCANS)
    assert st.stitch(imgs)[0] == cv2.Stitcher_OK
    cams = st.cameras()
    warper = cv2.PyRotationWarper("affine", float(np.median([c.focal for c in cams])))
    tls = [warper.warpRoi((200, 200), c.K().astype(np.float32), c.R.astype(np.float32))[:2] for c in cams]
    o = np.min(np.array(tls), axis=0)
    g = grid_pixels((200, 200), 40, margin=20)
    for i in (0, 3, 6):
        tl, warped = warper.warp(imgs[i], cams[i].K().astype(np.float32), cams[i].R.astype(np.float32),
                                 cv2.INTER_LINEAR, cv2.BORDER_CONSTANT)
        pi, di = detect_and_describe(imgs[i], "SIFT")
        pw, dw = detect_and_describe(warped, "SIFT")
        m = match_descriptors(di, dw, cv2.NORM_L2, 0.7)
        H, inl = ransac_homography(pi[m[:, 0]], pw[m[:, 1]], 1.0)
        placed = transfer(H, g) + np.array(tl) - o
        assert np.abs(placed - transfer(pr.composed[i], g)).max() < 0.5  # R^-1 alone: off by several px


def test_peer_recovery_at_reduced_registration_resolution():
    """Frames above 0.6 Mpx are registered at workScale() < 1: the recovered maps must account for it."""
    imgs, deps, poses, K = _similarity_sequence(3, (1000, 700), 500.0)
    pr = opencv_stitch(imgs)
    assert pr.ok
    sc = score_homographies(pr.homographies, deps, poses, K, None, (1000, 700), step=40)
    assert sc["rms_px"] < 2 * tol.PEER_RECOVERY_PX  # was ~8 px when the work scale was ignored


def test_ours_not_worse_than_peer(pinhole):
    masks = [np.full(pinhole.images[0].shape[:2], 255, np.uint8)] * 10
    g = compare_on_group(pinhole.images[:10], masks, pinhole.K, pinhole.depths, pinhole.poses, pinhole.K, None,
                         10, StitchParams(blend=False))
    assert g["peer"]["ok"] and g["ours"]["registered"] == 10
    assert g["ours"]["pairs"] == g["peer"]["pairs"] > 20  # scored on the same pairs
    assert g["ours"]["rms_px"] <= g["peer"]["rms_px"]
    assert g["ours"]["rms_px"] < tol.STITCH_SYNTH_RMS_PX


def test_stitch_command(tmp_path):
    s = serpentine_sequence(8, size=(160, 160), f_px=80.0, dist=DIST, row_len=8, step_mm=2.0, rng=41)
    s.images[4] = np.zeros_like(s.images[4])  # a frame that cannot be registered
    root = write_dataset(s, tmp_path / "ds")
    out = tmp_path / "out"
    assert recon_main(["stitch", str(root), "-o", str(out), "--frames", "1:8", "-q"]) == 0
    tr = json.loads((out / "transforms.json").read_text())
    met = json.loads((out / "metrics.json").read_text())
    assert set(tr["frames"]) == {f"{i:06d}" for i in (1, 2, 3, 5, 6, 7)}
    assert "000004" in tr["unregistered"] and "000004" in met["unregistered"]
    assert met["truth"]["rms_px"] < tol.STITCH_SYNTH_DISTORTED_RMS_PX
    mosaic = cv2.imread(str(out / "mosaic.png"))
    assert mosaic.shape[1::-1] == tuple(tr["mosaic_size"])
    # transforms.json reproduces the score: undistorted pixels of frame 1 -> mosaic -> frame 2
    K_new = np.array(tr["K_undistorted"])
    H1, H2 = (np.array(tr["frames"][f"{i:06d}"]["H"]) for i in (1, 2))
    hs = {1: H1, 2: H2}
    sc = score_homographies(hs, [None, s.depths[1], s.depths[2]], s.poses, s.K, s.dist, s.size, K_new)
    assert sc["pairs"] == 1 and sc["rms_px"] < tol.STITCH_SYNTH_DISTORTED_RMS_PX


def test_stitch_command_user_errors(tmp_path, capsys):
    s = serpentine_sequence(3, size=(120, 120), f_px=60.0, rng=42)
    root = write_dataset(s, tmp_path / "ds")
    assert recon_main(["stitch", str(root), "-o", str(tmp_path / "o"), "--frames", "9:12", "-q"]) == 2
    assert "selects no frame" in capsys.readouterr().err
    assert recon_main(["stitch", str(root), "-o", str(tmp_path / "o"), "--alpha", "2", "-q"]) == 2
    assert recon_main(["stitch", str(root), "-o", str(tmp_path / "o"), "--method", "SURF", "-q"]) == 2


def test_matching_does_not_depend_on_what_ran_before(pinhole):
    """FLANN draws from OpenCV's global RNG: a second call in the same process must give the same pairs."""
    p = StitchParams()
    a = match_frames(pinhole.images[:6], p)
    cv2.setRNGSeed(12345)
    cv2.randu(np.zeros(10), 0, 1)  # anything else that draws from it
    b = match_frames(pinhole.images[:6], p)
    assert [(q.a, q.b, q.inliers) for q in a.pairs] == [(q.a, q.b, q.inliers) for q in b.pairs]
    for qa, qb in zip(a.pairs, b.pairs, strict=True):
        assert np.array_equal(qa.pa, qb.pa) and np.array_equal(qa.pb, qb.pb)


def test_exact_descriptor_distances_match_the_difference_path(pinhole, matched):
    """SIFT's integer-valued descriptors take the dot-product path (cached squared norms), which gives the
    same pair matches and guided matches, and so the same mosaic, as the difference path without it."""
    from recon.stitch.match import exact_matches, exact_sq_norms

    fm0 = matched[2]
    assert all(exact_sq_norms(fm0.descs[f]) is not None for f in fm0.descs)
    assert exact_sq_norms(fm0.descs[0] + 0.5) is None  # not integer-valued: no shortcut
    fast = copy.deepcopy(fm0)
    for a, b in [(0, 1), (3, 12)]:
        assert np.array_equal(exact_matches(fast, a, b), match_descriptors(fm0.descs[a], fm0.descs[b], cv2.NORM_L2))
    p = StitchParams(blend=False)
    plain = copy.deepcopy(fm0)
    plain.sq_norms = dict.fromkeys(plain.descs)  # None for every frame: the difference path
    r_fast = stitch(pinhole.images, pinhole.K, p, matches=copy.deepcopy(fm0))
    r_plain = stitch(pinhole.images, pinhole.K, p, matches=plain)
    assert r_fast.registered == r_plain.registered == list(range(20))
    assert [(q.a, q.b, q.inliers) for q in r_fast.pairs] == [(q.a, q.b, q.inliers) for q in r_plain.pairs]
    for f in r_fast.registered:
        assert np.allclose(r_fast.homographies[f], r_plain.homographies[f], rtol=0, atol=1e-9)


def test_pair_matchers_agree_and_unknown_is_rejected(pinhole):
    """``exact`` and ``flann`` pair matching accept the same pairs of a textured sequence; a typo raises."""
    imgs = pinhole.images[:8]
    a = match_frames(imgs, StitchParams(pair_matcher="exact"))
    b = match_frames(imgs, StitchParams(pair_matcher="flann"))
    assert {(q.a, q.b) for q in a.pairs} == {(q.a, q.b) for q in b.pairs}
    with pytest.raises(ValueError, match="pair matcher"):
        match_frames(imgs, StitchParams(pair_matcher="kd"))


def test_normal_equations_equal_the_sparse_jacobian_products(pinhole, matched):
    """The per-pair assembly of J^T W J and J^T W r equals the products of the sparse Jacobian."""
    from recon.stitch.adjust import Problem, initial_parameters

    fm0 = matched[2]
    pairs = fm0.pairs
    comp = sorted({q.a for q in pairs} | {q.b for q in pairs})
    loc = {f: k for k, f in enumerate(comp)}
    P0, ref = initial_parameters(pairs, comp, pinhole.K, "plane", "inliers")
    counts = [len(q.pa) for q in pairs]
    prob = Problem("plane", pinhole.K, len(comp), ref, np.array([loc[q.a] for q in pairs]),
                   np.array([loc[q.b] for q in pairs]), np.repeat(np.arange(len(pairs)), counts),
                   np.concatenate([q.pa for q in pairs]), np.concatenate([q.pb for q in pairs]))
    mask = np.ones(len(prob.pidx), bool)
    mask[::7] = False
    r = prob.residuals(P0, mask).ravel()
    w = np.random.default_rng(0).uniform(0.1, 1.0, len(r))
    J = prob.jacobian(P0, mask)
    # the Jacobian itself against central differences of the residuals, one free parameter at a time
    x0 = P0[prob.free]
    for j in np.linspace(0, len(x0) - 1, 5).astype(int):
        dx = np.zeros_like(x0)
        dx[j] = 1e-6
        fd = (prob.residuals(prob.full(x0 + dx, P0), mask) - prob.residuals(prob.full(x0 - dx, P0), mask)) / 2e-6
        assert np.allclose(J[:, j].toarray().ravel(), fd.ravel(), rtol=1e-3, atol=1e-3 * np.abs(fd).max())
    A0, g0 = (J.T @ J.multiply(w[:, None]).tocsr()).toarray(), J.T @ (w * r)
    for chunk in (16384, 50):  # one block, and chunks smaller than a pair
        A, g = prob.normal_equations(P0, mask, w, r, chunk=chunk)
        assert np.allclose(A, A0, rtol=1e-12, atol=1e-12 * np.abs(A0).max())
        assert np.allclose(g, g0, rtol=1e-12, atol=1e-12 * np.abs(g0).max())


def test_threads_give_the_same_mosaic(pinhole):
    """Features, votes, exact and guided matching on threads: the same pairs, matches and maps as without."""
    imgs = pinhole.images[:10]
    one = stitch(imgs, pinhole.K, StitchParams(blend=False, threads=1))
    two = stitch(imgs, pinhole.K, StitchParams(blend=False, threads=3))
    assert [(q.a, q.b, q.inliers) for q in one.pairs] == [(q.a, q.b, q.inliers) for q in two.pairs]
    for qa, qb in zip(one.pairs, two.pairs, strict=True):
        assert np.array_equal(qa.pa, qb.pa) and np.array_equal(qa.pb, qb.pb)
    assert one.registered == two.registered
    for f in one.registered:
        assert np.array_equal(one.homographies[f], two.homographies[f])
    with pytest.raises(ValueError, match="threads"):
        match_frames(imgs[:3], StitchParams(threads=-1))


def test_blending_feeds_only_each_frames_region(pinhole, stitched):
    """The blender is fed each frame's own region plus the margin its bands reach: the mosaic it gives is
    that of feeding every whole warped frame (computed here with the same seams and OpenCV's blender)."""
    from recon.stitch.blend import blend_mosaic, feed_margin_px, seams
    from recon.stitch.match import valid_mask

    reg = stitched.registered
    imgs = [pinhole.images[f] for f in reg]
    masks = [valid_mask(im) for im in imgs]
    Hs = [stitched.homographies[f] for f in reg]
    W, H = stitched.metrics["mosaic_size"]
    bands = 5
    out, out_mask = blend_mosaic(imgs, masks, Hs, (W, H), bands)
    # the reference: the same seams, every frame fed over its whole warped box
    owner, boxes = seams(imgs, masks, Hs, (W, H))
    bl = cv2.detail_MultiBandBlender(0, bands)
    bl.prepare((0, 0, W, H))
    assert all(b is not None for b in boxes) and set(np.unique(owner)) <= set(range(-1, len(imgs)))
    for k, (x0, y0, x1, y1, T) in enumerate(boxes):
        seam = (owner[y0:y1, x0:x1] == k).astype(np.uint8) * 255
        if seam.any():
            warped = cv2.warpPerspective(imgs[k], T, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REFLECT)
            bl.feed(warped.astype(np.int16), seam, (int(x0), int(y0)))
    ref, ref_mask = bl.blend(None, None)
    ref = np.clip(ref, 0, 255).astype(np.uint8)
    assert np.array_equal(out_mask, ref_mask)
    d = np.abs(out.astype(int) - ref.astype(int))[ref_mask > 0]
    assert np.percentile(d, 99.9) <= tol.BLEND_CROP_P999_GREY and d.mean() < tol.BLEND_CROP_MEAN_GREY
    assert feed_margin_px(5) == 64 and feed_margin_px(0) == 2


def test_vote_subset_and_a_smaller_vote_keep_the_neighbours(pinhole, matched):
    """The default candidate vote (300 of each frame's 1000 descriptors, strided) proposes nearly all the truly
    overlapping pairs (more than half of a frame inside the other, from the true homographies) that the full
    vote does; the loop pairs find the rest (the known-answer test above stitches with this vote)."""
    from recon.stitch.match import candidate_pairs, vote_subset
    from recon.stitch.models import overlap_fraction

    fm0 = matched[2]
    d = fm0.descs[0]
    sub = vote_subset(d, 50)
    assert len(sub) == 50 and np.array_equal(sub[0], d[0]) and np.array_equal(sub[-1], d[-1])
    assert vote_subset(d, 0) is d and vote_subset(d, len(d) + 1) is d
    assert min(len(x) for x in fm0.descs.values()) == 1000  # the cap
    w, h = pinhole.size
    overlapping = {(a, b) for a in range(20) for b in range(a + 1, 20)
                   if overlap_fraction(pinhole.true_homography(a, b)[None], w, h)[0] > 0.5}
    full = candidate_pairs(fm0.descs, fm0.norm, 6)
    part = candidate_pairs(fm0.descs, fm0.norm, 6, vote_features=StitchParams().vote_features)  # 300 of 1000
    assert {(i, i + 1) for i in range(19)} <= part
    assert len(part) <= len(full) + 2
    assert len(overlapping & part) >= tol.VOTE_SUBSET_RECALL * len(overlapping & full)


def test_hom_apply_is_the_projective_map():
    """One homography per point, written out per element: the same points as the matrix products."""
    from recon.stitch.models import hom_apply, pair_residuals

    rng = np.random.default_rng(3)
    G = np.eye(3) + 0.05 * rng.normal(size=(50, 3, 3))
    p = rng.uniform(0, 200, (50, 2))
    q = np.einsum("mij,mj->mi", G, np.column_stack([p, np.ones(50)]))
    assert np.allclose(hom_apply(G, p), q[:, :2] / q[:, 2:3], rtol=1e-12, atol=1e-9)
    Ga, Gb = G[:5], G[5:10]
    pidx = rng.integers(0, 5, 40)
    pi, pj = p[:40], p[10:50]
    r = pair_residuals(Ga, Gb, pidx, pi, pj, np.full(40, 2.0))
    Hab, Hba = Gb @ np.linalg.inv(Ga), Ga @ np.linalg.inv(Gb)
    for m in (0, 17, 39):
        x = Hab[pidx[m]] @ [*pi[m], 1.0]
        y = Hba[pidx[m]] @ [*pj[m], 1.0]
        assert np.allclose(r[m], 2 * np.r_[x[:2] / x[2] - pj[m], y[:2] / y[2] - pi[m]], rtol=1e-10, atol=1e-8)
