"""Auto-exposure: each frame's exposure chosen from its own radiance, as a capsule's exposure control does.

A capsule sees a bright wall a few millimetres away one moment and a dark lumen the next; its exposure control
meters every frame and sets the exposure so that the frame's mean brightness sits at a target. simgi meters the
noise-free signal the sensor would receive (``exposure * V * L``, vignetting included) on a grid of about
:data:`METER_PX` pixels along the longer side and picks the exposure, within ``[base / max_gain, base *
max_gain]``, at which the mean display luma ``0.2126 R + 0.7152 G + 0.0722 B`` of ``y = clip(gain * s, 0,
1) ** (1 / gamma)`` equals the target, or lower where more than a set share of the pixels would saturate.
Both figures grow with the exposure, so a bisection in log exposure finds it;
:data:`EXPOSURE_BISECTIONS` halvings leave it within ``2 * log(max_gain) / 2**n`` in log.

The control settles within the frame (a real loop lags one to a few frames): the exposure is a function of the
frame alone, so frames still render independently, in any order, on any worker. The exposure of every frame
is written to the manifest (``frames[i].exposure``, docs/format.md) and recon divides it out, as it would read
a real capsule's exposure register.
"""

from __future__ import annotations

import numpy as np

#: Metering grid: about this many pixels along the frame's longer side (a stride over the pixels).
METER_PX = 64
#: Halvings of the log-exposure interval: the exposure is then within 2 log(max_gain) / 2^24 in log.
EXPOSURE_BISECTIONS = 24
#: Display luma weights (Rec. 709) of R, G, B (also the specular mask's luminance, simgi.render).
LUMA = np.array([0.2126, 0.7152, 0.0722])


def meter_stride(height: int, width: int, meter_px: int = METER_PX) -> int:
    """Pixel stride of the metering grid: about ``meter_px`` samples along the longer side (at least 1)."""
    return max(1, int(round(max(int(height), int(width)) / float(meter_px))))


def auto_exposure(radiance: np.ndarray, vignetting: np.ndarray, camera, target: float, max_gain: float,
                  clip_pct: float = 100.0, meter_px: int = METER_PX) -> float:
    """The exposure at which the frame's mean display luma equals ``target``, unless more than ``clip_pct``
    percent of its pixels would saturate: then the largest exposure at which no more do.

    A mean alone over-exposes a near wall seen beside a dark lumen until it clips to white, which no capsule
    does (its control protects the bright part); the clipping limit keeps such a wall in range. The limit is
    exact (an order statistic of the brightest channel); the mean is found by bisection on ``(gain *
    exposure) ** (1 / gamma)``, which scales the precomputed ``s ** (1 / gamma)`` (no power per step).

    Parameters
    ----------
    radiance : (H, W, 3) float, linear radiance of the frame (render units, before the sensor).
    vignetting : (H, W) float, the vignetting field ``V`` in (0, 1].
    camera : simgi.camera.CameraModel, its ``exposure`` (the base), ``gain`` and ``gamma``.
    target : float in (0, 1), the mean display luma to reach.
    max_gain : float, >= 1, the exposure stays within ``[base / max_gain, base * max_gain]``.
    clip_pct : float in (0, 100], the percentage of metered pixels allowed to saturate in some channel
        (100 = no limit).
    meter_px : int, samples of the metering grid along the longer side.

    Returns
    -------
    float, the exposure (the base times a factor in ``[1 / max_gain, max_gain]``); the nearer limit when the
    target cannot be reached (a black frame gets ``base * max_gain``).
    """
    if not 0.0 < target < 1.0:
        raise ValueError(f"auto-exposure target {target}: expected a mean display value in (0, 1)")
    if not max_gain >= 1.0:
        raise ValueError(f"auto-exposure max_gain {max_gain}: expected >= 1")
    if not 0.0 < clip_pct <= 100.0:
        raise ValueError(f"auto-exposure clip_pct {clip_pct}: expected a percentage in (0, 100]")
    L = np.asarray(radiance)
    V = np.asarray(vignetting, np.float64)
    if L.ndim != 3 or L.shape[2] != 3 or V.shape != L.shape[:2]:
        raise ValueError(f"auto_exposure: radiance {L.shape} and vignetting {V.shape}: expected (H, W, 3), (H, W)")
    k = meter_stride(*L.shape[:2], meter_px)
    signal = np.maximum(L[::k, ::k].astype(np.float64) * V[::k, ::k, None], 0.0).reshape(-1, 3)
    base, g, inv_gamma = float(camera.exposure), float(camera.gain), 1.0 / float(camera.gamma)
    e_lo, e_hi = base / float(max_gain), base * float(max_gain)
    if clip_pct < 100.0:  # the (allowed + 1)-th brightest pixel must stay below full scale
        allowed = int(np.floor(clip_pct / 100.0 * len(signal)))
        if allowed < len(signal):
            m = np.partition(signal.max(-1), len(signal) - allowed - 1)[len(signal) - allowed - 1]
            if m > 0:
                e_hi = min(e_hi, np.nextafter(1.0 / (g * m), 0.0))
    if e_hi <= e_lo:
        return e_lo
    r = signal ** inv_gamma  # display value at g * e = 1 (before the clip), per channel

    def luma(e: float) -> float:  # mean display luma at exposure e
        return float((np.minimum(r * (g * e) ** inv_gamma, 1.0) @ LUMA).mean())

    if luma(e_hi) <= target:
        return e_hi
    if luma(e_lo) >= target:
        return e_lo
    lo, hi = np.log(e_lo), np.log(e_hi)
    for _ in range(EXPOSURE_BISECTIONS):
        mid = 0.5 * (lo + hi)
        if luma(np.exp(mid)) < target:
            lo = mid
        else:
            hi = mid
    return float(np.exp(0.5 * (lo + hi)))


__all__ = ["auto_exposure", "meter_stride", "LUMA", "METER_PX", "EXPOSURE_BISECTIONS"]
