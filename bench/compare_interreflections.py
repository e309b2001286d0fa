"""Interreflections predicted on the fused mesh against the per-frame estimate, on production frames.

    .venv/bin/python bench/compare_interreflections.py --cases DATASET:RUN[,DATASET:RUN...] [--frames 1:30:2]
        [--side 64] [--spp 64] [-o FILE]

Each ``DATASET`` is a production-quality (path-traced) simgi sequence and ``RUN`` its ``recon run`` folder
(default options: near-light SfS with one round of the per-frame interreflection correction, the estimated
path, ``mesh.ply``). For each frame the light the fused surface sends to itself is rendered with Mitsuba
(``simgi.render.ViewRenderer``: the run's mesh, a diffuse BSDF of the prior albedo, the capsule's LEDs at the
frame's *estimated* pose, ``--side`` px, path-traced minus direct-only), subtracted from the frame's radiance
(keeping at least 20 % of it, as the per-frame correction does) and SfS solved again from the run's depth
(``--iterations``). Rows per frame: the run; the control (the same iterations from the run's depth, no
correction); the surface correction; the per-frame correction again from the run's depth (one more round).
Scored against the true depth (no fit, % of the mean true depth; without the far lumen in brackets). The
ground truth only scores. With ``DATASET:RUN:DIRECT`` (``DIRECT``: the same sequence rendered direct-only,
``--quality preview``) an ORACLE diagnostic adds the true interreflected share by band of true depth against
the two estimates. The sequences: ``simgi render stomach --camera naneye --frames 30 --quality production
--spp 16 --seed S -o DATASET`` (and ``--quality preview`` for ``DIRECT``), ``recon run DATASET -o RUN
--deterministic``. A comparison, not part of ``make bench``.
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

KEYS = ("run", "control", "surface", "per_frame", "both", "near")
#: The "near" variant takes the surface's estimate where the run's depth is at most this multiple of its median.
NEAR_FACTOR = 1.5
#: Bands of true depth of the diagnostic, multiples of the frame's median.
BANDS = ((0, 1), (1, 2), (2, 4), (4, 9))
HEAD = ("the run (per-frame correction)", "control (more iterations, no correction)", "surface correction (mesh)",
        "per-frame correction, one more round", "surface where the mesh is seen, per-frame elsewhere",
        "surface where the mesh is seen and near, per-frame elsewhere")


def one_case(ds_path: Path, run: Path, frames: list[int] | None, side: int, spp: int, iterations: int,
             direct_path: Path | None = None) -> tuple[list[dict], dict]:
    """Rows of one sequence (module docstring), and with ``direct_path`` (the same sequence rendered
    direct-only) the interreflected share by band of true depth: {band: [blocks, true, surface, per-frame]}."""
    import cv2
    import trimesh

    import simgi.dataset
    from recon.evaluate import depth_error, far_lumen_mask, read_depth_png, read_run_poses
    from recon.pipeline import CHANNELS, _albedo, preprocess, sfs_noise
    from recon.run_config import RunConfig
    from recon.sfs.near_light import DEFAULT_SMOOTHNESS, near_light_sfs
    from simgi.material import Material
    from simgi.render import ViewRenderer

    ds = simgi.dataset.open(ds_path, verify_checksums=False)
    cam, cfg = ds.camera, RunConfig()
    ch = CHANNELS[cfg.channel]
    rho = _albedo(cfg)[0]
    field = ds.vignetting.astype(np.float64)
    rays = cam.pixel_rays()
    lights = np.asarray(cam.lights.positions_mm, np.float64)
    poses = read_run_poses(run / "poses.txt", ds)
    mesh = trimesh.load(str(run / "mesh.ply"), process=False)
    surf = [(np.asarray(mesh.vertices), np.asarray(mesh.faces), None,
             Material(albedo=np.full(3, rho, np.float32), film=False))]
    small = cam.resized(side)
    path_traced = ViewRenderer(surf, small, spp=spp, quality="production")
    direct = ViewRenderer(surf, small, spp=spp, quality="preview")
    from recon.sfs.near_light import _pyramid
    from recon.sfs.near_light_model import interreflection_radiance

    dd = simgi.dataset.open(direct_path, verify_checksums=False) if direct_path is not None else None
    bands: dict = {}
    rows = []
    for f in (frames if frames is not None else sorted(poses)):
        if f not in poses:
            continue
        fr = ds.frame(f)
        L, mask, _ = preprocess(fr.rgb_codes, cam, field, cfg, fr.exposure)
        mask, noise = sfs_noise(fr.rgb_codes, mask, cam, field, cfg, fr.exposure)
        gt = fr.depth.astype(np.float64)
        z_run = read_depth_png(run / "depth" / f"{f:06d}.png")
        z_run = np.where(z_run > 0, z_run, np.nan)
        t = time.perf_counter()
        pt = path_traced.render_raw(poses[f], seed=f)
        ind = pt.radiance[..., ch] - direct.render_raw(poses[f], seed=f).radiance[..., ch]
        size = (L.shape[1], L.shape[0])
        ind = cv2.resize(np.maximum(np.nan_to_num(ind.astype(np.float64)), 0.0), size, interpolation=cv2.INTER_LINEAR)
        hit = np.isfinite(pt.depth_mm) & (pt.depth_mm > 0)
        hit = cv2.resize(hit.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0
        render_s = time.perf_counter() - t
        L_dir = np.where(mask, np.maximum(L - ind, 0.2 * L), L)
        kw = dict(mask=mask, sensor_noise=noise, smoothness=DEFAULT_SMOOTHNESS, max_side=cfg.max_side, robust=True,
                  solver=cfg.sfs_solver, z_init=z_run, refine_iter=iterations)
        args = (rays, lights, cam.lights.intensity, cam.lights.mu, rho)
        far = far_lumen_mask(gt)

        def score(z, gt=gt, far=far):
            full = depth_error(z, gt)
            return full["rms_pct"], 100.0 * depth_error(z, gt, mask=~far)["rms_mm"] / full["mean_gt_mm"]

        t = time.perf_counter()
        z_surf = near_light_sfs(L_dir, *args, interreflections=0, **kw)
        solve_s = time.perf_counter() - t
        row = {"frame": f, "run": score(z_run), "control": score(near_light_sfs(L, *args, interreflections=0, **kw)),
               "surface": score(z_surf), "per_frame": score(near_light_sfs(L, *args, interreflections=1, **kw)),
               "both": score(near_light_sfs(L, *args, interreflections=1, indirect=np.where(hit, ind, np.nan), **kw)),
               "near": score(near_light_sfs(L, *args, interreflections=1, indirect=np.where(
                   hit & (z_run <= NEAR_FACTOR * np.nanmedian(z_run)), ind, np.nan), **kw)),
               "share": float(np.median(ind[mask & (L > 0)] / L[mask & (L > 0)])), "render_s": render_s,
               "solve_s": solve_s}
        if dd is not None:
            _bands(bands, dd.frame(f), L, mask, noise, ind, z_run, gt, cam, cfg, field, rho, rays, lights,
                   _pyramid, interreflection_radiance, preprocess)
        print(f"[interreflections] {ds_path.name} frame {f}: run {row['run'][0]:.2f}, surface "
              f"{row['surface'][0]:.2f} %", file=sys.stderr, flush=True)
        rows.append(row)
    return rows, bands


def _bands(acc: dict, fd, L, mask, noise, ind, z_run, gt, cam, cfg, field, rho, rays, lights, pyramid, ir, preprocess
           ) -> None:
    """Add one frame's pooled radiance and interreflected light by band of true depth (multiples of its median):
    the true one (ORACLE: the frame minus the same frame rendered direct-only, both preprocessed), the surface's
    and the per-frame model's on the run's depth, at the solve level."""
    import cv2

    L_dir, _, _ = preprocess(fd.rgb_codes, cam, field, cfg, fd.exposure)
    pyr = pyramid(L, rays, mask, rho, 4, cfg.max_side, 16, noise, None)[0]
    Lc, rc, vc, ac = pyr[0]
    size = (Lc.shape[1], Lc.shape[0])

    def lv(a):
        return cv2.resize(np.nan_to_num(a), size, interpolation=cv2.INTER_AREA)

    zl = cv2.resize(np.nan_to_num(z_run, nan=float(np.nanmedian(z_run))), size, interpolation=cv2.INTER_AREA)
    per_frame = ir(zl, rc, lights, cam.lights.intensity, cam.lights.mu, ac, vc, 3, None)
    g, true, surf, Ll = lv(gt), lv(np.where(mask, L - L_dir, 0.0)), lv(ind), lv(np.where(mask, L, 0.0))
    med = np.median(g[g > 0])
    for lo, hi in BANDS:
        b = (g > lo * med) & (g <= hi * med) & vc
        a = acc.setdefault((lo, hi), np.zeros(5))
        a += [b.sum(), true[b].sum(), surf[b].sum(), per_frame[b].sum(), Ll[b].sum()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", required=True, help="comma-separated DATASET:RUN[:DIRECT] (DIRECT: the same "
                    "sequence rendered direct-only, for the ORACLE diagnostic)")
    ap.add_argument("--frames", default=None, help="A:B[:S], frames of each run (default: all with a pose)")
    ap.add_argument("--side", type=int, default=64, help="width of the rendered interreflection image, px")
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--iterations", type=int, default=10, help="iterations of each solve from the run's depth")
    ap.add_argument("-o", "--out", default=None)
    a = ap.parse_args(argv)
    frames = None
    if a.frames:
        parts = [int(x) for x in a.frames.split(":")]
        frames = list(range(*parts))
    cmd = " ".join([".venv/bin/python bench/compare_interreflections.py", *(sys.argv[1:] if argv is None else argv)])
    summary = ["# Interreflections on the fused surface against per frame (production frames)", "",
               "Per-frame depth RMS, % of the mean true depth, no fit, mean over the frames (without the far lumen "
               f"in brackets); estimated path, no ground truth as input. Command: `{cmd}`.", "",
               "| sequence | frames | " + " | ".join(HEAD) + " | indirect / radiance (median) | render + solve s |",
               "|---" * (len(HEAD) + 4) + "|"]
    detail = []
    for pair in a.cases.split(","):
        ds_path, run, *direct = (Path(x) for x in pair.split(":"))
        rows, bands = one_case(ds_path, run, frames, a.side, a.spp, a.iterations, direct[0] if direct else None)
        if not rows:
            continue
        mean = {k: np.mean([r[k] for r in rows], 0) for k in KEYS}
        secs = np.mean([r["render_s"] for r in rows]), np.mean([r["solve_s"] for r in rows])
        summary.append(f"| {ds_path.name} | {len(rows)} | " + " | ".join(
            f"**{mean[k][0]:.2f}** ({mean[k][1]:.2f})" for k in KEYS)
            + f" | {np.median([r['share'] for r in rows]):.3f} | {secs[0]:.2f} + {secs[1]:.2f} |")
        detail += ["", f"## {ds_path.name} ({run})", "", "| frame | " + " | ".join(HEAD) + " | indirect share |",
                   "|---" * (len(HEAD) + 2) + "|"]
        for r in rows:
            detail.append(f"| {r['frame']} | " + " | ".join(f"{r[k][0]:.2f} ({r[k][1]:.2f})" for k in KEYS)
                          + f" | {r['share']:.3f} |")
        if bands:
            detail += ["", f"Interreflected light / radiance by band of true depth, {ds_path.name} (ORACLE diagnostic: "
                       "the true share is the frame minus the same frame rendered direct-only; the bands use the true "
                       "depth)", "", "| band (x median) | blocks | true | surface (mesh) | per-frame model |",
                       "|---|---|---|---|---|"]
            for (lo, hi), (n, t, su, pf, tot) in sorted(bands.items()):
                if n:
                    detail.append(f"| {lo}-{hi} | {int(n)} | {t / tot:.3f} | {su / tot:.3f} | {pf / tot:.3f} |")
    return publish(summary + detail, a.out)


if __name__ == "__main__":
    raise SystemExit(main())
