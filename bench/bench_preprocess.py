"""Time per frame of each preprocessing module at each camera preset's resolution, against its frame interval.

    .venv/bin/python bench/bench_preprocess.py [--repeat N]
    .venv/bin/python bench/bench_preprocess.py --specular-pair FILM_DATASET NOFILM_DATASET

The second form scores the specular detectors on a rendered dataset against an area-integrated ground
truth: the same scene rendered with ``--set material.film=false`` (same seed, so same poses and texture);
a pixel is specular where the clean (noise- and vignetting-free) linear signal with the film exceeds the
one without by more than ``--fraction`` of it (default 0.25, the renderer's own mask criterion) and by
0.01 absolute. The renderer's own mask is point-sampled at the pixel centre and misses sub-pixel glints of
a smooth film; this one is integrated over the pixel like the image. Both are reported.

Prints a markdown table: median milliseconds per frame, CPU time of this (one-thread) process and wall
time, and the ratio of the CPU time to the camera's frame interval (22.7 ms NanEye at 44 fps, 66.7 ms
Potensic / Voyager at 15 fps); a ratio below 1 keeps up with the camera on one idle core (on a shared machine
the wall time is longer: see the load average bench/run.py records). Frames are synthetic capsule-like
images (tests/test_specular.py) with highlights, vignetted by the preset's field. The chain's targets go out
as ``<!-- target {json} -->`` lines for ``bench/run.py`` (which adds the SfS time from bench_sfs.py).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recon import preprocess as pp  # noqa: E402
from recon import specular as spec  # noqa: E402
from recon import undistort as und  # noqa: E402
from recon import unsharp as ush  # noqa: E402
from recon import vignetting as vig  # noqa: E402
from simgi.camera import preset  # noqa: E402
from tests.test_specular import synthetic_frame  # noqa: E402


def _time(fn, repeat: int) -> tuple[float, float]:
    """Median (cpu s, wall s) of ``repeat`` calls after one warm-up call."""
    fn()  # warm-up
    ts = []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        ts.append((time.process_time() - c0, time.perf_counter() - t0))
    cpu, wall = np.median(np.array(ts), axis=0)
    return float(cpu), float(wall)


#: Row of :func:`bench` that is the whole per-frame chain (the real-time target).
CHAIN = "chain per frame (field and tables given)"


def bench(name: str, repeat: int) -> dict[str, tuple[float, float]]:
    cam = preset(name)
    shape = (cam.height, cam.width)
    disp, gt, _ = synthetic_frame(shape, rng=1)
    V = cam.vignetting_field().astype(np.float32)
    img = (((disp ** 2.2) * V[..., None]) ** (1 / 2.2)).astype(np.float32)
    K, dist = cam.K_array, cam.dist_array
    lin = img ** 2.2
    mask = spec.detect_turan(img)
    u = pp.make_undistorter(K, dist, (cam.width, cam.height), 1.0)
    p = pp.PreprocessParams(channel_order="bgr")
    p_fast = pp.PreprocessParams(channel_order="bgr", detect_max_side=720)
    r = {
        "specular: ratio detect (the chain's default)": _time(lambda: spec.detect_ratio(img), repeat),
        "specular: Turan detect": _time(lambda: spec.detect_turan(img), repeat),
        "specular: Arnold detect": _time(lambda: spec.detect_arnold(img), repeat),
        "specular: inpaint (Telea)": _time(lambda: spec.inpaint(lin, spec.dilate_mask(mask, 2)), repeat),
        "vignetting: RGS estimate (1 frame)": _time(
            lambda: vig.estimate_rgs(lin, center=cam.principal_point, exclude=mask), repeat),
        "vignetting: correct": _time(lambda: vig.correct(lin, V), repeat),
        "undistort: tables (once per camera)": _time(
            lambda: und.undistort_maps(K, dist, u.K_new, u.size), repeat),
        "undistort: remap": _time(lambda: und.remap(lin, u.maps), repeat),
        "unsharp": _time(lambda: ush.unsharp_mask(img), repeat),
        CHAIN: _time(
            lambda: pp.preprocess_frame(img, K, dist, 2.2, p, field=V, undistorter=u), repeat),
        "chain, detect_max_side=720 (opt-in: detection at half size on Potensic)": _time(
            lambda: pp.preprocess_frame(img, K, dist, 2.2, p_fast, field=V, undistorter=u), repeat),
    }
    return r


def specular_pair(film_dir: str, nofilm_dir: str, fraction: float) -> None:
    import simgi.dataset as sds

    film, bare = sds.open(film_dir), sds.open(nofilm_dir)
    g = float(film.camera.gamma)
    counts = {(d, t): [0, 0, 0] for d in spec.DETECTORS for t in ("renderer", "area")}
    gt_frac = {"renderer": [], "area": []}
    for k in range(min(len(film), len(bare))):
        f, b = film[k], bare[k]
        lf, lb = f.clean_image.astype(np.float64) ** g, b.clean_image.astype(np.float64) ** g
        s_lin = (lf - lb).mean(-1)
        gts = {"renderer": f.specular, "area": (s_lin > fraction * lf.mean(-1)) & (s_lin > 0.01)}
        img = np.ascontiguousarray(f.image[..., ::-1])
        for d in spec.DETECTORS:
            m = spec.detect_specular(img, d)
            for t, gt in gts.items():
                sc = spec.mask_scores(m, gt)
                c = counts[(d, t)]
                c[0], c[1], c[2] = c[0] + sc["tp"], c[1] + sc["fp"], c[2] + sc["fn"]
        for t, gt in gts.items():
            gt_frac[t].append(float(gt.mean()))
    print(f"| detector | ground truth | GT fraction | precision | recall | F1 |  ({film_dir}, {film.camera.name})")
    print("|---|---|---|---|---|---|")
    for (d, t), c in counts.items():
        sc = spec.scores_from_counts(*c)
        print(f"| {d} | {t} | {np.mean(gt_frac[t]):.4f} | {sc['precision']:.3f} | {sc['recall']:.3f} | "
              f"{sc['f1']:.3f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed repetitions per module (median)")
    ap.add_argument("--specular-pair", nargs=2, metavar=("FILM", "NOFILM"),
                    help="score the specular detectors on a rendered pair of datasets instead of timing")
    ap.add_argument("--fraction", type=float, default=0.25, help="area ground truth: specular share of the pixel")
    args = ap.parse_args(argv)
    if args.specular_pair:
        specular_pair(*args.specular_pair, args.fraction)
        return 0
    import cv2

    cv2.setNumThreads(1)
    names = ["naneye", "potensic", "voyager"]
    res = {n: bench(n, args.repeat) for n in names}
    head = " | ".join(f"{n} {preset(n).width}x{preset(n).height} ms cpu (wall) [cpu / {1000 / preset(n).fps:.1f} ms]"
                      for n in names)
    print(f"| module | {head} |")
    print("|---|" + "---|" * len(names))
    for mod in res[names[0]]:
        cells = []
        for n in names:
            cpu, wall = (1000 * x for x in res[n][mod])
            cells.append(f"{cpu:.1f} ({wall:.1f}) [{cpu / (1000 / preset(n).fps):.2f}]")
        print(f"| {mod} | " + " | ".join(cells) + " |")
    print(f"\nOne thread (cv2.setNumThreads(1)); synthetic frames; median of {args.repeat} runs; cpu = process CPU "
          "time (what one idle core needs), wall = elapsed time on this (possibly shared) machine. The chain uses "
          "the default detector (ratio) and inpainting; the RGS vignetting estimate is per camera, not per "
          "frame (pooled over frames once), so the chain takes the field as given. detect_max_side=720 trades "
          "detection quality for time on Potensic (F1 0.73 -> 0.71 on rendered frames, see "
          "recon.preprocess.PreprocessParams); it is not the default.")
    for n in names:
        cpu, wall = res[n][CHAIN]
        iv = 1000 / preset(n).fps
        print("<!-- target " + json.dumps({
            "target": f"preprocessing within the frame interval ({n}, {iv:.1f} ms)",
            "measured": f"{1000 * cpu:.1f} ms cpu ({1000 * wall:.1f} ms wall)", "met": bool(1000 * cpu <= iv),
            "note": "one thread, field and undistortion tables given (once per camera)",
            "data": {"key": "preprocess_chain", "preset": n, "cpu_ms": 1000 * cpu, "wall_ms": 1000 * wall,
                     "interval_ms": iv, "width": preset(n).width, "height": preset(n).height},
            "value": 1000 * cpu, "limit": iv}) + " -->")
    return 0


if __name__ == "__main__":
    sys.exit(main())
