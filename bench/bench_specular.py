"""Specular detectors scored against the renderer's ground-truth masks on production-quality sequences.

    .venv/bin/python bench/bench_specular.py [--cache DIR] [--presets naneye voyager potensic] [--no-floor]

For each camera preset the default stomach scene (scenes/stomach.toml, anatomy seed 0) is rendered at
production quality with the SCORING seed 0 into ``--cache`` (default bench/_work/specular/PRESET) when that
folder holds no dataset yet: NanEye 6 frames at 16 spp, Voyager 3 frames at 8 spp, Potensic 3 frames at
4 spp (each a few minutes on a loaded 2-core machine). The detectors' defaults were tuned on other renders
(anatomy seed 3, seed 21, see :class:`recon.specular.RatioParams`), never on these.

Prints markdown: per preset and detector the pixel counts summed over the frames and precision / recall /
F1 of :func:`recon.specular.detect_specular` on the delivered images (distorted, vignetted, noisy, 10-bit)
against the ``specular/`` masks.

Unless ``--no-floor``, a second table says what limits recall: the renderer's ground-truth pass (direct
glossy radiance ``S`` and direct radiance ``D`` at exact pixel centres, the same at preview and production
quality) is re-run for frame 0 at preview quality, and for the ground-truth pixels it reports

- ``S < 3 sigma``: the share whose delivered specular signal ``V lum(S)`` is below 3 sigma of the sensor
  noise of that pixel (Poisson-Gaussian, camera.json), per pixel and after the detector's 1 px Gaussian;
- ``share < t``: the share whose specular part of ALL the light the pixel delivers (production includes the
  interreflected light, which the mask criterion leaves out) is below the ratio detector's ``rel_threshold``:
  the mask says specular (``S > 0.25 D``) but the image holds less than ``t`` of neutral light there;
- ``within 2 sigma of t``: the share whose specular share lies within 2 sigma (sensor noise after the
  pre-blur, propagated through ``m_s = (1 + rho) I_min - rho I_max``) of the threshold: coin flips;
- oracle F1: the ratio detector's threshold applied with every pixel's TRUE diffuse ratio, on the clean and
  on the delivered image (what sensor noise costs, and what estimating the ratio locally costs).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from recon import specular as spec  # noqa: E402

#: Scoring sequences: preset -> (frames, spp). Seed 0 and anatomy seed 0 (the scene file's) are scoring-only.
SCORING = {"naneye": (6, 16), "voyager": (3, 8), "potensic": (3, 4)}
SCORING_SEED = 0
_LUMA = np.array([0.2126, 0.7152, 0.0722])


def ensure_rendered(preset: str, out: Path, quiet: bool = False) -> Path:
    """Render the scoring sequence of ``preset`` into ``out``: a dataset already there is resumed (nothing
    re-rendered when complete), and rendered afresh when ``simgi render --resume`` refuses it (the scene's
    defaults changed since, or it is unreadable)."""
    frames, spp = SCORING[preset]
    cmd = [str(ROOT / ".venv/bin/simgi"), "render", str(ROOT / "scenes/stomach.toml"), "-o", str(out),
           "--camera", preset, "--quality", "production", "--frames", str(frames), "--spp", str(spp),
           "--seed", str(SCORING_SEED)] + (["-q"] if quiet else [])
    if (out / "manifest.json").exists():
        r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True)
        if r.returncode == 0:
            return out
        print(f"{out}: not resumable ({r.stderr.strip().splitlines()[-1] if r.stderr.strip() else r.returncode}); "
              "rendering afresh", file=sys.stderr)
    print(f"rendering {out} ({' '.join(cmd[1:])})", file=sys.stderr)
    subprocess.run(cmd + ["--force"], check=True)
    return out


def score(ds) -> dict:
    """Summed counts and scores per detector over every frame of a dataset."""
    counts = {d: [0, 0, 0] for d in spec.DETECTORS}
    gt_frac = []
    for k in range(len(ds)):
        f = ds[k]
        img = np.ascontiguousarray(f.image[..., ::-1])  # BGR, display values
        gt = f.specular
        gt_frac.append(float(gt.mean()))
        for d in spec.DETECTORS:
            params = spec.RatioParams(gamma=float(ds.camera.gamma)) if d == "ratio" else None
            s = spec.mask_scores(spec.detect_specular(img, d, params), gt)
            c = counts[d]
            c[0], c[1], c[2] = c[0] + s["tp"], c[1] + s["fp"], c[2] + s["fn"]
    return {"gt_frac": float(np.mean(gt_frac)), "scores": {d: spec.scores_from_counts(*c) for d, c in counts.items()}}


def recall_floor(ds, preset: str) -> dict:
    """What limits recall on frame 0 (see the module docstring)."""
    import cv2

    from simgi.config import load_scene
    from simgi.render import Renderer
    from simgi.sequence import Sequence

    cfg = load_scene(str(ROOT / "scenes/stomach.toml"), [f"camera.preset={preset}", f"seed={SCORING_SEED}",
                                                         "render.quality=preview", "render.spp=1"])
    seq = Sequence.from_config(cfg, frames=len(ds))
    if not np.allclose(seq.poses[0], ds[0].pose, atol=1e-6):
        raise RuntimeError(f"{ds.root}: poses differ from the scene's: not the scoring sequence")
    fr = Renderer(seq).render(0)
    cam = ds.camera
    f = ds[0]
    gt = f.specular
    vig = cv2.imread(str(Path(ds.root) / "vignetting.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) / 65535.0
    expo = float(cam.exposure) * float(cam.gain)
    s_lum = (fr.specular_radiance.astype(np.float64) @ _LUMA) * expo * vig
    total = f.clean_image.astype(np.float64) ** float(cam.gamma)  # production light, V = 1, clipped at 1
    t_lum = total @ _LUMA
    fw, rd = float(cam.full_well_e), float(cam.read_noise_e)
    lmin = total.min(-1) * vig  # delivered min channel (the ratio detector's noisiest input)
    sigma = np.sqrt(np.maximum(lmin, 0) * fw + rd ** 2) / fw
    rp = spec.RatioParams(gamma=float(cam.gamma))
    g_gain = 1.0 / (2.0 * np.sqrt(np.pi) * rp.pre_sigma)  # noise std factor of a 2-D Gaussian
    share = (fr.specular_radiance.astype(np.float64) @ _LUMA) * expo / np.maximum(t_lum, 1e-9)
    t = rp.rel_threshold
    n = max(int(gt.sum()), 1)
    # oracle: the ratio detector's threshold with the TRUE diffuse ratio of every pixel (from the clean light
    # less its direct glossy part), on the clean and on the delivered image: what noise alone costs
    diff = np.maximum(total - fr.specular_radiance.astype(np.float64) * expo, 0)
    rho_true = diff.min(-1) / np.maximum(diff.max(-1) - diff.min(-1), 1e-9)
    ok = f.depth > 0

    def oracle(lin):
        ms = lin.min(-1) - rho_true * (lin.max(-1) - lin.min(-1))
        return spec.mask_scores((ms > t * (lin @ _LUMA)) & (ms > rp.min_specular) & ok, gt)["f1"]

    # noise of the share estimate m_s / lum after the pre-blur: m_s = (1 + rho) min - rho max
    lmax = total.max(-1) * vig
    s_max = np.sqrt(np.maximum(lmax, 0) * fw + rd ** 2) / fw
    s_ms = g_gain * np.sqrt((1 + rho_true) ** 2 * sigma ** 2 + rho_true ** 2 * s_max ** 2)
    s_share = s_ms / np.maximum(t_lum * vig, 1e-9)
    near = np.abs(share - t) < 2 * s_share
    deliv = cv2.GaussianBlur(np.clip(f.image.astype(np.float32), 0, 1) ** np.float32(cam.gamma), (0, 0),
                             rp.pre_sigma).astype(np.float64)
    return {"gt_px": int(gt.sum()), "mask_match": float((fr.specular == gt).mean()),
            "near_t": float(near[gt].sum() / n),
            "oracle_clean": oracle(total), "oracle_delivered": oracle(deliv),
            "ratio_f0": spec.mask_scores(spec.detect_ratio(np.ascontiguousarray(f.image[..., ::-1]), rp), gt)["f1"],
            "below_3sigma_px": float((s_lum[gt] < 3 * sigma[gt]).sum() / n),
            "below_3sigma_smooth": float((s_lum[gt] < 3 * g_gain * sigma[gt]).sum() / n),
            "share_below_t": float((share[gt] < t).sum() / n), "t": t,
            "share_median": float(np.median(share[gt])) if gt.any() else float("nan")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", default=str(ROOT / "bench/_work/specular"), help="folder of the rendered sequences")
    ap.add_argument("--presets", nargs="+", default=list(SCORING), choices=list(SCORING))
    ap.add_argument("--no-floor", action="store_true", help="skip the recall-limit table (re-renders frame 0)")
    ap.add_argument("--quiet", "-q", action="store_true", help="no render progress bars")
    args = ap.parse_args(argv)
    import simgi.dataset as sds

    rows, floors = [], []
    for preset in args.presets:
        out = ensure_rendered(preset, Path(args.cache) / preset, args.quiet)
        ds = sds.open(out)
        r = score(ds)
        frames, spp = SCORING[preset]
        for d, s in r["scores"].items():
            rows.append(f"| {preset} | {frames} x {spp} spp | {r['gt_frac']:.4f} | {d} | {s['tp']} | {s['fp']} | "
                        f"{s['fn']} | {s['precision']:.3f} | {s['recall']:.3f} | {s['f1']:.3f} |")
        if not args.no_floor:
            floors.append((preset, recall_floor(ds, preset)))
    print(f"Specular detectors vs the renderer's masks: stomach.toml, production quality, seed {SCORING_SEED} "
          "(counts summed over the frames)\n")
    print("| preset | frames | GT fraction | detector | TP | FP | FN | precision | recall | F1 |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    if floors:
        print("\nWhat limits recall (frame 0; GT pixels = the renderer's mask):\n")
        print("| preset | GT px | mask re-rendered = stored | V lum(S) < 3 sigma (pixel) | "
              "< 3 sigma (after the pre-blur) | "
              "specular share of delivered light < t | median share | share within 2 sigma of t | "
              "oracle F1 clean | oracle F1 delivered | ratio F1 (frame 0) |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for preset, fl in floors:
            print(f"| {preset} | {fl['gt_px']} | {fl['mask_match']:.4f} | "
                  f"{fl['below_3sigma_px']:.3f} | {fl['below_3sigma_smooth']:.3f} | "
                  f"{fl['share_below_t']:.3f} (t = {fl['t']}) | {fl['share_median']:.3f} | {fl['near_t']:.3f} | "
                  f"{fl['oracle_clean']:.3f} | {fl['oracle_delivered']:.3f} | {fl['ratio_f0']:.3f} |")
        print("\n(oracle = the ratio threshold with every pixel's true diffuse ratio, no median or area filter: "
              "'clean' on the noise- and vignetting-free image, 'delivered' on the sensor image; the gap between "
              "them is what sensor noise costs, the gap to the detector what estimating the ratio costs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
