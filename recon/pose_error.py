"""Camera-path error against the true path, as defined by the TUM RGB-D benchmark and evo.

- ATE: RMSE of the camera centres after aligning the estimated path to the true one with Umeyama's
  closed form, as a similarity (``sim3``: for any path, up to scale) and as a rigid motion (``se3``: for a
  metric path, whose scale error then shows); mm and % of the true path length.
- RPE between consecutive frames (``delta = 1``), on the Sim(3)-aligned path: ``E = (Q_i^-1 Q_j)^-1
  (P_i^-1 P_j)``, its translation norm (mm) and rotation angle (deg); RMSE and mean.
- Scale error of a metric path: ``100 (1 / s - 1)`` % with ``s`` the scale of the Sim(3) alignment (how much
  longer the estimated path is than the true one).
- Registered fraction: frames with an estimated pose / frames given.

Only frames with both poses are compared.
"""

from __future__ import annotations

import numpy as np

from recon.evaluate import umeyama

#: A path whose centres spread less than this fraction of the true path length (or of 1 mm) is a point.
DEGENERATE_SPREAD = 1e-9


def path_length(poses: np.ndarray) -> float:
    """Length (mm) of the polyline through the camera centres of (n, 4, 4) poses ``T_wc``."""
    c = np.asarray(poses, np.float64)[:, :3, 3]
    return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0


def align(est: np.ndarray, gt: np.ndarray, with_scale: bool) -> np.ndarray:
    """(4, 4) transform ``S`` (similarity or rigid) with ``S @ c_est ~ c_gt`` for the camera centres.

    Parameters
    ----------
    est : (n, 4, 4) float, estimated ``T_wc``.
    gt : (n, 4, 4) float, true ``T_wc``.
    with_scale : bool, Sim(3) (True) or SE(3).

    Returns
    -------
    (4, 4) float64, the scale folded into the rotation block.
    """
    return umeyama(np.asarray(est)[:, :3, 3], np.asarray(gt)[:, :3, 3], with_scale)


def align_poses(est: np.ndarray, gt: np.ndarray, with_scale: bool) -> np.ndarray:
    """(4, 4) transform ``S`` with ``S @ T_est ~ T_gt`` from whole poses: rotation from the orientations
    (chordal mean of ``R_gt R_est^T``), scale from the Sim(3) fit of the centres, translation from the mean
    centres. Unlike :func:`align` it is well posed for a straight or short path (the roll about a line of
    centres comes from the orientations); it starts the map's ICP.

    Parameters
    ----------
    est : (n, 4, 4) float, estimated ``T_wc``.
    gt : (n, 4, 4) float, true ``T_wc``, mm.
    with_scale : bool, estimate a scale (up-to-scale paths).

    Returns
    -------
    (4, 4) float64, the scale folded into the rotation block.
    """
    est, gt = np.asarray(est, np.float64), np.asarray(gt, np.float64)
    M = np.einsum("nij,nkj->ik", gt[:, :3, :3], est[:, :3, :3])
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    s = 1.0
    if with_scale and len(est) >= 3 and not _is_point(est, gt):
        s = float(np.cbrt(np.linalg.det(align(est, gt, True)[:3, :3])))
    S = np.eye(4)
    S[:3, :3] = s * R
    S[:3, 3] = gt[:, :3, 3].mean(0) - s * R @ est[:, :3, 3].mean(0)
    return S


def apply(S: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Poses moved by a similarity ``S``: centres ``S c``, rotations ``R_S R`` (the scale taken out of R_S)."""
    S = np.asarray(S, np.float64)
    s = float(np.cbrt(np.linalg.det(S[:3, :3])))
    if not s > 0:
        raise ValueError("apply: the alignment has no positive scale")
    R = S[:3, :3] / s
    out = np.array(poses, np.float64, copy=True)
    out[:, :3, :3] = R @ out[:, :3, :3]
    out[:, :3, 3] = out[:, :3, 3] @ S[:3, :3].T + S[:3, 3]
    return out


def _is_point(est: np.ndarray, gt: np.ndarray) -> bool:
    """Whether the estimated centres all lie at one point (no similarity can be fitted)."""
    c = np.asarray(est, np.float64)[:, :3, 3]
    spread = float(np.sqrt(np.mean(np.sum((c - c.mean(0)) ** 2, 1))))
    return spread <= DEGENERATE_SPREAD * max(path_length(gt), 1.0)


def ate(est: np.ndarray, gt: np.ndarray, with_scale: bool = True) -> dict:
    """Absolute trajectory error of the camera centres after alignment.

    Parameters
    ----------
    est : (n, 4, 4) float, estimated ``T_wc`` (any unit for Sim(3), mm for SE(3)).
    gt : (n, 4, 4) float, true ``T_wc``, mm.
    with_scale : bool, Sim(3) alignment (True) or SE(3).

    Returns
    -------
    dict: ``rmse_mm``, ``mean_mm``, ``max_mm``, ``rmse_pct`` (of the true path length), ``scale`` (of the
    alignment), ``T`` ((4, 4) list).
    """
    est, gt = np.asarray(est, np.float64), np.asarray(gt, np.float64)
    if len(est) < 3:
        raise ValueError(f"ATE needs at least 3 poses, got {len(est)}")
    if with_scale and _is_point(est, gt):
        # every estimated centre at one point (e.g. identity poses): the best similarity maps them all to the
        # mean of the true centres
        d = np.linalg.norm(gt[:, :3, 3] - gt[:, :3, 3].mean(0), axis=1)
        rmse, L = float(np.sqrt(np.mean(d * d))), path_length(gt)
        S = np.eye(4)
        S[:3, 3] = gt[:, :3, 3].mean(0)
        return {"rmse_mm": rmse, "mean_mm": float(d.mean()), "max_mm": float(d.max()),
                "rmse_pct": 100.0 * rmse / L if L > 0 else float("nan"), "path_length_mm": L, "scale": 0.0,
                "T": S.tolist(), "note": "the estimated centres do not move: scale 0"}
    S = align(est, gt, with_scale)
    d = np.linalg.norm(apply(S, est)[:, :3, 3] - gt[:, :3, 3], axis=1)
    rmse = float(np.sqrt(np.mean(d * d)))
    L = path_length(gt)
    return {"rmse_mm": rmse, "mean_mm": float(d.mean()), "max_mm": float(d.max()),
            "rmse_pct": 100.0 * rmse / L if L > 0 else float("nan"), "path_length_mm": L,
            "scale": float(np.cbrt(np.linalg.det(S[:3, :3]))), "T": S.tolist()}


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles (deg) of (..., 3, 3) rotation matrices."""
    R = np.asarray(R, np.float64)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    return np.degrees(np.arctan2(np.linalg.norm(w, axis=-1) / 2.0, c))  # stable near 0, unlike arccos


def rpe(est: np.ndarray, gt: np.ndarray, delta: int = 1) -> dict:
    """Relative pose error between frames ``delta`` apart, on the Sim(3)-aligned estimate.

    Parameters
    ----------
    est : (n, 4, 4) float, estimated ``T_wc``.
    gt : (n, 4, 4) float, true ``T_wc``, mm.
    delta : int, frame step.

    Returns
    -------
    dict: ``trans_rmse_mm``, ``trans_mean_mm``, ``rot_rmse_deg``, ``rot_mean_deg``, ``n_pairs``.
    """
    gt = np.asarray(gt, np.float64)
    est = np.asarray(est, np.float64)
    if not _is_point(est, gt):
        est = apply(align(est, gt, True), est)
    if len(est) <= delta:
        raise ValueError(f"RPE with delta {delta} needs more than {delta} poses, got {len(est)}")
    Q = np.linalg.inv(gt[:-delta]) @ gt[delta:]
    P = np.linalg.inv(est[:-delta]) @ est[delta:]
    E = np.linalg.inv(Q) @ P
    t = np.linalg.norm(E[:, :3, 3], axis=1)
    r = rotation_angle_deg(E[:, :3, :3])
    return {"trans_rmse_mm": float(np.sqrt(np.mean(t * t))), "trans_mean_mm": float(t.mean()),
            "rot_rmse_deg": float(np.sqrt(np.mean(r * r))), "rot_mean_deg": float(r.mean()), "n_pairs": int(len(t))}


def path_error(est: dict[int, np.ndarray], gt: dict[int, np.ndarray], frames: list[int], metric: bool) -> dict:
    """Every camera-path figure of an estimated path against the truth (module docstring).

    Parameters
    ----------
    est : dict frame id -> (4, 4) estimated ``T_wc``.
    gt : dict frame id -> (4, 4) true ``T_wc``, mm.
    frames : list of int, the frames given to the estimator (for the registered fraction).
    metric : bool, the estimate claims mm (then SE(3) ATE and the scale error are reported too).

    Returns
    -------
    dict: ``registered`` / ``of`` / ``registered_fraction``; with 3 or more common frames ``ate_sim3``,
    ``rpe`` and, when ``metric``, ``ate_se3`` and ``scale_error_pct``.
    """
    common = [f for f in frames if f in est and f in gt]
    out: dict = {"registered": int(sum(f in est for f in frames)), "of": len(frames),
                 "registered_fraction": (sum(f in est for f in frames) / len(frames)) if frames else 0.0,
                 "compared": len(common), "metric": bool(metric)}
    if len(common) < 3:
        out["note"] = f"fewer than 3 frames with both poses ({len(common)}): no ATE / RPE"
        return out
    E = np.array([est[f] for f in common])
    G = np.array([gt[f] for f in common])
    out["ate_sim3"] = ate(E, G, True)
    out["rpe"] = rpe(E, G)
    if metric:
        out["ate_se3"] = ate(E, G, False)
        s = out["ate_sim3"]["scale"]
        out["scale_error_pct"] = 100.0 * (1.0 / s - 1.0) if s > 0 else float("nan")
    return out
