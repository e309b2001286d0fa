"""Structure from motion: the former options against the defaults, stage by stage, on the same frames.

    .venv/bin/python bench/compare_sfm_speed.py [--presets naneye,voyager,potensic] [--frames 50] [--scene closed]

For each preset: the first ``--frames`` frames of the validation's sequence (seed 0, preview, 16 spp, cached in
``bench/_work/cache``), preprocessed as ``recon run`` does (``recon.pipeline.preprocess``), then
``recon.sfm.estimate_path`` once with the former options (SIFT from the upsampled first octave at full
resolution, initial pair from 4 deg and 100 inliers) and once with the defaults, deterministic (one thread, as
``recon validate`` runs it), in one process. Reported: seconds of feature extraction, matching and mapping
(timed around the pycolmap calls), registered frames, triangulated points, and the ATE after Sim(3) against
the true camera centres (``recon.pose_error.path_error``). A comparison, not part of ``make bench`` (its
name does not start with ``bench_``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402  (before pycolmap: the other order crashes pycolmap 4.2 here)

from simgi.io import atomic_write_text  # noqa: E402

#: The options before this comparison (same fields, former values).
FORMER = {"init_min_tri_angle_deg": 4.0, "init_min_inliers": 100, "max_image_size": 0, "first_octave": -1}
#: The pycolmap calls timed as stages.
STAGES = {"extract_features": "extraction", "match_exhaustive": "matching", "match_image_pairs": "matching",
          "incremental_mapping": "mapping"}


def frames_of(preset: str, scene: str, n: int):
    """The preprocessed frames, masks, calibration and true poses of the first ``n`` frames."""
    import simgi.dataset
    from recon.pipeline import RunConfig, preprocess
    from recon.validate.cache import ensure_rendered
    from recon.validate.plan import Plan, scene_config

    plan = Plan(cameras=(preset,), groups=(100,), repeats=1)
    path, _ = ensure_rendered(scene_config(scene, preset, 0, plan), 100, REPO / "bench" / "_work" / "cache",
                              quiet=False)
    ds = simgi.dataset.open(path, verify_checksums=False)
    cfg = RunConfig()
    field = ds.vignetting.astype(np.float64)
    imgs, masks = [], []
    for i in range(n):
        _, m, im = preprocess(ds.frame(i).rgb_codes, ds.camera, field, cfg)
        imgs.append(im)
        masks.append(m)
    return imgs, masks, ds.camera.K_array, ds.camera.dist_array, {i: ds.frame(i).pose for i in range(n)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="naneye,voyager,potensic")
    ap.add_argument("--scene", default="closed", choices=("closed", "open"))
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--note", default="", help="a line for the report's end (e.g. what else ran on the machine)")
    ap.add_argument("-o", "--out", default=str(REPO / "bench" / "results" / "sfm_speed.md"))
    a = ap.parse_args(argv)
    import datetime as dt
    import os

    import pycolmap

    import recon.sfm as sfm
    from recon.pose_error import path_error

    stage: dict[str, float] = {}
    for name in STAGES:
        f = getattr(pycolmap, name)

        def timed(*args, _f=f, _n=name, **kw):
            t = time.perf_counter()
            try:
                return _f(*args, **kw)
            finally:
                stage[STAGES[_n]] = stage.get(STAGES[_n], 0.0) + time.perf_counter() - t
        setattr(pycolmap, name, timed)
    rows = []
    for preset in a.presets.split(","):
        imgs, masks, K, dist, gt = frames_of(preset, a.scene, a.frames)
        ids = list(range(a.frames))
        for label, over in (("former", FORMER), ("default", {})):
            stage.clear()
            opts = dataclasses.replace(sfm.SfmOptions(deterministic=True), **over)
            t0 = time.perf_counter()
            res = sfm.estimate_path(imgs, masks, K, dist, ids, REPO / "bench" / "_work" / "sfm_speed", opts)
            total = time.perf_counter() - t0
            pe = path_error(res.poses, gt, ids, False) if len(res.poses) >= 3 else {}
            ate = (pe.get("ate_sim3") or {}).get("rmse_pct", float("nan"))
            rows.append((preset, label, total, stage.get("extraction", 0.0), stage.get("matching", 0.0),
                         stage.get("mapping", 0.0), len(res.poses), len(res.points), ate))
            print(f"[sfm_speed] {preset} {label}: {total:.1f} s, {len(res.poses)}/{a.frames} registered, "
                  f"ATE {ate:.3f} %", flush=True)
    lines = [f"# Structure from motion: former options vs defaults ({dt.date.today().isoformat()}, "
             f"{os.cpu_count()} cores)", "",
             f"`.venv/bin/python bench/compare_sfm_speed.py --presets {a.presets} --scene {a.scene} "
             f"--frames {a.frames}`: `recon.sfm.estimate_path` on the first {a.frames} preprocessed frames of the "
             f"validation's {'closed stomach' if a.scene == 'closed' else 'open patch'} (seed 0, preview, 16 spp), "
             "deterministic (one thread), former options (SIFT from the upsampled octave -1 at full resolution, "
             "initial pair from 4 deg / 100 inliers, relaxed by COLMAP when none passes) against the defaults "
             "(features at most 720 px, octave 0 above 500 px, initial pair from 2 deg / 50 inliers), one process. "
             "ATE after Sim(3), % of the true path length.", "",
             "| preset | options | total s | extraction s | matching s | mapping s | registered | points | "
             "ATE Sim(3) % | time vs former |", "|---|---|---|---|---|---|---|---|---|---|"]
    for k, r in enumerate(rows):
        base = rows[k - 1][2] if r[1] == "default" else r[2]
        lines.append(f"| {r[0]} | {r[1]} | {r[2]:.1f} | {r[3]:.1f} | {r[4]:.1f} | {r[5]:.1f} | {r[6]}/{a.frames} | "
                     f"{r[7]} | {r[8]:.3f} | {r[2] / base:.2f}x |")
    if a.note:
        lines += ["", a.note]
    atomic_write_text(Path(a.out), "\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
