"""Evaluation known answers: depth RMS with and without scale, Umeyama, ICP, map-to-mesh distances."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from recon.evaluate import depth_error, fit_scale_offset, icp, map_error, surface_sample, transform, umeyama
from tests import tolerances as tol


def bumpy_mesh(n=60, size=40.0):
    s = np.linspace(-size / 2, size / 2, n)
    x, y = np.meshgrid(s, s)
    z = 3 * np.sin(x / 5) * np.cos(y / 7) + 0.02 * x * y / 4
    v = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    return trimesh.Trimesh(v, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)]), process=False)


def test_depth_error_known_answers():
    rng = np.random.default_rng(0)
    gt = rng.uniform(10, 30, (20, 20))
    gt[0, 0] = 0  # no ground truth there
    est = 1.1 * gt
    e = depth_error(est, gt, "none")
    g = gt[gt > 0]
    assert e["rms_mm"] == pytest.approx(0.1 * np.sqrt(np.mean(g ** 2)), rel=1e-12)
    assert e["rms_pct"] == pytest.approx(100 * e["rms_mm"] / g.mean(), rel=1e-12)
    assert e["n_px"] == 399 and e["alignment"] == "none"
    s = depth_error(est, gt, "scale-per-frame")
    assert s["rms_mm"] < 1e-12 and s["scale"] == pytest.approx(1 / 1.1)
    est[1, 1] = 0  # no estimate: coverage drops
    assert depth_error(est, gt)["coverage"] == pytest.approx(398 / 399)


def test_fit_scale_offset():
    x = np.linspace(0, 1, 50)
    assert fit_scale_offset(x, 3 * x - 2) == pytest.approx((3.0, -2.0))


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(100, 3))
    T = np.eye(4)
    T[:3, :3] = 2.5 * Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix()
    T[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(umeyama(P, transform(P, T), with_scale=True), T, atol=1e-10)


def test_icp_recovers_a_rigid_offset():
    mesh = bumpy_mesh()
    target = surface_sample(mesh, 0.25, rng=0)
    P = surface_sample(mesh, 1.0, rng=3)
    P = P[np.all(np.abs(P[:, :2]) < 14, 1)]  # a patch inside the mesh
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec([0.03, -0.02, 0.05]).as_matrix()
    T[:3, 3] = [0.8, -0.6, 0.4]
    moved = transform(P, np.linalg.inv(T))
    est, _ = icp(moved, target, trim=1.0, iterations=300, tol_mm=1e-9)
    back = transform(moved, est)
    _, dist, _ = trimesh.proximity.closest_point(mesh, back)
    assert np.sqrt(np.mean(dist ** 2)) < tol.ICP_RMS_MM  # exact point-to-surface after alignment
    assert np.abs(back - P).max() < 0.1  # and the offset itself is undone


def test_bounded_nearest_neighbour_search_gives_the_unbounded_answer():
    """ICP's bounded search (_trimmed_query): the same distances and kept pairs as an unbounded search, for a
    bound below, near and above the trimming distance, with 8 % of the points far inside a tube (a lumen)."""
    from scipy.spatial import cKDTree

    from recon.evaluate import _trimmed_query

    rng = np.random.default_rng(3)
    a = rng.uniform(0, 2 * np.pi, 200_000)
    wall = np.c_[20 * np.cos(a), 20 * np.sin(a), rng.uniform(0, 100, len(a))]  # a tube of radius 20 mm
    tree = cKDTree(wall)
    b = rng.uniform(0, 2 * np.pi, 5000)
    r = np.where(rng.random(5000) < 0.08, rng.uniform(2, 15, 5000), 20 + rng.normal(0, 0.5, 5000))
    Q = np.c_[r * np.cos(b), r * np.sin(b), rng.uniform(0, 100, 5000)]
    d0, j0 = tree.query(Q)
    keep0 = d0 <= np.quantile(d0, 0.9)
    for bound in (0.1, float(np.quantile(d0, 0.9)), 3.0, 50.0, np.inf):
        d, j, keep, nxt = _trimmed_query(tree, Q, 0.9, bound)
        assert np.array_equal(keep, keep0)
        assert np.array_equal(d[keep], d0[keep0]) and np.array_equal(j[keep], j0[keep0])
        assert np.isfinite(nxt)


def test_surface_tree_gives_the_default_trees_answers():
    """The sliding-midpoint tree the scoring uses finds the same nearest points as scipy's default tree, on a
    surface sample (a capsule) queried by points on, near and far from it."""
    from scipy.spatial import cKDTree

    from recon.evaluate import surface_tree

    target = surface_sample(trimesh.creation.capsule(height=60.0, radius=15.0), 0.5, rng=1)
    rng = np.random.default_rng(2)
    Q = np.concatenate([target[rng.choice(len(target), 2000)] + rng.normal(0, 0.3, (2000, 3)),
                        rng.uniform(-40, 40, (2000, 3))])
    d0, j0 = cKDTree(target).query(Q)
    d, j = surface_tree(target).query(Q)
    assert np.array_equal(d, d0) and np.array_equal(j, j0)


def test_map_error_of_a_known_offset():
    """Points 0.3 mm above a plane: RMS 0.3, accuracy 1 at 1 mm, 0 below 0.3 mm thresholds."""
    mesh = trimesh.creation.box(extents=(40, 40, 2))
    mesh.apply_translation([0, 0, -1])  # top face at z = 0
    xy = np.random.default_rng(0).uniform(-15, 15, (2000, 2))
    P = np.column_stack([xy, np.full(2000, 0.3)])
    ref = np.column_stack([xy, np.zeros(2000)])
    m = map_error(P, mesh, ref, ref_depth_mm=20.0, align=False)
    assert m["rms_mm"] == pytest.approx(0.3, abs=1e-9)
    assert m["rms_pct"] == pytest.approx(1.5, abs=1e-7)
    assert m["accuracy"]["1mm"] == 1.0
    assert m["completeness"]["1mm"] == 1.0
    assert m["chamfer_mm"] == pytest.approx(0.6, abs=1e-9)


# ---- the commands, end to end on the exact analytic plane dataset (no Mitsuba) ----------------------------
@pytest.fixture(scope="module")
def plane_dataset(tmp_path_factory):
    from simgi.config import load_scene
    from simgi.dataset import analytic, render_dataset

    out = tmp_path_factory.mktemp("ds") / "plane"
    cfg = load_scene(None, ["seed=7", "name='plane'"])
    sf, rf = analytic.factories()
    render_dataset(cfg, out, frames=4, sequence_factory=sf, renderer_factory=rf, quiet=True)
    return out


def test_run_gt_depth_fusion_then_evaluate(plane_dataset, tmp_path):
    import json

    import cv2

    from recon.cli import main

    out = tmp_path / "run"
    assert main(["run", str(plane_dataset), "-o", str(out), "--sfs", "gt", "--map", "fusion", "--poses", "gt",
                 "-q"]) == 0
    d = cv2.imread(str(out / "depth" / "000002.png"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and (d > 0).any()
    assert main(["evaluate", str(plane_dataset), str(out), "-o", str(tmp_path / "m.json"), "-q"]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["depth"]["alignment"] == "none" and m["depth"]["mean_rms_mm"] < 0.01  # 0.01 mm depth quantum
    assert m["map"]["rms_mm"] < tol.FUSION_EXACT_RMS_MM
    assert m["map"]["completeness"]["1mm"] > 0.99
    # the surface of the same exact depth: on the plane; where every frame saw it by default (4 frames: the
    # default 5 becomes 4), and as complete as the points when one frame suffices
    run = json.loads((out / "run.json").read_text())
    assert run["mesh_faces"] > 0 and run["mesh_min_frames"] == 4
    assert m["mesh"]["rms_mm"] < tol.FUSION_EXACT_RMS_MM
    one = tmp_path / "one"
    assert main(["run", str(plane_dataset), "-o", str(one), "--sfs", "gt", "--poses", "gt", "--mesh-min-frames", "1",
                 "-q"]) == 0
    assert main(["evaluate", str(plane_dataset), str(one), "-o", str(tmp_path / "m1.json"), "-q"]) == 0
    m1 = json.loads((tmp_path / "m1.json").read_text())["mesh"]
    assert m1["rms_mm"] < tol.FUSION_EXACT_RMS_MM
    assert m1["completeness"]["1mm"] > tol.MESH_EXACT_COMPLETENESS > m["mesh"]["completeness"]["1mm"]


def test_a_mesh_is_scored_in_the_points_alignment(plane_dataset, tmp_path):
    """A foreign run's surface moved with its path and points: scored where the points' ICP put it."""
    from recon.evaluate import evaluate_run
    from simgi.dataset import open as open_dataset
    from simgi.dataset.format import ply_bytes

    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("xyz", [10, 25, -40], degrees=True).as_matrix()
    G[:3, 3] = [5.0, 3.0, -9.0]
    run = tmp_path / "theirs"
    _write_foreign_run(plane_dataset, run, G, sigma_mm=0.0)
    truth = open_dataset(plane_dataset).mesh(0)
    (run / "mesh.ply").write_bytes(ply_bytes(truth.vertices @ G[:3, :3].T + G[:3, 3], truth.faces))
    m = evaluate_run(plane_dataset, run)
    assert m["mesh"]["rms_mm"] < tol.FUSION_EXACT_RMS_MM and m["mesh"]["alignment"]["method"] == "the map's"
    shifted = truth.vertices @ G[:3, :3].T + G[:3, 3] + [0.0, 0.0, 1.0]  # 1 mm off along world z
    (run / "mesh.ply").write_bytes(ply_bytes(shifted, truth.faces))
    assert evaluate_run(plane_dataset, run)["mesh"]["rms_mm"] > 0.3


def test_run_rejects_near_light_on_a_mosaic(plane_dataset, tmp_path, capsys):
    from recon.cli import main

    assert main(["run", str(plane_dataset), "-o", str(tmp_path / "x"), "--sfs", "near-light", "--map", "mosaic",
                 "-q"]) == 2
    assert "mosaic" in capsys.readouterr().err


def test_evaluate_names_a_missing_run(plane_dataset, tmp_path, capsys):
    from recon.cli import main

    assert main(["evaluate", str(plane_dataset), str(tmp_path / "nothing"), "-q"]) == 2
    assert "nothing: run folder not found" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["evaluate", str(plane_dataset), str(tmp_path / "empty"), "-q"]) == 2
    assert "nothing to score" in capsys.readouterr().err


def test_featureless_sequence_gives_exit_2_and_says_why(plane_dataset, tmp_path, capsys):
    """The analytic plane has no texture SIFT can match: nothing registers, no map; exit 2, metrics say why."""
    import json

    from recon.cli import main

    out = tmp_path / "run"
    assert main(["run", str(plane_dataset), "-o", str(out), "--sfs", "gt", "--deterministic", "-q"]) == 2
    err = capsys.readouterr().err
    assert "no frame has both depth and a pose" in err and "Traceback" not in err
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["left_out"]) == {f"{i:06d}" for i in range(4)}
    assert all(v.startswith("not registered: ") for v in m["left_out"].values())
    assert m["path"]["registered"] == 0 and "error" in m


# ---- scoring a folder written by another method (the contract in docs/format.md) --------------------------
#: Relative tolerance of the depth RMS of N(0, sigma) noise over ~10^5 pixels (sampling error ~0.3 %).
NOISE_RMS_REL = 0.02
#: Path figures of an exactly transformed true path (TUM text keeps 17 significant digits).
PATH_EXACT = 1e-6


def _write_foreign_run(ds_dir, out, G: np.ndarray, sigma_mm: float, seed: int = 0) -> None:
    """What another group's method would write, with simgi's readers and numpy only: true depth plus noise,
    the true path moved by ``G`` (4x4, rigid or similarity), and the true surface moved by ``G``."""
    import cv2

    from simgi.dataset import open as open_dataset
    from simgi.poses import write_tum

    ds = open_dataset(ds_dir)
    rng = np.random.default_rng(seed)
    (out / "depth").mkdir(parents=True)
    pts, poses = [], []
    s = float(np.cbrt(np.linalg.det(G[:3, :3])))
    for fr in ds:
        z = fr.depth.astype(np.float64)
        noisy = np.where(z > 0, z + rng.normal(0.0, sigma_mm, z.shape), 0.0)
        cv2.imwrite(str(out / "depth" / f"{fr.index:06d}.png"), np.rint(noisy * 100).astype(np.uint16))
        P = fr.points_world()
        pts.append(P[np.isfinite(P).all(-1)].reshape(-1, 3)[::7])
        T = fr.pose.copy()
        T[:3, :3] = (G[:3, :3] / s) @ T[:3, :3]
        T[:3, 3] = G[:3, :3] @ T[:3, 3] + G[:3, 3]
        poses.append(T)
    write_tum(out / "poses.txt", ds.times, np.array(poses))
    X = np.concatenate(pts) @ G[:3, :3].T + G[:3, 3]
    trimesh.PointCloud(X).export(str(out / "map.ply"))


def test_a_foreign_methods_folder_gets_the_known_scores(plane_dataset, tmp_path):
    from recon.evaluate import evaluate_run

    G = np.eye(4)
    G[:3, :3] = Rotation.from_euler("xyz", [20, -35, 50], degrees=True).as_matrix()
    G[:3, 3] = [40.0, -7.0, 12.0]  # the method's own world frame: a rigid motion away from ours
    run = tmp_path / "theirs"
    _write_foreign_run(plane_dataset, run, G, sigma_mm=0.5)
    m = evaluate_run(plane_dataset, run)
    assert m["depth"]["alignment"] == "none" and len(m["depth"]["frames"]) == 4
    assert m["depth"]["mean_rms_mm"] == pytest.approx(0.5, rel=NOISE_RMS_REL)
    p = m["path"]
    assert p["registered"] == 4 and p["ate_se3"]["rmse_mm"] < PATH_EXACT and abs(p["scale_error_pct"]) < PATH_EXACT
    assert m["map"]["rms_mm"] < tol.FUSION_EXACT_RMS_MM and "estimated path" in m["map"]["init"]


def test_a_foreign_path_ten_percent_long_has_a_ten_percent_scale_error(plane_dataset, tmp_path):
    from recon.cli import main
    from recon.evaluate import evaluate_run

    G = np.diag([1.1, 1.1, 1.1, 1.0])
    run = tmp_path / "long"
    _write_foreign_run(plane_dataset, run, G, sigma_mm=0.0)
    (run / "map.ply").unlink()
    m = evaluate_run(plane_dataset, run)
    assert m["path"]["ate_sim3"]["rmse_mm"] < PATH_EXACT
    assert m["path"]["scale_error_pct"] == pytest.approx(10.0, abs=PATH_EXACT)
    assert main(["evaluate", str(plane_dataset), str(run), "-o", str(tmp_path / "s.json"), "-q"]) == 0
    assert not (run / "metrics.json").exists()  # nothing written into the run folder unless asked


def test_evaluate_refuses_a_run_from_another_dataset(plane_dataset, tmp_path, capsys):
    import json

    from recon.cli import main

    run = tmp_path / "run"
    assert main(["run", str(plane_dataset), "-o", str(run), "--sfs", "gt", "--poses", "gt", "-q"]) == 0
    meta = json.loads((run / "run.json").read_text())
    meta["dataset_id"]["config_hash"] = "0" * 64
    (run / "run.json").write_text(json.dumps(meta))
    assert main(["evaluate", str(plane_dataset), str(run), "-q"]) == 2
    assert "made from another dataset" in capsys.readouterr().err


def test_evaluate_of_an_empty_run_json_says_there_is_nothing_to_score(plane_dataset, tmp_path, capsys):
    from recon.cli import main

    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    assert main(["evaluate", str(plane_dataset), str(run), "-q"]) == 2
    assert "nothing to score" in capsys.readouterr().err
    assert sorted(p.name for p in run.iterdir()) == ["run.json"]  # nothing written there


def test_evaluate_says_what_it_does_while_it_scores_the_map(plane_dataset, tmp_path, capsys):
    from recon.cli import main

    run = tmp_path / "run"
    assert main(["run", str(plane_dataset), "-o", str(run), "--sfs", "gt", "--poses", "gt", "-q"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(plane_dataset), str(run)]) == 0
    out = capsys.readouterr().out
    assert "scoring the map: ICP to the true mesh" in out and "map (icp-rigid)" in out
    assert "oracle inputs: true poses, true depth" in out


def test_run_options_of_near_light_photometry_reach_the_config():
    """``--no-noise-model`` and ``--depth-bound`` arrive in the RunConfig that ``recon run`` reconstructs with."""
    import argparse

    from recon.commands.run import add_arguments, config_from_args

    p = argparse.ArgumentParser()
    add_arguments(p)
    default = config_from_args(p.parse_args(["ds", "-o", "out"]), 10)
    assert default.noise_model and default.depth_bound is None
    cfg = config_from_args(p.parse_args(["ds", "-o", "out", "--no-noise-model", "--depth-bound", "1.5"]), 10)
    assert not cfg.noise_model and cfg.depth_bound == 1.5


def test_surface_distance_is_trimeshs_exact_closest_point_distance():
    """The scoring's point-to-surface distance (VTK's cell locator) equals trimesh's exact closest-point
    distance, for points inside, outside and on a sphere mesh and far from it."""
    from recon.evaluate import surface_distance

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    rng = np.random.default_rng(4)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = d * rng.uniform(0.0, 30.0, (3000, 1))
    _, want, _ = trimesh.proximity.closest_point(mesh, P)
    got = surface_distance(mesh, P)
    assert got.shape == (3000,) and np.allclose(got, want, rtol=0, atol=tol.SURFACE_DISTANCE_MM)
    assert surface_distance(mesh, np.zeros((0, 3))).shape == (0,)
