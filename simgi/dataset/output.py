"""The output folder of a render and what identifies the dataset in it: the checks before any work, ``--force``
(delete only the format's files), and the manifest header that ``--resume`` compares with the folder's.

Apart from :mod:`simgi.dataset.writer` because none of it renders or writes a frame: it decides whether a
folder may be written into and which finished frames may be kept.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import simgi
from simgi.dataset import format as fmt
from simgi.errors import DatasetError
from simgi.io import make_output_dir

_TMP = re.compile(r"^\..+\.tmp$")

def stale_tmp_files(root: Path) -> list[Path]:
    """Our own temp files (``.NAME.tmp``) left under ``root`` by an interrupted write."""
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
        raise DatasetError(f"{p}: unreadable manifest ({e}); use --force to start again") from None
    problems = fmt.validate_manifest(m, str(p))
    if problems:
        raise DatasetError("; ".join(problems) + "; use --force to start again")
    return m


#: Folders of a dataset (``--force`` deletes the format's files in them, then the folder when it is empty).
DATASET_FOLDERS = frozenset({"mesh", *fmt.FRAME_KINDS})


def _clear(root: Path) -> None:
    """Delete a dataset folder's files for ``--force``: only the files format v1 names, by exact path.

    Every file is checked first (:func:`simgi.dataset.format.is_format_path`); a file or folder the format
    does not name (``rgb/holiday.jpg``, ``mesh/model.obj``, ``notes/``), or a frame folder that is a symlink,
    makes it refuse before anything is deleted. Symlinked files are unlinked, never followed.
    """
    doomed, foreign = [], []
    for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
        d = Path(dirpath)
        rel_dir = d.relative_to(root).as_posix()
        for name in list(dirnames):
            rel = name if rel_dir == "." else f"{rel_dir}/{name}"
            if (d / name).is_symlink():
                dirnames.remove(name)
                foreign.append(f"{rel} (a symlink to a folder)")
            elif rel_dir != "." or name not in DATASET_FOLDERS:
                dirnames.remove(name)
                foreign.append(rel + "/")
        for name in filenames:
            rel = name if rel_dir == "." else f"{rel_dir}/{name}"
            (doomed if fmt.is_format_path(rel) else foreign).append(rel)
    if foreign:
        foreign.sort()
        raise DatasetError(f"{root}: --force refused: the folder holds files that are not part of a simgi dataset "
                        f"({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''}); nothing was deleted: "
                        "choose another output folder or remove them yourself")
    for rel in sorted(doomed):
        (root / rel).unlink()
    for name in sorted(DATASET_FOLDERS):
        d = root / name
        if d.is_dir() and not d.is_symlink():
            d.rmdir()  # empty now: every file in it was the format's


def prepare_output(out: Path, *, resume: bool, force: bool) -> dict | None:
    """Check (and for ``force`` clear) the output folder before any work.

    Returns
    -------
    The existing manifest when resuming a dataset, else ``None`` (start from scratch).

    Raises
    ------
    DatasetError
        ``out`` is a file, is not writable, is non-empty without ``resume``/``force``, or ``resume`` finds
        something that is not a simgi dataset.
    """
    if resume and force:
        raise DatasetError("--resume and --force exclude each other: --resume keeps finished frames, --force "
                        "deletes them")
    make_output_dir(out, "output")
    if not _entries(out):
        for p in stale_tmp_files(out):
            p.unlink()
        return None
    if force:
        _clear(out)
        return None
    if not resume:
        raise DatasetError(f"{out}: output folder is not empty; use --resume to continue an interrupted render or "
                        "--force to delete it and start again")
    m = _read_manifest(out)
    if m is None:
        raise DatasetError(f"{out}: --resume needs a simgi dataset, but there is no manifest.json in the folder")
    return m


def diff_keys(a: object, b: object, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two JSON-like trees."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += diff_keys(a.get(k), b.get(k), f"{prefix}{k}.")
        return out
    return [] if a == b else [f"{prefix.rstrip('.')} ({_short(a)} -> {_short(b)})"]


def _short(v: object, n: int = 60) -> str:
    r = repr(v)
    return r if len(r) <= n else r[: n - 3] + "..."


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
