"""``recon evaluate DATASET RUN_DIR [-o scores.json]``: score a run folder against the dataset's ground truth.

The run folder may come from ``recon run`` or from any other method (docs/format.md, "Scoring your own
method"): ``depth/NNNNNN.png``, ``map.ply``, ``poses.txt``, each optional. Per frame: depth RMS (mm, and % of
the mean true depth) with the alignment named; the camera path: ATE after Sim(3) and SE(3) alignment, RPE,
scale error, registered fraction; the map: ICP to the true mesh (started from the path's alignment), then
point-to-surface RMS, Chamfer distance, accuracy and completeness at 1, 2 and 5 mm (:mod:`recon.evaluate`).
Nothing is written into the run folder unless ``-o`` names a file there.
"""

from __future__ import annotations

import argparse
from pathlib import Path

NAME = "evaluate"
HELP = "score a run folder (recon run's or your own method's) against the dataset's ground truth"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (format v1, with ground truth)")
    p.add_argument("run_dir", help="run folder: recon run's output, or depth/, map.ply, poses.txt of any method")
    p.add_argument("-o", "--out", default=None, help="write the scores to this JSON file (default: print only)")
    p.add_argument("--max-points", type=int, default=20000, help="map points scored (random subset), default 20000")
    p.add_argument("--depth-alignment", default=None, choices=("none", "scale-per-frame"),
                   help="alignment of the depth maps before scoring (default: run.json's, else none = metric)")
    p.add_argument("--map-scale", default=None, choices=("metric", "up-to-scale"),
                   help="the map is metric (rigid ICP) or up to scale (similarity ICP); default run.json's, "
                        "else metric")
    p.add_argument("--path-up-to-scale", action="store_true",
                   help="poses.txt is up to scale (no SE(3) ATE or scale error); default: run.json's, else mm")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars or summary")


def run(args: argparse.Namespace) -> int:
    from recon.evaluate import evaluate_run
    from simgi.errors import UserError
    from simgi.io import atomic_write_text, json_text

    if args.max_points < 100:
        raise UserError(f"--max-points {args.max_points}: expected at least 100")
    m = evaluate_run(args.dataset, args.run_dir, max_points=args.max_points, progress=not args.quiet,
                     depth_alignment=args.depth_alignment, map_scale=args.map_scale,
                     metric_path=False if args.path_up_to_scale else None)
    if args.out:
        atomic_write_text(Path(args.out), json_text(m))
    if not args.quiet:
        for line in summary_lines(m):
            print(line)
        if args.out:
            print(f"wrote {args.out}")
    return 0


def summary_lines(m: dict) -> list[str]:
    """The scores of :func:`recon.evaluate.evaluate_run` as a few readable lines."""
    lines = []
    if m.get("oracle_inputs"):
        lines.append(f"oracle inputs: {', '.join(m['oracle_inputs'])} (ground truth used by the run)")
    d = m.get("depth")
    if d:
        lines.append(f"depth ({d['alignment']}): mean RMS {d['mean_rms_mm']:.3f} mm = {d['mean_rms_pct']:.2f} % "
                     f"of the mean true depth over {len(d['frames'])} frames")
    pe = m.get("path")
    if pe:
        s = f"path: {pe['registered']}/{pe['of']} frames registered"
        if "ate_sim3" in pe:
            a = pe["ate_sim3"]
            s += (f"; ATE Sim(3) {a['rmse_mm']:.3f} mm = {a['rmse_pct']:.2f} % of the {a['path_length_mm']:.1f} mm "
                  f"path; RPE {pe['rpe']['trans_rmse_mm']:.3f} mm / {pe['rpe']['rot_rmse_deg']:.3f} deg")
        if "ate_se3" in pe:
            s += f"; ATE SE(3) {pe['ate_se3']['rmse_mm']:.3f} mm; scale error {pe['scale_error_pct']:+.2f} %"
        lines.append(s)
    mp = m.get("map")
    if mp:
        lines.append(f"map ({mp['alignment']['method']}): " + _surface_figures(mp, f" of {mp['ref_depth_mm']:.1f} mm"))
    me = m.get("mesh")
    if me:
        lines.append(f"mesh ({me['n_faces']} triangles, the map's alignment): " + _surface_figures(me))
    return lines


def _surface_figures(e: dict, of: str = "") -> str:
    """RMS, Chamfer, accuracy and completeness of a map or mesh score (``recon.evaluate.map_error``)."""
    return (f"RMS {e['rms_mm']:.3f} mm = {e['rms_pct']:.2f} %{of}; chamfer {e['chamfer_mm']:.3f} mm; accuracy@2mm "
            f"{e['accuracy']['2mm']:.3f}; completeness@2mm {e['completeness']['2mm']:.3f}")
