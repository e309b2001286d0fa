"""The specular detectors on each look of bench_realism.py: what the realism-tuned look does to them.

    .venv/bin/python bench/compare_specular_looks.py [--presets naneye] [--looks former default tuned+ae]
                                                     [--seeds 0 1] [--frames 4] [--spp 4]

For each preset and look (:data:`bench_realism.LOOKS`: ``former`` the lumen view the scene had until
2026-12-22, ``default`` the scene as it ships, the realism-tuned look; ``tuned`` / ``tuned+ae`` that look as
first measured, without / with auto-exposure), ``--frames`` frames spread over a 6 s sequence of
``scenes/stomach.toml`` per seed (peristalsis off, preview quality) are rendered in memory; each detector of
:mod:`recon.specular` (defaults, tuned on other renders) runs on the delivered image and is scored against the
renderer's mask. Pixel counts are summed over the frames before precision, recall and F1. Also reported: the
share of the frame the ground truth marks, the share each detector marks, and the mean exposure. A
comparison, not part of ``make bench`` (its name does not start with ``bench_``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_realism import LOOKS, look_frames  # noqa: E402

from recon.specular import detect_specular, scores_from_counts  # noqa: E402
from simgi.io import atomic_write_text  # noqa: E402

#: Detectors scored (recon run's default ``turan`` and the better-F1 ``ratio``).
DETECTORS = ("ratio", "turan")
#: Sequence length the frames are spread over (s): long enough for the mixed view to swing through its range.
DURATION_S = 6.0


def score_look(preset: str, keys: tuple[str, ...], seeds: list[int], n_frames: int, spp: int) -> dict:
    """Summed counts and shares of one (preset, look) over its frames."""
    counts = {d: [0, 0, 0] for d in DETECTORS}
    marked = {d: 0 for d in DETECTORS}
    gt_px = total = 0
    exposures = []
    for _, _, bits, fr in look_frames(preset, (*keys, "peristalsis.enabled=false"), seeds, n_frames, spp,
                                      DURATION_S):
        top = float((1 << bits) - 1)
        img = np.ascontiguousarray((fr.rgb.astype(np.float32) / top)[..., ::-1])  # BGR display values
        gt = fr.specular
        gt_px += int(gt.sum())
        total += gt.size
        exposures.append(fr.exposure)
        for d in DETECTORS:
            m = detect_specular(img, d)
            marked[d] += int(m.sum())
            counts[d][0] += int((m & gt).sum())
            counts[d][1] += int((m & ~gt).sum())
            counts[d][2] += int((~m & gt).sum())
    return {"scores": {d: scores_from_counts(*counts[d]) for d in DETECTORS},
            "marked_pct": {d: 100.0 * marked[d] / total for d in DETECTORS},
            "gt_pct": 100.0 * gt_px / total, "exposure": float(np.mean(exposures)), "frames": len(exposures)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", nargs="+", default=["naneye"])
    ap.add_argument("--looks", nargs="+", default=["former", "default"], choices=list(LOOKS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--frames", type=int, default=4, help="frames per sequence, spread over it")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("-o", "--out", type=Path, default=ROOT / "bench" / "results" / "specular_looks.md")
    a = ap.parse_args(argv)
    rows = []
    for preset in a.presets:
        for look in a.looks:
            t0 = time.perf_counter()
            res = score_look(preset, LOOKS[look], a.seeds, a.frames, a.spp)
            print(f"[specular_looks] {preset} {look}: {res['frames']} frames in {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr, flush=True)
            rows.append((preset, look, res))
    lines = ["# Specular detectors on each look (bench/compare_specular_looks.py)", "",
             f"`.venv/bin/python bench/compare_specular_looks.py --presets {' '.join(a.presets)} --looks "
             f"{' '.join(a.looks)} --seeds {' '.join(map(str, a.seeds))} --frames {a.frames} --spp {a.spp}`: "
             f"{a.frames} frames per seed spread over {DURATION_S:g} s of `scenes/stomach.toml` (peristalsis off, "
             "preview), the detectors' defaults on the delivered image against the renderer's mask, counts summed "
             "over the frames. Looks as in bench/bench_realism.py.", "",
             "| preset | look | frames | mean exposure | GT % of frame | " +
             " | ".join(f"{d} F1 | {d} P / R | {d} marks %" for d in DETECTORS) + " |",
             "|---|---|---|---|---|" + "---|---|---|" * len(DETECTORS)]
    for preset, look, r in rows:
        cells = []
        for d in DETECTORS:
            s = r["scores"][d]
            cells.append(f"{s['f1']:.3f} | {s['precision']:.2f} / {s['recall']:.2f} | {r['marked_pct'][d]:.2f}")
        lines.append(f"| {preset} | {look} | {r['frames']} | {r['exposure']:.2f} | {r['gt_pct']:.2f} | "
                     + " | ".join(cells) + " |")
    atomic_write_text(a.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
