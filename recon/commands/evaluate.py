"""``recon evaluate DATASET OUT -o metrics.json``: score a ``recon run`` folder against ground truth.

Per frame: depth RMS (mm, and % of the mean true depth of the scored pixels) with the alignment named
(``none`` for metric methods, ``scale-per-frame`` for up-to-scale ones). The map: ICP to the true mesh
(rigid, or similarity for up-to-scale maps), then point-to-surface RMS, Chamfer distance, accuracy and
completeness at 1, 2 and 5 mm (see :mod:`recon.evaluate`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

NAME = "evaluate"
HELP = "score a `recon run` output folder against the dataset's ground truth"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (format v1)")
    p.add_argument("run_dir", help="output folder of `recon run`")
    p.add_argument("-o", "--out", default=None, help="metrics JSON to write (default RUN_DIR/metrics.json)")
    p.add_argument("--max-points", type=int, default=20000, help="map points scored (random subset), default 20000")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or summary")


def run(args: argparse.Namespace) -> int:
    from recon.evaluate import evaluate_run
    from simgi.io import atomic_write_text

    m = evaluate_run(args.dataset, args.run_dir, max_points=args.max_points, progress=not args.quiet)
    out = Path(args.out) if args.out else Path(args.run_dir) / "metrics.json"
    atomic_write_text(out, json.dumps(m, indent=1, default=float))
    if not args.quiet:
        d = m.get("depth")
        if d:
            print(f"depth ({d['alignment']}): mean RMS {d['mean_rms_mm']:.3f} mm = {d['mean_rms_pct']:.2f} % "
                  f"of the mean true depth over {len(d['frames'])} frames")
        mp = m.get("map")
        if mp:
            print(f"map ({mp['alignment']['method']}): RMS {mp['rms_mm']:.3f} mm = {mp['rms_pct']:.2f} % of "
                  f"{mp['ref_depth_mm']:.1f} mm; chamfer {mp['chamfer_mm']:.3f} mm; accuracy@2mm "
                  f"{mp['accuracy']['2mm']:.3f}; completeness@2mm {mp['completeness']['2mm']:.3f}")
        print(f"wrote {out}")
    return 0
