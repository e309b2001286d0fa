"""Camera-path error (recon.pose_error): known answers on constructed paths, and agreement with evo (the
TUM / evo reference implementation, GPL, dev extra only) to 1e-6."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from recon import pose_error as pe

#: recon.pose_error against evo (same definitions, same closed-form alignment).
EVO_ATOL = 1e-6


def _path(n: int = 40, seed: int = 0) -> np.ndarray:
    """A capsule-like path: smooth translation along x (1 mm per frame) with a slow rotation."""
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, 3] = np.stack([np.arange(n) * 1.0, np.sin(np.arange(n) / 5.0), 0.1 * np.arange(n)], 1)
    T[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.02, (n, 3)), 0)).as_matrix()
    return T


def _similarity(s: float, seed: int = 1) -> np.ndarray:
    S = np.eye(4)
    S[:3, :3] = s * Rotation.random(random_state=seed).as_matrix()
    S[:3, 3] = [10.0, -5.0, 3.0]
    return S


def test_a_similar_path_has_zero_sim3_error_and_the_right_scale_error():
    gt = _path()
    est = pe.apply(_similarity(0.5), gt)  # the same path, half as long, elsewhere
    m = pe.path_error(dict(enumerate(est)), dict(enumerate(gt)), list(range(len(gt))), metric=True)
    assert m["registered_fraction"] == 1.0
    assert m["ate_sim3"]["rmse_mm"] < 1e-9 and m["rpe"]["rot_rmse_deg"] < 1e-6
    assert m["scale_error_pct"] == pytest.approx(-50.0, abs=1e-9)  # estimated path 50 % shorter
    assert m["ate_se3"]["rmse_mm"] > 1.0  # a rigid alignment cannot hide the scale


def test_known_offset_and_drift():
    gt = _path()
    est = gt.copy()
    est[::2, :3, 3] += [0.0, 0.3, 0.0]  # alternate frames off by 0.3 mm: RPE 0.3 mm between every pair
    r = pe.rpe(est, gt)
    assert r["trans_rmse_mm"] == pytest.approx(0.3, rel=0.05)
    drift = gt.copy()
    drift[:, :3, 3] += np.arange(len(gt))[:, None] * np.array([0.0, 0.0, 0.01])  # 0.01 mm per frame
    a = pe.ate(drift, gt, with_scale=False)
    assert 0.0 < a["rmse_mm"] < 0.01 * len(gt)
    assert a["rmse_pct"] == pytest.approx(100 * a["rmse_mm"] / pe.path_length(gt))


def test_registered_fraction_and_too_few_frames():
    gt = _path(10)
    m = pe.path_error({0: gt[0], 3: gt[3]}, dict(enumerate(gt)), list(range(10)), metric=True)
    assert m["registered"] == 2 and m["registered_fraction"] == 0.2 and "ate_sim3" not in m and "note" in m


def test_identity_poses_give_the_spread_of_the_true_path():
    gt = _path()
    est = np.tile(np.eye(4), (len(gt), 1, 1))
    a = pe.ate(est, gt, with_scale=True)
    c = gt[:, :3, 3]
    assert a["scale"] == 0.0 and a["rmse_mm"] == pytest.approx(np.sqrt(np.mean(np.sum((c - c.mean(0)) ** 2, 1))))
    assert np.isfinite(pe.rpe(est, gt)["trans_rmse_mm"])


def evo_figures(est: np.ndarray, gt: np.ndarray) -> dict:
    """ATE (Sim(3) and SE(3)) and RPE (delta 1 frame, Sim(3)-aligned) computed by evo."""
    evo_traj = pytest.importorskip("evo.core.trajectory")
    from evo.core import metrics

    t = np.arange(len(gt), dtype=float)
    ref = evo_traj.PoseTrajectory3D(poses_se3=list(gt), timestamps=t)
    out = {}
    for name, scale in (("sim3", True), ("se3", False)):
        e = copy.deepcopy(evo_traj.PoseTrajectory3D(poses_se3=list(est), timestamps=t))
        e.align(ref, correct_scale=scale)
        ape = metrics.APE(metrics.PoseRelation.translation_part)
        ape.process_data((ref, e))
        out[f"ate_{name}"] = ape.get_statistic(metrics.StatisticsType.rmse)
        if scale:
            for rel, key in ((metrics.PoseRelation.translation_part, "rpe_mm"),
                             (metrics.PoseRelation.rotation_angle_deg, "rpe_deg")):
                r = metrics.RPE(rel, delta=1, delta_unit=metrics.Unit.frames, all_pairs=False)
                r.process_data((ref, e))
                out[key] = r.get_statistic(metrics.StatisticsType.rmse)
    return out


def assert_matches_evo(est: np.ndarray, gt: np.ndarray) -> None:
    """recon.pose_error's ATE / RPE of ``est`` against ``gt`` equal evo's within EVO_ATOL."""
    ref = evo_figures(est, gt)
    assert pe.ate(est, gt, True)["rmse_mm"] == pytest.approx(ref["ate_sim3"], abs=EVO_ATOL)
    assert pe.ate(est, gt, False)["rmse_mm"] == pytest.approx(ref["ate_se3"], abs=EVO_ATOL)
    r = pe.rpe(est, gt)
    assert r["trans_rmse_mm"] == pytest.approx(ref["rpe_mm"], abs=EVO_ATOL)
    assert r["rot_rmse_deg"] == pytest.approx(ref["rpe_deg"], abs=EVO_ATOL)


def test_matches_evo_on_a_noisy_similar_path():
    gt = _path(50, seed=3)
    rng = np.random.default_rng(4)
    est = pe.apply(_similarity(0.8, seed=5), gt)
    est[:, :3, 3] += rng.normal(0, 0.05, (len(gt), 3))
    est[:, :3, :3] = est[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.01, (len(gt), 3))).as_matrix()
    assert_matches_evo(est, gt)


def test_align_poses_recovers_the_roll_of_a_straight_path():
    """Centres on a line leave the roll about it free for Umeyama; the orientations fix it."""
    gt = _path(20)
    gt[:, :3, 3] = np.arange(20)[:, None] * np.array([1.0, 0.0, 0.0])  # a straight path
    G = _similarity(1.0, seed=7)
    est = pe.apply(np.linalg.inv(G), gt)
    S = pe.align_poses(est, gt, with_scale=False)
    assert np.allclose(S, G, atol=1e-9)
    S2 = pe.align_poses(pe.apply(_similarity(0.25, seed=2), gt), gt, with_scale=True)
    assert np.allclose(pe.apply(S2, pe.apply(_similarity(0.25, seed=2), gt)), gt, atol=1e-9)
