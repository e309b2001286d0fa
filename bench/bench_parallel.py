"""Frames per second of :func:`simgi.parallel.run_tasks` with 1 (serial) and 2 local workers.

Three workloads, each frame an independent task that writes its files atomically and returns their sha256:

- ``fake``: a deterministic single-threaded numpy frame (seeded noise, FFT low-pass, 16-bit PNG), about
  the CPU cost of a small rendered frame; it isolates the engine's own overhead and scaling;
- ``tube``: real renders of a static textured tube (closed cavity) by :class:`simgi.render.ViewRenderer`
  through the NanEye preset (250x250, preview, 1 spp); each worker process builds its scene once
  (:func:`simgi.parallel.process_cache`) and reuses it for every frame it gets;
- ``scene``: the demo scene ``scenes/stomach.toml`` (procedural stomach with peristalsis, so every frame
  updates the mesh and rebuilds the BVH) through :class:`simgi.render.Renderer`, files as in format v1.

Each engine is timed cold (serial: the scene is built in the call; 2 workers: ``run_tasks(workers=2)``
starts a LocalCluster and each worker builds its scene) and warm (scenes already built, cluster
running: the steady state of a long render). Every run's files are checked byte-identical to the first
serial run's. Mitsuba's LLVM backend already spreads one render over all cores, so on a small machine
two processes mostly compete for the same cores; the gain from workers is expected on machines with many
cores or nodes.

A last table times the command itself, ``simgi render scenes/stomach.toml --workers 1`` against
``--workers 2`` (each a fresh ``python -m simgi.cli`` process: scene set-up, cluster start, rendering,
encoding and writing the dataset, all included), and checks that the two datasets are byte-identical.

Run: ``python bench/bench_parallel.py [--frames N]`` (prints markdown on stdout);
``--cli-only`` times the ``simgi render`` rows alone.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from simgi.io import atomic_write_bytes
from simgi.parallel import clear_process_cache, local_cluster, process_cache, run_tasks


def _png16(img: np.ndarray) -> bytes:
    import cv2

    cv2.setNumThreads(1)
    ok, buf = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def fake_frame(i: int, *, out: str, size: int = 512, seed: int = 5) -> str:
    """Deterministic numpy 'frame' ``i``: writes out/fake/NNNNNN.png (16-bit), returns its sha256."""
    rng = np.random.default_rng([seed, i])
    img = rng.random((size, size, 3))
    for _ in range(3):  # FFT low-pass per channel: single-threaded CPU work of a small frame's size
        f = np.fft.rfft2(img, axes=(0, 1))
        ky = np.fft.fftfreq(size)[:, None, None]
        kx = np.fft.rfftfreq(size)[None, :, None]
        img = np.fft.irfft2(f * np.exp(-(kx**2 + ky**2) * 400.0), s=(size, size), axes=(0, 1))
    img = (img - img.min()) / max(float(np.ptp(img)), 1e-12)
    data = _png16(np.round(img * 65535).astype(np.uint16))
    atomic_write_bytes(Path(out) / "fake" / f"{i:06d}.png", data)
    return hashlib.sha256(data).hexdigest()


# ---- real renders: a textured tube seen by the NanEye camera ------------------------------------------

TUBE_RADIUS_MM = 12.0
TUBE_LENGTH_MM = 120.0
STEP_MM = 1.5


def tube_mesh(radius_mm: float = TUBE_RADIUS_MM, length_mm: float = TUBE_LENGTH_MM, n_around: int = 96,
              n_along: int = 96):
    """A closed tube along +z (open cylinder with end caps), mm.

    Returns
    -------
    vertices : (m, 3) float, mm
    faces : (k, 3) int
    uv : (m, 2) float in [0, 1] (u along the axis, v around it; caps map to u = 0 or 1)
    """
    a = np.linspace(0.0, 2 * np.pi, n_around + 1)  # seam duplicated for the uv
    z = np.linspace(0.0, length_mm, n_along + 1)
    A, Z = np.meshgrid(a, z)
    v = np.stack([radius_mm * np.cos(A).ravel(), radius_mm * np.sin(A).ravel(), Z.ravel()], 1)
    uv = np.stack([(Z / length_mm).ravel(), (A / (2 * np.pi)).ravel()], 1)
    idx = np.arange(v.shape[0]).reshape(n_along + 1, n_around + 1)
    p, q, r, s = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    faces = [np.stack([p, q, s], 1), np.stack([p, s, r], 1)]
    verts, uvs = [v], [uv]
    for end, zc in ((0, 0.0), (1, length_mm)):  # fan caps around a centre vertex
        c = len(np.concatenate(verts))
        verts.append(np.array([[0.0, 0.0, zc]]))
        uvs.append(np.array([[float(end), 0.5]]))
        ring = idx[-1 if end else 0, :-1]
        nxt = np.roll(ring, -1)
        faces.append(np.stack([np.full_like(ring, c), ring, nxt], 1))
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(uvs)


def _tube_renderer(spp: int):
    from simgi.camera import preset
    from simgi.material import Material
    from simgi.render import ViewRenderer
    from simgi.texture import mucosa_albedo

    v, f, uv = tube_mesh()
    tex = mucosa_albedo((TUBE_LENGTH_MM, 2 * np.pi * TUBE_RADIUS_MM), px_per_mm=4.0, rng=3)
    return ViewRenderer([(v, f, uv, Material(albedo=tex))], preset("naneye"), spp=spp, quality="preview")


def tube_frame(i: int, *, out: str, spp: int = 1, seed: int = 9) -> dict[str, str]:
    """Render frame ``i`` of the tube fly-through; write rgb/ and depth/ PNGs; return variant and sha256s.

    The camera sits on the tube's axis at z = 10 + ``STEP_MM * i`` mm, looking down the tube (+z), with a
    small roll per frame. The sampler seed and the noise stream depend on ``i`` only.
    """
    from simgi.rng import stream

    view = process_cache(("bench-tube", spp), lambda: _tube_renderer(spp))
    roll = 0.05 * i
    T = np.eye(4)
    T[:3, :3] = [[np.cos(roll), -np.sin(roll), 0.0], [np.sin(roll), np.cos(roll), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [0.0, 0.0, 10.0 + STEP_MM * i]
    truth = view.render(T, seed=int(stream(seed, "noise", i, 1).integers(0, 2**31 - 1)),
                        noise_rng=stream(seed, "noise", i))
    files = {f"rgb/{i:06d}.png": _png16(truth.rgb[..., ::-1].astype(np.uint16)),
             f"depth/{i:06d}.png": _png16(np.round(truth.depth_mm * 100).astype(np.uint16))}
    for rel, data in files.items():
        atomic_write_bytes(Path(out) / rel, data)
    # the variant goes into the result: a worker that fell back to another variant than the parent's
    # renders different bytes, and this makes the comparison with the serial run say so
    return {"variant": view.variant, **{rel: hashlib.sha256(data).hexdigest() for rel, data in files.items()}}


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _cpu_timed(task, i: int, **kw) -> tuple[object, float]:
    """``(task(i, **kw), CPU seconds of the calling process spent in it)``."""
    c0 = time.process_time()
    out = task(i, **kw)
    return out, time.process_time() - c0


def measure(task, frames: int, tmp: Path, label: str) -> list[dict]:
    """Rows of the table for one workload: serial and 2 workers, each cold (incl. set-up) and warm."""
    items = list(range(frames))
    rows = []

    cpu: dict[str, float] = {}

    def run(name: str, **kw):
        out = tmp / f"{label}-{name}"
        t0 = time.perf_counter()
        timed = run_tasks(functools.partial(_cpu_timed, task, out=str(out)), items, progress=False, **kw)
        wall = time.perf_counter() - t0
        cpu[name] = sum(c for _, c in timed.values()) / len(items)
        return {i: r for i, (r, _) in timed.items()}, _tree(out), wall

    clear_process_cache()
    ref, ref_tree, wall = run("serial-cold")  # builds this process's scene (and JIT kernels) first
    rows.append({"engine": "serial, incl. scene set-up", "workers": 1, "wall": wall, "identical": "reference",
                 "base": wall})
    cold_base = wall
    res, tree, wall = run("serial-warm")
    rows.append({"engine": "serial, warm", "workers": 1, "wall": wall,
                 "identical": "yes" if res == ref and tree == ref_tree else "NO", "base": wall})
    warm_base = wall

    res, tree, wall = run("pool-cold", workers=2, timeout=1800)
    rows.append({"engine": "LocalCluster, incl. start and set-up", "workers": 2, "wall": wall,
                 "identical": "yes" if res == ref and tree == ref_tree else "NO", "base": cold_base})
    with local_cluster(2) as client:
        client.run(functools.partial(task, 0, out=str(tmp / f"{label}-warmup")))  # every worker builds once
        res, tree, wall = run("pool-warm", scheduler=client, timeout=1800)
        rows.append({"engine": "LocalCluster, warm", "workers": 2, "wall": wall,
                     "identical": "yes" if res == ref and tree == ref_tree else "NO", "base": warm_base})
    for r, name in zip(rows, ("serial-cold", "serial-warm", "pool-cold", "pool-warm"), strict=True):
        r.update(workload=label, frames=frames, fps=frames / r["wall"], speedup=r.pop("base") / r["wall"],
                 cpu=cpu[name])
    clear_process_cache()
    return rows


# ---- the demo scene: simgi.render.Renderer on simgi.sequence.Sequence ---------------------------------

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "stomach.toml"


def _scene_renderer(cfg_dict: dict, frames: int):
    from simgi.config import scene_from_dict
    from simgi.render import Renderer
    from simgi.sequence import Sequence

    return Renderer(Sequence.from_config(scene_from_dict(cfg_dict), frames=frames))


def scene_frame(i: int, *, cfg: dict, frames: int, out: str) -> dict[str, str]:
    """Frame ``i`` of scene ``cfg`` (one Renderer per process): rgb/depth/normal/specular as in format v1."""
    from simgi.config import scene_from_dict
    from simgi.dataset import format as fmt
    from simgi.dataset.writer import encode_frame_files

    r = process_cache(("bench-scene", scene_from_dict(cfg).hash(), frames), lambda: _scene_renderer(cfg, frames))
    t = r.render(i)
    files = encode_frame_files(("rgb", "depth", "normal", "specular"), i, t, bit_depth=r.camera.bit_depth)
    for rel, data in files.items():
        atomic_write_bytes(Path(out) / rel, data)
    return {"variant": r.variant, **{rel: fmt.sha256(data) for rel, data in files.items()}}


def measure_cli(frames: int, tmp: Path, workers=(1, 2), scene: Path = SCENE) -> list[dict]:
    """Rows for ``simgi render SCENE --frames N --workers W``, each run in its own fresh process."""
    import json
    import re
    import subprocess

    rows, ref = [], None
    for w in workers:
        out = tmp / f"cli-w{w}"
        load = _load()
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "simgi.cli", "render", str(scene), "-o", str(out), "--frames",
                            str(frames), "--workers", str(w)], capture_output=True, text=True, timeout=3600)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(f"simgi render --workers {w} failed: {r.stderr[-2000:]}")
        m = re.search(r"\(([\d.]+) frames/s after ([\d.]+) s of set-up\)", r.stdout)
        tree = _tree(out)
        identical = "reference" if ref is None else ("yes" if tree == ref else "NO")
        ref = tree if ref is None else ref
        variant = json.loads((out / "manifest.json").read_text())["variant"]
        rows.append({"workers": w, "frames": frames, "wall": wall, "fps": frames / wall,
                     "loop_fps": float(m.group(1)) if m else float("nan"),
                     "setup": float(m.group(2)) if m else float("nan"), "identical": identical,
                     "variant": variant, "load": f"{load} -> {_load()}"})
    for r in rows:
        r["speedup"] = r["fps"] / rows[0]["fps"]
    return rows


def _print_cli(rows: list[dict], cores: int) -> None:
    print(f"### `simgi render scenes/stomach.toml --workers W` (whole command, {cores} usable cores)\n")
    print("| workers | frames | wall (s) | frames/s (whole command) | vs --workers 1 | frames/s after set-up | "
          "set-up (s) | variant | load average (before -> after) | dataset identical |")
    print("|---:|---:|---:|---:|---:|---:|---:|---|---|---|")
    for r in rows:
        print(f"| {r['workers']} | {r['frames']} | {r['wall']:.1f} | {r['fps']:.2f} | {r['speedup']:.2f}x | "
              f"{r['loop_fps']:.2f} | {r['setup']:.1f} | {r['variant']} | {r['load']} | {r['identical']} |")
    print()
    print("Each row is a fresh `python -m simgi.cli render` process (the same process tree for both: the")
    print("command, plus for W > 1 its Dask LocalCluster of W worker processes with cores // W Dr.Jit threads")
    print("each). `frames/s after set-up` is the command's own figure: the frame loop, which for W > 1")
    print("includes starting the cluster and building the scene in every worker; `set-up` is the parent's")
    print("scene set-up before it. `dataset identical` compares every file's bytes, manifest included.")


def _load() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=16, help="frames per run (default 16)")
    ap.add_argument("--skip-mitsuba", action="store_true", help="fake workload only")
    ap.add_argument("--cli-only", action="store_true", help="only the simgi render --workers 1 vs 2 rows")
    args = ap.parse_args(argv)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()

    if args.cli_only:
        with tempfile.TemporaryDirectory(prefix="bench_parallel_") as d:
            cli_rows = measure_cli(args.frames, Path(d))
        _print_cli(cli_rows, cores)
        return 0 if all(r["identical"] in ("reference", "yes") for r in cli_rows) else 1

    rows, notes, cli_rows = [], [], []
    load0 = _load()
    with tempfile.TemporaryDirectory(prefix="bench_parallel_") as d:
        tmp = Path(d)
        rows += measure(fake_frame, args.frames, tmp, "fake (numpy 512x512, FFT, PNG)")
        if not args.skip_mitsuba:
            try:
                from simgi.mitsuba import choose_variant

                variant = choose_variant("auto").variant
            except ImportError as e:
                notes.append(f"Mitsuba workloads skipped: {e}")
            else:
                rows += measure(functools.partial(tube_frame, spp=1), args.frames, tmp,
                                f"Mitsuba tube (static), NanEye 250x250, preview, 1 spp, {variant}")
                try:
                    from simgi.config import load_scene

                    cfg = load_scene(SCENE, [f"render.variant={variant}"])  # the same in every worker
                except ImportError as e:
                    notes.append(f"demo-scene workload skipped: {e}")
                else:
                    label = (f"scenes/stomach.toml (peristalsis, NanEye, {cfg.render.quality}, "
                             f"{cfg.render.spp} spp), {variant}")
                    rows += measure(functools.partial(scene_frame, cfg=cfg.to_dict(), frames=args.frames),
                                    args.frames, tmp, label)
                    cli_rows = measure_cli(args.frames, tmp)

    print(f"### Parallel frame rendering (`simgi.parallel.run_tasks`), {cores} usable cores\n")
    print("| workload | engine | workers | frames | wall (s) | frames/s | speed-up vs serial | "
          "CPU s/frame in tasks | files identical |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---|")
    for r in rows:
        print(f"| {r['workload']} | {r['engine']} | {r['workers']} | {r['frames']} | {r['wall']:.2f} | "
              f"{r['fps']:.2f} | {r['speedup']:.2f}x | {r['cpu']:.3f} | {r['identical']} |")
    print()
    print("`incl. start and set-up`: a fresh `run_tasks(workers=2)` (starts a 2-process Dask LocalCluster on")
    print("127.0.0.1; each worker builds its own scene once) against a serial run that builds its scene;")
    print("`warm`: scenes built and cluster running, the steady state of a long render. Each speed-up is")
    print("relative to the serial row of the same kind; `files identical` compares every written file's bytes")
    print("with the first serial run. `CPU s/frame in tasks` is the CPU time of the process running each task")
    print("(Mitsuba's render threads included), a load-independent check of the engine's per-task overhead;")
    print("scene set-up counts in it for the cold rows. Mitsuba's LLVM backend already spreads one render over")
    print(f"all cores, and this machine has {cores} cores shared with other work (load average {load0} before,")
    print(f"{_load()} after), so process-level workers pay off mainly with many cores or many machines.")
    if cli_rows:
        print()
        _print_cli(cli_rows, cores)
    for n in notes:
        print(f"\n_{n}_")
    return 0 if all(r["identical"] in ("reference", "yes") for r in rows + cli_rows) else 1


if __name__ == "__main__":
    sys.exit(main())
