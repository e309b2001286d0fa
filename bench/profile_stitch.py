"""Where the stitcher spends its time: ``cProfile`` of :func:`recon.stitch.stitch` on a rendered dataset.

    .venv/bin/python bench/profile_stitch.py --dataset DIR [--frames 0:30] [--top 25] [--no-blend] [--threads 1]

The frames are read and undistorted (alpha 0.5) as ``recon stitch`` does, then one stitch runs under the
profiler. Prints the stitcher's own stage timings (``metrics["timings"]``) and the functions with the
largest own time and cumulative time, as markdown.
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

from recon.frames import read_frames  # noqa: E402
from recon.stitch import StitchParams, prepare_frames, stitch  # noqa: E402


def _table(stats: pstats.Stats, key: str, top: int, total: float) -> list[str]:
    """Markdown rows of the ``top`` functions by ``key``.

    Parameters
    ----------
    stats : pstats.Stats
        The profile.
    key : str
        ``tottime`` (own time) or ``cumtime`` (cumulative).
    top : int
        Rows listed.
    total : float
        Total own time (s), the 100 % of the shares.

    Returns
    -------
    list of str
        Markdown lines.
    """
    rows = []
    for (fname, line, func), (_cc, nc, tt, ct, _callers) in stats.stats.items():
        rows.append((tt if key == "tottime" else ct, tt, ct, nc, f"{Path(fname).name}:{line}({func})"))
    rows.sort(key=lambda r: -r[0])
    out = ["| function | calls | own s | own % | cumulative s | cumulative % |", "|---|---|---|---|---|---|"]
    for _, tt, ct, nc, name in rows[:top]:
        out.append(f"| `{name}` | {nc} | {tt:.2f} | {100 * tt / total:.1f} | {ct:.2f} | {100 * ct / total:.1f} |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", required=True, help="a simgi dataset folder")
    ap.add_argument("--frames", default="0:30", help="frame selection A:B[:S]")
    ap.add_argument("--top", type=int, default=25, help="functions listed per table")
    ap.add_argument("--no-blend", action="store_true", help="registration only")
    ap.add_argument("--threads", type=int, default=1,
                    help="StitchParams.threads (default 1: the profiler sees the main thread only)")
    ap.add_argument("--dump", default=None, help="also write the raw profile (pstats) here")
    a = ap.parse_args(argv)
    seq = read_frames(a.dataset, a.frames)
    frames, masks, K_new = prepare_frames(seq.images, seq.K, seq.dist, 0.5)
    params = StitchParams(blend=not a.no_blend, threads=a.threads)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    r = stitch(frames, K_new, params, masks, rng=0)
    prof.disable()
    wall = time.perf_counter() - t0
    if a.dump:
        prof.dump_stats(a.dump)
    stats = pstats.Stats(prof, stream=io.StringIO())
    total = sum(v[2] for v in stats.stats.values())
    tm = r.metrics.get("timings", {})
    out = [f"## {Path(a.dataset).name}, frames {a.frames} ({len(frames)} frames, {frames[0].shape[1]}x"
           f"{frames[0].shape[0]}), blend {not a.no_blend}", "",
           f"Registered {len(r.registered)}, pairs tested {r.metrics.get('pairs_tested')}, accepted "
           f"{r.metrics.get('pairs_accepted')}, loop pairs added {r.metrics.get('loop_pairs_added')}; wall "
           f"{wall:.1f} s under the profiler.", "", "| stage | s | % |", "|---|---|---|"]
    for k, v in tm.items():
        if k != "total_s":
            out.append(f"| {k} | {v:.2f} | {100 * v / tm.get('total_s', wall):.1f} |")
    out.append(f"| total_s | {tm.get('total_s', wall):.2f} | 100 |")
    out += ["", "By own time:", ""] + _table(stats, "tottime", a.top, total)
    out += ["", "By cumulative time:", ""] + _table(stats, "cumtime", a.top, total)
    print("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
