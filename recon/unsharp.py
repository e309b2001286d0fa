"""Unsharp masking: ``out = I + amount * (I - GaussianBlur(I, sigma))``, clipped to the valid range."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class UnsharpParams:
    """Unsharp-masking parameters."""

    sigma_px: float = 1.5
    """Standard deviation of the Gaussian blur (px); the kernel radius is ``ceil(3 sigma)``."""
    amount: float = 0.6
    """Gain of the detail layer ``I - blur(I)`` (0 = no change)."""
    threshold: float = 0.0
    """Detail smaller than this (in image units) is left alone (0 = sharpen everything), so noise is not
    amplified."""


def unsharp_mask(image: np.ndarray, params: UnsharpParams = UnsharpParams(), lo: float = 0.0,
                 hi: float = 1.0) -> np.ndarray:
    """Sharpen an image by unsharp masking.

    Parameters
    ----------
    image : (h, w) or (h, w, c) float image.
    params : UnsharpParams (``sigma_px`` > 0, ``amount`` >= 0).
    lo : float, lower end of the output clipping range (the image's valid range, default 0).
    hi : float, upper end of that range (default 1).

    Returns
    -------
    float32 array of ``image``'s shape, clipped to ``[lo, hi]``.
    """
    if not params.sigma_px > 0 or params.amount < 0:
        raise ValueError(f"unsharp masking sigma {params.sigma_px} px, amount {params.amount}: "
                        "expected sigma > 0 and amount >= 0")
    img = np.asarray(image, np.float32)
    r = int(np.ceil(3 * params.sigma_px))
    blur = cv2.GaussianBlur(img, (2 * r + 1, 2 * r + 1), params.sigma_px, borderType=cv2.BORDER_REFLECT)
    detail = np.subtract(img, blur, out=blur)  # in place from here: same operations, no temporaries
    if params.threshold > 0:
        detail[~(np.abs(detail) >= params.threshold)] = 0.0  # NaN detail -> 0, as np.where(|d| >= t, d, 0)
    detail *= np.float32(params.amount)
    detail += img
    return np.clip(detail, lo, hi, out=detail)
