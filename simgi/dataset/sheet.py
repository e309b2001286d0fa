"""``simgi sheet``: a contact sheet of a dataset (numpy + OpenCV, no display needed).

One row per chosen frame; columns: the sensor image (with a display gain, stated in the title, when the
images are dark: 99th percentile to 90 %), depth (turbo colour map over a shared range, black =
no surface), normals (``(n + 1) / 2`` as RGB, black = no surface) and the specular mask (white), with a
title row naming the depth range. Small cameras are upscaled (nearest neighbour) so every tile is at least
``min_tile`` pixels wide.

A legend row under the frames makes the sheet readable on its own: what the rgb gain means, a colour bar of
the depth map with its mm scale (red = near, blue = far), a sphere drawn in the normal encoding with the
axes it uses, and what white means in the specular mask.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from simgi.dataset import format as fmt
from simgi.dataset.reader import Dataset, open_dataset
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


#: Height of the legend row (px) under the frames.
LEGEND_H = 96
#: Where the depth colour bar sits in its legend tile (rows, px).
COLORBAR_ROWS = (30, 52)
_LEGEND_BG = 32


def depth_colorbar(lo: float, hi: float, width: int, height: int = LEGEND_H) -> np.ndarray:
    """The depth column's legend: a colour bar from ``lo`` (left, near) to ``hi`` (right, far) with mm ticks.

    Parameters
    ----------
    lo : float
        Near end of the colour map's depth range (mm), as passed to :func:`depth_colormap`.
    hi : float
        Far end of that range (mm).
    width : int
        Width of the legend tile (px).
    height : int
        Height of the legend tile (px).

    Returns
    -------
    (height, width, 3) uint8 RGB; rows :data:`COLORBAR_ROWS` hold ``depth_colormap`` of a linear ramp from
    ``lo`` to ``hi`` (a 6 px margin left and right), with the tick labels below and "near"/"far" above.
    """
    img = np.full((height, width, 3), _LEGEND_BG, np.uint8)
    m = 6
    n = max(2, width - 2 * m)
    ramp = np.linspace(lo, hi, n)[None, :].repeat(COLORBAR_ROWS[1] - COLORBAR_ROWS[0], 0)
    img[COLORBAR_ROWS[0]:COLORBAR_ROWS[1], m:m + n] = depth_colormap(np.maximum(ramp, 1e-6), lo, hi)
    sc = 0.38
    _label(img, "near (red)", (m, 22), sc)
    (tw, _), _ = cv2.getTextSize("far (blue)", _FONT, sc, 1)
    _label(img, "far (blue)", (max(m, width - m - tw), 22), sc)
    for k, frac in enumerate((0.0, 0.5, 1.0)):
        x = m + int(round(frac * (n - 1)))
        img[COLORBAR_ROWS[1]:COLORBAR_ROWS[1] + 4, x] = 255
        text = f"{lo + frac * (hi - lo):.1f}"
        (w_, _), _ = cv2.getTextSize(text, _FONT, sc, 1)
        x0 = [x, x - w_ // 2, x - w_][k]
        _label(img, text, (int(np.clip(x0, 0, max(0, width - w_))), COLORBAR_ROWS[1] + 17), sc)
    _label(img, "z-depth, mm; black = no surface", (m, height - 8), sc)
    return img


def normals_legend(width: int, height: int = LEGEND_H) -> np.ndarray:
    """The normals column's legend: a sphere facing the camera drawn in the sheet's normal encoding.

    Parameters
    ----------
    width : int
        Width of the legend tile (px).
    height : int
        Height of the legend tile (px).

    Returns
    -------
    (height, width, 3) uint8 RGB: at the left a disc whose pixels are :func:`normals_rgb` of the camera-frame
    normals of a sphere seen by the camera (x right, y down, z away from the camera, normals towards it);
    at the right the encoding in words (R = x right, G = y down, B = z: no blue where facing the camera).
    """
    img = np.full((height, width, 3), _LEGEND_BG, np.uint8)
    r = max(4, min(height // 2 - 6, width // 4))
    v, u = np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64) / r
    inside = u ** 2 + v ** 2 < 1
    n = np.zeros(u.shape + (3,))
    n[..., 0], n[..., 1] = u, v
    n[..., 2] = -np.sqrt(np.clip(1 - u ** 2 - v ** 2, 0, 1))  # towards the camera
    n[~inside] = 0
    disc = normals_rgb(n)
    y0, x0 = height // 2 - r, 6
    sub = img[y0:y0 + 2 * r + 1, x0:x0 + 2 * r + 1]
    sub[inside[:sub.shape[0], :sub.shape[1]]] = disc[:sub.shape[0], :sub.shape[1]][inside[:sub.shape[0],
                                                                                           :sub.shape[1]]]
    tx, sc = x0 + 2 * r + 8, 0.38
    key = ("RGB = (n + 1) / 2", "R: x, right = red", "G: y, down = green", "B: z; facing the", "camera = no blue")
    for k, text in enumerate(key):
        _label(img, text, (tx, 16 + 17 * k), sc)
    return img


def rgb_gain_note(gain: float) -> list[str]:
    """The rgb column's legend lines: what the display gain in its title ("rgb (sensor) x1.6") means.

    Parameters
    ----------
    gain : float
        The display gain applied to the sensor codes (1 = none).
    """
    if gain == 1:
        return ["sensor codes as stored", "(no display gain)"]
    return [f"x{gain:.1f} = display gain:", "codes scaled so the 99th", "percentile shows at 90 %",
            "(the files are unscaled)"]


def _text_legend(lines: list[str], width: int, height: int = LEGEND_H) -> np.ndarray:
    img = np.full((height, width, 3), _LEGEND_BG, np.uint8)
    for k, text in enumerate(lines):
        _label(img, text, (6, 16 + 17 * k), 0.38)
    return img


def contact_sheet(ds: Dataset, count: int = 4, min_tile: int = 240, gap: int = 4) -> np.ndarray:
    """The contact sheet of ``count`` evenly spread frames, with a title row and a legend row.

    Parameters
    ----------
    ds : Dataset
        The dataset.
    count : int
        Number of frames shown (spread evenly, first and last included).
    min_tile : int
        Tiles are upscaled (nearest neighbour, integer factor) to at least this width (px).
    gap : int
        Gap between tiles and rows (px).

    Returns
    -------
    (H, W, 3) uint8 RGB image: ``H = 28 + count * (gap + tile height) + gap + LEGEND_H``.
    """
    if len(ds) == 0:
        raise ValueError(f"{ds.root}: the dataset has no finished frames to show")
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
    legend = [_text_legend(rgb_gain_note(gain), tw), depth_colorbar(lo, hi, tw), normals_legend(tw),
              _text_legend(["white = specular highlight", "(ground-truth mask)"], tw)]
    row = np.full((LEGEND_H, width, 3), _LEGEND_BG, np.uint8)
    for c, t in enumerate(legend):
        row[:, c * (tw + gap): c * (tw + gap) + tw] = t
    parts += [np.full((gap, width, 3), 32, np.uint8), row]
    return np.concatenate(parts, 0)


def write_sheet(root: str | Path, out: str | Path, count: int = 4, min_tile: int = 240) -> Path:
    """Open the dataset in ``root`` and write its contact sheet to ``out`` (PNG, atomically)."""
    ds = open_dataset(root, allow_incomplete=True)
    img = contact_sheet(ds, count=count, min_tile=min_tile)
    out = Path(out)
    try:
        atomic_write_bytes(out, fmt.png_bytes(img[..., ::-1]))
    except OSError as e:
        raise ValueError(f"{out}: cannot write ({e.strerror or e})") from None
    return out
