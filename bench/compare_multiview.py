"""Near-light SfS with the multi-view term (:mod:`recon.sfs.multiview`) against the single-view solve.

    .venv/bin/python bench/compare_multiview.py [--cases naneye:closed:0,...] [--runs DIR,...]
        [--refs 10,30,50,70,90] [--offsets -6,-3,3,6] [--variants 1:0,3:0,...] [--work bench/_work/multiview]
        [-o FILE]

Each of the validation's sequences (``preset:scene:seed``, 100 frames, preview, in ``~/.cache/simgi``) is
reconstructed as ``recon run`` does it (near-light SfS, estimated camera path; or ``--runs``, finished
``recon run`` / ``recon validate`` run folders of those datasets with ``depth/`` and ``poses.txt``). For each
reference frame the single-view depth of that run is refined by near-light SfS from it (``z_init``, 10
iterations, soft-L1, at the run's 64 px solve level) without views (the control: what the extra iterations
alone do) and with the neighbours at ``--offsets`` frames, their relative poses from the *estimated* path,
for each variant ``weight:MIN_SIGNAL`` (the multi-view weight, and the fraction of the median radiance below
which a pixel carries no multi-view residual, :data:`recon.sfs.multiview.MIN_SIGNAL`). Scored per frame
against the true depth (no fit, % of the mean true depth), also without the far lumen
(``recon.evaluate.far_lumen_mask``).

The diagnostic table (ORACLE: it uses the true depth) gives the multi-view residuals of one frame at the true
depth, at the single-view depth and at 1.2 x it, per neighbour: how far the ratio of two views tells one depth
from another, against the residuals' spread and mean. A comparison, not part of ``make bench``.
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


def _run(case: str, run: str | None, work: Path):
    """(dataset, run folder): the validation's sequence and a run with depth and an estimated path."""
    import simgi.dataset
    from recon.pipeline import RunConfig, reconstruct
    from recon.validate.cache import default_cache_dir, ensure_rendered
    from recon.validate.plan import Plan, scene_config

    preset, scene, seed = case.split(":")
    cfg = scene_config(scene, preset, int(seed), Plan(cameras=(preset,), groups=(100,), repeats=1))
    path, _ = ensure_rendered(cfg, 100, default_cache_dir(), quiet=False)
    ds = simgi.dataset.open(path, verify_checksums=False)
    if run is not None:
        return ds, Path(run)
    out = work / Path(path).name
    if not (out / "run.json").exists():
        reconstruct(ds, RunConfig(quiet=False), out)
    return ds, out


class _Frames:
    """Preprocessed frames of a dataset as ``recon run`` reads them, with their pooled solve-level images."""

    def __init__(self, ds):
        from recon.pipeline import _albedo
        from recon.run_config import RunConfig

        self.ds, self.cfg = ds, RunConfig()
        self.cam = ds.camera
        self.albedo = _albedo(self.cfg)[0]
        self.field = ds.vignetting.astype(np.float64)
        self.rays = self.cam.pixel_rays()
        self.lights = np.asarray(self.cam.lights.positions_mm, np.float64)
        self._cache: dict[int, tuple] = {}

    def get(self, i: int) -> tuple:
        """(radiance, mask, sensor noise, pooled radiance, pooled valid, true depth) of frame ``i``."""
        from recon.pipeline import preprocess, sfs_noise
        from recon.sfs.near_light import solve_level_image

        if i not in self._cache:
            fr = self.ds.frame(i)
            L, mask, _ = preprocess(fr.rgb_codes, self.cam, self.field, self.cfg, fr.exposure)
            mask, noise = sfs_noise(fr.rgb_codes, mask, self.cam, self.field, self.cfg, fr.exposure)
            Ll, vl = solve_level_image(L, self.rays, mask, max_side=self.cfg.max_side, sensor_noise=noise)
            self._cache[i] = (L, mask, noise, Ll, vl, fr.depth.astype(np.float64))
        return self._cache[i]

    def views(self, r: int, offsets: list[int], poses: dict) -> list:
        """The neighbours of frame ``r`` at ``offsets`` that have a pose."""
        from recon.sfs.multiview import NeighbourView

        out = []
        for o in offsets:
            j = r + o
            if j in poses and r in poses and j in self.ds.indices:
                f = self.get(j)
                out.append(NeighbourView(f[3], f[4], np.linalg.inv(poses[j]) @ poses[r]))
        return out


def _score(z: np.ndarray, gt: np.ndarray, far: np.ndarray) -> tuple[float, float]:
    """Depth RMS % of the mean true depth, and the same without the far lumen (same denominator)."""
    from recon.evaluate import depth_error

    full = depth_error(z, gt)
    near = depth_error(z, gt, mask=~far)
    return full["rms_pct"], 100.0 * near["rms_mm"] / full["mean_gt_mm"]


def compare(F: _Frames, run: Path, refs: list[int], offsets: list[int], variants: list[tuple[float, float]]
            ) -> list[dict]:
    """Per-frame depth error of the single-view run, the control re-solve and each multi-view variant
    ``(weight, MIN_SIGNAL)``."""
    import recon.sfs.multiview as mv
    from recon.evaluate import far_lumen_mask, read_depth_png, read_run_poses
    from recon.sfs.near_light import DEFAULT_SMOOTHNESS, near_light_sfs

    poses = read_run_poses(run / "poses.txt", F.ds)
    rows = []
    for r in refs:
        L, mask, noise, _, _, gt = F.get(r)
        z1 = read_depth_png(run / "depth" / f"{r:06d}.png")
        z1 = np.where(z1 > 0, z1, np.nan)
        far = far_lumen_mask(gt)
        kw = dict(mask=mask, sensor_noise=noise, smoothness=DEFAULT_SMOOTHNESS, max_side=F.cfg.max_side,
                  robust=True, solver=F.cfg.sfs_solver, z_init=z1, refine_iter=10)
        row = {"frame": r, "single": _score(z1, gt, far)}
        t = time.perf_counter()
        z0 = near_light_sfs(L, F.rays, F.lights, F.cam.lights.intensity, F.cam.lights.mu, F.albedo, **kw)
        row["control"], row["control_s"] = _score(z0, gt, far), time.perf_counter() - t
        views = F.views(r, offsets, poses)
        former = mv.MIN_SIGNAL
        for w, sig in variants:
            mv.MIN_SIGNAL = sig
            try:
                t = time.perf_counter()
                z2 = near_light_sfs(L, F.rays, F.lights, F.cam.lights.intensity, F.cam.lights.mu, F.albedo,
                                    views=views, project=F.cam.project, view_weight=w, **kw)
                row[(w, sig)], row[(w, sig, "s")] = _score(z2, gt, far), time.perf_counter() - t
            finally:
                mv.MIN_SIGNAL = former
        print(f"[multiview] frame {r}: single {row['single'][0]:.2f} %, "
              + ", ".join(f"w {w:g} signal {sig:g}: {row[(w, sig)][0]:.2f} %" for w, sig in variants),
              file=sys.stderr, flush=True)
        rows.append(row)
    return rows


def diagnostic(F: _Frames, run: Path, r: int, offsets: list[int]) -> list[str]:
    """Markdown rows: multi-view residuals of frame ``r`` at the true depth (ORACLE), the single-view depth and
    1.2 x it, per neighbour."""
    import cv2

    from recon.evaluate import read_depth_png, read_run_poses
    from recon.sfs.multiview import ViewTerms
    from recon.sfs.near_light import _pyramid

    poses = read_run_poses(run / "poses.txt", F.ds)
    L, mask, noise, _, _, gt = F.get(r)
    pyr = _pyramid(L, F.rays, mask, F.albedo, 4, F.cfg.max_side, 16, noise, None)[0]
    Lc, rc, vc, _ = pyr[0]
    size = (Lc.shape[1], Lc.shape[0])

    def level(z):
        zl = cv2.resize(np.where(z > 0, z, np.nan), size, interpolation=cv2.INTER_AREA)
        return np.where(np.isfinite(zl), zl, np.nanmedian(zl))

    z_sfs = level(read_depth_png(run / "depth" / f"{r:06d}.png"))
    depths = (("true depth (ORACLE)", level(gt)), ("single-view SfS", z_sfs), ("1.2 x single-view", 1.2 * z_sfs))
    lines = ["", f"## Multi-view residuals of frame {r} (ORACLE diagnostic: uses the true depth)", "",
             "Residual = observed minus predicted log ratio of the neighbour's and the reference's radiance "
             "(weight 1), over the pixels visible in the neighbour; the estimated path's poses.", "",
             "| neighbour | baseline mm | depth | residuals | mean | std |", "|---|---|---|---|---|---|"]
    for o in offsets:
        v = F.views(r, [o], poses)
        if not v:
            continue
        base = float(np.linalg.norm(v[0].T_nr[:3, 3]))
        for name, z in depths:
            T = ViewTerms(v, rc, Lc, vc, F.cam.project, L.shape, F.lights, F.cam.lights.intensity, F.cam.lights.mu,
                          None, None, 1.0, z)
            e = T.residuals(z)
            lines.append(f"| {o:+d} | {base:.2f} | {name} | {T.size} | {e.mean():+.4f} | {e.std():.4f} |")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="naneye:closed:0,naneye:closed:1,naneye:closed:2")
    ap.add_argument("--runs", default=None, help="comma-separated finished run folders of the cases' datasets "
                    "(depth/, poses.txt), in the order of --cases")
    ap.add_argument("--refs", default="10,30,50,70,90")
    ap.add_argument("--offsets", default="-6,-3,3,6")
    ap.add_argument("--variants", default="1:0,3:0,10:0,3:0.3,10:0.3",
                    help="comma-separated weight:MIN_SIGNAL pairs (recon.sfs.multiview.MIN_SIGNAL)")
    ap.add_argument("--work", default=str(REPO / "bench" / "_work" / "multiview"))
    ap.add_argument("-o", "--out", default=None)
    a = ap.parse_args(argv)
    refs = [int(x) for x in a.refs.split(",")]
    offsets = [int(x) for x in a.offsets.split(",")]
    variants = [tuple(float(y) for y in x.split(":")) for x in a.variants.split(",")]
    cases = a.cases.split(",")
    runs = a.runs.split(",") if a.runs else [None] * len(cases)
    if len(runs) != len(cases):
        ap.error(f"--runs: {len(runs)} folders for {len(cases)} cases")
    cmd = " ".join([".venv/bin/python bench/compare_multiview.py", *(sys.argv[1:] if argv is None else argv)])
    keys = ["single", "control", *variants]
    head = ["single view (the run)", "control (10 more iterations, no views)",
            *(f"weight {w:g}, signal >= {sig:g} x median" for w, sig in variants)]
    summary = [f"# Near-light SfS with the multi-view term, neighbours {a.offsets}, frames {a.refs}", "",
               "Per-frame depth RMS, % of the mean true depth, no fit, mean over the frames; in brackets without the "
               "far lumen (same denominator). Estimated camera path, no ground truth as input. Command: "
               f"`{cmd}`.", "", "| sequence | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
    detail, first = [], None
    for case, run_dir in zip(cases, runs, strict=True):
        ds, run = _run(case, run_dir, Path(a.work))
        F = _Frames(ds)
        first = first or (F, run)
        rows = compare(F, run, refs, offsets, variants)
        summary.append(f"| {case} | " + " | ".join(
            f"**{np.mean([r[k][0] for r in rows]):.2f}** ({np.mean([r[k][1] for r in rows]):.2f})" for k in keys)
            + " |")
        detail += ["", f"## {case} ({run})", "", "| frame | " + " | ".join(head) + " |", "|---" * (len(head) + 1) + "|"]
        for r in rows:
            detail.append(f"| {r['frame']} | " + " | ".join(f"{r[k][0]:.2f} ({r[k][1]:.2f})" for k in keys) + " |")
        secs = [np.mean([r["control_s"] for r in rows]), *(np.mean([r[(*v, "s")] for r in rows]) for v in variants)]
        detail += ["", f"Solve time per frame (s): control {secs[0]:.2f}; "
                   + ", ".join(f"weight {w:g} signal {sig:g}: {t:.2f}" for (w, sig), t in zip(variants, secs[1:],
                                                                                           strict=True)) + "."]
    return publish(summary + detail + diagnostic(*first, refs[-1], offsets), a.out)


if __name__ == "__main__":
    raise SystemExit(main())
