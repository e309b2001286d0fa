"""Render time per frame for each camera preset and quality, and the overhead against a bare ``mi.render``.

Scene: the default procedural stomach (scenes/stomach.toml) with peristalsis off (static mesh; a deforming
mesh adds one BVH rebuild per frame, reported separately), the camera preset swapped in. For each preset and
quality, ``simgi.render.Renderer.render(i)`` (radiance pass + exact pixel-centre ground-truth pass + sensor
model) is timed frame by frame after warm-up frames, interleaved with a bare ``mi.render`` of the same Mitsuba
meshes in the same process (Mitsuba's own ``direct`` (preview) / ``path`` (production) integrator, pinhole
sensor, point lights at the LEDs, same film size and spp; no lens distortion, no GT, no sensor model).
Reported: medians over the frames of wall-clock and CPU time (``time.process_time``: all threads of this
process, less sensitive than wall time to other jobs on a shared machine), their ratio simgi / bare, the
frame rate and the camera's fps. The simgi time is also split into the backend (both render passes) and the
sensor model + specular mask (numpy). Then the scalar_rgb vs llvm_ad_rgb effect on a NanEye preview frame
(at ``--scalar-width`` px: scalar runs the Python plugins once per sample) and the per-frame cost of a
deforming mesh (vertex update + BVH rebuild). Prints a markdown table.

Usage: ``.venv/bin/python bench/bench_render.py [--spp 4] [--frames 5] [--presets naneye,voyager]
[--qualities preview] [--no-scalar]``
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
from simgi.render import Renderer, ViewRenderer, finish_frame, material_from_config  # noqa: E402
from simgi.rng import stream  # noqa: E402
from simgi.sequence import Sequence  # noqa: E402

WARMUP = 3  # frames before timing: kernel compilation and the first frozen-function recordings


def _timed(fn, i: int) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn(i)
    return time.perf_counter() - w, time.process_time() - c


def _interleaved(fns: dict, n: int) -> dict:
    """Median (wall s, cpu s) of each function over frames WARMUP..WARMUP+n-1, calls interleaved per frame."""
    for i in range(WARMUP):
        for f in fns.values():
            f(i)
    acc = {k: [] for k in fns}
    for i in range(WARMUP, WARMUP + n):
        for k, f in fns.items():
            acc[k].append(_timed(f, i))
    return {k: tuple(np.median(np.array(v), axis=0)) for k, v in acc.items()}


def _cfg(preset: str, quality: str, a, extra=()):
    return load_scene(REPO / "scenes" / "stomach.toml",
                      [f"camera.preset={preset}", "peristalsis.enabled=false", f"render.spp={a.spp}",
                       f"render.quality={quality}", f"render.max_depth={a.max_depth}",
                       "material.texture_px_per_mm=4.0", *extra])




def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--frames", type=int, default=5, help="timed frames per configuration (median)")
    ap.add_argument("--presets", default="naneye,voyager,potensic")
    ap.add_argument("--qualities", default="preview,production")
    ap.add_argument("--max-depth", type=int, default=4)
    ap.add_argument("--scalar-width", type=int, default=48, help="image width of the scalar vs llvm run")
    ap.add_argument("--no-scalar", action="store_true", help="skip the scalar_rgb vs llvm_ad_rgb comparison")
    ap.add_argument("--no-deform", action="store_true", help="skip the deforming-mesh (BVH rebuild) timing")
    a = ap.parse_args(argv)
    n_total = WARMUP + a.frames
    rows = []
    variant = "?"
    faces = 0
    for preset in a.presets.split(","):
        for quality in a.qualities.split(","):
            seq = Sequence.from_config(_cfg(preset, quality, a), frames=n_total)
            r = Renderer(seq)
            variant = r.variant
            sc = r.view.scene
            raws = {}

            def backend_only(i, r=r, seq=seq, raws=raws):
                raws[i] = r.view.render_raw(np.asarray(seq.poses[i], float), i)

            def sensor_only(i, r=r, raws=raws):
                finish_frame(raws[i], r.camera, stream(0, "noise", i), r.view.vignetting)

            t = _interleaved({"simgi": r.render, "bare": lambda i, sc=sc, seq=seq: sc.bare_render(seq.poses[i], i),
                              "backend": backend_only, "sensor": sensor_only}, a.frames)
            faces = len(seq.anatomy.render_faces)
            cam = seq.camera
            rows.append((preset, f"{cam.width}x{cam.height}", quality, t, cam.fps))
            print(f"# {preset} {quality}: simgi {t['simgi'][0] * 1e3:.1f} ms wall / {t['simgi'][1] * 1e3:.1f} ms cpu,"
                  f" bare {t['bare'][0] * 1e3:.1f} / {t['bare'][1] * 1e3:.1f}", file=sys.stderr)

    print(f"## Rendering ({variant}, {a.spp} spp, stomach {faces} faces, production max_depth {a.max_depth}, "
          f"median of {a.frames} frames)\n")
    print("| preset | size | quality | simgi ms/frame wall (cpu) | bare mi.render ms/frame wall (cpu) | "
          "ratio wall (cpu) | backend / sensor+mask ms cpu | fps simgi (wall) | fps at 1 core (1/cpu) | camera fps |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for p, size, q, t, fps in rows:
        (sw, sc_), (bw, bc) = t["simgi"], t["bare"]
        print(f"| {p} | {size} | {q} | {sw * 1e3:.1f} ({sc_ * 1e3:.1f}) | {bw * 1e3:.1f} ({bc * 1e3:.1f}) | "
              f"{sw / bw:.2f} ({sc_ / bc:.2f}) | {t['backend'][1] * 1e3:.1f} / {t['sensor'][1] * 1e3:.1f} | "
              f"{1 / sw:.1f} | {1 / sc_:.1f} | {fps:g} |")
    print("\nsimgi = radiance pass (lens rays, LED integrator, one LED per sample) + exact pixel-centre GT pass "
          "(depth, normals, albedo, direct and specular light from every LED), evaluated together (frozen "
          "function after the first frames) + sensor model (Poisson-Gaussian noise in numpy) + specular mask. "
          "bare = Mitsuba's direct (preview) / path (production, MIS) integrator, pinhole camera, no GT, no "
          "sensor model. cpu = process CPU time (all threads; the machine is shared, so wall time depends on "
          "the load). fps at 1 core = 1 / cpu time: the rate one idle core would give (two idle cores: up to "
          "twice that, the kernels and Embree run on all cores).")

    if not a.no_scalar:
        base = _cfg("naneye", "preview", a)
        seq = Sequence.from_config(base, frames=n_total)
        cam = seq.camera.resized(a.scalar_width)
        mat = material_from_config(base.material, base.seed)
        meshes = [(seq.anatomy.render_vertices, seq.anatomy.render_faces, seq.anatomy.render_uv, mat)]
        res = {}
        for v in ("llvm_ad_rgb", "scalar_rgb"):
            vr = ViewRenderer(meshes, cam, spp=a.spp, variant=v)
            res[v] = _interleaved({"f": lambda i, vr=vr: vr.render(seq.poses[i], seed=i, noise_rng=i)},
                                  max(1, min(a.frames, 2)))["f"]
        (lw, lc), (sw, sc_) = res["llvm_ad_rgb"], res["scalar_rgb"]
        print(f"\n## Variant effect (NanEye preview, {cam.width}x{cam.height}, {a.spp} spp, full frame incl. GT "
              f"and sensor)\n")
        print("| variant | ms/frame wall (cpu) |\n|---|---|")
        print(f"| llvm_ad_rgb | {lw * 1e3:.1f} ({lc * 1e3:.1f}) |\n| scalar_rgb | {sw * 1e3:.1f} ({sc_ * 1e3:.1f}) |")
        print(f"\nscalar_rgb / llvm_ad_rgb = {sw / lw:.1f}x wall ({sc_ / lc:.1f}x cpu): scalar runs the Python "
              "camera and integrator once per sample.")

    if not a.no_deform:
        cfg = load_scene(REPO / "scenes" / "stomach.toml", [f"render.spp={a.spp}", "material.texture_px_per_mm=4.0"])
        seq = Sequence.from_config(cfg, frames=n_total)
        r = Renderer(seq)
        verts = [seq.render_vertices_at(i) for i in range(n_total)]
        t = _interleaved({"bvh": lambda i: r.view.scene.set_vertices(verts[i])}, a.frames)["bvh"]
        print(f"\nDeforming mesh (peristalsis): + {t[0] * 1e3:.1f} ms wall ({t[1] * 1e3:.1f} ms cpu) per frame for "
              f"the vertex update / BVH rebuild ({len(seq.anatomy.render_faces)} faces); such frames render "
              "unfrozen.")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
