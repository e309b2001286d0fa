"""Writing a dataset (format v1) frame by frame, so that a long render never loses finished work.

Guarantees
----------
* Every file is written atomically (:mod:`simgi.io`: temp file, fsync, rename).
* ``manifest.json`` is written first (all frames ``pending``), rewritten atomically after every frame, and a
  frame is marked ``done`` only after all of its files are on disk and their sha256 are in the manifest.
* The manifest holds no timestamps, host names or timings, and is written with sorted keys: its bytes depend
  only on the resolved config, the frame count, the generator version and the Mitsuba variant. Together with
  deterministic PNG encoding and per-frame noise streams (``simgi.rng.stream(seed, "noise", i)``, the
  renderer's job), ``--resume`` after an interruption at any moment (SIGKILL included) gives the same bytes
  as an uninterrupted run.
* ``--resume`` re-checks the checksums of the frames already marked done and re-renders any that fail, and
  refuses a different resolved config, frame count, variant or generator version (naming what differs).

The output folder's checks, ``--force`` and the manifest header that ``--resume`` compares are in
:mod:`simgi.dataset.output`; the memory / disk estimate and the scheduler probe, run before any work, in
:mod:`simgi.dataset.resources`.

The integration with the geometry and the renderer is :func:`open_sequence` and :func:`make_renderer`;
:func:`render_dataset` accepts replacements for both (tests use the exact analytic scene of
:mod:`simgi.dataset.analytic`).

Parallel and distributed rendering (``workers > 1`` or ``scheduler``)
----------------------------------------------------------------------
Frames are independent, retryable tasks of :func:`simgi.parallel.run_tasks`. The task is
:func:`frame_task` (``functools.partial`` of it, so it pickles): in a worker process it builds the
sequence and the renderer once (:func:`simgi.parallel.process_cache`), renders frame ``i`` and returns its
encoded files ``{relative path: bytes}`` (:func:`encode_frame_files`, the very function the serial path
uses). The parent alone writes files and the manifest, as results arrive (no shared filesystem needed), so
a task that runs twice (its worker died after rendering) is still recorded once, and the folder is
resumable at any moment exactly as in a serial render. The parent resolves the Mitsuba variant once (it
builds its own renderer for the manifest header) and pins it into the config sent to the workers
(``render.variant``); a worker whose renderer reports another variant or another simgi version fails its
task instead of writing different bytes. The manifest keeps the config as given (``auto``), so serial,
parallel and resumed-either-way renders give the same bytes.
"""

from __future__ import annotations

import functools
import hashlib
import json
import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import simgi
from simgi.config import MAX_FRAMES
from simgi.dataset import format as fmt
from simgi.dataset.output import describe_renderer, diff_keys, manifest_header, prepare_output, stale_tmp_files
from simgi.dataset.resources import check_scheduler_reachable, preflight
from simgi.errors import DatasetError
from simgi.io import atomic_write_bytes, output_lock, path_problem
from simgi.parallel import DEFAULT_RETRIES, process_cache, run_tasks


@dataclass(frozen=True)
class RenderSummary:
    """What :func:`render_dataset` did."""

    out: Path
    n_frames: int
    rendered: int
    """Frames rendered by this call."""
    reused: int
    """Frames already done (``--resume``) whose checksums were verified and kept."""
    seconds: float
    """Wall time of the whole call (scene set-up included)."""
    render_seconds: float
    """Wall time of the frame loop alone (rendering, encoding, writing)."""
    variant: str
    engine: str = "serial"
    """Who rendered the frames: ``serial``, ``N local workers`` or ``cluster ADDRESS``."""


# ---- integration points -------------------------------------------------------------------------------------
def open_sequence(cfg, frames: int | None = None):
    """The scene's sequence (the geometry): ``simgi.sequence.Sequence.from_config``."""
    try:
        from simgi.sequence import Sequence
    except ImportError as e:  # pragma: no cover - a broken install
        raise DatasetError(f"simgi.sequence is not available ({e}); cannot render a scene") from None
    return Sequence.from_config(cfg, frames=frames)


def make_renderer(seq):
    """The renderer of a sequence: ``simgi.render.Renderer``."""
    try:
        from simgi.render import Renderer
    except ImportError as e:  # pragma: no cover - a broken install
        raise DatasetError(f"simgi.render is not available ({e}); cannot render a scene") from None
    return Renderer(seq)


# ---- the writer ---------------------------------------------------------------------------------------------
class DatasetWriter:
    """Writes one dataset folder: static files first, then frames in any order, each counted when complete.

    Parameters
    ----------
    root : Path
        The dataset folder (prepared by :func:`simgi.dataset.output.prepare_output`).
    header : dict
        Manifest keys that identify the dataset (see :func:`simgi.dataset.output.manifest_header`).
    times : (n,) float, s.
    existing : dict or None
        A previous manifest of this folder (``--resume``); its done frames whose files still match their
        checksums are kept. Any header key that differs raises :class:`DatasetError`.
    """

    def __init__(self, root: Path, header: dict, times: np.ndarray, existing: dict | None = None):
        self.root = Path(root)
        self.kinds = list(header["frame_kinds"])
        self.manifest = json.loads(json.dumps(header))  # plain JSON types
        n = int(header["n_frames"])
        self.manifest["frames"] = [{"index": i, "time_s": float(times[i]), "status": "pending",
                                    "files": self.frame_files(i)} for i in range(n)]
        self.manifest["files"] = {}
        self.manifest["complete"] = False
        self.per_frame_exposure = "exposure" in (header.get("renderer") or {})
        """Whether each frame's exposure goes into ``frames[i].exposure`` (auto-exposure renders only)."""
        if existing is not None:
            self._adopt(existing)

    def frame_files(self, i: int) -> list[str]:
        """Relative paths of frame ``i``'s files."""
        return frame_files(self.kinds, i)

    def _adopt(self, old: dict) -> None:
        diffs = []
        for key in sorted(set(self.manifest) - {"frames", "files", "complete"}):
            diffs += diff_keys(old.get(key), self.manifest[key], key + ".")
        if diffs:
            shown = "; ".join(diffs[:6]) + ("; ..." if len(diffs) > 6 else "")
            raise DatasetError(f"{self.root}: --resume refused: this render differs from the one in the folder "
                            f"({shown}); use --force to start again or render into another folder")
        files = old.get("files", {})
        for fr, ofr in zip(self.manifest["frames"], old["frames"], strict=True):
            if ofr.get("status") != "done" or ofr.get("time_s") != fr["time_s"]:
                continue
            if self.per_frame_exposure and "exposure" not in ofr:
                continue  # its exposure is unknown: render it again
            sums = {p: files.get(p) for p in fr["files"]}
            if all(s is not None and self._matches(p, s) for p, s in sums.items()):
                fr["status"] = "done"
                if self.per_frame_exposure:
                    fr["exposure"] = ofr["exposure"]
                self.manifest["files"].update(sums)

    def _matches(self, rel: str, digest: str) -> bool:
        if path_problem(self.root, rel):
            return False  # never read through a symlink out of the folder; the frame is rendered again
        p = self.root / rel
        return p.is_file() and fmt.sha256(p.read_bytes()) == digest

    @property
    def done(self) -> list[int]:
        """Indices of the frames already complete."""
        return [fr["index"] for fr in self.manifest["frames"] if fr["status"] == "done"]

    def _write(self, rel: str, data: bytes) -> None:
        problem = path_problem(self.root, rel)
        if problem:  # e.g. --resume into a folder whose rgb/ is a symlink to somewhere else
            raise DatasetError(f"{self.root / rel}: refusing to write: the path {problem}; the output folder must "
                            "not hold symlinks out of it")
        try:
            atomic_write_bytes(self.root / rel, data)
        except OSError as e:
            raise DatasetError(f"{self.root / rel}: cannot write ({e.strerror or e})") from None
        self.manifest["files"][rel] = fmt.sha256(data)

    def write_manifest(self) -> None:
        """Write ``manifest.json`` atomically (sorted keys, no timestamps: deterministic bytes)."""
        text = json.dumps(self.manifest, indent=1, sort_keys=True) + "\n"
        problem = path_problem(self.root, "manifest.json")
        if problem:
            raise DatasetError(f"{self.root / 'manifest.json'}: refusing to write: the path {problem}")
        try:
            atomic_write_bytes(self.root / "manifest.json", text.encode("utf-8"))
        except OSError as e:
            raise DatasetError(f"{self.root / 'manifest.json'}: cannot write ({e.strerror or e})") from None

    def write_static(self, camera, times: np.ndarray, poses: np.ndarray, rest_mesh) -> None:
        """camera.json, poses.txt, vignetting.png and mesh/rest.ply; then the manifest.

        Parameters
        ----------
        camera : simgi.camera.CameraModel
        times : (n,) float, s.
        poses : (n, 4, 4) float, ``T_wc``, mm.
        rest_mesh : trimesh.Trimesh, world frame, mm.
        """
        self._write("camera.json", (json.dumps(camera.to_json_dict(), indent=2) + "\n").encode())
        self._write("poses.txt", fmt.poses_text(times, poses).encode())
        self._write("vignetting.png", fmt.png_bytes(fmt.encode_unit(camera.vignetting_field())))
        self._write("mesh/rest.ply", fmt.ply_bytes(rest_mesh.vertices, rest_mesh.faces))
        self.write_manifest()

    def encode_frame(self, i: int, truth, mesh=None, bit_depth: int = 10) -> dict[str, bytes]:
        """All files of frame ``i`` as bytes (pure: nothing is written); see :func:`encode_frame_files`."""
        return encode_frame_files(self.kinds, i, truth, mesh, bit_depth)

    def write_frame(self, i: int, files: dict[str, bytes], exposure: float | None = None) -> None:
        """Write frame ``i``'s files, then mark it done in the manifest (in that order); ``exposure`` (the
        frame's, auto-exposure renders only) goes into its manifest entry."""
        for rel, data in files.items():
            self._write(rel, data)
        if self.per_frame_exposure:
            if exposure is None or not (math.isfinite(exposure) and exposure > 0):
                raise DatasetError(f"frame {i}: auto-exposure render without a finite exposure ({exposure!r})")
            self.manifest["frames"][i]["exposure"] = float(exposure)
        self.manifest["frames"][i]["status"] = "done"
        self.manifest["complete"] = all(fr["status"] == "done" for fr in self.manifest["frames"])
        self.write_manifest()


def frame_files(kinds, i: int) -> list[str]:
    """Relative paths of frame ``i``'s files for the dataset's ``frame_kinds``."""
    return [fmt.frame_path(k, i, "ply" if k == "mesh" else "png") for k in kinds]


def encode_frame_files(kinds, i: int, truth, mesh=None, bit_depth: int = 10) -> dict[str, bytes]:
    """All files of frame ``i`` as bytes (pure: nothing is written; deterministic bytes).

    Parameters
    ----------
    kinds : list of str
        The dataset's ``frame_kinds`` (manifest order), e.g. ``["rgb", "clean", "depth", ...]``.
    i : frame index.
    truth : FrameTruth-like
        ``rgb``, ``clean`` (h, w, 3) uint16 sensor codes; ``depth_mm`` (h, w) float mm (0 = none);
        ``normals`` (h, w, 3) float camera frame (0 = none); ``specular`` (h, w) bool; ``albedo``
        (h, w, 3) float linear (needed only when the dataset has albedo).
    mesh : trimesh.Trimesh or None
        The deformed mesh at this frame (needed only when the dataset has per-frame meshes).
    bit_depth : the sensor's bit depth (rgb/clean codes).

    Returns
    -------
    dict
        ``relative path -> file bytes``, in ``kinds`` order.
    """
    enc = {"rgb": lambda: fmt.encode_rgb(truth.rgb, bit_depth),
           "clean": lambda: fmt.encode_rgb(truth.clean, bit_depth),
           "depth": lambda: fmt.encode_depth(truth.depth_mm),
           "normal": lambda: fmt.encode_normals(truth.normals),
           "specular": lambda: fmt.encode_mask(truth.specular),
           "albedo": lambda: fmt.encode_unit(truth.albedo)}
    out = {}
    for kind, rel in zip(kinds, frame_files(kinds, i), strict=True):
        if kind == "mesh":
            out[rel] = fmt.ply_bytes(mesh.vertices, mesh.faces)
        else:
            try:
                out[rel] = fmt.png_bytes(enc[kind]())
            except ValueError as e:
                raise DatasetError(f"frame {i}: cannot store {kind}: {e}") from None
    return out


def _is_deforming(seq) -> bool:
    return bool(getattr(seq, "deforming", getattr(seq, "wave", None) is not None))


def _cap_render_threads(threads: int | None) -> None:
    """Limit Dr.Jit's CPU thread pool in this worker process (``None`` = leave it).

    Only touches Dr.Jit when the renderer has already loaded it (the analytic scene never loads it). The
    thread count does not change a frame's bytes
    (``tests/test_render_workers.py::test_real_naneye_preview_two_workers_equal_serial``).
    """
    from simgi.mitsuba import set_thread_count

    set_thread_count(threads)


def _build_frame_renderer(cfg_dict: dict, frames: int | None, sequence_factory, renderer_factory):
    from simgi.config import scene_from_dict

    cfg = scene_from_dict(cfg_dict, "<render task>")
    seq = (sequence_factory or open_sequence)(cfg, frames)
    return seq, (renderer_factory or make_renderer)(seq)


def frame_task(i: int, *, cfg: dict, frames: int | None, kinds: list[str], bit_depth: int, variant: str,
               version: str, cache_key: str, sequence_factory: Callable | None = None,
               renderer_factory: Callable | None = None, threads: int | None = None
               ) -> tuple[dict[str, bytes], float]:
    """Render and encode frame ``i`` in a worker process (the task of a parallel ``simgi render``).

    The sequence and renderer are built once per worker process and ``cache_key``
    (:func:`simgi.parallel.process_cache`); the frame's files come back as bytes for the parent to write.

    Parameters
    ----------
    i : int, frame index.
    cfg : dict, the resolved scene config (``SceneConfig.to_dict()``), ``render.variant`` pinned to the
        parent's variant.
    frames : int or None, frame count given to the sequence factory (``None`` = the sequence decides).
    kinds : list of str, the dataset's ``frame_kinds``.
    bit_depth : int, the camera's bit depth.
    variant : str, the variant the parent's renderer uses (written in the manifest).
    version : str, the parent's ``simgi.__version__``.
    cache_key : str, identity of (config, frames, factories) for the per-process cache.
    sequence_factory : callable or None, ``(cfg, frames) -> sequence`` as in :func:`render_dataset`
        (picklable; ``None`` = :func:`open_sequence`).
    renderer_factory : callable or None, ``sequence -> renderer`` (picklable; ``None`` = :func:`make_renderer`).
    threads : int or None, Dr.Jit CPU threads in this worker (``None`` = Dr.Jit's default, all cores).

    Returns
    -------
    files : dict
        ``relative path -> bytes`` of frame ``i`` (:func:`encode_frame_files`).
    exposure : float
        The exposure the frame was taken with (``FrameTruth.exposure``).

    Raises
    ------
    DatasetError
        The worker runs another simgi version, or its renderer picked another variant than the parent's.
    """
    if simgi.__version__ != version:
        raise DatasetError(f"worker runs simgi {simgi.__version__}, the render was started with simgi {version}; "
                        "install the same version on every worker")
    seq, renderer = process_cache(("simgi-frame-renderer", cache_key),
                                  lambda: _build_frame_renderer(cfg, frames, sequence_factory, renderer_factory))
    if str(renderer.variant) != variant:
        raise DatasetError(f"worker renders with Mitsuba variant {renderer.variant!r}, the manifest says {variant!r}: "
                        "the frames would differ; make the variant available on every worker")
    _cap_render_threads(threads)
    truth = renderer.render(i)
    mesh = seq.mesh_at(i) if _is_deforming(seq) else None
    return encode_frame_files(kinds, i, truth, mesh, bit_depth), float(getattr(truth, "exposure", 1.0))


def _factories_token(sequence_factory, renderer_factory) -> str:
    """A stable name for the factories (part of the worker cache key): sha256 of their pickle."""
    if sequence_factory is None and renderer_factory is None:
        return "default"
    try:
        import cloudpickle

        blob = cloudpickle.dumps((sequence_factory, renderer_factory))
    except Exception:  # noqa: BLE001 - unpicklable: the run itself will say so; any token will do
        blob = repr((sequence_factory, renderer_factory)).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _local_threads(workers: int) -> int:
    from simgi.parallel import usable_cores

    return max(1, usable_cores() // max(1, workers))


def render_dataset(cfg, out: str | Path, *, frames: int | None = None, resume: bool = False,
                   force: bool = False, quiet: bool = False, albedo: bool = True, overlap: bool = True,
                   sequence_factory: Callable | None = None,
                   renderer_factory: Callable | None = None, workers: int = 1, scheduler=None,
                   retries: int = DEFAULT_RETRIES) -> RenderSummary:
    """Render a scene into a dataset folder (``simgi render``).

    Parameters
    ----------
    cfg : simgi.config.SceneConfig
        The resolved scene (``--duration`` is ``trajectory.duration_s`` in it).
    out : str or Path
        Output folder; must be empty or absent unless ``resume`` or ``force``.
    frames : int or None
        Frame count; ``None`` = ``trajectory.duration_s * fps`` (the sequence decides).
    resume : continue an interrupted render in ``out`` (same config required).
    force : delete ``out``'s dataset first.
    quiet : no progress bar.
    albedo : also store ``albedo/`` (linear diffuse albedo, 16-bit).
    overlap : encode and write frame ``i`` in a worker thread while frame ``i + 1`` renders.
    sequence_factory : ``(cfg, frames) -> sequence``; default :func:`open_sequence`.
    renderer_factory : ``sequence -> renderer``; default :func:`make_renderer`.
        With ``workers > 1`` or ``scheduler`` both factories are pickled (cloudpickle) to the workers,
        which call them again there.
    workers : 1 = render in this process; N > 1 = N local worker processes (Dask ``LocalCluster`` on
        127.0.0.1), each with ``cores // N`` Dr.Jit threads. Same bytes either way.
    scheduler : ``"tcp://host:port"`` of an existing Dask scheduler (or a ``distributed.Client``); its
        workers need the same simgi version and Mitsuba variant. Overrides ``workers``.
    retries : re-runs of a frame whose task raised or whose worker died (parallel only; serial renders
        stop at the first error and are continued with ``resume``).

    Returns
    -------
    RenderSummary
    """
    from tqdm import tqdm

    out = Path(out)
    t0 = time.perf_counter()
    check_scheduler_reachable(scheduler)
    if resume and force:
        raise DatasetError("--resume and --force exclude each other: --resume keeps finished frames, --force "
                        "deletes them")
    if frames is not None and not 1 <= int(frames) <= MAX_FRAMES:  # any sequence, the analytic one too
        raise DatasetError(f"frames={frames}: expected a frame count from 1 to {MAX_FRAMES}")
    if sequence_factory is None:  # the real scene: refuse impossible jobs before building anything
        preflight(cfg, out, frames)
    with output_lock(out, "output"):  # a second writer into the same folder fails here, before any work
        existing = prepare_output(out, resume=resume, force=force)
        if existing is not None and existing.get("config_hash") != cfg.hash():
            diffs = diff_keys(existing.get("config"), json.loads(json.dumps(cfg.to_dict())), "")
            raise DatasetError(f"{out}: --resume refused: the resolved scene config differs from the one in the folder "
                            f"({'; '.join(diffs[:6]) or 'config hash differs'}); use --force to start again")
        seq = (sequence_factory or open_sequence)(cfg, frames)
        renderer = (renderer_factory or make_renderer)(seq)
        camera = seq.camera
        n = int(seq.n_frames)
        times = np.asarray(seq.times, np.float64)
        poses = np.asarray(seq.poses, np.float64)
        peristalsis = _is_deforming(seq)
        header = manifest_header(cfg, n_frames=n, variant=str(renderer.variant), camera=camera,
                                 peristalsis=peristalsis, albedo=albedo)
        header["renderer"] = describe_renderer(renderer)
        writer = DatasetWriter(out, header, times, existing)
        for p in stale_tmp_files(out):
            p.unlink()
        writer.write_manifest()  # a kill from here on leaves a resumable folder
        writer.write_static(camera, times, poses, seq.anatomy.mesh)
        done = set(writer.done)
        todo = [i for i in range(n) if i not in done]
        t_loop = time.perf_counter()
        bar = tqdm(total=n, initial=len(done), unit="frame", desc=out.name or str(out), disable=quiet,
                   dynamic_ncols=True, smoothing=0.1)

        # no more local workers than frames left; one frame left renders here (same bytes, no cluster start)
        workers = min(int(workers), max(1, len(todo)))
        parallel = scheduler is not None or workers > 1
        variant = str(renderer.variant)
        if parallel:
            engine = f"cluster {scheduler}" if isinstance(scheduler, str) else (
                "cluster" if scheduler is not None else f"{int(workers)} local workers")
            renderer = None  # the workers render: free this process's scene (it only served the manifest header)
            try:
                _render_parallel(writer, todo, bar, cfg, frames, camera.bit_depth, variant,
                                 sequence_factory, renderer_factory, workers, scheduler, retries)
            finally:
                bar.close()
        else:
            engine = "serial"
            _render_serial(writer, todo, bar, renderer, seq, peristalsis, camera.bit_depth, overlap)
        if not todo:  # nothing to render: still make sure the manifest says complete
            writer.manifest["complete"] = True
            writer.write_manifest()
        t1 = time.perf_counter()
        return RenderSummary(out=out, n_frames=n, rendered=len(todo), reused=len(done), seconds=t1 - t0,
                             render_seconds=t1 - t_loop, variant=variant, engine=engine)


def _render_parallel(writer: DatasetWriter, todo: list[int], bar, cfg, frames, bit_depth: int, variant: str,
                     sequence_factory, renderer_factory, workers: int, scheduler, retries: int) -> None:
    """Frames ``todo`` as :func:`frame_task` tasks; this process writes each frame as its bytes arrive."""
    cfg_dict = json.loads(json.dumps(cfg.to_dict()))
    if variant in ("scalar_rgb", "llvm_ad_rgb", "cuda_ad_rgb"):  # the parent's choice, for every worker
        cfg_dict["render"]["variant"] = variant
    pinned_hash = hashlib.sha256(json.dumps(cfg_dict, sort_keys=True).encode()).hexdigest()
    key = f"{pinned_hash}-{frames}-{_factories_token(sequence_factory, renderer_factory)}"
    fn = functools.partial(frame_task, cfg=cfg_dict, frames=frames, kinds=list(writer.kinds),
                           bit_depth=int(bit_depth), variant=variant, version=simgi.__version__, cache_key=key,
                           sequence_factory=sequence_factory, renderer_factory=renderer_factory,
                           threads=None if scheduler is not None else _local_threads(workers))

    def on_result(i: int, result: tuple[dict[str, bytes], float]) -> None:
        files, exposure = result
        expected = writer.frame_files(i)
        if sorted(files) != sorted(expected):  # a worker of another simgi would be caught before; be sure
            raise RuntimeError(f"frame {i}: task returned files {sorted(files)}, expected {expected}")
        writer.write_frame(i, {rel: files[rel] for rel in expected}, exposure)
        bar.update(1)

    run_tasks(fn, todo, workers=int(workers), scheduler=scheduler, retries=int(retries), on_result=on_result,
              progress=False, desc="frames")


def _render_serial(writer: DatasetWriter, todo: list[int], bar, renderer, seq, peristalsis: bool,
                   bit_depth: int, overlap: bool) -> None:
    """Frames ``todo`` rendered in this process (encoding and writing overlapped with the next render)."""
    def store(i: int, truth, mesh) -> None:
        writer.write_frame(i, writer.encode_frame(i, truth, mesh, bit_depth), getattr(truth, "exposure", None))

    # Frame i is encoded and written by one worker thread while frame i + 1 renders (OpenCV's PNG encoder
    # releases the GIL). At most one frame waits; leaving the ``with`` (also on an error or Ctrl-C) waits for
    # the frame being written, so finished work is kept. Only the worker touches the manifest in the loop.
    try:
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="simgi-writer") as pool:
            in_flight = None
            for i in todo:
                truth = renderer.render(i)
                mesh = seq.mesh_at(i) if peristalsis else None
                if not overlap:
                    store(i, truth, mesh)
                    bar.update(1)
                    continue
                if in_flight is not None:
                    in_flight.result()
                    bar.update(1)
                in_flight = pool.submit(store, i, truth, mesh)
            if in_flight is not None:
                in_flight.result()
                bar.update(1)
    finally:
        bar.close()
