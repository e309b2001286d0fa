"""Render time per frame for each camera preset and quality, and the overhead against a bare ``mi.render``.

Scene: the default procedural stomach (scenes/stomach.toml) with peristalsis off (static mesh; a deforming
mesh adds one BVH rebuild per frame, reported separately), the camera preset swapped in. For each preset and
quality, ``simgi.render.Renderer.render(i)`` (radiance pass + exact pixel-centre ground-truth pass + sensor
model) is timed frame by frame after warm-up frames, interleaved with a bare ``mi.render`` of the same Mitsuba
meshes in the same process (Mitsuba's own ``direct`` (preview) / ``path`` (production) integrator, pinhole
sensor, point lights at the LEDs, same film size and spp; no lens distortion, no GT, no sensor model).
Reported: medians over the frames of wall-clock and CPU time (``time.process_time``: all threads of this
process, less sensitive than wall time to other jobs on a shared machine), their ratio simgi / bare, the
frame rate and the camera's fps. The simgi time is split into the sensor model + specular mask (numpy,
``finish_frame`` timed on a stored backend output of the same camera) and the backend (the rest: both render
passes). Production frames are few (``--production-frames``, 1 warm-up: a path-traced frame costs seconds,
so kernel tracing is negligible there). Then where the overhead over the bare render is (NanEye preview:
the same frame with 1 LED instead of 4, constant albedo, film off), the scalar_rgb vs llvm_ad_rgb effect on
a NanEye preview frame (at ``--scalar-width`` px: scalar runs the Python plugins once per sample), cuda_ad_rgb
where a GPU is usable, and the per-frame cost of a deforming mesh (vertex update + BVH rebuild).

Prints markdown; targets (issue 9) as ``<!-- target {json} -->`` lines that ``bench/run.py`` collects into
its summary table.

Preview is timed at 4 spp and at the default scene's own spp (16, ``--preview-spp``; the preview targets are judged
there), production at ``--spp``.

Usage: ``.venv/bin/python bench/bench_render.py [--spp 4] [--preview-spp 4,16] [--frames 5] [--production-frames 2]
[--presets naneye,voyager] [--qualities preview] [--no-scalar] [--no-deform] [--no-breakdown]``
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simgi.config import load_scene  # noqa: E402
from simgi.exposure import auto_exposure  # noqa: E402
from simgi.render import Renderer, ViewRenderer, finish_frame, material_from_config  # noqa: E402
from simgi.rng import stream  # noqa: E402
from simgi.sequence import Sequence  # noqa: E402

WARMUP = 3  # frames before timing: kernel compilation and the first frozen-function recordings
#: Issue 9 targets.
TARGET_OVERHEAD = 1.10  # simgi / bare mi.render, CPU time
TARGET_FPS_PRESET = "naneye"  # preview rendering faster than this camera's frame rate on the machine's cores
#: The default scene's samples per pixel (scenes/stomach.toml render.spp): the preview a user renders, so the
#: preview targets are judged there; the rows at ``--spp`` (4) show how the per-pixel costs weigh at fewer samples.
SCENE_SPP = load_scene(REPO / "scenes" / "stomach.toml").render.spp


def _timed(fn, i: int) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn(i)
    return time.perf_counter() - w, time.process_time() - c


def _interleaved(fns: dict, n: int, warmup: int = WARMUP) -> dict:
    """Median (wall s, cpu s) of each function over frames warmup..warmup+n-1, calls interleaved per frame."""
    for i in range(warmup):
        for f in fns.values():
            f(i)
    acc = {k: [] for k in fns}
    for i in range(warmup, warmup + n):
        for k, f in fns.items():
            acc[k].append(_timed(f, i))
    return {k: tuple(np.median(np.array(v), axis=0)) for k, v in acc.items()}


def _cfg(preset: str, quality: str, a, extra=(), spp: int | None = None):
    return load_scene(REPO / "scenes" / "stomach.toml",
                      [f"camera.preset={preset}", "peristalsis.enabled=false", f"render.spp={spp or a.spp}",
                       f"render.quality={quality}", f"render.max_depth={a.max_depth}",
                       "material.texture_px_per_mm=4.0", *extra])


def target(name: str, measured: str, met: bool | None, note: str = "", value: float | None = None,
           limit: float | None = None, higher_is_better: bool = False) -> None:
    """One target line for bench/run.py's summary (an HTML comment: invisible in the rendered markdown);
    ``value`` against ``limit`` says by how much a missed target is missed."""
    met = None if met is None else bool(met)
    d = {"target": name, "measured": measured, "met": met, "note": note}
    if value is not None and limit is not None:
        d.update(value=float(value), limit=float(limit), higher_is_better=bool(higher_is_better))
    print("<!-- target " + json.dumps(d) + " -->")


def _time_presets(a) -> tuple[list, str, int]:
    rows, variant, faces = [], "?", 0
    settings = [(q, spp) for q in a.qualities.split(",")
                for spp in ([a.spp] if q != "preview" else [int(v) for v in a.preview_spp.split(",")])]
    for preset in a.presets.split(","):
        for quality, spp in settings:
            prod = quality != "preview"
            warmup, n = (1, a.production_frames) if prod else (WARMUP, a.frames)
            seq = Sequence.from_config(_cfg(preset, quality, a, spp=spp), frames=warmup + n)
            r = Renderer(seq)
            variant = r.variant
            sc = r.view.scene
            raw = r.view.render_raw(np.asarray(seq.poses[0], float), 0)  # a real backend output to time the sensor on

            def sensor_only(i, r=r, raw=raw):
                finish_frame(raw, r.camera, stream(0, "noise", i), r.view.vignetting)

            def metering(i, r=r, raw=raw, c=seq.config.camera):  # camera.auto_exposure's cost, the scene's settings
                auto_exposure(raw.radiance, r.view.vignetting, r.camera, c.ae_target, c.ae_max_gain, c.ae_clip_pct)

            t = _interleaved({"simgi": r.render, "bare": lambda i, sc=sc, seq=seq: sc.bare_render(seq.poses[i], i),
                              "sensor": sensor_only, "auto-exposure": metering}, n, warmup)
            t["backend"] = tuple(np.subtract(t["simgi"], t["sensor"]))
            faces = len(seq.anatomy.render_faces)
            cam = seq.camera
            rows.append((preset, f"{cam.width}x{cam.height}", quality, t, cam.fps, spp))
            print(f"# {preset} {quality} {spp} spp: simgi {t['simgi'][0] * 1e3:.1f} ms wall / "
                  f"{t['simgi'][1] * 1e3:.1f} ms cpu, bare {t['bare'][0] * 1e3:.1f} / {t['bare'][1] * 1e3:.1f}",
                  file=sys.stderr)
    return rows, variant, faces


def _breakdown(a) -> None:
    """Where simgi's time over a bare render goes: the same NanEye preview frames with one thing changed (the
    bare render has no bump map: it shades with the mesh's normals)."""
    import dataclasses

    from simgi.camera import Lights

    base = _cfg("naneye", "preview", a)
    seq = Sequence.from_config(base, frames=WARMUP + a.frames)
    mat = material_from_config(base.material, base.seed)
    an, cam = seq.anatomy, seq.camera
    one_led = Lights.ring(1, 0.0, cam.lights.intensity, cam.lights.mu)
    cases = [(f"as rendered (triplanar texture, film, {len(cam.lights.positions_mm)} LEDs)", mat, cam),
             ("1 LED at the lens (GT: 1 shadow ray per pixel)", mat, dataclasses.replace(cam, lights=one_led)),
             ("bump map off", dataclasses.replace(mat, bump=None, bump_mm=0.0), cam),
             ("constant albedo, bump map off (no texture lookups)", dataclasses.replace(
                 mat, albedo=np.array([0.6, 0.4, 0.35], np.float32), triplanar_tile_mm=0.0, bump=None,
                 bump_mm=0.0), cam),
             ("film off (diffuse BSDF, one lobe)", dataclasses.replace(mat, film=False), cam)]
    print(f"\n## Where the overhead is (NanEye preview, {a.spp} spp, backend only: both passes, no sensor model)\n")
    print("| case | simgi backend ms cpu (wall) | bare mi.render ms cpu (wall) | ratio cpu |\n|---|---|---|---|")
    res = []
    for name, m, c in cases:
        sc = ViewRenderer([(an.render_vertices, an.render_faces, an.render_uv, m)], c, spp=a.spp).scene
        t = _interleaved({"simgi": lambda i, sc=sc: sc.render(np.asarray(seq.poses[i], float), i),
                          "bare": lambda i, sc=sc: sc.bare_render(seq.poses[i], i)}, a.frames)
        (sw, s_c), (bw, bc) = t["simgi"], t["bare"]
        res.append((s_c, bc))
        print(f"| {name} | {s_c * 1e3:.1f} ({sw * 1e3:.1f}) | {bc * 1e3:.1f} ({bw * 1e3:.1f}) | {s_c / bc:.2f} |")
    n_led = len(cam.lights.positions_mm)
    extra = (res[0][0] - res[1][0]) - (res[0][1] - res[1][1])
    print("\nThe bare render samples one of the point lights per sample (as simgi's radiance pass does); the bare "
          "scene has as many point lights as the case. simgi's GT pass adds, per pixel, one exact centre ray, "
          "one shadow ray per LED and two BSDF evaluations per LED (total and glossy lobe: the specular mask's D "
          f"and S). Going from 1 to {n_led} LEDs costs simgi's backend {1e3 * (res[0][0] - res[1][0]):.1f} ms and "
          f"the bare render {1e3 * (res[0][1] - res[1][1]):.1f} ms cpu: about {1e3 * extra:.1f} ms per frame "
          f"({1e3 * extra / max(n_led - 1, 1):.1f} ms per extra LED) is the GT pass's per-LED shadow rays and BSDF "
          "evaluations. Single runs on a shared machine vary by 10-20 %.")


def _variants(a) -> None:
    from simgi.mitsuba import choose_variant

    base = _cfg("naneye", "preview", a)
    seq = Sequence.from_config(base, frames=WARMUP + 2)
    cam = seq.camera.resized(a.scalar_width)
    mat = material_from_config(base.material, base.seed)
    meshes = [(seq.anatomy.render_vertices, seq.anatomy.render_faces, seq.anatomy.render_uv, mat)]
    res, why = {}, {}
    for v in ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb"):
        try:
            choose_variant(v)
        except ValueError as e:
            why[v] = str(e).split(": ", 1)[-1].split("; use render.variant")[0]
            continue
        vr = ViewRenderer(meshes, cam, spp=a.spp, variant=v)
        res[v] = _interleaved({"f": lambda i, vr=vr: vr.render(seq.poses[i], seed=i, noise_rng=i)}, 2)["f"]
    print(f"\n## Variant effect (NanEye preview, {cam.width}x{cam.height}, {a.spp} spp, full frame incl. GT "
          f"and sensor)\n")
    print("| variant | ms/frame wall (cpu) | vs llvm_ad_rgb (wall) |\n|---|---|---|")
    ref = res.get("llvm_ad_rgb")
    for v in ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb"):
        if v in res:
            w, c = res[v]
            rel = f"{w / ref[0]:.1f}x" if ref else "-"
            print(f"| {v} | {w * 1e3:.1f} ({c * 1e3:.1f}) | {rel} |")
        else:
            gpu = " (no GPU lent to this session)" if v == "cuda_ad_rgb" else ""
            print(f"| {v} | not measured: {why[v]}{gpu} | - |")
    if "scalar_rgb" in res and ref:
        print(f"\nscalar_rgb / llvm_ad_rgb = {res['scalar_rgb'][0] / ref[0]:.1f}x wall "
              f"({res['scalar_rgb'][1] / ref[1]:.1f}x cpu): scalar runs the Python camera and integrator once per "
              "sample.")
    target("Mitsuba variant effect measured (scalar vs llvm; cuda where a GPU is lent)",
           ", ".join(f"{v} {res[v][0] * 1e3:.0f} ms" for v in res) + f" per {cam.width}x{cam.height} frame"
           + ("" if "cuda_ad_rgb" in res else "; cuda_ad_rgb: no GPU lent to this session"),
           None, "informative, no threshold")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=4, help="spp of the production rows, the breakdown and the rest")
    ap.add_argument("--preview-spp", default=f"4,{SCENE_SPP}",
                    help=f"spp of the preview rows, comma-separated ({SCENE_SPP}: the scene's own, the target's)")
    ap.add_argument("--frames", type=int, default=5, help="timed preview frames per configuration (median)")
    ap.add_argument("--production-frames", type=int, default=2, help="timed production frames (seconds each)")
    ap.add_argument("--presets", default="naneye,voyager,potensic")
    ap.add_argument("--qualities", default="preview,production")
    ap.add_argument("--max-depth", type=int, default=4)
    ap.add_argument("--scalar-width", type=int, default=48, help="image width of the scalar vs llvm run")
    ap.add_argument("--no-scalar", action="store_true", help="skip the variant comparison")
    ap.add_argument("--no-deform", action="store_true", help="skip the deforming-mesh (BVH rebuild) timing")
    ap.add_argument("--no-breakdown", action="store_true", help="skip the overhead breakdown (NanEye preview)")
    a = ap.parse_args(argv)
    rows, variant, faces = _time_presets(a)
    import os

    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(f"## Rendering ({variant}, preview at {a.preview_spp} spp, production at {a.spp} spp, stomach {faces} "
          f"faces, production max_depth {a.max_depth}, "
          f"median of {a.frames} preview" + (f" / {a.production_frames} production" if "production" in a.qualities
                                              else "") + f" frames, {cores} cores)\n")
    print("| preset | size | quality | spp | simgi ms/frame wall (cpu) | bare mi.render ms/frame wall (cpu) | "
          "ratio wall (cpu) | backend / sensor+mask ms cpu | auto-exposure ms cpu | fps simgi (wall) | "
          "fps at 1 core (1/cpu) | camera fps |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for p, size, q, t, fps, spp in rows:
        (sw, sc_), (bw, bc) = t["simgi"], t["bare"]
        print(f"| {p} | {size} | {q} | {spp} | {sw * 1e3:.1f} ({sc_ * 1e3:.1f}) | {bw * 1e3:.1f} ({bc * 1e3:.1f}) | "
              f"{sw / bw:.2f} ({sc_ / bc:.2f}) | {t['backend'][1] * 1e3:.1f} / {t['sensor'][1] * 1e3:.1f} | "
              f"{t['auto-exposure'][1] * 1e3:.1f} | {1 / sw:.1f} | {1 / sc_:.1f} | {fps:g} |")
    print("\nsimgi = radiance pass (lens rays, LED integrator, one LED per sample) + exact pixel-centre GT pass "
          "(depth, normals, albedo, direct and specular light from every LED), evaluated together (frozen "
          "function after the first frames) + sensor model (Poisson-Gaussian noise in numpy) + specular mask. "
          "bare = Mitsuba's direct (preview) / path (production, MIS) integrator, pinhole camera, no GT, no "
          "sensor model. cpu = process CPU time (all threads; the machine is shared, so wall time depends on "
          "the load). fps at 1 core = 1 / cpu time: the rate one idle core would give (two idle cores: up to "
          "twice that, the kernels and Embree run on all cores). sensor+mask = `finish_frame` on a stored "
          "backend output (its floor is numpy's Poisson and normal draws: about 50 ns per value, 9 ms for "
          "250x250x3); backend = simgi - sensor+mask. auto-exposure = `simgi.exposure.auto_exposure` on the same "
          "output (`camera.auto_exposure`, on in the default scene since 2026-12-22: part of simgi's time and of "
          "the backend column).")
    for p, _size, q, t, fps, spp in rows:
        (sw, sc_), (bw, bc) = t["simgi"], t["bare"]
        label = f"{p} {q}" if spp == SCENE_SPP or q != "preview" else f"{p} {q}, {spp} spp"
        target(f"overhead over bare mi.render <= {100 * (TARGET_OVERHEAD - 1):.0f} % ({label})",
               f"{100 * (sc_ / bc - 1):+.0f} % cpu ({100 * (sw / bw - 1):+.0f} % wall)", sc_ / bc <= TARGET_OVERHEAD,
               f"backend {t['backend'][1] * 1e3:.1f} ms + sensor/mask {t['sensor'][1] * 1e3:.1f} ms vs bare "
               f"{bc * 1e3:.1f} ms cpu", value=sc_ / bc, limit=TARGET_OVERHEAD)
        if p == TARGET_FPS_PRESET and q == "preview" and spp == SCENE_SPP:
            target(f"{p} preview rendering faster than the camera ({fps:g} fps) on {cores} cores",
                   f"{1 / sw:.1f} fps wall ({1 / sc_:.1f} fps per core from cpu time)", 1 / sw >= fps,
                   "wall time on the shared machine; see the load average in the header", value=1 / sw, limit=fps,
                   higher_is_better=True)

    if not a.no_breakdown:
        _breakdown(a)

    if not a.no_scalar:
        _variants(a)

    if not a.no_deform:
        cfg = load_scene(REPO / "scenes" / "stomach.toml", [f"render.spp={a.spp}", "material.texture_px_per_mm=4.0"])
        seq = Sequence.from_config(cfg, frames=WARMUP + a.frames)
        r = Renderer(seq)
        verts = [seq.render_vertices_at(i) for i in range(WARMUP + a.frames)]
        t = _interleaved({"bvh": lambda i: r.view.scene.set_vertices(verts[i])}, a.frames)["bvh"]
        print(f"\nDeforming mesh (peristalsis): + {t[0] * 1e3:.1f} ms wall ({t[1] * 1e3:.1f} ms cpu) per frame for "
              f"the vertex update / BVH rebuild ({len(seq.anatomy.render_faces)} faces); such frames render "
              "unfrozen.")
    return 0


if __name__ == "__main__":
    np.seterr(all="ignore")
    sys.exit(main())
