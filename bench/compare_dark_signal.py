"""Near-light SfS on dark pixels: the former pooling (2 % dark cut, pixels as read) against the sensor noise model.

    .venv/bin/python bench/compare_dark_signal.py [--cases naneye:closed:0,voyager:closed:0] [--frames 100]
        [--work bench/_work/dark_signal] [-o FILE]

For each ``preset:scene:seed`` (the validation's sequences, preview at 16 spp, in the validation's cache
``~/.cache/simgi``): ``recon.pipeline.reconstruct`` with near-light SfS as ``recon run`` does it (video warm
start, 64 px), per-frame depth only (no path, no map), in three variants:

* ``former``: zero codes left out, the pyramid averages the pixels as read, dark cut 2 % of the median;
* ``dark cut 0.5 %``: the same with the present cut (:data:`recon.sfs.near_light.DARK_FRACTION`);
* ``noise model`` (the default): every pixel pooled in electrons with camera.json's noise model and each
  level's means corrected for the clipping at zero (``RunConfig.noise_model``).

Scored per frame against the true depth (``recon.evaluate.depth_error``, no fit: RMS in % of the mean true
depth); the table gives the mean, standard deviation and largest value over the frames. ``--timing N``
compares the CPU time of the solve with and without the noise model, alternated in one process. A comparison,
not part of ``make bench``. Finished variants are reused from ``--work``.

``--consistency FRAMES`` adds a diagnostic that uses the true depth (an oracle, only to explain the figures):
the radiance of the first case's frames averaged over 4 x 4 blocks (the solve level of a 250 px frame) against
the near-light model at the true depth, by band of true depth, for the frame as ``recon run`` reads it, pooled
with the noise model, read before unsharp masking and pooled with the noise model, and the noise-free
``clean`` image (no vignetting, no noise).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from md_report import publish  # noqa: E402

#: (label, RunConfig changes, dark cut)
VARIANTS = (("former (as read, 2 % cut)", {"noise_model": False}, 0.02),
            ("dark cut 0.5 %", {"noise_model": False}, None),
            ("noise model (default)", {}, None),
            ("noise model + film 1.47 (--film-ior)", {"film_ior": 1.47}, None))


def _sequence(preset: str, scene: str, seed: int, frames: int):
    """The validation's sequence (rendered into its cache if absent) and what the near-light model needs:
    (dataset, camera, default RunConfig, rays (h, w, 3), LED positions (k, 3) mm, albedo, vignetting (h, w))."""
    import simgi.dataset
    from recon.pipeline import RunConfig, _albedo
    from recon.validate.cache import default_cache_dir, ensure_rendered
    from recon.validate.plan import Plan, scene_config

    cfg = scene_config(scene, preset, seed, Plan(cameras=(preset,), groups=(frames,), repeats=1))
    path, _ = ensure_rendered(cfg, frames, default_cache_dir(), quiet=False)
    ds = simgi.dataset.open(path, verify_checksums=False)
    cam, run = ds.camera, RunConfig()
    return (ds, cam, run, cam.pixel_rays(), np.asarray(cam.lights.positions_mm, np.float64), _albedo(run)[0],
            ds.vignetting.astype(np.float64))


def one_case(preset: str, scene: str, seed: int, frames: int, work: Path) -> list[dict]:
    """The variants of one sequence; their per-frame depth figures (the runs cached in ``work``)."""
    import recon.sfs.near_light as nl
    from recon.evaluate import depth_error, far_lumen_mask, read_depth_png
    from recon.pipeline import RunConfig, reconstruct

    ds = _sequence(preset, scene, seed, frames)[0]
    path = Path(ds.root)
    rows = []
    for k, (label, changes, dark) in enumerate(VARIANTS):
        out = work / f"{path.name}-v{k}"
        if not (out / "run.json").exists():
            run_cfg = dataclasses.replace(RunConfig(sfs="near-light", map="none", poses="none", quiet=True),
                                          **changes)
            former = nl.DARK_FRACTION
            nl.DARK_FRACTION = former if dark is None else dark
            try:
                reconstruct(ds, run_cfg, out)
            finally:
                nl.DARK_FRACTION = former
        errs, near = [], []
        for i in json.loads((out / "run.json").read_text())["frames"]:
            p = out / "depth" / f"{i:06d}.png"
            if not p.exists():
                continue
            z, gt = read_depth_png(p), ds.frame(i).depth.astype(np.float64)
            full = depth_error(z, gt)
            errs.append(full["rms_pct"])
            # the same denominator (mean true depth of all scored pixels), the far lumen's pixels left out
            d = depth_error(z, gt, mask=~far_lumen_mask(gt))
            near.append(100.0 * d["rms_mm"] / full["mean_gt_mm"])
        row = {"case": f"{preset} {scene} seed {seed}", "variant": label, "frames": len(errs),
               "mean_pct": float(np.mean(errs)), "std_pct": float(np.std(errs)), "max_pct": float(np.max(errs)),
               "near_pct": float(np.mean(near))}
        rows.append(row)
        print(f"[dark] {row['case']}: {label}: {row['mean_pct']:.2f} +- {row['std_pct']:.2f} %", file=sys.stderr,
              flush=True)
    return rows


def consistency(preset: str, scene: str, seed: int, frames: int, which: list[int]) -> list[str]:
    """Markdown rows: pooled observed / model radiance at the true depth by depth band (module docstring)."""
    import cv2

    from recon.pipeline import preprocess
    from recon.preprocess import PreprocessParams, preprocess_frame
    from recon.sfs.near_light_model import render_radiance, unclipped_mean

    ds, cam, run, rays, lights, albedo, V = _sequence(preset, scene, seed, frames)
    top = 2 ** cam.bit_depth - 1
    bands = ((0, 1), (1, 2), (2, 4), (4, 9))
    sums = {b: np.zeros(6) for b in bands}  # blocks, the four pooled radiances, the model: summed per band

    def pool(a, m, size):
        w = cv2.resize(m.astype(np.float64), size, interpolation=cv2.INTER_AREA)
        return cv2.resize(np.where(m, a, 0.0), size, interpolation=cv2.INTER_AREA) / np.maximum(w, 1e-12), w

    for i in which:
        fr = ds.frame(i)
        L, mask, _ = preprocess(fr.rgb_codes, cam, V, run, fr.exposure)
        seen = mask | (fr.rgb_codes[..., 0] == 0)
        lin = preprocess_frame(fr.rgb_codes.astype(np.float32) / top, cam.K_array, cam.dist_array, cam.gamma,
                               PreprocessParams(undistort=False, detector=run.detector, unsharp=False,
                                                channel_order="rgb"), field=V)
        L_lin = lin.frame[..., 0].astype(np.float64) ** cam.gamma / cam.gain / fr.exposure
        clean, _, _ = preprocess(fr.clean_codes, cam, np.ones_like(V), dataclasses.replace(run, vignetting=False),
                                 fr.exposure)
        zt = fr.depth.astype(np.float64)
        model = render_radiance(np.where(zt > 0, zt, np.nan), rays, lights, cam.lights.intensity, cam.lights.mu,
                                albedo)
        size = (zt.shape[1] // 4, zt.shape[0] // 4)
        k = cam.full_well_e * fr.exposure * V
        as_read, w = pool(L, mask & (L > 0), size)
        cols = [as_read]
        for src in (L, L_lin):
            e, ws = pool(src * k, seen, size)
            kk, _ = pool(k, seen, size)
            with np.errstate(invalid="ignore", divide="ignore"):
                cols.append(unclipped_mean(e, cam.read_noise_e) / kk)
        cols.append(pool(clean, mask, size)[0])
        mod, _ = pool(model, mask & np.isfinite(model), size)
        zp, _ = pool(zt, zt > 0, size)
        med = np.median(zp[zp > 0])
        for lo, hi in bands:
            b = (w > 0.9) & (zp > lo * med) & (zp <= hi * med) & np.isfinite(mod)
            sums[(lo, hi)] += [b.sum()] + [float(np.sum(c[b])) for c in cols] + [float(np.sum(mod[b]))]
    rows = ["", f"Photometric consistency, {preset} {scene} seed {seed}, frames {', '.join(map(str, which))} (ORACLE: "
            "the true depth, for the diagnosis only): summed 4 x 4-block radiance / the near-light model at the "
            "true depth, by band of true depth (multiples of the frame's median).", "",
            "| band | blocks | as `recon run` read it (zeros out) | noise model | noise model, before unsharp "
            "masking | clean image |", "|---|---|---|---|---|---|"]
    for lo, hi in bands:
        n, *vals, m = sums[(lo, hi)]
        if n:
            rows.append(f"| {lo}-{hi} x | {int(n)} | " + " | ".join(f"{v / m:.3f}" for v in vals) + " |")
    return rows


def timing(preset: str, scene: str, seed: int, frames: int, n: int) -> list[str]:
    """Markdown rows: CPU time of one cold near-light solve with and without the noise model, alternated on
    the same ``n`` frames in this process (medians, and their ratio)."""
    import time

    from recon.pipeline import preprocess
    from recon.sfs.near_light import near_light_sfs

    ds, cam, run, rays, lights, albedo, V = _sequence(preset, scene, seed, frames)
    t = {False: [], True: []}
    for i in np.linspace(0, frames - 1, n).astype(int):
        fr = ds.frame(int(i))
        L, mask, _ = preprocess(fr.rgb_codes, cam, V, run, fr.exposure)
        for noise in (False, True):
            kw = {"sensor_noise": (cam.full_well_e * fr.exposure * V, cam.read_noise_e),
                  "mask": mask | (fr.rgb_codes[..., 0] == 0)} if noise else {"mask": mask}
            t0 = time.process_time()
            near_light_sfs(L, rays, lights, cam.lights.intensity, cam.lights.mu, albedo, max_side=run.max_side,
                           robust=True, solver=run.sfs_solver, **kw)
            t[noise].append(time.process_time() - t0)
    a, b = 1000 * np.median(t[False]), 1000 * np.median(t[True])
    return ["", f"CPU time of one solve from the pyramid, {preset} {scene} seed {seed}, {n} frames alternated in one "
            f"process (medians): {a:.0f} ms as read, {b:.0f} ms with the noise model ({b / a:.2f}x)."]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="naneye:closed:0,naneye:closed:1,naneye:closed:2,voyager:closed:0,"
                                       "naneye:open:0")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--work", default=str(REPO / "bench" / "_work" / "dark_signal"))
    ap.add_argument("--consistency", default="", help="comma-separated frames of the first case for the "
                    "photometric-consistency diagnostic (uses the true depth)")
    ap.add_argument("--timing", type=int, default=0, help="frames of the first case for the CPU-time comparison")
    ap.add_argument("-o", "--out", default=None)
    a = ap.parse_args(argv)
    rows = []
    for case in a.cases.split(","):
        preset, scene, seed = case.split(":")
        rows += one_case(preset, scene, int(seed), a.frames, Path(a.work))
    lines = [f"# Near-light SfS on dark pixels: former pooling against the sensor noise model ({a.frames} frames)",
             "", "Per-frame depth RMS, % of the mean true depth, no fit (mean +- std over the frames, largest; and "
             "the mean over the frames without the far lumen, pixels deeper than twice the frame's median true "
             "depth, against the same denominator). "
             "Command: `" + " ".join([".venv/bin/python bench/compare_dark_signal.py",
                                     *(sys.argv[1:] if argv is None else argv)]) + "`.", "",
             "| sequence | variant | depth RMS % | largest % | without the far lumen % |", "|---|---|---|---|---|"]
    for r in rows:
        big = f"{r['max_pct']:.1f}" if r["max_pct"] < 1e4 else f"{r['max_pct']:.1e} (run off)"
        mean = f"{r['mean_pct']:.2f} +- {r['std_pct']:.2f}" if r["mean_pct"] < 1e4 else "run off"
        lines.append(f"| {r['case']} | {r['variant']} | {mean} | {big} | {r['near_pct']:.2f} |")
    if a.consistency:
        preset, scene, seed = a.cases.split(",")[0].split(":")
        lines += consistency(preset, scene, int(seed), a.frames, [int(f) for f in a.consistency.split(",")])
    if a.timing:
        preset, scene, seed = a.cases.split(",")[0].split(":")
        lines += timing(preset, scene, int(seed), a.frames, a.timing)
    return publish(lines, a.out)


if __name__ == "__main__":
    raise SystemExit(main())
