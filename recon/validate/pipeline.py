"""One reconstruction of a group of frames, scored against ground truth (the unit of every experiment).

The reconstruction is :func:`recon.pipeline.reconstruct` (the code path of ``recon run``) with a
:class:`recon.pipeline.RunConfig`; the score is :func:`recon.evaluate.evaluate_run` (the code path of
``recon evaluate``). Map routes:

- ``mosaic`` (the seed paper's pipeline): stitch -> Tsai-Shah on the mosaic -> height map, up to scale,
  scored after a similarity ICP (``icp-similarity``); its per-frame depth is Tsai-Shah, one scale per frame.
- ``fusion``: near-light SfS per frame, fused along the camera path: the estimated path (the headline) or
  the true one (``poses="gt"``, an oracle row); metric, scored after a rigid ICP started from the path's
  alignment to the true path.
- ``none`` (label ``depth``): per-frame depth only.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from recon.pipeline import RunConfig, check_config, reconstruct


def reconstruct_and_score(ds_dir: str | Path, frames: list[int], cfg: RunConfig, out: str | Path,
                          quiet: bool = True, max_points: int = 20000) -> dict:
    """Reconstruct ``frames`` of a dataset with ``cfg`` into ``out`` and score it.

    Parameters
    ----------
    ds_dir : str or Path, dataset folder (format v1).
    frames : list of int, consecutive frame numbers (the group).
    cfg : RunConfig (its ``frames`` and ``quiet`` are replaced by the arguments).
    out : str or Path, output folder (``recon run`` layout).
    quiet : bool, no progress bars.
    max_points : int, map points scored (random subset, as ``recon evaluate --max-points``).

    Returns
    -------
    dict: ``label``, ``depth_rms_mm`` / ``depth_rms_pct`` (mean over frames, alignment ``depth_alignment``),
    ``map_rms_mm`` / ``map_rms_pct`` (of ``map_ref_depth_mm``, after ``map_alignment``; NaN without a
    map), ``registered`` / ``of`` (mosaic route: frames stitched; fusion: frames with an estimated pose),
    ``path`` (camera-path figures when estimated), ``seconds``, and ``error`` (why nothing was built, or None).
    """
    from recon.evaluate import evaluate_run

    frames = [int(f) for f in frames]
    if not frames:
        raise ValueError("reconstruct_and_score: empty group of frames")
    cfg = dataclasses.replace(cfg, frames=tuple(frames), quiet=quiet)
    check_config(cfg)
    ds_dir, out = Path(ds_dir), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    fail, res = None, None
    try:
        res = reconstruct(ds_dir, cfg, out)
    except ValueError as e:  # e.g. the frames could not be stitched: a result, not a crash
        fail = str(e)
    t_rec = time.perf_counter() - t0
    nan = float("nan")
    r: dict = {"label": cfg.label(), "config": dataclasses.asdict(cfg), "frames": [frames[0], frames[-1] + 1],
               "n_frames": len(frames), "depth_rms_mm": nan, "depth_rms_pct": nan, "depth_alignment": None,
               "map_rms_mm": nan, "map_rms_pct": nan, "map_ref_depth_mm": nan, "map_alignment": None,
               "map_points": 0, "registered": None, "of": len(frames), "error": fail,
               "poses": cfg.poses, "oracle": cfg.poses == "gt" or cfg.sfs == "gt"}
    r["config"]["frames"] = None
    if fail is None:
        m = evaluate_run(ds_dir, out, max_points=max_points)
        d = m.get("depth")
        if d:
            r.update(depth_rms_mm=d["mean_rms_mm"], depth_rms_pct=d["mean_rms_pct"], depth_alignment=d["alignment"],
                     depth_frames_rms_pct=[f["rms_pct"] for f in d["frames"]])
        mp = m.get("map")
        if mp:
            r.update(map_rms_mm=mp["rms_mm"], map_rms_pct=mp["rms_pct"], map_ref_depth_mm=mp["ref_depth_mm"],
                     map_alignment=mp["alignment"]["method"], map_scale=mp["alignment"]["scale"],
                     map_points=mp["n_points"], map_accuracy_2mm=mp["accuracy"]["2mm"],
                     map_completeness_2mm=mp["completeness"]["2mm"], map_chamfer_mm=mp["chamfer_mm"],
                     map_T=mp["alignment"]["T"])
        me = m.get("mesh")
        if me:
            r.update(mesh_rms_mm=me["rms_mm"], mesh_rms_pct=me["rms_pct"], mesh_faces=me["n_faces"],
                     mesh_accuracy_2mm=me["accuracy"]["2mm"], mesh_completeness_2mm=me["completeness"]["2mm"])
        if "mosaic" in res.meta:
            r["registered"] = int(res.meta["mosaic"]["registered"])
        path = res.meta.get("path", {})
        if path.get("source") == "estimate":
            r["registered"] = int(path.get("registered", 0))
        pe = m.get("path")
        if pe and path.get("source") != "gt":
            r["path"] = _path_figures(pe, path)
        r["left_out"] = len(res.left_out)
        r["timings"] = res.meta.get("timings")
    r["seconds"] = {"reconstruct": t_rec, "total": time.perf_counter() - t0}
    return r


def _path_figures(pe: dict, meta: dict) -> dict:
    """The camera-path figures of a record (flat, for tables)."""
    out = {"registered": pe.get("registered"), "of": pe.get("of"),
           "registered_pct": 100.0 * float(pe.get("registered_fraction", 0.0)),
           "scale": meta.get("scale"), "scale_spread": (meta.get("scale_fit") or {}).get("log_mad")}
    if "ate_sim3" in pe:
        out.update(ate_sim3_mm=pe["ate_sim3"]["rmse_mm"], ate_sim3_pct=pe["ate_sim3"]["rmse_pct"],
                   path_length_mm=pe["ate_sim3"]["path_length_mm"], rpe_mm=pe["rpe"]["trans_rmse_mm"],
                   rpe_deg=pe["rpe"]["rot_rmse_deg"])
    if "ate_se3" in pe:
        out.update(ate_se3_mm=pe["ate_se3"]["rmse_mm"], ate_se3_pct=pe["ate_se3"]["rmse_pct"],
                   scale_error_pct=pe["scale_error_pct"])
    return out
