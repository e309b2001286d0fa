"""``simgi sheet``: a contact sheet of a dataset (numpy + OpenCV, no display needed).

One row per chosen frame; columns: the sensor image (with a display gain, stated in the title, when the
images are dark: 99th percentile to 90 %), depth (turbo colour map over a shared range, black =
no surface), normals (``(n + 1) / 2`` as RGB, black = no surface) and the specular mask (white), with a
title row naming the depth range. Small cameras are upscaled (nearest neighbour) so every tile is at least
``min_tile`` pixels wide.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from simgi.dataset import format as fmt
from simgi.dataset.reader import Dataset, open_dataset
from simgi.errors import UserError
from simgi.io import atomic_write_bytes

COLUMNS = ("rgb", "depth", "normals", "specular")
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def pick_frames(n: int, count: int) -> list[int]:
    """``count`` frame positions spread evenly over ``0 .. n - 1`` (first and last included)."""
    if n <= 0:
        return []
    count = max(1, min(count, n))
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, count)})


def depth_colormap(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(h, w) mm -> (h, w, 3) uint8 RGB, turbo over ``[lo, hi]`` (near = red... far = blue), 0 -> black."""
    valid = depth > 0
    x = np.clip((depth - lo) / max(hi - lo, 1e-9), 0, 1)
    u8 = np.rint(255 * (1 - x)).astype(np.uint8)
    rgb = cv2.applyColorMap(u8, cv2.COLORMAP_TURBO)[..., ::-1]
    rgb[~valid] = 0
    return rgb


def normals_rgb(normals: np.ndarray) -> np.ndarray:
    """(h, w, 3) unit normals -> (h, w, 3) uint8 RGB ``(n + 1) / 2``, black where there is no surface."""
    valid = np.any(normals != 0, axis=2)
    out = np.rint((np.clip(normals, -1, 1) + 1) * 127.5).astype(np.uint8)
    out[~valid] = 0
    return out


def _label(img: np.ndarray, text: str, org: tuple[int, int], scale: float) -> None:
    cv2.putText(img, text, org, _FONT, scale, (0, 0, 0), max(1, int(3 * scale)), cv2.LINE_AA)
    cv2.putText(img, text, org, _FONT, scale, (255, 255, 255), max(1, int(1.2 * scale)), cv2.LINE_AA)


def contact_sheet(ds: Dataset, count: int = 4, min_tile: int = 240, gap: int = 4) -> np.ndarray:
    """The contact sheet of ``count`` evenly spread frames.

    Returns
    -------
    (H, W, 3) uint8 RGB image.
    """
    if len(ds) == 0:
        raise UserError(f"{ds.root}: the dataset has no finished frames to show")
    picks = [ds[k] for k in pick_frames(len(ds), count)]
    depths = [f.depth for f in picks]
    vals = np.concatenate([d[d > 0] for d in depths]) if any((d > 0).any() for d in depths) else np.array([1.0])
    lo, hi = (float(v) for v in np.percentile(vals, [1, 99]))
    scale = max(1, int(np.ceil(min_tile / ds.width)))
    th, tw = ds.height * scale, ds.width * scale
    title_h, label_scale = 28, 0.5
    rows = []
    top = 2 ** ds.bit_depth - 1
    p99 = float(np.percentile(np.concatenate([f.image.ravel() for f in picks]), 99))
    gain = float(np.clip(0.9 / p99, 1.0, 16.0)) if p99 > 0 else 1.0
    for f in picks:
        rgb8 = np.rint(np.clip(f.rgb_codes.astype(np.float64) * (gain / top), 0, 1) * 255).astype(np.uint8)
        spec = np.repeat(fmt.encode_mask(f.specular)[..., None], 3, axis=2)
        tiles = [rgb8, depth_colormap(f.depth, lo, hi), normals_rgb(f.normals), spec]
        tiles = [np.kron(t, np.ones((scale, scale, 1), np.uint8)) if scale > 1 else t for t in tiles]
        row = np.zeros((th, 4 * tw + 3 * gap, 3), np.uint8)
        for c, t in enumerate(tiles):
            row[:, c * (tw + gap): c * (tw + gap) + tw] = t
        row = np.ascontiguousarray(row)
        _label(row, f"frame {f.index}  t={f.time:.3f} s", (6, 18), label_scale)
        rows.append(row)
    width = rows[0].shape[1]
    title = np.full((title_h, width, 3), 32, np.uint8)
    names = ("rgb (sensor)" if gain == 1 else f"rgb (sensor) x{gain:.1f}", f"depth {lo:.1f}-{hi:.1f} mm",
             "normals (camera)", "specular mask")
    for c, name in enumerate(names):
        _label(title, name, (c * (tw + gap) + 6, 19), label_scale)
    parts = [title]
    for r in rows:
        parts += [np.full((gap, width, 3), 32, np.uint8), r]
    return np.concatenate(parts, 0)


def write_sheet(root: str | Path, out: str | Path, count: int = 4, min_tile: int = 240) -> Path:
    """Open the dataset in ``root`` and write its contact sheet to ``out`` (PNG, atomically)."""
    ds = open_dataset(root, allow_incomplete=True)
    img = contact_sheet(ds, count=count, min_tile=min_tile)
    out = Path(out)
    try:
        atomic_write_bytes(out, fmt.png_bytes(img[..., ::-1]))
    except OSError as e:
        raise UserError(f"{out}: cannot write ({e.strerror or e})") from None
    return out
