"""Rendered frames of the default scene against real capsule / endoscope frames, on image statistics.

    .venv/bin/python bench/bench_realism.py [--presets naneye voyager potensic] [--seeds 0 1] [--frames 4]
                                            [--spp 4] [--looks before former default] [--no-timing]

Real frames: the 8 crops of ``../shared/data/endoscopy_frames/`` (4 cameras, ex-vivo porcine GI tract).
Rendered frames: ``scenes/stomach.toml`` at preview quality, for each camera preset, seeds ``--seeds``,
``--frames`` frames spread evenly over ``--duration`` seconds of each sequence, the delivered ``rgb/`` image
(10-bit codes shown as 8 bit), in the looks of :data:`LOOKS`, each set by explicit ``--set`` keys so that it
stays reproducible when the scene's defaults move: ``before`` the first look (:data:`BEFORE`: flat facets,
aliased relief, lumen view); ``former`` the scene as it shipped until the realism-tuned look became the default
(:data:`FORMER`); ``default`` the scene as it ships; ``tuned`` / ``tuned+ae`` the realism-tuned values as first
measured (:data:`TUNED`, albedo [0.70, 0.40, 0.45]), without / with auto-exposure (:data:`AUTO_EXPOSURE`).

Every frame is compared inside its circular field of view only: the largest centred circle (radius 0.47 of
the shorter side), without the real crops' overlay text rows (top 8 %, the bottom 10 % left third where
"IntroMedic" sits) and panel letters (top-left 15 % x 16 %). The circle is then resampled to a common
diameter of :data:`DIAMETER` px, so sizes in px and densities per 10^4 px compare across cameras.

Statistics per frame (ranges over frames are reported, never means):

- ``Lab dist``: Hellinger distance between the frame's CIE Lab histogram (10 x 10 x 10 bins, L 0-100, a
  -30..70, b -50..50) and the pooled histogram of the real frames (for a real frame: of the other seven);
- ``L* median``, ``a* median``, ``b* median``;
- ``dark %``: share of the field of view with L* < 20 (the dark lumen);
- ``clipped %``: share with every channel >= 245 (white, clipped highlights);
- ``highlight %``: share of highlight pixels (HSV value >= 235 and saturation <= 0.25);
- highlight blobs (8-connected components of those pixels, >= 4 px): ``blobs /1e4 px``, ``blob area px``
  (median), ``elongation`` (median sqrt of the ratio of the second-moment eigenvalues, 1 = round, for blobs
  >= 6 px) and ``solidity`` (median pixel count / area of the convex hull of the pixel centres grown by
  half a pixel: hull area + half its perimeter + 1);
- ``grad``: mean Sobel gradient magnitude of L* (per px) in the eroded field of view;
- ``PSD slope``: slope of the radially averaged power spectrum of L* (Hann-windowed central square) in
  log-log over 1/64 to 1/4 cycles per px;
- ``SIFT /1e4 px``: OpenCV SIFT keypoints (default parameters) per 10^4 px of the eroded field of view.

Target (the issue's): every rendered statistic within the range the real frames span, per preset; the
table marks each rendered range ``in`` (inside the real range), ``overlaps`` or ``out``.

Outputs: markdown on stdout and in ``bench/results/realism.md``; the grid figure ``assets/realism_grid.png``
(real frames in the top row, then per preset one row per look). Unless ``--no-timing``, the
render time per frame of each look against the first one (same process, NanEye, after warm-up frames)
goes into the same file.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from simgi.config import load_scene  # noqa: E402
from simgi.io import atomic_write_text  # noqa: E402
from simgi.presets import STOMACH_FORMER_LOOK  # noqa: E402
from simgi.render import Renderer  # noqa: E402
from simgi.sequence import Sequence  # noqa: E402

REAL_DIR = ROOT.parent / "shared" / "data" / "endoscopy_frames"
SCENE = ROOT / "scenes" / "stomach.toml"
#: Common field-of-view diameter (px) every frame is resampled to before the statistics.
DIAMETER = 288
#: The scene's look until 2026-12-22: camera down the lumen, bright grey highlights, fixed exposure.
FORMER = STOMACH_FORMER_LOOK
#: The first look: flat facets and relief in the mesh (before issue #15), on top of :data:`FORMER`.
BEFORE = ("material.shading=flat", "material.bump_mm=0", "anatomy.relief_mm=0.3", "anatomy.rugae_height_mm=3.0",
          "anatomy.rugae_width_mm=2.5", *FORMER)
#: The realism-tuned view, light and material as first measured (docs/realism.md); the default scene has them
#: with the albedo scaled to the former red, [0.75, 0.43, 0.48].
TUNED = ("trajectory.look=mixed", "lights.intensity=50", "material.film_roughness=0.05",
         "material.albedo_mean=[0.70, 0.40, 0.45]", "material.vessel_density=0.4")
#: Auto-exposure on (simgi.exposure), at the scene's default target and clipping limit.
AUTO_EXPOSURE = ("camera.auto_exposure=true",)
#: The looks a run can render: their --set keys on top of scenes/stomach.toml.
LOOKS = {"before": BEFORE, "former": FORMER, "default": (), "tuned": (*TUNED, "camera.auto_exposure=false"),
         "tuned+ae": TUNED + AUTO_EXPOSURE}
#: Dark lumen: L* below this.
DARK_L = 20.0
#: Clipped: every channel at or above this (8 bit).
CLIP_8BIT = 245
#: Highlight pixel: HSV value >= this (8 bit) and saturation <= HIGHLIGHT_S.
HIGHLIGHT_V = 235
HIGHLIGHT_S = 0.25
#: Smallest highlight blob counted (px at DIAMETER), and smallest blob whose shape is measured.
BLOB_MIN_PX = 4
SHAPE_MIN_PX = 6
#: Statistics in table order: (key, label, format).
STATS = (("lab", "Lab dist (to real)", "{:.2f}"), ("L", "L* median", "{:.0f}"), ("a", "a* median", "{:.0f}"),
         ("b", "b* median", "{:.0f}"), ("dark", "dark % (L*<20)", "{:.1f}"), ("clip", "clipped % (white)", "{:.2f}"),
         ("hl", "highlight %", "{:.2f}"), ("blobs", "blobs /1e4 px", "{:.1f}"), ("area", "blob area px (median)",
                                                                                 "{:.0f}"),
         ("elong", "elongation (median)", "{:.2f}"), ("solid", "solidity (median)", "{:.2f}"),
         ("grad", "grad L* /px", "{:.2f}"), ("psd", "PSD slope", "{:.2f}"), ("sift", "SIFT /1e4 px", "{:.1f}"))


def fov_mask(h: int, w: int, overlays: bool) -> np.ndarray:
    """(h, w) bool: the centred circle of radius 0.47 min(h, w), less the overlay regions of the real crops."""
    yy, xx = np.mgrid[:h, :w]
    r = 0.47 * min(h, w)
    m = (yy - (h - 1) / 2) ** 2 + (xx - (w - 1) / 2) ** 2 <= r * r
    if overlays:
        m &= yy >= 0.08 * h
        m &= ~((yy < 0.16 * h) & (xx < 0.15 * w))
        m &= ~((yy > 0.90 * h) & (xx < 0.35 * w))
    return m


def standardise(rgb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The circle's bounding square resampled to DIAMETER px: (rgb uint8 (D, D, 3), mask (D, D) bool)."""
    h, w = mask.shape
    r = 0.47 * min(h, w)
    cy, cx = (h - 1) / 2, (w - 1) / 2
    y0, y1 = int(round(cy - r)), int(round(cy + r)) + 1
    x0, x1 = int(round(cx - r)), int(round(cx + r)) + 1
    img = cv2.resize(rgb[y0:y1, x0:x1], (DIAMETER, DIAMETER), interpolation=cv2.INTER_AREA)
    m = cv2.resize(mask[y0:y1, x0:x1].astype(np.uint8), (DIAMETER, DIAMETER), interpolation=cv2.INTER_NEAREST)
    return img, m.astype(bool)


def lab_hist(lab: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Normalised 10 x 10 x 10 CIE Lab histogram of the masked pixels."""
    h, _ = np.histogramdd(lab[mask], bins=(10, 10, 10), range=((0, 100), (-30, 70), (-50, 50)))
    return h / max(h.sum(), 1.0)


def hellinger(p: np.ndarray, q: np.ndarray) -> float:
    return float(np.sqrt(max(0.0, 1.0 - np.sum(np.sqrt(p * q)))))


def frame_stats(rgb: np.ndarray, mask: np.ndarray) -> tuple[dict, np.ndarray]:
    """Statistics of one standardised frame (see the module docstring) and its Lab histogram.

    Parameters
    ----------
    rgb : (D, D, 3) uint8 RGB.
    mask : (D, D) bool field of view.
    """
    f = rgb.astype(np.float32) / 255.0
    lab = cv2.cvtColor(f, cv2.COLOR_RGB2Lab)
    n = float(mask.sum())
    L = lab[..., 0]
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    hl = mask & (hsv[..., 2] >= HIGHLIGHT_V) & (hsv[..., 1] <= HIGHLIGHT_S * 255)
    out = {"L": float(np.median(L[mask])), "a": float(np.median(lab[..., 1][mask])),
           "b": float(np.median(lab[..., 2][mask])), "dark": 100 * float((L[mask] < DARK_L).mean()),
           "clip": 100 * float((rgb[mask].min(1) >= CLIP_8BIT).mean()), "hl": 100 * float(hl[mask].mean())}
    k, lbl, st, _ = cv2.connectedComponentsWithStats(hl.astype(np.uint8), connectivity=8)
    areas, elong, solid = [], [], []
    for j in range(1, k):
        a = int(st[j, cv2.CC_STAT_AREA])
        if a < BLOB_MIN_PX:
            continue
        areas.append(a)
        if a < SHAPE_MIN_PX:
            continue
        ys, xs = np.nonzero(lbl == j)
        ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys]).astype(float)))
        elong.append(float(np.sqrt(ev[1] / max(ev[0], 1e-6))) if ev[0] > 0 else np.nan)
        hull = cv2.convexHull(np.stack([xs, ys], 1).astype(np.int32))
        solid.append(a / max(cv2.contourArea(hull) + 0.5 * cv2.arcLength(hull, True) + 1.0, 1.0))
    out["blobs"] = 1e4 * len(areas) / n
    out["area"] = float(np.median(areas)) if areas else np.nan
    out["elong"] = float(np.nanmedian(elong)) if elong else np.nan
    out["solid"] = float(np.median(solid)) if solid else np.nan
    inner = cv2.erode(mask.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool)
    gx = cv2.Sobel(L, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(L, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    out["grad"] = float(np.hypot(gx, gy)[inner].mean())
    side = int(DIAMETER / np.sqrt(2)) - 4
    c0 = (DIAMETER - side) // 2
    sq = L[c0:c0 + side, c0:c0 + side].astype(np.float64)
    sq = (sq - sq.mean()) * np.outer(np.hanning(side), np.hanning(side))
    P = np.abs(np.fft.fftshift(np.fft.fft2(sq))) ** 2
    fy, fx = np.meshgrid(np.fft.fftshift(np.fft.fftfreq(side)), np.fft.fftshift(np.fft.fftfreq(side)), indexing="ij")
    fr = np.hypot(fx, fy)
    bins = np.geomspace(1 / 64, 1 / 4, 13)
    idx = np.digitize(fr.ravel(), bins)
    pm = np.array([P.ravel()[idx == i].mean() for i in range(1, len(bins))])
    fc = np.sqrt(bins[1:] * bins[:-1])
    out["psd"] = float(np.polyfit(np.log(fc), np.log(pm + 1e-12), 1)[0])
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    kps = cv2.SIFT_create().detect(gray, inner.astype(np.uint8) * 255)
    out["sift"] = 1e4 * len(kps) / float(inner.sum())
    return out, lab_hist(lab, mask)


def real_frames() -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, standardised rgb, mask) of every real crop."""
    out = []
    for p in sorted(REAL_DIR.glob("*.png")):
        bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        img, m = standardise(rgb, fov_mask(*rgb.shape[:2], overlays=True))
        out.append((p.stem, img * m[..., None].astype(np.uint8), m))
    return out


def look_frames(preset: str, overrides: tuple[str, ...], seeds, n_frames: int, spp: int, duration_s: float = 6.0):
    """Yield ``(seed, frame index, bit depth, FrameTruth)`` of ``n_frames`` preview frames spread over each
    seed's sequence of ``duration_s`` seconds of ``scenes/stomach.toml`` with ``overrides``."""
    for seed in seeds:
        cfg = load_scene(SCENE, [*overrides, f"camera.preset={preset}", f"seed={seed}", f"render.spp={spp}",
                                 "render.quality=preview", f"trajectory.duration_s={duration_s}"])
        seq = Sequence.from_config(cfg)
        r = Renderer(seq)
        for i in np.unique(np.linspace(0, seq.n_frames - 1, n_frames).round().astype(int)):
            yield seed, int(i), seq.camera.bit_depth, r.render(int(i))


def rendered_frames(preset: str, overrides: tuple[str, ...], seeds, n_frames: int, spp: int,
                    duration_s: float = 6.0) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(label, standardised rgb, mask) of the frames of :func:`look_frames`."""
    out = []
    for seed, i, bits, fr in look_frames(preset, overrides, seeds, n_frames, spp, duration_s):
        rgb8 = np.clip(fr.rgb.astype(np.float64) / ((1 << bits) - 1) * 255 + 0.5, 0, 255).astype(np.uint8)
        img, m = standardise(rgb8, fov_mask(*rgb8.shape[:2], overlays=False))
        out.append((f"{preset} s{seed} f{i}", img * m[..., None].astype(np.uint8), m))
    return out


def timing(looks: list[str], n: int = 6) -> list[float]:
    """Seconds per NanEye preview frame (spp 16, peristalsis on, after 2 warm-up frames) of each look."""
    res = []
    for ov in (LOOKS[lk] for lk in looks):
        cfg = load_scene(SCENE, list(ov))
        r = Renderer(Sequence.from_config(cfg, frames=n + 2))
        r.render(0)
        r.render(1)
        t0 = time.perf_counter()
        for i in range(2, n + 2):
            r.render(i)
        res.append((time.perf_counter() - t0) / n)
    return res


def _range(vals) -> tuple[float, float]:
    v = np.asarray([x for x in vals if np.isfinite(x)], float)
    return (float(v.min()), float(v.max())) if len(v) else (np.nan, np.nan)


def _fmt_range(lo: float, hi: float, fmt: str) -> str:
    if not np.isfinite(lo):
        return "none"
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else f"{fmt.format(lo)} - {fmt.format(hi)}"


def _verdict(rng: tuple[float, float], real: tuple[float, float]) -> str:
    if not np.isfinite(rng[0]):
        return "none"
    if rng[0] >= real[0] and rng[1] <= real[1]:
        return "in"
    if rng[1] < real[0] or rng[0] > real[1]:
        return "out"
    return "overlaps"


def grid(rows: list[tuple[str, list[np.ndarray]]], path: Path, tile: int = 144, cols: int = 8) -> None:
    """One PNG: a labelled row of up to ``cols`` tiles per entry of ``rows``."""
    lines = []
    for label, imgs in rows:
        row = np.zeros((tile + 18, cols * tile, 3), np.uint8)
        for k, im in enumerate(imgs[:cols]):
            row[18:, k * tile:(k + 1) * tile] = cv2.resize(im, (tile, tile), interpolation=cv2.INTER_AREA)
        cv2.putText(row, label, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        lines.append(row)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(lines, 0), cv2.COLOR_RGB2BGR))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", nargs="+", default=["naneye", "voyager", "potensic"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--frames", type=int, default=4, help="frames per sequence, spread over it")
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--duration", type=float, default=6.0,
                    help="seconds of sequence the frames are spread over (6 = one swing of the mixed view)")
    ap.add_argument("--looks", nargs="+", default=["before", "former", "default"], choices=list(LOOKS))
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="extra scene override for every look but 'before' (tuning; the default run uses none)")
    ap.add_argument("--no-timing", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "realism.md")
    ap.add_argument("--grid", type=Path, default=ROOT / "assets" / "realism_grid.png")
    args = ap.parse_args(argv)
    if not REAL_DIR.is_dir():
        print(f"bench_realism: error: real frames not found at {REAL_DIR}", file=sys.stderr)
        return 2
    real = real_frames()
    real_stats, real_h = zip(*(frame_stats(im, m) for _, im, m in real), strict=True)
    real_stats = list(real_stats)
    for k in range(len(real)):  # leave-one-out distance to the other real frames
        pool = np.sum([h for j, h in enumerate(real_h) if j != k], 0)
        real_stats[k]["lab"] = hellinger(real_h[k], pool / pool.sum())
    pooled = np.sum(real_h, 0)
    pooled /= pooled.sum()
    rendered: dict[tuple[str, str], list[dict]] = {}
    rows = [("real (EndoSLAM crops)", [im for _, im, _ in real])]
    for preset in args.presets:
        for look in args.looks:
            t0 = time.perf_counter()
            keys = LOOKS[look] + (() if look == "before" else tuple(args.overrides))
            frs = rendered_frames(preset, keys, args.seeds, args.frames, args.spp, args.duration)
            print(f"bench_realism: {preset} {look}: {len(frs)} frames in {time.perf_counter() - t0:.0f} s",
                  file=sys.stderr)
            stats = []
            for _, im, m in frs:
                s, h = frame_stats(im, m)
                s["lab"] = hellinger(h, pooled)
                stats.append(s)
            rendered[(preset, look)] = stats
            rows.append((f"{preset} {look}", [im for _, im, _ in frs]))
    grid(rows, args.grid)

    md = ["## Realism: rendered frames vs real capsule frames (bench/bench_realism.py)", "",
          f"Real: {len(real)} EndoSLAM crops (4 cameras). Rendered: `scenes/stomach.toml`, preview, "
          f"{args.spp} spp, seeds {' '.join(map(str, args.seeds))}, {args.frames} frames spread over "
          f"{args.duration:g} s of each sequence (`trajectory.duration_s`; 6 s = one swing of the mixed view), the "
          "delivered rgb. `before` = the first look (`--set " + " ".join(BEFORE) + "`); `former` = the scene as "
          "it shipped until 2026-12-22 (`--set " + " ".join(FORMER) + "`); `default` = the scene as it ships "
          "(the realism-tuned look); `tuned+ae` = the tuned look as first measured (`--set " + " ".join(TUNED)
          + " " + " ".join(AUTO_EXPOSURE) + "`). "
          "Ranges over frames (min - max). Target: each rendered range inside the real range "
          "(in / overlaps / out). Definitions in the script's docstring.", ""]
    head = "| statistic | real | " + " | ".join(f"{p} {lk}" for p in args.presets for lk in args.looks) + " |"
    md += [head, "|" + "---|" * (2 + len(args.presets) * len(args.looks))]
    n_in = {k: 0 for k in rendered}
    for key, label, fmt in STATS:
        rr = _range([s[key] for s in real_stats])
        cells = []
        for k in rendered:
            rg = _range([s[key] for s in rendered[k]])
            v = _verdict(rg, rr)
            n_in[k] += v == "in"
            cells.append(f"{_fmt_range(*rg, fmt)} ({v})")
        md.append(f"| {label} | {_fmt_range(*rr, fmt)} | " + " | ".join(cells) + " |")
    md += ["", "Statistics inside the real range: " + ", ".join(f"{p} {lk} {n_in[(p, lk)]}/{len(STATS)}"
                                                              for (p, lk) in rendered), ""]
    if not args.no_timing:
        ts = timing(args.looks)
        md += ["Render time per NanEye preview frame (16 spp, peristalsis on, this machine, same process): "
               + ", ".join(f"{lk} {1e3 * t:.0f} ms ({t / ts[0]:.2f}x)" for lk, t in zip(args.looks, ts, strict=True))
               + ".", ""]
    md += [f"Grid: `{args.grid.relative_to(ROOT) if args.grid.is_relative_to(ROOT) else args.grid}` (top row "
           "real, then per preset one row per look: " + " / ".join(args.looks) + ")."]
    text = "\n".join(md) + "\n"
    atomic_write_text(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
