"""What dominates near-light SfS depth error on rendered frames of the default stomach: an error budget.

Each row renders the same NanEye sequence of ``scenes/stomach.toml`` (preview quality unless named, static
organ so that every row sees the same geometry) with ONE departure from the solver's assumptions removed
(or, in the last rows, all of them), reconstructs it with ``recon run`` (near-light SfS + fusion with the
true poses, the command's defaults) and scores it with ``recon evaluate`` (per-frame depth RMS, no fit, % of
the mean true depth; the fused map's RMS distance to the true mesh after a rigid ICP, mm). The drop from the
baseline row is that factor's share. Departures: the specular film (highlights masked and inpainted), sensor
noise, vignetting (corrected with the calibrated field: residual only), the albedo texture (SfS assumes the
channel's mean albedo everywhere), and the solver's working resolution (``--max-side``). A further row renders
the former look of the scene (the lumen view at a fixed exposure, before 2026-12-22) for comparison, and the
last two solve the baseline frames with the film model (``--film-ior 1.47``) and without the sensor noise
model (``--no-noise-model``). Runs are cached by dataset and row, not by code: remove ``--out``'s ``run-*``
folders after a change to recon. Where the
error sits: the share of the squared depth error from the far lumen (pixels deeper than twice the frame's
median true depth) and the depth RMS without them.

Usage::

    .venv/bin/python bench/sfs_error_budget.py [--frames 20] [--start 0] [--out bench/_work/sfs_budget]
        [--md bench/results/sfs_error_budget.md]

Prints a markdown table; with ``--md`` also writes it (atomically). Datasets (keyed by their scene's hash, as
``recon validate``'s cache) and runs are kept under ``--out`` and reused when present (rerun after an
interruption continues; a changed scene default renders afresh).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from recon.evaluate import FAR_LUMEN_FACTOR, far_lumen_mask, read_depth_png  # noqa: E402
from recon.validate.cache import ensure_rendered  # noqa: E402
from simgi.config import load_scene  # noqa: E402
from simgi.dataset import open as open_dataset  # noqa: E402
from simgi.io import atomic_write_text  # noqa: E402
from simgi.presets import STOMACH_FORMER_LOOK  # noqa: E402

BIN = Path(sys.executable).parent
IDEAL = ("material.film=false", "camera.noise=false", "camera.vignetting_scale=0",
         "material.albedo_variation=0", "material.vessel_density=0")
#: (row label, scene overrides, extra ``recon run`` options)
ROWS = (
    ("baseline (preview, film, noise, vignetting, texture)", (), ()),
    ("- specular film", ("material.film=false",), ()),
    ("- sensor noise", ("camera.noise=false",), ()),
    ("- vignetting", ("camera.vignetting_scale=0",), ()),
    ("- albedo texture (uniform albedo)", ("material.albedo_variation=0", "material.vessel_density=0"), ()),
    ("ideal: all four removed", IDEAL, ()),
    ("ideal, solver at 128 px (default 64)", IDEAL, ("--max-side", "128")),
    ("former look (lumen view, fixed exposure)", STOMACH_FORMER_LOOK, ()),
    ("baseline, SfS with the film model (--film-ior 1.47)", (), ("--film-ior", "1.47")),
    ("baseline, SfS without the noise model (--no-noise-model)", (), ("--no-noise-model",)),
)


def _run(cmd: list[str]) -> None:
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-2000:]}")


def measure(label: str, overrides, run_opts, frames: int, out: Path, start: int = 0) -> dict:
    """Render (if absent), reconstruct (if absent) and score one row (frames ``start`` .. ``start + frames - 1``
    of the sequence); returns its figures."""
    tag = "".join(c if c.isalnum() else "_" for c in label)[:60]
    cfg = load_scene(REPO / "scenes" / "stomach.toml", ["peristalsis.enabled=false", *overrides])
    ds, _ = ensure_rendered(cfg, start + frames, out / "datasets")
    run = out / (f"run-{ds.name}-{tag}" if start == 0 else f"run-{ds.name}-from{start}-{tag}")
    metrics = run / "scores.json"
    if not metrics.exists():
        # the true poses (an oracle input) keep the map column about the depth alone, as in earlier budgets
        _run([str(BIN / "recon"), "run", str(ds), "-o", str(run), "-q", "--poses", "gt",
              "--frames", f"{start}:{start + frames}", *run_opts])
        _run([str(BIN / "recon"), "evaluate", str(ds), str(run), "-o", str(metrics), "-q"])
    m = json.loads(metrics.read_text())
    d, mp = m.get("depth") or {}, m.get("map") or {}
    return {"label": label, "depth_pct": d.get("mean_rms_pct"), "depth_mm": d.get("mean_rms_mm"),
            "map_mm": mp.get("rms_mm"), "map_pct": mp.get("rms_pct"), **far_lumen(ds, run)}


def far_lumen(ds_dir: Path, run: Path) -> dict:
    """Over the frames of a run: the share of the squared depth error from far-lumen pixels (true depth above
    FAR_LUMEN_FACTOR x the frame's median) and the mean per-frame depth RMS without them (% of their mean true
    depth, as the depth column)."""
    ds = open_dataset(ds_dir, verify_checksums=False)
    sq_far = sq_all = 0.0
    near_pct = []
    for f in range(len(ds)):
        path = run / "depth" / f"{f:06d}.png"
        if not path.exists():
            continue
        gt, est = ds.frame(f).depth, read_depth_png(path)
        ok = (gt > 0) & (est > 0)
        if not ok.any():
            continue
        e2 = (est - gt) ** 2
        far = ok & far_lumen_mask(gt, over=ok)
        near = ok & ~far
        sq_far, sq_all = sq_far + e2[far].sum(), sq_all + e2[ok].sum()
        near_pct.append(100 * np.sqrt(e2[near].mean()) / gt[near].mean())
    return {"far_share": sq_far / sq_all if sq_all else float("nan"),
            "near_pct": float(np.mean(near_pct)) if near_pct else float("nan")}


def table(rows: list[dict], frames: int, start: int = 0) -> str:
    base = rows[0]["depth_pct"]
    which = f"{frames} frames" if start == 0 else f"frames {start}-{start + frames - 1}"
    out = [f"# Near-light SfS error budget (NanEye, default stomach, static, {which}, "
           f"{_dt.date.today().isoformat()})", "",
           "| scene | depth RMS % (no fit) | change vs baseline (points) | depth RMS mm "
           "| far lumen's share of the squared error | depth RMS % without the far lumen "
           "| map RMS mm (rigid ICP, true poses: oracle) |",
           "|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['label']} | {r['depth_pct']:.2f} | {r['depth_pct'] - base:+.2f} | {r['depth_mm']:.2f} | "
                   f"{r['far_share']:.2f} | {r['near_pct']:.2f} | {r['map_mm']:.2f} |")
    out += ["", "Each row removes one departure from near-light SfS's assumptions (scene overrides in "
            "bench/sfs_error_budget.py); depth RMS is the mean over frames of the per-frame RMS, % of the mean "
            "true depth, with no scale fit. What remains in the ideal rows is the solver's own error: its "
            "smoothness prior across occluding rugae and depth edges, and the working resolution. Far lumen: "
            f"true depth above {FAR_LUMEN_FACTOR:g} x the frame's median true depth.", ""]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--start", type=int, default=0, help="first frame (e.g. 40: views into the lumen)")
    ap.add_argument("--out", default=str(REPO / "bench" / "_work" / "sfs_budget"))
    ap.add_argument("--md", default=None, help="also write the table to this markdown file")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for label, ov, opts in ROWS:
        rows.append(measure(label, ov, opts, a.frames, out, a.start))
        print(f"{label}: depth {rows[-1]['depth_pct']:.2f} %, map {rows[-1]['map_mm']:.2f} mm", file=sys.stderr,
              flush=True)
    md = table(rows, a.frames, a.start)
    print(md)
    if a.md:
        atomic_write_text(Path(a.md), md + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
