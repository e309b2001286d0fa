"""Scoring reconstructions against ground truth: per-frame depth error and map-to-mesh error (DESIGN.md).

Depth error per frame: RMS of ``z_est - z_gt`` (mm) over pixels where both exist, after the alignment the
method needs, always named: ``"none"`` (metric methods) or ``"scale-per-frame"`` (one least-squares scale
``s = sum(z_est z_gt) / sum(z_est^2)`` per frame, for up-to-scale methods). The percentage is the RMS over
the mean true depth of the same pixels.

Map error: the reconstructed points are aligned to the true mesh by ICP (rigid, or similarity for up-to-scale
maps; nearest neighbours on a dense sample of the mesh surface and from the seen surface back to the map,
trimmed, closed-form Umeyama steps), then

- ``rms_mm``: RMS point-to-surface distance (exact closest points on the triangles, :func:`surface_distance`);
- ``accuracy@t``: fraction of reconstructed points within ``t`` mm of the surface;
- ``completeness@t``: fraction of the *reference* points within ``t`` mm of a reconstructed point; the
  reference is the surface the evaluated frames saw (their ground-truth depth back-projected with the true
  poses, voxel-merged), not the whole organ;
- ``chamfer_mm``: mean reconstruction-to-surface distance + mean reference-to-reconstruction distance;
- ``rms_pct``: ``rms_mm`` over the stated reference depth (the mean ground-truth depth of the evaluated
  pixels).

The only I/O here is :func:`evaluate_run` (reads a dataset through :func:`simgi.dataset.open` and a
``recon run`` output folder).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

#: Thresholds (mm) of accuracy and completeness.
THRESHOLDS_MM = (1.0, 2.0, 5.0)
ALIGNMENTS = ("none", "scale-per-frame")


# ---------------------------------------------------------------------------------------------------------
# depth
# ---------------------------------------------------------------------------------------------------------
def fit_scale(est: np.ndarray, gt: np.ndarray) -> float:
    """Least-squares scale ``s`` minimising ``|s est - gt|``.

    Parameters
    ----------
    est : (n,) float, the estimate (e.g. depth up to scale).
    gt : (n,) float, the truth, same units as the result times ``est``.

    Returns
    -------
    float scale.
    """
    est = np.asarray(est, np.float64)
    den = float(np.sum(est * est))
    return float(np.sum(est * np.asarray(gt, np.float64)) / den) if den > 0 else 1.0


def fit_scale_offset(est: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """Least-squares ``(a, b)`` minimising ``|a est + b - gt|`` (heights known up to scale and offset)."""
    A = np.stack([np.asarray(est, np.float64).ravel(), np.ones(np.size(est))], 1)
    (a, b), *_ = np.linalg.lstsq(A, np.asarray(gt, np.float64).ravel(), rcond=None)
    return float(a), float(b)


#: The far lumen of a frame: true depth above this multiple of the frame's median true depth (the split of the
#: near-light SfS benchmarks' depth error).
FAR_LUMEN_FACTOR = 2.0


def far_lumen_mask(gt: np.ndarray, over: np.ndarray | None = None, factor: float = FAR_LUMEN_FACTOR) -> np.ndarray:
    """Pixels of the far lumen: true depth above ``factor`` x the median true depth of the pixels ``over``.

    Parameters
    ----------
    gt : (h, w) float, mm, true z-depth (0 = none).
    over : (h, w) bool or None, pixels whose median is taken (None: every pixel with a true depth).
    factor : float, multiple of the median.

    Returns
    -------
    (h, w) bool.
    """
    g = np.asarray(gt, np.float64)
    sel = g > 0 if over is None else np.asarray(over, bool)
    return g > factor * np.median(g[sel])


def depth_error(est: np.ndarray, gt: np.ndarray, alignment: str = "none",
                mask: np.ndarray | None = None) -> dict:
    """Depth error of one frame.

    Parameters
    ----------
    est : (h, w) float, mm, estimated z-depth (0 / nan = none).
    gt : (h, w) float, mm, true z-depth (0 / nan = none).
    alignment : ``"none"`` or ``"scale-per-frame"``.
    mask : (h, w) bool or None, further restriction of the scored pixels.

    Returns
    -------
    dict: ``rms_mm``, ``rms_pct`` (of ``mean_gt_mm``), ``mean_abs_mm``, ``bias_mm``, ``mean_gt_mm``,
    ``n_px``, ``coverage`` (scored / true pixels), ``alignment``, ``scale``.
    """
    if alignment not in ALIGNMENTS:
        raise ValueError(f"alignment '{alignment}': expected one of {', '.join(ALIGNMENTS)}")
    e = np.asarray(est, np.float64)
    g = np.asarray(gt, np.float64)
    have_gt = np.isfinite(g) & (g > 0)
    ok = have_gt & np.isfinite(e) & (e > 0)
    if mask is not None:
        ok &= np.asarray(mask, bool)
    n = int(ok.sum())
    if n == 0:
        return {"rms_mm": float("nan"), "rms_pct": float("nan"), "mean_abs_mm": float("nan"),
                "bias_mm": float("nan"), "mean_gt_mm": float("nan"), "n_px": 0, "coverage": 0.0,
                "alignment": alignment, "scale": float("nan")}
    s = fit_scale(e[ok], g[ok]) if alignment == "scale-per-frame" else 1.0
    d = s * e[ok] - g[ok]
    rms = float(np.sqrt(np.mean(d * d)))
    mg = float(g[ok].mean())
    return {"rms_mm": rms, "rms_pct": 100.0 * rms / mg, "mean_abs_mm": float(np.abs(d).mean()),
            "bias_mm": float(d.mean()), "mean_gt_mm": mg, "n_px": n,
            "coverage": n / max(int(have_gt.sum()), 1), "alignment": alignment, "scale": s}


# ---------------------------------------------------------------------------------------------------------
# alignment
# ---------------------------------------------------------------------------------------------------------
def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False) -> np.ndarray:
    """Least-squares rigid or similarity transform ``T`` with ``T @ src ~ dst`` (Umeyama 1991).

    Parameters
    ----------
    src : (n, 3) float, points to move.
    dst : (n, 3) float, the corresponding target points.
    with_scale : bool, estimate a uniform scale too.

    Returns
    -------
    (4, 4) float64 homogeneous transform (scale folded into the rotation block).
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    C = b.T @ a / len(src)
    U, S, Vt = np.linalg.svd(C)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    s = float(np.trace(np.diag(S) @ D) / np.mean(np.sum(a * a, 1))) if with_scale else 1.0
    T = np.eye(4)
    T[:3, :3] = s * R
    T[:3, 3] = md - s * R @ ms
    return T


def transform(points: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to (n, 3) points."""
    return np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]


def surface_sample(mesh: trimesh.Trimesh, spacing_mm: float = 0.25, rng=0, max_points: int = 2_000_000
                   ) -> np.ndarray:
    """Points sampled uniformly on a mesh surface at about ``spacing_mm`` apart.

    Parameters
    ----------
    mesh : trimesh.Trimesh, mm.
    spacing_mm : float, mm, target distance between samples.
    rng : int seed or numpy Generator.
    max_points : int, cap on the sampled points (the vertices come on top).

    Returns
    -------
    (n, 3) float64 points (the mesh vertices included).
    """
    rng = np.random.default_rng(rng)
    n = int(min(max_points, max(1000, mesh.area / spacing_mm ** 2)))
    face = rng.choice(len(mesh.faces), n, p=mesh.area_faces / mesh.area)
    tri = mesh.triangles[face]
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    P = tri[:, 0] + u[:, None] * (tri[:, 1] - tri[:, 0]) + v[:, None] * (tri[:, 2] - tri[:, 0])
    return np.concatenate([P, mesh.vertices])


def surface_distance(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Distance of every point to its exact closest point on a triangle mesh (VTK's cell locator, via pyvista).

    The same distances as ``trimesh.proximity.closest_point`` (to rounding), faster: the locator's search and
    the point-triangle projection run in C++ rather than per point in Python, and the scoring of a validation
    calls this for every map and mesh it scores (bench/compare_scoring_speed.py).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The surface (mm).
    points : (n, 3) float
        Query points (mm).

    Returns
    -------
    (n,) float64
        mm.
    """
    import pyvista as pv

    Q = np.asarray(points, np.float64).reshape(-1, 3)
    if len(Q) == 0:
        return np.zeros(0)
    faces = np.column_stack([np.full(len(mesh.faces), 3), np.asarray(mesh.faces)]).ravel()
    poly = pv.PolyData(np.asarray(mesh.vertices, np.float64), faces)
    _, closest = poly.find_closest_cell(Q, return_closest_point=True)
    return np.linalg.norm(np.asarray(closest, np.float64).reshape(-1, 3) - Q, axis=1)


def surface_tree(points: np.ndarray) -> cKDTree:
    """A KD-tree of ``points`` (n, 3) for nearest-neighbour queries, built with sliding-midpoint splits.

    On points that lie on a surface (a mesh sample, a fused map) scipy's default median splits with compact
    nodes made the queries of a map several times slower (bench/results/scoring_speed.md); the answers are
    the same, only the tree's shape differs.
    """
    return cKDTree(np.asarray(points, np.float64), balanced_tree=False, compact_nodes=False)


#: ICP searches each map point's nearest target point no farther than this times the previous iteration's
#: trimming distance first (:func:`_trimmed_query`; the result is that of an unbounded search).
ICP_SEARCH_BOUND = 1.05


def icp(points: np.ndarray, target: np.ndarray, init: np.ndarray | None = None, with_scale: bool = False,
        iterations: int = 50, trim: float = 0.9, tol_mm: float = 1e-5,
        reference: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Align ``points`` to a dense ``target`` cloud (e.g. :func:`surface_sample` of the true mesh).

    Point-to-point ICP with nearest neighbours (KD-tree), trimmed (the ``trim`` fraction of closest pairs
    is used each iteration), closed-form :func:`umeyama` steps, rigid or similarity. With a ``reference``
    (the part of the target the map should cover) the pairs go both ways: map -> target and
    reference -> map (those within 3x the current map -> target RMS). A similarity fitted to one-way pairs
    can shrink the map onto a patch of the target (every point then has a near neighbour); the
    reference -> map pairs forbid that. ``map_error`` passes the reference only for similarity ICP.

    Parameters
    ----------
    points : (n, 3) float, mm (or model units with ``with_scale``), the cloud to align.
    target : (m, 3) float, mm, the dense target cloud.
    init : (4, 4) float or None, initial transform (None: identity).
    with_scale : bool, similarity (up-to-scale maps) instead of rigid.
    iterations : int, most ICP iterations.
    trim : float in (0, 1], fraction of the closest pairs used each iteration.
    tol_mm : float, mm, stop when the RMS of the used pairs changes less than this.
    reference : (k, 3) float, mm, or None, see above.

    Returns
    -------
    T : (4, 4) float64
        ``T @ points`` ~ target.
    rms : float
        RMS distance of the used map -> target pairs, mm.
    """
    tree = surface_tree(target)
    P = np.asarray(points, np.float64)
    ref = None if reference is None else np.asarray(reference, np.float64)
    T = np.eye(4) if init is None else np.asarray(init, np.float64).copy()
    prev = np.inf

    def trimmed(d):
        return d <= np.quantile(d, trim) if trim < 1 else np.ones(len(d), bool)

    bound = np.inf
    for _ in range(int(iterations)):
        Q = transform(P, T)
        d, j, keep, bound = _trimmed_query(tree, Q, trim, bound)
        rms = float(np.sqrt(np.mean(d[keep] ** 2)))
        src, dst = P[keep], tree.data[j[keep]]
        if ref is not None:
            # the reference may hold surface the map does not (beyond its depth range): only pairs closer
            # than a few times the current map -> target RMS count
            d2, j2 = surface_tree(Q).query(ref)
            k2 = trimmed(d2) & (d2 <= 3.0 * max(rms, 1e-3))
            src, dst = np.concatenate([src, P[j2[k2]]]), np.concatenate([dst, ref[k2]])
        T = umeyama(src, dst, with_scale)
        if abs(prev - rms) < tol_mm:
            break
        prev = rms
    d, _, keep, _ = _trimmed_query(tree, transform(P, T), trim, bound)
    return T, float(np.sqrt(np.mean(d[keep] ** 2)))


def _trimmed_query(tree: cKDTree, Q: np.ndarray, trim: float, bound: float):
    """Nearest target points of ``Q`` (n, 3) and the ``trim`` fraction of closest pairs, searched no farther
    than ``bound`` (mm) where that gives the same answer.

    A map point far from every wall (in the lumen) makes the KD-tree search a large ball, and such points
    are trimmed anyway. Distances up to ``bound`` are exact, the rest come back infinite; when the trimming
    quantile of those is finite it is the exact quantile (every pair it keeps was found), else the query is
    repeated with twice the bound, then without one. So the result is that of the unbounded query.
    Returns ``(d, j, keep, next bound)``, the next bound :data:`ICP_SEARCH_BOUND` x this trimming distance.
    """
    if trim >= 1:  # every pair is kept: nothing to bound
        d, j = tree.query(Q)
        return d, j, np.ones(len(d), bool), np.inf
    for b in ((bound, 2.0 * bound, np.inf) if np.isfinite(bound) else (np.inf,)):
        d, j = tree.query(Q, distance_upper_bound=b)
        with np.errstate(invalid="ignore"):
            q = float(np.quantile(d, trim))
        if np.isfinite(q):
            return d, j, d <= q, ICP_SEARCH_BOUND * q
    raise AssertionError("unreachable: an unbounded query finds every point")


# ---------------------------------------------------------------------------------------------------------
# map
# ---------------------------------------------------------------------------------------------------------
def map_error(points: np.ndarray, mesh: trimesh.Trimesh, reference: np.ndarray, ref_depth_mm: float,
              with_scale: bool = False, init: np.ndarray | None = None, align: bool = True,
              max_points: int = 20000, rng=0) -> dict:
    """Map-to-mesh error after ICP (module docstring).

    Parameters
    ----------
    points : (n, 3) float, mm, the reconstructed map.
    mesh : trimesh.Trimesh, the true surface (world frame, mm).
    reference : (k, 3) float, mm, the true surface the frames saw (for completeness).
    ref_depth_mm : float, reference depth of the percentage (mean true depth of the evaluated pixels).
    with_scale : bool, similarity ICP (up-to-scale maps).
    init : (4, 4) float or None, initial alignment (None: identity).
    align : bool, run ICP (False: score the map where it is).
    max_points : int, random subset of the map used for ICP and exact distances.
    rng : seed or generator of that subset.

    Returns
    -------
    dict with ``rms_mm``, ``rms_pct``, ``mean_mm``, ``median_mm``, ``chamfer_mm``, ``accuracy`` and
    ``completeness`` ({threshold: fraction}), ``alignment`` ({"method", "scale", "T"}), ``n_points``.
    """
    rng = np.random.default_rng(rng)
    P = np.asarray(points, np.float64)
    P = P[np.all(np.isfinite(P), 1)]
    if len(P) == 0:
        raise ValueError("map_error: the map has no points")
    sub = P if len(P) <= max_points else P[rng.choice(len(P), max_points, replace=False)]
    T = np.eye(4) if init is None else np.asarray(init, np.float64)
    ref = np.asarray(reference, np.float64)
    refsub = ref if len(ref) <= max_points else ref[rng.choice(len(ref), max_points, replace=False)]
    method = "none"
    if align:
        target = surface_sample(mesh, 0.25, rng)
        T, _ = icp(sub, target, T, with_scale=with_scale, reference=refsub if with_scale else None)
        method = "icp-similarity" if with_scale else "icp-rigid"
    Q = transform(sub, T)
    dist = surface_distance(mesh, Q)
    d_ref, _ = surface_tree(transform(P, T)).query(refsub)
    rms = float(np.sqrt(np.mean(dist ** 2)))
    scale = float(np.cbrt(np.linalg.det(T[:3, :3])))
    return {
        "rms_mm": rms, "rms_pct": 100.0 * rms / ref_depth_mm, "ref_depth_mm": float(ref_depth_mm),
        "mean_mm": float(dist.mean()), "median_mm": float(np.median(dist)),
        "chamfer_mm": float(dist.mean() + d_ref.mean()),
        "accuracy": {f"{t:g}mm": float(np.mean(dist <= t)) for t in THRESHOLDS_MM},
        "completeness": {f"{t:g}mm": float(np.mean(d_ref <= t)) for t in THRESHOLDS_MM},
        "alignment": {"method": method, "scale": scale, "T": T.tolist()},
        "n_points": int(len(P)), "n_scored": int(len(sub)), "n_reference": int(len(ref)),
    }


# ---------------------------------------------------------------------------------------------------------
# I/O edge: a dataset and a `recon run` folder
# ---------------------------------------------------------------------------------------------------------
def read_depth_png(path: Path) -> np.ndarray:
    """z-depth (mm) from a dataset-encoded 16-bit PNG (``round(z * 100)``, 0 = none)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError(f"{path}: not a 16-bit single-channel depth PNG")
    return img.astype(np.float64) / 100.0


def read_ply_points(path: Path) -> np.ndarray:
    """(n, 3) vertices of a PLY file (points or mesh)."""
    try:
        obj = trimesh.load(str(path), process=False)
    except Exception as e:  # trimesh raises many kinds
        raise ValueError(f"{path}: cannot read PLY ({e})") from None
    return np.asarray(obj.vertices, np.float64)


def read_ply_mesh(path: Path) -> trimesh.Trimesh:
    """A triangle mesh from a PLY file (at least one face)."""
    try:
        obj = trimesh.load(str(path), process=False, force="mesh")
    except Exception as e:  # trimesh raises many kinds
        raise ValueError(f"{path}: cannot read PLY ({e})") from None
    if len(getattr(obj, "faces", ())) == 0:
        raise ValueError(f"{path}: no triangles")
    return obj


def _read_run_meta(run_dir: Path) -> dict:
    """``run.json`` of a run folder, or ``{}`` when there is none (a folder written by another method)."""
    import json

    meta_path = run_dir / "run.json"
    if not meta_path.exists():
        return {}
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{meta_path}: not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{meta_path}: expected a JSON object")
    return meta


def check_same_dataset(meta: dict, ds, run_dir: Path) -> None:
    """Refuse to score a run against a dataset other than the one it was made from (``run.json``'s
    ``dataset_id``: the scene config hash and frame count)."""
    rid = meta.get("dataset_id")
    if not rid:
        return
    mine = ds.manifest.get("config_hash")
    if rid.get("config_hash") and mine and rid["config_hash"] != mine:
        raise ValueError(f"{run_dir / 'run.json'}: the run was made from another dataset ({meta.get('dataset')}, "
                        f"config hash {rid['config_hash'][:12]}...), not {ds.root} (config hash {mine[:12]}...)")


def _frame_of_time(times: np.ndarray, t: float, source: str) -> int:
    k = int(np.argmin(np.abs(times - t)))
    if abs(times[k] - t) > 1e-6 * max(1.0, abs(t)) + 1e-9:
        raise ValueError(f"{source}: time {t!r} s is not the time of any frame of the dataset")
    return k


def read_run_poses(path: Path, ds) -> dict[int, np.ndarray]:
    """Poses of a run's ``poses.txt`` (TUM, camera-to-world), keyed by the frame whose time they carry."""
    from simgi.poses import read_tum

    t, P = read_tum(path)
    times = np.asarray(ds.times, np.float64)
    return {_frame_of_time(times, float(ti), str(path)): Pi for ti, Pi in zip(t, P, strict=True)}


def has_ground_truth(ds) -> bool:
    """Whether a dataset holds the labels scoring needs (true depth and poses)."""
    return bool(ds.manifest.get("ground_truth", True)) and "depth" in ds.frame_kinds


def evaluate_run(dataset_dir: str | Path, run_dir: str | Path, *, max_points: int = 20000,
                 progress: bool = False, depth_alignment: str | None = None, map_scale: str | None = None,
                 metric_path: bool | None = None) -> dict:
    """Score a run folder against its dataset's ground truth.

    The folder is the contract of ``recon run`` and of any other method: ``depth/NNNNNN.png`` (the
    dataset's depth encoding), ``map.ply`` (points, mm, in the frame of ``poses.txt`` when there is one,
    else the world frame), ``mesh.ply`` (a surface in the same frame, scored in the alignment found for
    ``map.ply``), ``poses.txt`` (TUM, camera-to-world, mm, times of the dataset's frames) and
    ``run.json``, each optional. Without ``run.json`` the frames scored are those with a depth map or a
    pose, depth and map are taken as metric and the path as mm, unless the arguments say otherwise.

    Parameters
    ----------
    dataset_dir : str or Path, the dataset (format v1, with ground truth).
    run_dir : str or Path, the run folder.
    max_points : int, map points scored (random subset).
    progress : bool, progress bars and a note while the map is scored.
    depth_alignment : ``"none"`` or ``"scale-per-frame"``, or None (run.json's, else ``"none"``).
    map_scale : ``"metric"`` or ``"up-to-scale"``, or None (run.json's, else metric).
    metric_path : bool or None, poses.txt is in mm (None: run.json's, else True).

    Returns
    -------
    The metrics dict written by ``recon evaluate`` (``depth``, ``path``, ``map`` where their files exist).
    """
    from tqdm import tqdm

    import simgi.dataset

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise ValueError(f"{run_dir}: run folder not found")
    meta = _read_run_meta(run_dir)
    ds = simgi.dataset.open(dataset_dir, verify_checksums=False)
    if not has_ground_truth(ds):
        raise ValueError(f"{dataset_dir}: the dataset has no ground truth (imported frames); there is nothing to "
                        "score against")
    check_same_dataset(meta, ds, run_dir)
    alignment = depth_alignment or meta.get("depth_alignment", "none")
    if alignment not in ALIGNMENTS:
        raise ValueError(f"depth alignment '{alignment}': expected one of {', '.join(ALIGNMENTS)}")
    depth_files = sorted(run_dir.glob("depth/[0-9]*.png"))
    est_poses = read_run_poses(run_dir / "poses.txt", ds) if (run_dir / "poses.txt").exists() else None
    mp = run_dir / "map.ply"
    if not depth_files and est_poses is None and not mp.exists():
        raise ValueError(f"{run_dir}: nothing to score: expected depth/NNNNNN.png, map.ply or poses.txt "
                        "(see docs/format.md, 'Scoring your own method')")
    frames = meta.get("frames")
    if frames is None:
        fs = {int(p.stem) for p in depth_files if p.stem.isdigit()} | set(est_poses or {})
        frames = sorted(fs) if fs else list(ds.indices)
    frames = [int(f) for f in frames]
    bad = [f for f in frames if f not in set(ds.indices)]
    if bad:
        raise ValueError(f"{run_dir}: frame {bad[0]} is not in {dataset_dir}")
    per_frame = []
    for i in tqdm(frames, disable=not progress, desc="depth"):
        p = run_dir / "depth" / f"{int(i):06d}.png"
        if not p.exists():
            continue
        gt = ds.frame(int(i)).depth.astype(np.float64)
        est = read_depth_png(p)
        if est.shape != gt.shape:
            raise ValueError(f"{p}: {est.shape[1]}x{est.shape[0]} px, expected the dataset's "
                            f"{gt.shape[1]}x{gt.shape[0]}")
        e = depth_error(est, gt, alignment)
        e["frame"] = int(i)
        per_frame.append(e)
    out: dict = {"dataset": str(dataset_dir), "run": str(run_dir), "method": meta.get("sfs"),
                 "map_method": meta.get("map"), "depth_alignment": alignment,
                 "oracle_inputs": meta.get("oracle_inputs", [])}
    if per_frame:
        rms = np.array([f["rms_mm"] for f in per_frame])
        pct = np.array([f["rms_pct"] for f in per_frame])
        out["depth"] = {"alignment": alignment, "frames": per_frame,
                        "mean_rms_mm": float(np.nanmean(rms)), "mean_rms_pct": float(np.nanmean(pct)),
                        "median_rms_pct": float(np.nanmedian(pct))}
    path_meta = meta.get("path") or {}
    metric = bool(path_meta.get("metric", True)) if metric_path is None else bool(metric_path)
    gt_poses = {f: ds.frame(f).pose for f in frames}
    init = None
    if est_poses is not None:
        from recon.pose_error import align_poses, path_error

        out["path"] = path_error(est_poses, gt_poses, frames, metric)
        common = [f for f in frames if f in est_poses]
        if common:
            init = align_poses(np.array([est_poses[f] for f in common]), np.array([gt_poses[f] for f in common]),
                               with_scale=not metric)
    if mp.exists():
        if progress:
            print("scoring the map: ICP to the true mesh, then exact distances ...", flush=True)
        from recon.fusion import VoxelMap, backproject

        rays = ds.camera.pixel_rays()
        ref = VoxelMap(0.5)
        depths = []
        map_frames = [int(f) for f in meta.get("map_frames", frames)] or frames
        for i in map_frames:
            fr = ds.frame(int(i))
            d = fr.depth.astype(np.float64)
            depths.append(d[d > 0])
            ref.add(backproject(d, rays, fr.pose, stride=2))
        ref_pts, _, _ = ref.points()
        ref_depth = float(np.concatenate(depths).mean()) if depths else float("nan")
        if map_scale not in (None, "metric", "up-to-scale"):
            raise ValueError(f"map scale '{map_scale}': expected metric or up-to-scale")
        up_to_scale = bool(meta.get("map_up_to_scale", False)) if map_scale is None else map_scale == "up-to-scale"
        if meta.get("map_reference_frame") is not None:
            # mosaic map: reference camera frame in plane units (that camera's height = 1): start ICP from
            # the reference frame's true pose and its true depth on the optical axis
            fr = ds.frame(int(meta["map_reference_frame"]))
            cx, cy = ds.camera.principal_point
            d = fr.depth.astype(np.float64)
            win = d[int(round(cy)) - 2:int(round(cy)) + 3, int(round(cx)) - 2:int(round(cx)) + 3]
            s = float(np.median(win[win > 0])) if (win > 0).any() else float(np.median(d[d > 0]))
            init = fr.pose @ np.diag([s, s, s, 1.0])
        mesh = ds.mesh(int(frames[0]) if frames else None)
        out["map"] = map_error(read_ply_points(mp), mesh, ref_pts, ref_depth, with_scale=up_to_scale, init=init,
                               max_points=max_points)
        out["map"]["up_to_scale"] = up_to_scale
        out["map"]["init"] = ("the estimated path aligned to the true path" if init is not None
                              and meta.get("map_reference_frame") is None else
                              "the mosaic's reference frame" if init is not None else "identity (world frame)")
        mesh_path = run_dir / "mesh.ply"
        if mesh_path.exists():
            # the surface scored in the alignment found for the points, so the two figures compare
            T_map = np.asarray(out["map"]["alignment"]["T"], np.float64)
            theirs = read_ply_mesh(mesh_path)
            surf = surface_sample(theirs, 0.25, 0, max_points)
            out["mesh"] = map_error(surf, mesh, ref_pts, ref_depth, init=T_map, align=False, max_points=max_points)
            out["mesh"]["alignment"]["method"] = "the map's"
            out["mesh"]["n_faces"] = int(len(theirs.faces))
    return out
