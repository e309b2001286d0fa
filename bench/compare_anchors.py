"""Near-light SfS with and without the anchors of the estimated path (``RunConfig.anchors``), same frames.

    .venv/bin/python bench/compare_anchors.py [--cases naneye:open,voyager:closed] [--frames 100]
        [--pull 1e-4,1e-3] [--work bench/_work/anchors] [-o FILE]

For each ``preset:scene`` (the validation's sequences, seed 0, preview at 16 spp, cached in
``bench/_work/cache``): ``recon.pipeline.reconstruct`` with near-light SfS, the estimated path (deterministic
SfM) and fusion, scored by ``recon.validate.pipeline.reconstruct_and_score``; then the same with
``anchors=True`` on the first run's per-frame SfS depth (``depth_dir``: the same SfS, the correction alone
differs). No ground truth enters either run. Prints a markdown table (and writes it to ``-o``): per-frame
depth RMS (% of the mean true depth, alignment none) and map RMS after a rigid ICP (mm and %). A comparison,
not part of ``make bench``.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402, F401  (numpy before pycolmap: the other order crashes on this machine)

from simgi.io import atomic_write_text  # noqa: E402


def one_case(preset: str, scene: str, frames: int, work: Path, pulls: tuple[float, ...] = ()) -> list[dict]:
    """The plain and the anchored run of one sequence, and one anchored run per ``pulls`` value
    (``AnchorOptions.pull``, the rest at the defaults); their figures."""
    import recon.sfs.anchors as anchors
    from recon.pipeline import RunConfig
    from recon.sfm import SfmOptions
    from recon.validate.cache import ensure_rendered
    from recon.validate.pipeline import reconstruct_and_score
    from recon.validate.plan import Plan, scene_config

    cfg = scene_config(scene, preset, 0, Plan(cameras=(preset,), groups=(frames,), repeats=1))
    ds, _ = ensure_rendered(cfg, frames, REPO / "bench" / "_work" / "cache", quiet=False)
    out = work / f"{preset}-{scene}-{frames}"
    base = RunConfig(sfs="near-light", map="fusion", poses="estimate", sfm=SfmOptions(deterministic=True))
    rows = []
    anchored = dataclasses.replace(base, anchors=True, depth_dir=str(out / "plain" / "depth"))
    runs = [("without anchors", base, "plain", None), ("with anchors", anchored, "anchored", None)]
    runs += [(f"with anchors, pull {p:g}", anchored, f"pull{p:g}", p) for p in pulls]
    defaults = anchors.AnchorOptions
    for name, run_cfg, folder, pull in runs:
        t0 = time.perf_counter()
        # the pipeline builds AnchorOptions() itself: a pull other than the default goes in through the class
        anchors.AnchorOptions = defaults if pull is None else functools.partial(defaults, pull=pull)
        try:
            r = reconstruct_and_score(ds, list(range(frames)), run_cfg, out / folder)
        finally:
            anchors.AnchorOptions = defaults
        rows.append({"preset": preset, "scene": scene, "frames": frames, "case": name, "depth_pct": r["depth_rms_pct"],
                     "map_mm": r["map_rms_mm"], "map_pct": r["map_rms_pct"], "registered": r["registered"],
                     "seconds": time.perf_counter() - t0, "anchors_s": (r.get("timings") or {}).get("anchors_s")})
        print(f"[anchors] {preset} {scene}: {name}: depth {r['depth_rms_pct']:.3f} %, map {r['map_rms_mm']:.4f} mm",
              file=sys.stderr, flush=True)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="naneye:open,naneye:closed,voyager:open,voyager:closed")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--work", default=str(REPO / "bench" / "_work" / "anchors"))
    ap.add_argument("--pull", default="", help="comma-separated AnchorOptions.pull values to run as well")
    ap.add_argument("-o", "--out", default=None)
    a = ap.parse_args(argv)
    rows = []
    for case in a.cases.split(","):
        preset, scene = case.split(":")
        rows += one_case(preset, scene, a.frames, Path(a.work),
                         tuple(float(p) for p in a.pull.split(",") if p.strip()))
    lines = [f"# Near-light SfS with and without anchors ({a.frames} frames, seed 0, estimated path)", "",
             f"`.venv/bin/python bench/compare_anchors.py --cases {a.cases} --frames {a.frames}"
             + (f" --pull {a.pull}" if a.pull else "") + "`", "",
             "| sequence | case | per-frame depth RMS % | map RMS mm | map RMS % | registered | run s (anchors s) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        an = f" ({r['anchors_s']:.1f})" if r["anchors_s"] is not None else ""
        lines.append(f"| {r['preset']} {r['scene']} | {r['case']} | {r['depth_pct']:.3f} | {r['map_mm']:.4f} | "
                     f"{r['map_pct']:.3f} | {r['registered']} | {r['seconds']:.0f}{an} |")
    md = "\n".join(lines) + "\n"
    print(md)
    if a.out:
        atomic_write_text(Path(a.out), md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
