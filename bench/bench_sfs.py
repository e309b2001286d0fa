"""Shape-from-shading timing and accuracy on exact synthetic images; prints a markdown table.

    .venv/bin/python bench/bench_sfs.py [--quick]

Near-light SfS: an exactly ray-traced sphere (radius 12 mm at 30 mm) under a ring of 4 LEDs, pinhole
camera with the NanEye focal length scaled to the image size; error = RMS depth error over the sphere's
non-grazing pixels / mean true depth, no fit. Tsai-Shah: an orthographic Lambertian sphere (radius 0.4 of
the image side) under a distant light (slant 30, tilt 45 deg), error = RMS height error over r < 0.9 R
after a scale-and-offset fit / R, 300 iterations, for each ``scheme`` (``paper``: the seed paper's update,
the pipeline's default; ``upwind``; ``auto``: upwind and boundary solves, the better-explaining one kept; see
recon/sfs/tsai_shah.py). Time per megapixel = wall time / (pixels / 1e6).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from recon.evaluate import fit_scale_offset
from recon.sfs.near_light import near_light_sfs
from recon.sfs.tsai_shah import tsai_shah

RING = np.array([[1.414, 1.414, 0.0], [-1.414, 1.414, 0.0], [-1.414, -1.414, 0.0], [1.414, -1.414, 0.0]])


def _near_light_case(n: int, max_side: int | None):
    f = 120.0 * n / 250
    u, v = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    rays = np.dstack([(u - (n - 1) / 2) / f, (v - (n - 1) / 2) / f, np.ones((n, n))])
    C, R = np.array([1.0, -0.5, 30.0]), 12.0
    d = rays / np.linalg.norm(rays, axis=2, keepdims=True)
    b = d @ C
    disc = b * b - (C @ C - R * R)
    hit = disc > 0
    t = b - np.sqrt(np.maximum(disc, 0))
    X = d * t[..., None]
    nrm = (X - C) / R
    z = np.where(hit, X[..., 2], np.nan)
    L = np.zeros((n, n))
    for P in RING:
        dd = P - X
        r = np.linalg.norm(dd, axis=2)
        L += 60.0 * np.maximum(-dd[..., 2] / r, 0) * np.maximum(np.sum(nrm * dd, 2) / r, 0) / r ** 2
    L = np.where(hit, 0.7 / np.pi * L, 0.0)
    mask = hit & (np.sum(-nrm * rays, 2) / np.linalg.norm(rays, axis=2) > 0.2)
    t0 = time.perf_counter()
    ze = near_light_sfs(L, rays, RING, 60.0, 1.0, 0.7, mask=mask, max_side=max_side)
    dt = time.perf_counter() - t0
    ok = mask & np.isfinite(ze)
    return dt, float(np.sqrt(np.mean((ze - z)[ok] ** 2)) / z[ok].mean())


def _tsai_shah_case(n: int, scheme: str = "paper"):
    R = 0.4 * n
    y, x = np.mgrid[0:n, 0:n] - (n - 1) / 2
    r2 = x * x + y * y
    h = np.sqrt(np.maximum(R * R - r2, 0))
    sl, tl = np.radians(30), np.radians(45)
    Lv = np.array([np.cos(tl) * np.sin(sl), np.sin(tl) * np.sin(sl), np.cos(sl)])
    E = np.maximum((x * Lv[0] + y * Lv[1] + h * Lv[2]) / R, 0) * (r2 < R * R)
    t0 = time.perf_counter()
    with np.errstate(all="ignore"):
        Z = tsai_shah(E, sl, tl, mask=r2 < R * R, iterations=300, scheme=scheme)
    dt = time.perf_counter() - t0
    m = r2 < (0.9 * R) ** 2
    a, b = fit_scale_offset(Z[m], h[m])
    return dt, float(np.sqrt(np.mean((a * Z[m] + b - h[m]) ** 2)) / R)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small sizes only")
    a = p.parse_args(argv)
    rows = []
    cases = [(64, None), (128, None)] if a.quick else [(64, None), (128, None), (250, 64), (250, 128), (250, None)]
    for n, ms in cases:
        dt, err = _near_light_case(n, ms)
        rows.append(("near-light", f"{n}x{n}", "full" if ms is None else f"solve <= {ms}", dt, dt / (n * n / 1e6),
                     f"{100 * err:.2f} % of mean depth, no fit"))
    sizes = [128] if a.quick else [128, 256, 512]
    for scheme, scheme_sizes in (("paper", sizes), ("upwind", sizes), ("auto", sizes[:2])):
        for n in scheme_sizes:
            dt, err = _tsai_shah_case(n, scheme)
            rows.append(("tsai-shah", f"{n}x{n}", f"300 iterations, scheme={scheme}", dt, dt / (n * n / 1e6),
                         f"{100 * err:.1f} % of radius after scale+offset fit"))
    print("| method | image | setting | time (s) | s per megapixel | error on sphere |")
    print("|---|---|---|---|---|---|")
    for m, size, s, dt, mp, err in rows:
        print(f"| {m} | {size} | {s} | {dt:.2f} | {mp:.1f} | {err} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
