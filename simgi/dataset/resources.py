"""What a render needs before it starts: a lower-bound estimate of its memory and disk (refused when it
cannot fit) and, for ``--scheduler``, a scheduler that accepts connections.

Apart from :mod:`simgi.dataset.writer` because these checks build nothing and touch no output folder: a
job that cannot run fails before anything is written.
"""

from __future__ import annotations

import shutil
from pathlib import Path

from simgi.errors import DatasetError

#: Seconds to wait for a TCP connection to ``--scheduler`` before any work (a mistyped address fails fast).
SCHEDULER_PROBE_TIMEOUT_S = 10.0


def check_scheduler_reachable(scheduler) -> None:
    """Raise :class:`DatasetError` unless a ``tcp://host[:port]`` scheduler accepts a TCP connection.

    Run before the output folder is touched, so a mistyped address leaves nothing behind. Other schemes
    (tls, ucx...) and ``distributed.Client`` objects are not probed; :func:`simgi.parallel.run_tasks`
    reports their connection errors.
    """
    import socket
    from urllib.parse import urlsplit

    if not isinstance(scheduler, str) or not scheduler.startswith("tcp://"):
        return
    u = urlsplit(scheduler)
    host, port = u.hostname, u.port or 8786
    try:
        with socket.create_connection((host, port), timeout=SCHEDULER_PROBE_TIMEOUT_S):
            pass
    except OSError as e:
        raise DatasetError(f"--scheduler: {scheduler!r}: nothing accepts connections at {host}:{port} "
                        f"({e.strerror or e}); start one with `dask scheduler` (and `dask worker {scheduler}` "
                        "on each machine) or check the address") from None


#: Bytes per pixel of one frame's files before PNG compression: rgb, clean, normal, albedo 6 each, depth 2,
#: specular 1.
RAW_BYTES_PER_PIXEL = 27
#: Smallest PNG size / raw size expected of rendered frames (noisy 16-bit data barely compresses): the disk
#: estimate is a lower bound, so only jobs that cannot fit are refused. Measurements: docs/notes.md#disk-estimate
PNG_MIN_RATIO = 0.25
#: Bytes of memory per mesh vertex while rendering (trimesh arrays and caches, the Mitsuba copy, its BVH).
BYTES_PER_VERTEX = 400
#: Bytes of memory per texel of the albedo tile (float32 RGB plus the noise layers that build it).
BYTES_PER_TEXEL = 48
#: Bytes of memory per frame of the sequence (times, poses, trajectory intermediates, manifest entry).
BYTES_PER_FRAME = 2048
#: Surface of the procedural stomach at ``size_scale = 1`` (mm^2), for its vertex count.
STOMACH_AREA_MM2 = 60000.0


def estimate_render(cfg, frames: int | None = None) -> dict:
    """Lower-bound estimate of the memory and disk a render of ``cfg`` needs (nothing is built).

    Parameters
    ----------
    cfg : simgi.config.SceneConfig
        The resolved scene.
    frames : int or None
        Frame count; ``None`` = ``round(trajectory.duration_s * fps)``.

    Returns
    -------
    dict
        ``n_frames``, ``width``, ``height``, ``vertices`` (estimated mesh size), ``memory_bytes``,
        ``disk_bytes``.
    """
    import math

    from simgi.camera import camera_from_config

    cam = camera_from_config(cfg)
    n = int(frames) if frames is not None else max(1, int(round(cfg.trajectory.duration_s * cam.fps)))
    a = cfg.anatomy
    res = float(a.resolution_mm)
    if a.kind == "open":
        lx, ly = a.patch_size_mm
        vertices = (math.ceil(lx / res) + 1) * (math.ceil(ly / res) + 1)
    elif a.kind == "stomach":
        vertices = int(STOMACH_AREA_MM2 * a.size_scale ** 2 / (res * res * math.sqrt(3) / 4) / 2)
    else:
        vertices = 0  # a user mesh: its size is known once it is read
    from simgi.render import TEXTURE_TILE_MM

    texels = int(TEXTURE_TILE_MM * cfg.material.texture_px_per_mm) ** 2
    pixels = cam.width * cam.height
    memory = vertices * BYTES_PER_VERTEX + texels * BYTES_PER_TEXEL + n * BYTES_PER_FRAME
    mesh_bytes = vertices * 24 + 2 * vertices * 13  # float64 vertices, uchar + 3 int32 per face
    per_frame = pixels * RAW_BYTES_PER_PIXEL * PNG_MIN_RATIO + (mesh_bytes if cfg.peristalsis.enabled else 0)
    disk = n * per_frame + mesh_bytes
    return {"n_frames": n, "width": cam.width, "height": cam.height, "vertices": vertices,
            "memory_bytes": int(memory), "disk_bytes": int(disk)}


def _gib(b: float) -> str:
    return f"{b / 2 ** 30:.3g} GiB"


def _available_memory() -> int | None:
    """MemAvailable + SwapFree from /proc/meminfo (bytes), or None where it is not known."""
    try:
        info = {}
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                k, v = line.split(":", 1)
                info[k] = int(v.split()[0]) * 1024
        return info["MemAvailable"] + info.get("SwapFree", 0)
    except (OSError, ValueError, KeyError):
        return None


def preflight(cfg, out: str | Path, frames: int | None = None) -> dict:
    """Refuse a render that cannot fit in this machine's memory or on the output's disk.

    Parameters
    ----------
    cfg : simgi.config.SceneConfig
        The resolved scene.
    out : str or Path
        The output folder (its nearest existing parent is measured for free space).
    frames : int or None
        Frame count (``None`` = from the duration).

    Returns
    -------
    dict
        The estimate (:func:`estimate_render`).

    Raises
    ------
    DatasetError
        The lower-bound estimate exceeds the available memory or the free disk space; the message gives both.
    """
    from simgi.config import MAX_FRAMES

    est = estimate_render(cfg, frames)
    if est["n_frames"] > MAX_FRAMES:
        raise DatasetError(f"{cfg.source}: {est['n_frames']} frames: at most {MAX_FRAMES} frames per dataset "
                        "(shorten trajectory.duration_s or pass --frames)")
    mem = _available_memory()
    if mem is not None and est["memory_bytes"] > mem:
        raise DatasetError(f"{cfg.source}: this render needs at least {_gib(est['memory_bytes'])} of memory (estimate: "
                        f"{est['vertices']} mesh vertices, {est['n_frames']} frames), {_gib(mem)} is available; "
                        "use a coarser anatomy.resolution_mm, a smaller patch or texture, or fewer frames")
    probe = Path(out).absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        free = shutil.disk_usage(probe).free
    except OSError:
        free = None
    if free is not None and est["disk_bytes"] > free:
        raise DatasetError(f"{out}: this render needs at least {_gib(est['disk_bytes'])} of disk (estimate: "
                        f"{est['n_frames']} frames of {est['width']}x{est['height']}), {_gib(free)} is free there; "
                        "render fewer frames or into another folder")
    return est
