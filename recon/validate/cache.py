"""Rendered sequences cached by scene hash: ``CACHE/<scene name>-<hash[:16]>-<frames>f/`` (dataset v1).

A cached folder is reused when its manifest is complete and records the same resolved config hash; an
interrupted render is resumed (:func:`simgi.dataset.writer.render_dataset` with ``resume``), so the cache
never holds a half-written sequence that is taken for a finished one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from simgi.config import SceneConfig

#: Environment variable that overrides the default cache folder.
CACHE_ENV = "SIMGI_CACHE"


def default_cache_dir() -> Path:
    """``$SIMGI_CACHE`` if set, else ``~/.cache/simgi``."""
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "simgi"


def cache_path(cfg: SceneConfig, frames: int, cache_dir: str | Path) -> Path:
    """Folder of the sequence ``cfg`` with ``frames`` frames in ``cache_dir``."""
    safe = "".join(c if c.isalnum() or c in "-_" else "_" for c in cfg.name) or "scene"
    return Path(cache_dir) / f"{safe}-{cfg.hash()[:16]}-{int(frames)}f"


def is_complete(path: Path, cfg: SceneConfig) -> bool:
    """Whether ``path`` holds a finished render of ``cfg`` (manifest complete, same config hash)."""
    try:
        m = json.loads((Path(path) / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return bool(m.get("complete")) and m.get("config_hash") == cfg.hash()


def ensure_rendered(cfg: SceneConfig, frames: int, cache_dir: str | Path, quiet: bool = True) -> tuple[Path, bool]:
    """Render ``cfg`` (``frames`` frames) into the cache unless it is there already.

    Parameters
    ----------
    cfg : SceneConfig, the resolved scene.
    frames : int, number of frames.
    cache_dir : folder of the cache (created).
    quiet : no progress bar.

    Returns
    -------
    path : Path
        The dataset folder.
    rendered : bool
        False when it was reused from the cache.
    """
    from simgi.dataset.writer import render_dataset

    path = cache_path(cfg, frames, cache_dir)
    if is_complete(path, cfg):
        return path, False
    path.parent.mkdir(parents=True, exist_ok=True)
    resume = (path / "manifest.json").exists()
    render_dataset(cfg, path, frames=int(frames), resume=resume, force=False, quiet=quiet, albedo=False)
    return path, True
