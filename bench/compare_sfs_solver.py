"""Near-light SfS with its sparse solves done by SuperLU (the solver's) or by conjugate gradients, same frames.

    .venv/bin/python bench/compare_sfs_solver.py [--frames 20] [--preset naneye] [-o bench/results/sfs_solver.md]

Runs ``recon.pipeline.reconstruct`` (near-light SfS at the default 64 px cap, no map, no camera path) on the
first frames of the validation's closed stomach (seed 0, preview, 16 spp; cached in ``bench/_work/cache``) once
per linear solver, in one process, with ``recon.sfs.near_light._solve_spd`` replaced for the candidates:
Jacobi-preconditioned conjugate gradients at two tolerances. SuperLU runs first and last (the spread of the
baseline's time). Reported: CPU time of the whole reconstruction per solver, its ratio to SuperLU's, and the
per-frame depth RMS against the true depth (``recon.evaluate``, alignment none). A comparison, not part of
``make bench`` (its name does not start with ``bench_``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simgi.io import atomic_write_text  # noqa: E402

#: Conjugate-gradient tolerances compared (relative residual).
CG_RTOLS = (1e-6, 1e-4)
#: Conjugate-gradient iterations at most per solve.
CG_MAXITER = 1000


def cg_solver(rtol: float):
    """A drop-in for ``_solve_spd``: Jacobi-preconditioned conjugate gradients to relative residual ``rtol``."""
    from scipy import sparse
    from scipy.sparse import linalg as spl

    def solve(A, b):
        A = sparse.csr_matrix(A)
        x, _ = spl.cg(A, b, M=sparse.diags(1.0 / A.diagonal()), rtol=rtol, maxiter=CG_MAXITER)
        return x
    return solve


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="naneye")
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--note", default="", help="a line for the report's end (e.g. what else ran on the machine)")
    ap.add_argument("-o", "--out", default=str(REPO / "bench" / "results" / "sfs_solver.md"))
    a = ap.parse_args(argv)
    import datetime as dt
    import os

    import recon.sfs.near_light as nl
    from recon.evaluate import evaluate_run
    from recon.pipeline import RunConfig, reconstruct
    from recon.validate.cache import ensure_rendered
    from recon.validate.plan import Plan, scene_config

    work = REPO / "bench" / "_work"
    plan = Plan(cameras=(a.preset,), groups=(100,), repeats=1)
    ds, _ = ensure_rendered(scene_config("closed", a.preset, 0, plan), 100, work / "cache", quiet=False)
    superlu = nl._solve_spd
    cases = [("SuperLU (the solver's)", superlu)] + [(f"conjugate gradients, rtol {t:g}", cg_solver(t))
                                                     for t in CG_RTOLS] + [("SuperLU again", superlu)]
    rows = []
    try:
        for k, (name, fn) in enumerate(cases):
            nl._solve_spd = fn
            out = work / "sfs_solver" / f"case{k}"
            t0 = time.process_time()
            reconstruct(ds, RunConfig(sfs="near-light", map="none", poses="none", frames=tuple(range(a.frames))),
                        out)
            cpu = time.process_time() - t0
            d = evaluate_run(ds, out)["depth"]
            rows.append((name, cpu, d["mean_rms_pct"], d["mean_rms_mm"]))
            print(f"[sfs_solver] {name}: {cpu:.1f} s CPU, depth RMS {d['mean_rms_pct']:.3f} %", flush=True)
    finally:
        nl._solve_spd = superlu
    base = 0.5 * (rows[0][1] + rows[-1][1])
    lines = [f"# Near-light SfS: sparse solver compared ({dt.date.today().isoformat()}, {os.cpu_count()} cores)", "",
             f"`.venv/bin/python bench/compare_sfs_solver.py --preset {a.preset} --frames {a.frames}`: "
             f"`recon.pipeline.reconstruct` (near-light SfS, 64 px cap, map none) on frames 0-{a.frames - 1} of the "
             "validation's closed stomach, once per solver in one process; CPU time of the whole reconstruction "
             "(preprocessing included), ratio to the mean of the two SuperLU runs; depth RMS against the true "
             "depth, mean over frames, alignment none.", "",
             "| solver | CPU s | ratio to SuperLU | depth RMS % | depth RMS mm |", "|---|---|---|---|---|"]
    for name, cpu, pct, mm in rows:
        lines.append(f"| {name} | {cpu:.1f} | {cpu / base:.2f} | {pct:.3f} | {mm:.3f} |")
    if a.note:
        lines += ["", a.note]
    text = "\n".join(lines) + "\n"
    atomic_write_text(Path(a.out), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
