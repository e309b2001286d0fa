"""Near-light SfS per frame: the two linear solvers, with and without the video warm start, on the same frames.

    .venv/bin/python bench/compare_sfs_solver.py [--frames 20] [--preset naneye] [--scene closed] [-o FILE]

Runs ``recon.pipeline.reconstruct`` (near-light SfS at the default 64 px cap, no map, no camera path) on the
first frames of the validation's closed stomach or open patch (seed 0, preview, 16 spp; cached in
``bench/_work/cache``) once per case, in one process: ``RunConfig.sfs_solver`` (``superlu`` or ``cg``),
``RunConfig.warm_start`` (each frame from the previous frame's depth, afresh every N frames) and
``RunConfig.warm_iterations``. The former default (SuperLU, every frame afresh) runs first and last (the
spread of the baseline's time). Reported: CPU time per frame of the whole reconstruction (preprocessing
included) beside the camera's frame interval, its ratio to the baseline's, and the per-frame depth RMS
against the true depth (``recon.evaluate``, alignment none). A comparison, not part of ``make bench`` (its
name does not start with ``bench_``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simgi.io import atomic_write_text  # noqa: E402

#: (label, RunConfig overrides) of the cases; the first, the former default, is the baseline.
BASELINE = {"sfs_solver": "superlu", "warm_start": 0}
CASES = (("SuperLU, every frame afresh (the former default)", BASELINE),
         ("conjugate gradients, every frame afresh", {"sfs_solver": "cg", "warm_start": 0}),
         ("conjugate gradients, warm start, 1 iteration", {"warm_iterations": 1}),
         ("conjugate gradients, warm start, 2 iterations (the default)", {}),
         ("conjugate gradients, warm start, 6 iterations", {"warm_iterations": 6}),
         ("conjugate gradients, warm start every 50, 2 iterations", {"warm_start": 50}))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="naneye")
    ap.add_argument("--scene", default="closed", choices=("closed", "open"))
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--note", default="", help="a line for the report's end (e.g. what else ran on the machine)")
    ap.add_argument("-o", "--out", default=str(REPO / "bench" / "results" / "sfs_solver.md"))
    a = ap.parse_args(argv)
    import datetime as dt
    import os

    from recon.evaluate import evaluate_run
    from recon.pipeline import RunConfig, reconstruct
    from recon.validate.cache import ensure_rendered
    from recon.validate.plan import Plan, scene_config

    work = REPO / "bench" / "_work"
    plan = Plan(cameras=(a.preset,), groups=(100,), repeats=1)
    ds, _ = ensure_rendered(scene_config(a.scene, a.preset, 0, plan), 100, work / "cache", quiet=False)
    import simgi.dataset

    interval_ms = 1000.0 / float(simgi.dataset.open(ds, verify_checksums=False).camera.fps)
    cases = list(CASES) + [("the former default again", BASELINE)]
    rows = []
    for k, (name, over) in enumerate(cases):
        out = work / "sfs_solver" / f"case{k}"
        t0 = time.process_time()
        reconstruct(ds, RunConfig(sfs="near-light", map="none", poses="none", frames=tuple(range(a.frames)),
                                  quiet=True, **over), out)
        cpu_ms = 1000.0 * (time.process_time() - t0) / a.frames
        d = evaluate_run(ds, out)["depth"]
        rows.append((name, cpu_ms, d["mean_rms_pct"], d["mean_rms_mm"]))
        print(f"[sfs_solver] {name}: {cpu_ms:.0f} ms CPU per frame, depth RMS {d['mean_rms_pct']:.3f} %",
              flush=True)
    base = 0.5 * (rows[0][1] + rows[-1][1])
    lines = [f"# Near-light SfS: solver and warm start compared ({dt.date.today().isoformat()}, "
             f"{os.cpu_count()} cores)", "",
             f"`.venv/bin/python bench/compare_sfs_solver.py --preset {a.preset} --scene {a.scene} "
             f"--frames {a.frames}`: "
             f"`recon.pipeline.reconstruct` (near-light SfS, 64 px cap, map none) on frames 0-{a.frames - 1} of the "
             f"validation's {'closed stomach' if a.scene == 'closed' else 'open patch'}, once per case in one "
             "process; CPU time per frame of the whole "
             "reconstruction (preprocessing included; the frame interval is "
             f"{interval_ms:.1f} ms), ratio to the mean of the two baseline runs; warm start = each frame from "
             "the previous frame's depth, afresh every 10 unless said; depth RMS against the true depth, "
             "mean over frames, alignment none.", "",
             "| case | CPU ms per frame | x frame interval | ratio to the baseline | depth RMS % | depth RMS mm |",
             "|---|---|---|---|---|---|"]
    for name, cpu_ms, pct, mm in rows:
        lines.append(f"| {name} | {cpu_ms:.0f} | {cpu_ms / interval_ms:.1f} | {cpu_ms / base:.2f} | {pct:.3f} | "
                     f"{mm:.3f} |")
    if a.note:
        lines += ["", a.note]
    text = "\n".join(lines) + "\n"
    atomic_write_text(Path(a.out), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
