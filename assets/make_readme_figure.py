"""Write assets/overview.png, the README's figure: one rendered frame beside its ground truth (depth, normals,
specular mask), and the map recon reconstructs from the frames alone, on the true mesh.

    .venv/bin/python assets/make_readme_figure.py [--frames 30] [--work bench/_work/readme]

Renders the default open-patch scene (NanEye, preview), runs ``recon.pipeline.reconstruct`` with the estimated
camera path, scores it with ``recon.evaluate`` and draws both panels. Regenerated, never edited by hand.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--work", default=str(REPO / "bench" / "_work" / "readme"))
    ap.add_argument("--reuse", action="store_true", help="keep an earlier reconstruction in --work")
    ap.add_argument("-o", "--out", default=str(REPO / "assets" / "overview.png"))
    a = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import simgi.dataset
    from recon.evaluate import evaluate_run
    from recon.pipeline import RunConfig, reconstruct
    from recon.sfm import SfmOptions
    from recon.validate.cache import ensure_rendered
    from recon.validate.plots import overlay_png
    from simgi.config import load_scene

    work = Path(a.work)
    cfg = load_scene(REPO / "scenes" / "open_stomach.toml", ["render.quality=preview", "render.spp=16"])
    ds_path, _ = ensure_rendered(cfg, a.frames, work / "cache", quiet=False)
    run = work / "run"
    if not (a.reuse and (run / "map.ply").exists()):
        reconstruct(ds_path, RunConfig(sfm=SfmOptions(deterministic=True), quiet=False), run)
    m = evaluate_run(ds_path, run)
    overlay = work / "overlay.png"
    overlay_png(ds_path, run, np.asarray(m["map"]["alignment"]["T"]), overlay,
                title="")
    ds = simgi.dataset.open(ds_path)
    fr = ds[a.frames // 2]
    fig = plt.figure(figsize=(14, 3.9))
    gs = fig.add_gridspec(1, 5, width_ratios=[1, 1, 1, 1, 1.9])
    depth = np.where(fr.depth > 0, fr.depth, np.nan)
    panels = [(np.clip(fr.image * 1.6, 0, 1), "rgb (display gain x1.6)", None),
              (depth, "true z-depth, mm", "turbo_r"), ((fr.normals + 1) / 2 * (fr.depth[..., None] > 0),
                                                        "true normals (camera frame)", None),
              (fr.specular, "true specular mask", "gray")]
    for k, (img, title, cmap) in enumerate(panels):
        ax = fig.add_subplot(gs[0, k])
        im = ax.imshow(img, cmap=cmap)
        if k == 1:
            fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    ax = fig.add_subplot(gs[0, 4])
    ax.imshow(plt.imread(overlay))
    ax.axis("off")
    ax.set_title(f"recon's map from the {a.frames} frames alone, on the true mesh\n(RMS {m['map']['rms_mm']:.2f} mm; "
                 "colour: distance to the mesh, mm)", fontsize=9)
    fig.suptitle(f"simgi NanEye frame {fr.index} of the open wall patch, with its exact labels; recon's map from the "
                 "frames alone", fontsize=10)
    fig.tight_layout()
    fig.savefig(a.out, dpi=90)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
