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

The integration with the geometry and rendering rooms is :func:`open_sequence` and :func:`make_renderer`;
:func:`render_dataset` accepts replacements for both (tests use the exact analytic scene of
:mod:`simgi.dataset.analytic`).
"""

from __future__ import annotations

import json
import re
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import simgi
from simgi.dataset import format as fmt
from simgi.errors import UserError
from simgi.io import atomic_write_bytes

#: Entries of a dataset folder that ``--force`` may delete (anything else makes it refuse).
DATASET_ENTRIES = frozenset({"manifest.json", "camera.json", "poses.txt", "vignetting.png", "mesh",
                             *fmt.FRAME_KINDS})
_TMP = re.compile(r"^\..+\.tmp$")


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


# ---- integration points -------------------------------------------------------------------------------------
def open_sequence(cfg, frames: int | None = None):
    """The scene's sequence (geometry room): ``simgi.sequence.Sequence.from_config``."""
    try:
        from simgi.sequence import Sequence
    except ImportError as e:  # pragma: no cover - only while the geometry room has not landed
        raise UserError(f"simgi.sequence is not available ({e}); cannot render a scene") from None
    return Sequence.from_config(cfg, frames=frames)


def make_renderer(seq):
    """The renderer of a sequence (rendering room): ``simgi.render.Renderer``."""
    try:
        from simgi.render import Renderer
    except ImportError as e:  # pragma: no cover - only while the rendering room has not landed
        raise UserError(f"simgi.render is not available ({e}); cannot render a scene") from None
    return Renderer(seq)


# ---- output folder ------------------------------------------------------------------------------------------
def _tmp_files(root: Path) -> list[Path]:
    return [p for p in root.rglob(".*.tmp") if p.is_file() and _TMP.match(p.name)]


def _entries(root: Path) -> list[str]:
    """Names in ``root`` other than our own stale temp files."""
    return sorted(p.name for p in root.iterdir() if not _TMP.match(p.name))


def _read_manifest(root: Path) -> dict | None:
    p = root / "manifest.json"
    if not p.exists():
        return None
    try:
        m = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: unreadable manifest ({e}); use --force to start again") from None
    problems = fmt.validate_manifest(m, str(p))
    if problems:
        raise UserError("; ".join(problems) + "; use --force to start again")
    return m


def _clear(root: Path) -> None:
    """Delete a dataset folder's contents for ``--force``, refusing if it holds anything else."""
    names = _entries(root)
    foreign = [n for n in names if n not in DATASET_ENTRIES]
    if foreign:
        raise UserError(f"{root}: --force refused: the folder holds entries that are not part of a simgi dataset "
                        f"({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''}); "
                        "choose another output folder or remove them yourself")
    for p in root.iterdir():
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        else:
            p.unlink()


def prepare_output(out: Path, *, resume: bool, force: bool) -> dict | None:
    """Check (and for ``force`` clear) the output folder before any work.

    Returns
    -------
    The existing manifest when resuming a dataset, else ``None`` (start from scratch).

    Raises
    ------
    UserError
        ``out`` is a file, is not writable, is non-empty without ``resume``/``force``, or ``resume`` finds
        something that is not a simgi dataset.
    """
    if resume and force:
        raise UserError("--resume and --force exclude each other: --resume keeps finished frames, --force "
                        "deletes them")
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: output path exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{out}: cannot create the output folder ({e.strerror or e})") from None
    if not _entries(out):
        for p in _tmp_files(out):
            p.unlink()
        return None
    if force:
        _clear(out)
        return None
    if not resume:
        raise UserError(f"{out}: output folder is not empty; use --resume to continue an interrupted render or "
                        "--force to delete it and start again")
    m = _read_manifest(out)
    if m is None:
        raise UserError(f"{out}: --resume needs a simgi dataset, but there is no manifest.json in the folder")
    return m


def _diff_keys(a: object, b: object, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two JSON-like trees."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix.rstrip('.')} ({_short(a)} -> {_short(b)})"]


def _short(v: object, n: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[: n - 3] + "..."


# ---- the writer ---------------------------------------------------------------------------------------------
class DatasetWriter:
    """Writes one dataset folder: static files first, then frames in any order, each counted when complete.

    Parameters
    ----------
    root : Path
        The dataset folder (prepared by :func:`prepare_output`).
    header : dict
        Manifest keys that identify the dataset (see :func:`manifest_header`).
    times : (n,) float, s.
    existing : dict or None
        A previous manifest of this folder (``--resume``); its done frames whose files still match their
        checksums are kept. Any header key that differs raises :class:`UserError`.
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
        if existing is not None:
            self._adopt(existing)

    def frame_files(self, i: int) -> list[str]:
        """Relative paths of frame ``i``'s files."""
        return [fmt.frame_path(k, i, "ply" if k == "mesh" else "png") for k in self.kinds]

    def _adopt(self, old: dict) -> None:
        diffs = []
        for key in sorted(set(self.manifest) - {"frames", "files", "complete"}):
            diffs += _diff_keys(old.get(key), self.manifest[key], key + ".")
        if diffs:
            shown = "; ".join(diffs[:6]) + ("; ..." if len(diffs) > 6 else "")
            raise UserError(f"{self.root}: --resume refused: this render differs from the one in the folder "
                            f"({shown}); use --force to start again or render into another folder")
        files = old.get("files", {})
        for fr, ofr in zip(self.manifest["frames"], old["frames"], strict=True):
            if ofr.get("status") != "done" or ofr.get("time_s") != fr["time_s"]:
                continue
            sums = {p: files.get(p) for p in fr["files"]}
            if all(s is not None and self._matches(p, s) for p, s in sums.items()):
                fr["status"] = "done"
                self.manifest["files"].update(sums)

    def _matches(self, rel: str, digest: str) -> bool:
        p = self.root / rel
        return p.is_file() and fmt.sha256(p.read_bytes()) == digest

    @property
    def done(self) -> list[int]:
        """Indices of the frames already complete."""
        return [fr["index"] for fr in self.manifest["frames"] if fr["status"] == "done"]

    def _write(self, rel: str, data: bytes) -> None:
        try:
            atomic_write_bytes(self.root / rel, data)
        except OSError as e:
            raise UserError(f"{self.root / rel}: cannot write ({e.strerror or e})") from None
        self.manifest["files"][rel] = fmt.sha256(data)

    def write_manifest(self) -> None:
        """Write ``manifest.json`` atomically (sorted keys, no timestamps: deterministic bytes)."""
        text = json.dumps(self.manifest, indent=1, sort_keys=True) + "\n"
        try:
            atomic_write_bytes(self.root / "manifest.json", text.encode("utf-8"))
        except OSError as e:
            raise UserError(f"{self.root / 'manifest.json'}: cannot write ({e.strerror or e})") from None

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
        """All files of frame ``i`` as bytes (pure: nothing is written).

        Parameters
        ----------
        truth : FrameTruth-like
            ``rgb``, ``clean`` (h, w, 3) uint16 sensor codes; ``depth_mm`` (h, w) float mm (0 = none);
            ``normals`` (h, w, 3) float camera frame (0 = none); ``specular`` (h, w) bool; ``albedo``
            (h, w, 3) float linear (needed only when the dataset has albedo).
        mesh : trimesh.Trimesh or None
            The deformed mesh at this frame (needed only when the dataset has per-frame meshes).
        """
        enc = {"rgb": lambda: fmt.encode_rgb(truth.rgb, bit_depth),
               "clean": lambda: fmt.encode_rgb(truth.clean, bit_depth),
               "depth": lambda: fmt.encode_depth(truth.depth_mm),
               "normal": lambda: fmt.encode_normals(truth.normals),
               "specular": lambda: fmt.encode_mask(truth.specular),
               "albedo": lambda: fmt.encode_unit(truth.albedo)}
        out = {}
        for kind, rel in zip(self.kinds, self.frame_files(i), strict=True):
            if kind == "mesh":
                out[rel] = fmt.ply_bytes(mesh.vertices, mesh.faces)
            else:
                try:
                    out[rel] = fmt.png_bytes(enc[kind]())
                except ValueError as e:
                    raise UserError(f"frame {i}: cannot store {kind}: {e}") from None
        return out

    def write_frame(self, i: int, files: dict[str, bytes]) -> None:
        """Write frame ``i``'s files, then mark it done in the manifest (in that order)."""
        for rel, data in files.items():
            self._write(rel, data)
        self.manifest["frames"][i]["status"] = "done"
        self.manifest["complete"] = all(fr["status"] == "done" for fr in self.manifest["frames"])
        self.write_manifest()


def manifest_header(cfg, *, n_frames: int, variant: str, camera, peristalsis: bool, albedo: bool) -> dict:
    """The identifying part of the manifest (every key except ``frames``, ``files`` and ``complete``).

    Parameters
    ----------
    cfg : simgi.config.SceneConfig, resolved.
    n_frames : number of frames.
    variant : the Mitsuba variant that renders (``Renderer.variant``).
    camera : simgi.camera.CameraModel.
    peristalsis : whether the mesh moves (then each frame has ``mesh/NNNNNN.ply``).
    albedo : whether frames have ``albedo/NNNNNN.png``.
    """
    kinds = ["rgb", "clean", "depth", "normal", "specular"] + (["albedo"] if albedo else []) + \
        (["mesh"] if peristalsis else [])
    r = cfg.render
    lighting = ("direct light only" if r.quality == "preview"
                else f"path-traced interreflections, max_depth {r.max_depth}")
    return {
        "format": "simgi-dataset",
        "format_version": fmt.FORMAT_VERSION,
        "generator": {"name": "simgi", "version": simgi.__version__},
        "name": cfg.name,
        "seed": cfg.seed,
        "config": cfg.to_dict(),
        "config_hash": cfg.hash(),
        "variant": variant,
        "quality": r.quality,
        "lighting": lighting,
        "spp": r.spp,
        "camera": camera.name,
        "width": camera.width,
        "height": camera.height,
        "fps": camera.fps,
        "n_frames": int(n_frames),
        "peristalsis": bool(peristalsis),
        "frame_kinds": kinds,
        "depth_scale_mm": fmt.DEPTH_SCALE_MM,
        "encodings": fmt.encodings(camera.bit_depth, albedo),
        "reproducibility": "no timestamps are stored: the same config, frame count, variant and simgi version "
                           "give the same bytes, also after an interrupted render resumed with --resume",
    }


#: Keys of ``Renderer.describe()`` left out of the manifest: they vary between runs of the same render (the
#: variant probe says whether its result was cached), which would break byte-identical resume.
VOLATILE_RENDERER_KEYS = ("variant_reason",)


def describe_renderer(renderer) -> dict:
    """What the renderer says it renders (``describe()``), without :data:`VOLATILE_RENDERER_KEYS`."""
    d = renderer.describe() if hasattr(renderer, "describe") else {"variant": str(renderer.variant)}
    return {k: v for k, v in json.loads(json.dumps(d)).items() if k not in VOLATILE_RENDERER_KEYS}


def render_dataset(cfg, out: str | Path, *, frames: int | None = None, resume: bool = False,
                   force: bool = False, quiet: bool = False, albedo: bool = True, overlap: bool = True,
                   sequence_factory: Callable | None = None,
                   renderer_factory: Callable | None = None) -> RenderSummary:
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

    Returns
    -------
    RenderSummary
    """
    from tqdm import tqdm

    out = Path(out)
    t0 = time.perf_counter()
    existing = prepare_output(out, resume=resume, force=force)
    if existing is not None and existing.get("config_hash") != cfg.hash():
        diffs = _diff_keys(existing.get("config"), json.loads(json.dumps(cfg.to_dict())), "")
        raise UserError(f"{out}: --resume refused: the resolved scene config differs from the one in the folder "
                        f"({'; '.join(diffs[:6]) or 'config hash differs'}); use --force to start again")
    seq = (sequence_factory or open_sequence)(cfg, frames)
    renderer = (renderer_factory or make_renderer)(seq)
    camera = seq.camera
    n = int(seq.n_frames)
    times = np.asarray(seq.times, np.float64)
    poses = np.asarray(seq.poses, np.float64)
    peristalsis = bool(getattr(seq, "deforming", getattr(seq, "wave", None) is not None))
    header = manifest_header(cfg, n_frames=n, variant=str(renderer.variant), camera=camera,
                             peristalsis=peristalsis, albedo=albedo)
    header["renderer"] = describe_renderer(renderer)
    writer = DatasetWriter(out, header, times, existing)
    for p in _tmp_files(out):
        p.unlink()
    writer.write_manifest()  # a kill from here on leaves a resumable folder
    writer.write_static(camera, times, poses, seq.anatomy.mesh)
    done = set(writer.done)
    todo = [i for i in range(n) if i not in done]
    t_loop = time.perf_counter()
    bar = tqdm(total=n, initial=len(done), unit="frame", desc=out.name or str(out), disable=quiet,
               dynamic_ncols=True, smoothing=0.1)

    def store(i: int, truth, mesh) -> None:
        writer.write_frame(i, writer.encode_frame(i, truth, mesh, camera.bit_depth))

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
    if not todo:  # nothing to render: still make sure the manifest says complete
        writer.manifest["complete"] = True
        writer.write_manifest()
    t1 = time.perf_counter()
    return RenderSummary(out=out, n_frames=n, rendered=len(todo), reused=len(done), seconds=t1 - t0,
                         render_seconds=t1 - t_loop, variant=str(renderer.variant))
