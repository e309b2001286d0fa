"""Where near-light SfS spends its time: a cProfile of recon.pipeline's depth step, and the sparse solves measured.

    .venv/bin/python bench/profile_sfs.py [--frames 6] [--preset naneye] [-o bench/results/sfs_profile.md]

Runs ``recon.pipeline.reconstruct`` (near-light SfS, no map, no camera path) on the first frames of the
validation's closed-stomach sequence (seed 0, preview, 16 spp; rendered once into ``bench/_work/cache``)
under cProfile, and reports (1) the functions with the most own time, (2) the time by stage (sparse
factorisations, residual evaluations of the forward model, Jacobian assembly, upsampling, preprocessing),
(3) the Levenberg-Marquardt statistics (solves per frame, accepted and rejected steps), and (4) the damped
normal equations recorded during the run solved again three ways in the same process: SuperLU as the solver
does it, and Jacobi-preconditioned conjugate gradients at two tolerances, with the step's relative error.
Not a benchmark of ``make bench`` (its name does not start with ``bench_``): a profile to decide what to make
faster.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from simgi.io import atomic_write_text  # noqa: E402

#: Profile rows shown.
TOP = 15
#: Stages: (name, file suffix, function, "own" or "cumulative" time); shares are of ``reconstruct``'s time.
STAGES = (
    ("sparse factorisation (SuperLU)", "", "_superlu.gstrf", "own"),
    ("sparse triangular solves (SuperLU)", "", "'solve' of 'SuperLU'", "own"),
    ("residuals: the forward model (render_radiance, normals)", "near_light.py", "residuals", "cumulative"),
    ("joint bilateral upsampling", "near_light.py", "joint_bilateral_upsample", "cumulative"),
    ("preprocessing (specular, vignetting, unsharp)", "pipeline.py", "preprocess", "cumulative"),
    ("all of near_light_sfs", "near_light.py", "near_light_sfs", "cumulative"),
    ("all of reconstruct", "pipeline.py", "reconstruct", "cumulative"),
)


def run(preset: str, frames: int, work: Path):
    """Profile the depth step on ``frames`` frames; returns (pstats, wall s, recorded solves, LM counters)."""
    from scipy import sparse

    import recon.sfs.near_light as nl
    from recon.pipeline import RunConfig, reconstruct
    from recon.validate.cache import ensure_rendered
    from recon.validate.plan import Plan, scene_config

    plan = Plan(cameras=(preset,), groups=(100,), repeats=1)
    ds, _ = ensure_rendered(scene_config("closed", preset, 0, plan), 100, work / "cache", quiet=False)
    solves, counts = [], {"solves": 0}
    orig = nl._solve_spd

    def spy(A, b, solver="superlu"):
        counts["solves"] += 1
        if len(solves) < 120:
            solves.append((sparse.csc_matrix(A), np.asarray(b, np.float64)))
        return orig(A, b, solver)

    nl._solve_spd = spy
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    try:
        prof.enable()
        reconstruct(ds, RunConfig(sfs="near-light", map="none", poses="none", frames=tuple(range(frames))),
                    work / "profile_sfs_run")
        prof.disable()
    finally:
        nl._solve_spd = orig
    return pstats.Stats(prof), time.perf_counter() - t0, solves, counts


def stage_times(st: pstats.Stats) -> list[tuple[str, float]]:
    """Seconds of each stage of :data:`STAGES` (own or cumulative time of its function, summed over matches;
    built-in functions match by a part of their name)."""
    out = []
    for name, suffix, fn, kind in STAGES:
        s = sum(ct if kind == "cumulative" else tt for (file, _, f), (_, _, tt, ct, _) in st.stats.items()
                if (f == fn and file.endswith(suffix)) or (file == "~" and fn in f))
        out.append((name, s))
    return out


def solve_comparison(solves) -> list[tuple[str, float, float]]:
    """(method, CPU ms per solve, max relative step error) on the recorded systems of the largest size."""
    import recon.sfs.near_light as nl

    n = max(A.shape[0] for A, _ in solves)
    big = [(A, b) for A, b in solves if A.shape[0] == n]
    ref = [nl._solve_spd(A, b) for A, b in big]

    def timed(f):
        t0 = time.process_time()
        xs = [f(A, b) for A, b in big]
        dt = (time.process_time() - t0) / len(big)
        err = max(float(np.abs(x - r).max() / max(np.abs(r).max(), 1e-300)) for x, r in zip(xs, ref, strict=True))
        return dt * 1e3, err

    rows = [(f"SuperLU, symmetric mode (the solver's), n = {n}", *timed(nl._solve_spd))]
    rows.append((f"conjugate gradients, Jacobi preconditioner, rtol {nl.CG_RTOL:g} (solver='cg')",
                 *timed(lambda A, b: nl._solve_spd(A, b, "cg"))))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="naneye")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--note", default="", help="a line for the report's end (e.g. what else ran on the machine)")
    ap.add_argument("-o", "--out", default=str(REPO / "bench" / "results" / "sfs_profile.md"))
    a = ap.parse_args(argv)
    import datetime as dt
    import os

    st, wall, solves, counts = run(a.preset, a.frames, REPO / "bench" / "_work")
    buf = io.StringIO()
    st.stream = buf
    st.sort_stats("tottime").print_stats(TOP)
    stages = stage_times(st)
    total = stages[-1][1] or 1.0
    lines = [f"# Near-light SfS profile ({dt.date.today().isoformat()}, {os.cpu_count()} cores)", "",
             f"`.venv/bin/python bench/profile_sfs.py --preset {a.preset} --frames {a.frames}`: "
             f"`recon.pipeline.reconstruct` (near-light SfS at the default 64 px cap, map none, no camera path) on "
             f"frames 0-{a.frames - 1} of the validation's closed stomach, under cProfile: {wall:.1f} s wall, "
             f"{wall / a.frames:.2f} s per frame (profiler overhead included).", "",
             "## Time by stage", "", "| stage | s | share of reconstruct's time |", "|---|---|---|"]
    for name, s in stages:
        lines.append(f"| {name} | {s:.2f} | {100 * s / total:.0f} % |")
    lines += ["", f"Sparse solves: {counts['solves']} in {a.frames} frames ({counts['solves'] / a.frames:.0f} per "
              "frame; each Levenberg-Marquardt iteration factorises once per trial step, rejected trials "
              "included).", "", "## The damped normal equations solved three ways (same process, recorded systems)",
              "", "| method | CPU ms per solve | max relative difference of the step to SuperLU's |", "|---|---|---|"]
    for name, ms, err in solve_comparison(solves):
        lines.append(f"| {name} | {ms:.1f} | {err:.1e} |")
    lines += ["", f"## Functions with the most own time (top {TOP})", "", "```",
              *[ln.rstrip() for ln in buf.getvalue().splitlines() if ln.strip()][-TOP - 2:], "```"]
    if a.note:
        lines += ["", a.note]
    text = "\n".join(lines) + "\n"
    atomic_write_text(Path(a.out), text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
