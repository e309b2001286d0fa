"""Map scoring: ICP's nearest-neighbour search (bounded or not, which KD-tree) and the closest points, same run.

    .venv/bin/python bench/compare_scoring_speed.py [--run DIR] [--repeats 2] [-o bench/results/scoring_speed.md]

Scores one ``recon run`` folder with ``recon.evaluate.evaluate_run`` (map RMS after ICP to the true mesh, depth
RMS) in four ways in turn, ``--repeats`` times each, in one process: the former scoring (unbounded search,
scipy's default KD-tree, trimesh's closest points), the bounded search (``ICP_SEARCH_BOUND``: each ICP query
searches no farther than that times the previous trimming distance, falling back when that would change the
answer) on the default tree, the bounded search on the sliding-midpoint tree of ``recon.evaluate.surface_tree``,
and that with VTK's closest points (``recon.evaluate.surface_distance``, the current scoring); checks that all give
the same alignment to the last bit and the same RMS to rounding. Without ``--run`` it first reconstructs the 100-frame
NanEye closed stomach of the validation (seed 0, preview, 16 spp, cached in ``bench/_work/cache``) with
near-light SfS fused along the true camera path (an oracle input, but only the scoring is timed here). A
comparison, not part of ``make bench``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from simgi.io import atomic_write_text  # noqa: E402

#: The map RMS of VTK's and of trimesh's exact closest points may differ by rounding only (mm).
RMS_ROUNDING_MM = 1e-9


def default_run() -> Path:
    """The 100-frame NanEye closed-stomach map along the true path (reconstructed once, then reused)."""
    from recon.pipeline import RunConfig, reconstruct
    from recon.validate.cache import ensure_rendered
    from recon.validate.plan import Plan, scene_config

    out = REPO / "bench" / "_work" / "scoring_speed" / "naneye-closed-100-true-poses"
    if not (out / "map.ply").exists():
        plan = Plan(cameras=("naneye",), groups=(100,), repeats=1)
        ds, _ = ensure_rendered(scene_config("closed", "naneye", 0, plan), 100, REPO / "bench" / "_work" / "cache",
                                quiet=False)
        reconstruct(ds, RunConfig(sfs="near-light", map="fusion", poses="gt", quiet=False), out)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default=None, help="a recon run folder (default: see the module docstring)")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--note", default="", help="a line for the report's end (e.g. what else ran on the machine)")
    ap.add_argument("-o", "--out", default=str(REPO / "bench" / "results" / "scoring_speed.md"))
    a = ap.parse_args(argv)
    import datetime as dt
    import os

    import recon.evaluate as ev

    run = Path(a.run) if a.run else default_run()
    dataset = json.loads((run / "run.json").read_text())["dataset"]
    bounded, tree, dist = ev.ICP_SEARCH_BOUND, ev.surface_tree, ev.surface_distance

    def default_tree(points):
        return cKDTree(np.asarray(points, np.float64))

    def trimesh_distance(mesh, points):
        import trimesh

        return trimesh.proximity.closest_point(mesh, np.asarray(points, np.float64))[1]

    cases = [("unbounded search, scipy's default tree, trimesh's closest points (the former scoring)", np.inf,
              default_tree, trimesh_distance),
             ("bounded search, scipy's default tree, trimesh's closest points", bounded, default_tree,
              trimesh_distance),
             ("bounded search, sliding-midpoint tree, trimesh's closest points (2026-12-20)", bounded, tree,
              trimesh_distance),
             ("bounded search, sliding-midpoint tree, VTK's closest points (now)", bounded, tree, dist)]
    times: dict[str, list[float]] = {c[0]: [] for c in cases}
    results: dict[str, tuple] = {}
    for _ in range(a.repeats):
        for name, factor, build, closest in cases:
            ev.ICP_SEARCH_BOUND, ev.surface_tree, ev.surface_distance = factor, build, closest
            t0 = time.perf_counter()
            m = ev.evaluate_run(dataset, run, max_points=20000)
            times[name].append(time.perf_counter() - t0)
            results[name] = (m["map"]["rms_mm"], m["map"]["alignment"]["T"])
            print(f"[scoring_speed] {name}: {times[name][-1]:.1f} s, map RMS {m['map']['rms_mm']:.4f} mm", flush=True)
    ev.ICP_SEARCH_BOUND, ev.surface_tree, ev.surface_distance = bounded, tree, dist
    # ICP does not use the closest points: its alignment must be the same to the last bit, the RMS to rounding
    same_T = all(results[c[0]][1] == results[cases[0][0]][1] for c in cases)
    rms_diff = max(abs(results[c[0]][0] - results[cases[0][0]][0]) for c in cases)
    same = same_T and rms_diff < RMS_ROUNDING_MM
    med = {k: float(np.median(v)) for k, v in times.items()}
    t0_ = med[cases[0][0]]
    where = run.relative_to(REPO) if run.is_relative_to(REPO) else run
    lines = [f"# Map scoring: ICP's nearest-neighbour search ({dt.date.today().isoformat()}, {os.cpu_count()} cores)",
             "", f"`.venv/bin/python bench/compare_scoring_speed.py{' --run ' + a.run if a.run else ''} "
             f"--repeats {a.repeats}`: `recon.evaluate.evaluate_run` on `{where}` "
             "(map RMS after ICP to the true mesh, 20000 map points, and the depth RMS), the cases in turn, in one "
             f"process; median seconds of each. Bounded: `ICP_SEARCH_BOUND` = {bounded:g}; the tree: the KD-tree of "
             "the target sample, the map and its subset (`recon.evaluate.surface_tree`).", "",
             "| case | seconds (median) | all runs | map RMS mm | ratio to the former |", "|---|---|---|---|---|"]
    lines += [f"| {name} | {med[name]:.1f} | {', '.join(f'{t:.1f}' for t in times[name])} | "
              f"{results[name][0]:.4f} | {med[name] / t0_:.2f} |" for name, _, _, _ in cases]
    lines += ["", f"Same alignment to the last bit in every case: {'yes' if same_T else 'NO'}; largest difference of "
              f"the map RMS: {rms_diff:.1e} mm (the two closest-point codes round differently)."]
    if a.note:
        lines += ["", a.note]
    atomic_write_text(Path(a.out), "\n".join(lines) + "\n")
    print(f"wrote {a.out}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
