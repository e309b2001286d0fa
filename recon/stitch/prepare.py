"""Frames as the stitcher wants them: undistorted (pinhole), with the mask of the pixels that carry content.

The stitcher's models are homographies between pinhole images, which lens distortion breaks; undistorting
first (``recon.undistort``) makes a plane's frame-to-frame map exactly a homography.
"""

from __future__ import annotations

import cv2
import numpy as np


def prepare_frames(images: list, K: np.ndarray, dist: np.ndarray, alpha: float = 0.5, mode: str = "undistort",
                   gamma: float = 2.2) -> tuple[list, list, np.ndarray]:
    """Undistort (and optionally fully preprocess) frames for the stitcher.

    Parameters
    ----------
    images : list of (h, w, 3) uint8
        Raw frames, B, G, R.
    K : (3, 3) float
        Raw camera intrinsics (px).
    dist : (5,) float
        Raw camera distortion (Brown-Conrady).
    alpha : float
        Undistortion field of view in [0, 1] (see :func:`recon.undistort.undistorted_camera`).
    mode : str
        ``undistort``, or ``full`` for the whole :mod:`recon.preprocess` chain (specular, vignetting,
        undistortion, unsharp masking).
    gamma : float
        Sensor response exponent, for ``full``.

    Returns
    -------
    frames : list of (h, w, 3) uint8
        Undistorted frames.
    masks : list of (h, w) uint8
        Valid pixels (255), eroded by 2 px from the undistortion's black fill.
    K_new : (3, 3) float64
        Camera of the undistorted frames.

    Raises
    ------
    ValueError
        ``alpha`` outside [0, 1], or ``full`` without :mod:`recon.preprocess`.
    """
    from recon import undistort as und

    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"--alpha {alpha}: expected a value in [0, 1]")
    h, w = images[0].shape[:2]
    K_new = und.undistorted_camera(K, dist, (w, h), alpha)
    maps = und.undistort_maps(K, dist, K_new, (w, h))
    valid = und.valid_mask(K, dist, K_new, (w, h))
    mask = cv2.erode(valid.astype(np.uint8) * 255, np.ones((5, 5), np.uint8))
    if mode == "full":
        try:
            from recon import preprocess as pre
        except ImportError as e:
            raise ValueError(f"--preprocess full needs recon.preprocess ({e})") from None
        params = pre.PreprocessParams(alpha=alpha, channel_order="bgr")
        u = pre.make_undistorter(K, dist, (w, h), alpha)
        f32 = [im.astype(np.float32) / 255 for im in images]
        field = pre.estimate_vignetting(f32[:: max(1, len(f32) // 10)], K, gamma, params=params).field
        frames = [pre.to_uint8(pre.preprocess_frame(im, K, dist, gamma, params, field, u).frame) for im in f32]
        K_new = u.K_new
    else:
        frames = [und.remap(im, maps) for im in images]
    return frames, [mask] * len(frames), K_new
