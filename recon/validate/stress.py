"""Peristalsis stress test: reconstruction error against the contraction amplitude.

The closed stomach (``scenes/stomach.toml``) is rendered once static (``peristalsis.enabled = false``) and
once per amplitude of the sweep (``peristalsis.enabled = true``, ``peristalsis.amplitude = a``), same seed,
camera and frames. On each sequence:

- near-light SfS + fusion along the estimated camera path (structure from motion, deterministic): how much
  of the path and the map survives a moving wall (rigid SfM assumes a static scene);
- near-light SfS + fusion with the true poses (an oracle row): the map is scored against the true mesh *at the group's
  first frame* (the deformed mesh; frames later in the group saw the wall elsewhere), after a rigid ICP,
  and the per-frame depth against each frame's own true depth (no alignment);
- Tsai-Shah per-frame depth (one scale per frame);
- the stitcher (:func:`recon.stitch.stitch`, registration only, on the undistorted frames exactly as
  ``recon stitch`` prepares them): the share of frames it still registers;
- the share of frames still usable in fusion: frames whose own points (near-light depth, true pose, the
  map's ICP alignment) lie within a median :data:`FUSION_CONSISTENT_REL` of that frame's mean true depth
  of the mesh the map is scored against (the group's first frame); a frame of a moving wall fails it.
  (Relative, because a contraction brings the wall closer and shrinks every error in mm.)

Amplitude 0 is the identity deformation (:mod:`simgi.peristalsis`), so its sequence and every figure equal
the static ones; the sweep checks it and records ``amplitude0_equals_static``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from recon.pipeline import RunConfig
from recon.sfm import SfmOptions
from recon.validate.pipeline import reconstruct_and_score
from recon.validate.plan import Plan, quick_plan, scene_config

AMPLITUDES = (0.0, 0.1, 0.2, 0.4)
#: A frame counts as usable in fusion when the median distance of its points to the scored mesh is at most this
#: fraction of the frame's mean true depth.
FUSION_CONSISTENT_REL = 0.05
#: Figures compared between amplitude 0 and the static sequence.
COMPARED = ("map_rms_mm", "depth_rms_mm", "ts_depth_rms_pct", "stitch_registered", "fusion_used", "est_map_rms_mm",
            "est_registered")


def stitch_share(ds_dir: str | Path, frames: list[int], rng: int = 0) -> tuple[int, int]:
    """Frames the stitcher registers (largest component), as ``recon stitch`` runs it (registration only).

    Returns
    -------
    (registered, of) ints.
    """
    import simgi.dataset
    from recon.stitch import StitchParams, prepare_frames, stitch

    ds = simgi.dataset.open(ds_dir, verify_checksums=False)
    cam = ds.camera
    top = 2 ** cam.bit_depth - 1
    raw = [np.clip(np.rint(ds[i].rgb_codes[..., ::-1].astype(np.float64) * 255 / top), 0, 255).astype(np.uint8)
           for i in frames]
    imgs, masks, K_new = prepare_frames(raw, cam.K_array, cam.dist_array, 0.5, "undistort", cam.gamma)
    res = stitch(imgs, K_new, StitchParams(blend=False), masks, rng=rng, progress=False)
    return len(res.registered), len(frames)


def run_sweep(amplitudes=AMPLITUDES, camera: str = "naneye", n_frames: int = 10, plan: Plan | None = None,
              cache_dir: str | Path = ".", work_dir: str | Path = ".", seed: int = 0, quiet: bool = True) -> dict:
    """Run the sweep (module docstring).

    Parameters
    ----------
    amplitudes : iterable of float in [0, 1], ``peristalsis.amplitude`` values.
    camera : str, camera preset.
    n_frames : int, frames per sequence (= the fused / stitched group).
    plan : Plan or None, render quality, spp and SfS resolution (:class:`recon.validate.plan.Plan`);
        default :func:`recon.validate.plan.quick_plan`.
    cache_dir : str or Path, folder of the rendered sequences.
    work_dir : str or Path, folder of the reconstructions.
    seed : int, scene seed (and anatomy seed).
    quiet : bool, no progress output.

    Returns
    -------
    dict: ``rows`` (one per amplitude, plus ``static``) with ``amplitude``, ``map_rms_mm``, ``map_rms_pct``,
    ``depth_rms_mm``, ``depth_rms_pct``, ``ts_depth_rms_pct``, ``stitch_registered``, ``stitch_share``,
    ``fusion_used``, ``fusion_share``; ``amplitude0_equals_static`` (bool or None) and
    ``amplitude0_max_abs_diff``.
    """
    from recon.validate.cache import ensure_rendered

    plan = plan or quick_plan()
    frames = list(range(int(n_frames)))
    nl = RunConfig(sfs="near-light", map="fusion", poses="gt", max_side=plan.max_side)
    nl_est = RunConfig(sfs="near-light", map="fusion", poses="estimate", max_side=plan.max_side,
                       sfm=SfmOptions(deterministic=True))
    ts = RunConfig(sfs="tsai-shah", map="none", poses="none", max_side=plan.max_side)
    cases = [("static", None)] + [(f"a={a:g}", float(a)) for a in amplitudes]
    rows = []
    for name, a in cases:
        extra = ("peristalsis.enabled=false",) if a is None else ("peristalsis.enabled=true",
                                                                  f"peristalsis.amplitude={a}")
        cfg = scene_config("closed", camera, seed, plan, extra)
        t0 = time.perf_counter()
        path, _ = ensure_rendered(cfg, len(frames), cache_dir, quiet=quiet)
        work = Path(work_dir) / f"stress-{camera}-{name}"
        r_nl = reconstruct_and_score(path, frames, nl, work / "nl", quiet=quiet)
        r_ts = reconstruct_and_score(path, frames, ts, work / "ts", quiet=quiet)
        r_est = reconstruct_and_score(path, frames, nl_est, work / "nl-est", quiet=quiet)
        pe = r_est.get("path") or {}
        med = _frame_medians(path, work / "nl", frames, r_nl.get("map_T"))
        used = int(sum(m <= FUSION_CONSISTENT_REL for m in med))
        reg, of = stitch_share(path, frames)
        rows.append({"case": name, "amplitude": a, "dataset": str(path),
                     "map_rms_mm": r_nl["map_rms_mm"], "map_rms_pct": r_nl["map_rms_pct"],
                     "map_alignment": r_nl["map_alignment"], "depth_rms_mm": r_nl["depth_rms_mm"],
                     "depth_rms_pct": r_nl["depth_rms_pct"], "ts_depth_rms_pct": r_ts["depth_rms_pct"],
                     "stitch_registered": reg, "stitch_share": reg / of, "fusion_used": used,
                     "fusion_share": used / len(frames), "fusion_frame_median_rel": med, "n_frames": len(frames),
                     "est_map_rms_mm": r_est["map_rms_mm"], "est_map_rms_pct": r_est["map_rms_pct"],
                     "est_registered": r_est.get("registered"), "est_ate_sim3_pct": pe.get("ate_sim3_pct"),
                     "est_ate_sim3_mm": pe.get("ate_sim3_mm"), "est_scale_error_pct": pe.get("scale_error_pct"),
                     "est_error": r_est.get("error"),
                     "seconds": time.perf_counter() - t0})
        if not quiet:
            print(f"[stress] {name}: map {r_nl['map_rms_mm']:.3f} mm (true poses), {r_est['map_rms_mm']:.3f} mm "
                  f"(estimated path, {r_est.get('registered')}/{len(frames)} registered), depth "
                  f"{r_nl['depth_rms_pct']:.2f} %, stitched {reg}/{of}", flush=True)
    static = rows[0]
    zero = next((r for r in rows[1:] if r["amplitude"] == 0.0), None)
    eq, diff = None, None
    if zero is not None:
        diffs = [abs(float(zero[k]) - float(static[k])) for k in COMPARED
                 if not (math.isnan(float(zero[k])) and math.isnan(float(static[k])))]
        diff = max(diffs) if diffs else 0.0
        eq = diff == 0.0
    return {"camera": camera, "n_frames": len(frames), "seed": seed, "rows": rows,
            "amplitude0_equals_static": eq, "amplitude0_max_abs_diff": diff, "compared": list(COMPARED)}


def _frame_medians(ds_dir: Path, run_dir: Path, frames: list[int], T, n_sample: int = 2000,
                   max_depth_mm: float = RunConfig.max_depth_mm) -> list[float]:
    """Per frame: median distance of its aligned points to the true mesh at the group's first frame, as a
    fraction of the frame's mean true depth."""
    import simgi.dataset
    from recon.evaluate import read_depth_png, surface_distance, transform
    from recon.fusion import backproject

    if T is None:
        return [float("inf")] * len(frames)
    ds = simgi.dataset.open(ds_dir, verify_checksums=False)
    mesh = ds.mesh(int(frames[0]))
    rays = ds.camera.pixel_rays()
    rng = np.random.default_rng(0)
    out = []
    for i in frames:
        p = run_dir / "depth" / f"{i:06d}.png"
        z = read_depth_png(p) if p.exists() else np.zeros(rays.shape[:2])
        P = backproject(np.where(z <= max_depth_mm, z, 0.0), rays, ds[i].pose, 2)
        if len(P) == 0:
            out.append(float("inf"))
            continue
        P = P[rng.choice(len(P), min(n_sample, len(P)), replace=False)]
        d = surface_distance(mesh, transform(P, np.asarray(T)))
        gt = ds[i].depth
        out.append(float(np.median(d)) / float(gt[gt > 0].mean()))
    return out
