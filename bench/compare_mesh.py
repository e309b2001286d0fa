"""The map as a mesh (``OUT/mesh.ply``, :mod:`recon.mesh`) against the map as points (``OUT/map.ply``).

    .venv/bin/python bench/compare_mesh.py --runs DIR,... [--cases naneye:closed:0,...] [--truncs 1,2,4]
        [--min-frames 1,3,5,10] [-o FILE]

Each run folder (``recon run`` / ``recon validate`` output of the case's 100-frame dataset: ``depth/``,
``poses.txt``, ``map.ply``) is scored as ``recon evaluate`` does: the points after ICP from the estimated path
aligned to the true one; then the TSDF mesh of the same depth and path, for each truncation distance (mm) and
each least number of frames that must have seen every voxel of a triangle, is scored in the points'
alignment (``recon.evaluate.map_error`` on its surface sampled every 0.25 mm): RMS and median distance to the
true surface, accuracy (the share of the reconstruction within 2 mm of the truth) and completeness (the share
of the truly seen surface within 2 mm of the reconstruction). Also the time of the fusion into the field.
A comparison, not part of ``make bench``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from md_report import publish  # noqa: E402


def one_case(case: str, run: Path, truncs: list[float], min_frames: list[int]) -> list[dict]:
    """Rows (points first, then each mesh variant) of one run."""
    import tempfile

    import trimesh

    import simgi.dataset
    from recon.evaluate import evaluate_run, map_error, read_depth_png, read_run_poses, surface_sample
    from recon.fusion import VoxelMap, backproject
    from recon.mesh import tsdf_fuse, tsdf_mesh
    from recon.run_config import RunConfig
    from recon.validate.cache import default_cache_dir, ensure_rendered
    from recon.validate.plan import Plan, scene_config

    preset, scene, seed = case.split(":")
    cfg = scene_config(scene, preset, int(seed), Plan(cameras=(preset,), groups=(100,), repeats=1))
    path, _ = ensure_rendered(cfg, 100, default_cache_dir(), quiet=False)
    ds = simgi.dataset.open(path, verify_checksums=False)
    # the points alone (a copy of the run without its mesh, so evaluate_run scores only them)
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("run.json", "poses.txt", "map.ply"):
            (Path(tmp) / name).write_bytes((run / name).read_bytes())
        out = evaluate_run(path, tmp)
    m = out["map"]
    T = np.asarray(m["alignment"]["T"], np.float64)
    rows = [{"case": case, "what": "points (map.ply)", "n": m["n_points"], **_fig(m), "s": float("nan")}]
    poses = read_run_poses(run / "poses.txt", ds)
    frames = [i for i in sorted(poses) if (run / "depth" / f"{i:06d}.png").exists()]
    depths = [read_depth_png(run / "depth" / f"{i:06d}.png") for i in frames]
    rays = ds.camera.pixel_rays()
    ref = VoxelMap(0.5)
    for i in frames:
        fr = ds.frame(i)
        ref.add(backproject(fr.depth.astype(np.float64), rays, fr.pose, stride=2))
    ref_pts = ref.points()[0]
    truth = ds.mesh(frames[0])
    P = np.asarray(trimesh.load(str(run / "map.ply"), process=False).vertices, np.float64)
    max_depth = RunConfig().max_depth_mm
    for trunc in truncs:
        t = time.perf_counter()
        grid = tsdf_fuse(depths, [poses[i] for i in frames], ds.camera.project, rays, P, 0.5, trunc, max_depth)
        secs = time.perf_counter() - t
        for k in min_frames:
            V, F = tsdf_mesh(*grid, min_weight=k)
            if len(F) == 0:
                continue
            surf = surface_sample(trimesh.Trimesh(V, F, process=False), 0.25, 0, 20000)
            e = map_error(surf, truth, ref_pts, m["ref_depth_mm"], init=T, align=False)
            rows.append({"case": case, "what": f"mesh, trunc {trunc:g} mm, seen by >= {k} frames", "n": len(F),
                         **_fig(e), "s": secs})
            print(f"[mesh] {case}: {rows[-1]['what']}: RMS {e['rms_mm']:.3f} mm", file=sys.stderr, flush=True)
    return rows


def _fig(e: dict) -> dict:
    return {"rms_mm": e["rms_mm"], "rms_pct": e["rms_pct"], "median_mm": e["median_mm"],
            "acc": e["accuracy"]["2mm"], "compl": e["completeness"]["2mm"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="naneye:closed:0,naneye:closed:1,naneye:closed:2")
    ap.add_argument("--runs", required=True, help="comma-separated run folders, in the order of --cases")
    ap.add_argument("--truncs", default="1,2,4")
    ap.add_argument("--min-frames", default="1,3,5,10")
    ap.add_argument("-o", "--out", default=None)
    a = ap.parse_args(argv)
    cases, runs = a.cases.split(","), a.runs.split(",")
    if len(cases) != len(runs):
        ap.error(f"--runs: {len(runs)} folders for {len(cases)} cases")
    truncs = [float(x) for x in a.truncs.split(",")]
    mins = [int(x) for x in a.min_frames.split(",")]
    rows = []
    for case, run in zip(cases, runs, strict=True):
        rows += one_case(case, Path(run), truncs, mins)
    cmd = " ".join([".venv/bin/python bench/compare_mesh.py", *(sys.argv[1:] if argv is None else argv)])
    lines = ["# The map as a mesh against the map as points (100 frames, estimated path)", "",
             f"Command: `{cmd}`. Distances to the true surface in the alignment `recon evaluate` finds for the "
             "points; accuracy and completeness at 2 mm; fusion s = the time to fuse the 100 depth maps into the "
             "field (the meshing itself takes under a second).", "",
             "| sequence | map | triangles / points | RMS mm | RMS % | median mm | accuracy | completeness | "
             "fusion s |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = "" if not np.isfinite(r["s"]) else f"{r['s']:.1f}"
        lines.append(f"| {r['case']} | {r['what']} | {r['n']} | {r['rms_mm']:.3f} | {r['rms_pct']:.2f} | "
                     f"{r['median_mm']:.3f} | {r['acc']:.3f} | {r['compl']:.3f} | {s} |")
    return publish(lines, a.out)


if __name__ == "__main__":
    raise SystemExit(main())
