"""Render time per frame for each camera preset and quality, and the overhead against a bare ``mi.render``.

Scene: the default procedural stomach (scenes/stomach.toml) with peristalsis off (static mesh; a deforming
mesh adds one BVH rebuild per frame, reported separately), the camera preset swapped in. For each preset and
quality, ``simgi.render.Renderer.render(i)`` (radiance pass + ground-truth pass + sensor model) is timed over
a few frames after a warm-up frame, and compared with a bare ``mi.render`` of the same Mitsuba meshes with
Mitsuba's own ``direct`` (preview) / ``path`` (production) integrator, pinhole sensor, point lights, same
film size and spp (no lens distortion, no GT, no sensor). Prints a markdown table.

Usage: ``.venv/bin/python bench/bench_render.py [--spp 4] [--frames 3] [--presets naneye,voyager]``
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simgi.config import load_scene  # noqa: E402
from simgi.render import Renderer  # noqa: E402
from simgi.sequence import Sequence  # noqa: E402


def _time(fn, n: int) -> float:
    fn(0)  # warm-up (kernel compilation)
    t = time.perf_counter()
    for i in range(1, n + 1):
        fn(i)
    return (time.perf_counter() - t) / n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--presets", default="naneye,voyager,potensic")
    ap.add_argument("--qualities", default="preview,production")
    ap.add_argument("--max-depth", type=int, default=4)
    a = ap.parse_args(argv)
    rows = []
    variant = "?"
    for preset in a.presets.split(","):
        for quality in a.qualities.split(","):
            cfg = load_scene(REPO / "scenes" / "stomach.toml",
                             [f"camera.preset={preset}", "peristalsis.enabled=false", f"render.spp={a.spp}",
                              f"render.quality={quality}", f"render.max_depth={a.max_depth}",
                              "material.texture_px_per_mm=4.0"])
            seq = Sequence.from_config(cfg, frames=a.frames + 1)
            r = Renderer(seq)
            variant = r.variant
            ours = _time(r.render, a.frames)
            bare = _time(lambda i, r=r, seq=seq: r.view.scene.bare_render(seq.poses[i], seed=i), a.frames)
            faces = len(seq.anatomy.render_faces)
            cam = seq.camera
            rows.append((preset, f"{cam.width}x{cam.height}", quality, faces, ours * 1e3, bare * 1e3, ours / bare,
                         cam.fps, 1.0 / ours))
            print(f"# {preset} {quality}: {ours * 1e3:.1f} ms (bare {bare * 1e3:.1f} ms)", file=sys.stderr)
    # BVH rebuild cost of a deforming mesh (naneye)
    cfg = load_scene(REPO / "scenes" / "stomach.toml", [f"render.spp={a.spp}", "material.texture_px_per_mm=4.0"])
    seq = Sequence.from_config(cfg, frames=a.frames + 1)
    r = Renderer(seq)
    verts = [seq.render_vertices_at(i) for i in range(a.frames + 1)]
    t_bvh = _time(lambda i: r.view.scene.set_vertices(verts[i]), a.frames)
    print(f"## Rendering ({variant}, {a.spp} spp, stomach {rows[0][3]} faces, production max_depth {a.max_depth})\n")
    print("| preset | size | quality | ms/frame (simgi) | ms/frame (bare mi.render) | ratio | fps (simgi) | "
          "camera fps |")
    print("|---|---|---|---|---|---|---|---|")
    for p, size, q, _f, ours, bare, ratio, fps, ofps in rows:
        print(f"| {p} | {size} | {q} | {ours:.1f} | {bare:.1f} | {ratio:.2f} | {ofps:.1f} | {fps:g} |")
    print(f"\nsimgi = radiance pass (lens rays, LED integrator, one LED per sample) + exact pixel-centre GT pass "
          f"(depth, normals, albedo, direct and specular light from every LED) + sensor model (Poisson-Gaussian "
          f"noise in numpy). bare = Mitsuba's direct (preview) / path (production, MIS) integrator, pinhole "
          f"camera, no GT, no sensor model. Deforming mesh (peristalsis): + {t_bvh * 1e3:.1f} ms per frame "
          f"for the vertex update / BVH rebuild ({len(seq.anatomy.render_faces)} faces).")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
