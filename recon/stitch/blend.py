"""Multi-band blending of the registered frames into the mosaic (Brown & Lowe's step 7).

Each mosaic pixel goes to the frame whose warped distance to its own border is largest there (seams
between frames: the maximum-weight assignment), and ``cv2.detail_MultiBandBlender`` blends each frequency
band across the seams over a width that grows with the band's scale, so that exposure steps and small
misregistrations are smoothed without blurring the detail. Each frame is fed over its own region and the margin
its bands reach (:func:`feed_margin_px`), not over its whole warped frame: in a capsule sequence a frame owns a
fraction of what it covers.
"""

from __future__ import annotations

import cv2
import numpy as np

from recon.stitch.models import frame_corners


def feed_margin_px(bands: int) -> int:
    """Margin (px) around a frame's own region of the mosaic that is fed to the multi-band blender.

    Band ``l`` of the blender smooths its weights with a 5-tap Gaussian at ``2 ** l`` px spacing, so a frame's
    weight reaches about ``2 ** (bands + 1)`` px beyond its own region (the sum over the bands); within that
    margin the frame's pyramid is built on its own pixels, not on a border fill. The mosaic differs from
    whole-frame feeds by at most a grey level or two at a few pixels (tests/test_stitch.py).

    Parameters
    ----------
    bands : int
        Bands of the blender.

    Returns
    -------
    int
        px of the mosaic.
    """
    return 2 ** (max(int(bands), 0) + 1)


def seams(images: list, masks: list, homographies: list, size: tuple[int, int]
          ) -> tuple[np.ndarray, list[tuple | None]]:
    """Which frame each mosaic pixel comes from: the one whose warped distance to its own border is largest.

    Parameters
    ----------
    images : list of (h, w, 3) uint8
        Undistorted frames.
    masks : list of (h, w) uint8
        Valid-pixel masks of the frames.
    homographies : list of (3, 3) float
        Frame pixels -> mosaic pixels.
    size : (int, int)
        (width, height) of the mosaic (px).

    Returns
    -------
    owner : (height, width) int32
        Index of the frame owning each mosaic pixel, -1 where none covers it.
    boxes : list of (x0, y0, x1, y1, T) or None
        Per frame its bounding box in the mosaic (px, end exclusive) and ``T`` (3, 3), frame pixels -> box
        pixels; None for a frame outside the mosaic.
    """
    W, H = size
    best = np.zeros((H, W), np.float32)
    owner = np.full((H, W), -1, np.int32)
    rois = []
    last_mask, dist = None, None
    for k, (im, m, Hk) in enumerate(zip(images, masks, homographies, strict=True)):
        h, w = im.shape[:2]
        c = cv2.perspectiveTransform(frame_corners(w, h).reshape(-1, 1, 2), Hk).reshape(-1, 2)
        x0, y0 = np.maximum(np.floor(c.min(0)).astype(int), 0)
        x1, y1 = np.minimum(np.ceil(c.max(0)).astype(int) + 1, [W, H])
        if x1 <= x0 or y1 <= y0:
            rois.append(None)
            continue
        T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], np.float64) @ Hk
        if last_mask is None or not np.array_equal(m, last_mask):  # undistorted frames share one mask
            valid = m > 0
            dist = (cv2.distanceTransform(valid.astype(np.uint8), cv2.DIST_L2, 3) + 1e-3) * valid
            last_mask = m
        dw = cv2.warpPerspective(dist, T, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR)
        sub = best[y0:y1, x0:x1]
        upd = dw > sub
        sub[upd] = dw[upd]
        owner[y0:y1, x0:x1][upd] = k
        rois.append((x0, y0, x1, y1, T))
    return owner, rois


def blend_mosaic(images: list, masks: list, homographies: list, size: tuple[int, int], bands: int = 5
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Warp frames into the mosaic and blend them with ``cv2.detail_MultiBandBlender``.

    Each mosaic pixel is assigned to the frame whose warped distance-to-border is largest there (seams
    between frames, Brown & Lowe); the multi-band blender smooths each band across the seams.

    Parameters
    ----------
    images : list of (h, w, 3) uint8
        Undistorted frames.
    masks : list of (h, w) uint8
        Valid-pixel masks of the frames.
    homographies : list of (3, 3) float
        Frame pixels -> mosaic pixels.
    size : (int, int)
        (width, height) of the mosaic (px).
    bands : int
        Bands of the multi-band blender.

    Returns
    -------
    mosaic : (height, width, 3) uint8
        The blended mosaic.
    mask : (height, width) uint8
        255 where a frame covers the mosaic.
    """
    W, H = size
    owner, rois = seams(images, masks, homographies, size)
    blender = cv2.detail_MultiBandBlender(0, bands)
    blender.prepare((0, 0, W, H))
    margin = feed_margin_px(bands)
    for k, roi in enumerate(rois):
        if roi is None:
            continue
        x0, y0, x1, y1, T = roi
        own = owner[y0:y1, x0:x1] == k
        rows, cols = np.flatnonzero(own.any(axis=1)), np.flatnonzero(own.any(axis=0))
        if not len(rows):
            continue
        # feed only the frame's own region and the margin its bands reach (not the whole warped frame)
        u0, v0 = max(int(cols[0]) - margin, 0), max(int(rows[0]) - margin, 0)
        u1, v1 = min(int(cols[-1]) + 1 + margin, x1 - x0), min(int(rows[-1]) + 1 + margin, y1 - y0)
        Tc = np.array([[1, 0, -u0], [0, 1, -v0], [0, 0, 1]], np.float64) @ T
        warped = cv2.warpPerspective(images[k], Tc, (u1 - u0, v1 - v0), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REFLECT)
        seam = own[v0:v1, u0:u1].astype(np.uint8) * 255
        blender.feed(warped.astype(np.int16), seam, (int(x0 + u0), int(y0 + v0)))
    dst, dmask = blender.blend(None, None)
    out = np.clip(dst, 0, 255).astype(np.uint8)
    return out, dmask
