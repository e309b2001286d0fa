"""The capsule sensor: vignetting, Poisson-Gaussian noise, response curve and quantisation (pure numpy).

Model (the :mod:`simgi.camera` docstring; parameters from a :class:`simgi.camera.CameraModel`):

* signal ``s = exposure * V * L`` (``L`` linear radiance in render units, ``V`` the vignetting field);
* noise in electrons: ``e ~ Poisson(full_well_e * max(s, 0)) + Normal(0, read_noise_e)``, ``s' = e / full_well_e``
  (``s = 1`` fills the well), drawn from ``simgi.rng.stream(seed, "noise", frame_index)``;
* response ``y = clip(gain * s', 0, 1) ** (1 / gamma)``;
* quantisation to ``bit_depth`` bits: ``code = round(y * (2**bit_depth - 1))``;
  a PNG stores ``code << (16 - bit_depth)``.

The *clean* image uses the same response and quantisation with ``V = 1`` and no noise.
"""

from __future__ import annotations

import numpy as np


def response(s: np.ndarray, gain: float, gamma: float) -> np.ndarray:
    """``y = clip(gain * s, 0, 1) ** (1 / gamma)``; s, y : (...) float."""
    y = gain * np.asarray(s, np.float64)
    np.clip(y, 0.0, 1.0, out=y)  # in place: these arrays are (H, W, 3) frames, temporaries cost more than math
    return np.power(y, 1.0 / gamma, out=y)


def inverse_response(y: np.ndarray, gain: float, gamma: float) -> np.ndarray:
    """Inverse of :func:`response` on ``(0, 1)``: ``s = y ** gamma / gain``."""
    return np.asarray(y, np.float64) ** gamma / gain


def quantize(y: np.ndarray, bit_depth: int) -> np.ndarray:
    """``y`` in [0, 1] to integer codes ``round(y * (2**bit_depth - 1))``, (...) uint16."""
    top = (1 << bit_depth) - 1
    t = np.asarray(y, np.float64) * top
    np.rint(t, out=t)
    np.clip(t, 0, top, out=t)
    return t.astype(np.uint16)


def codes_to_png(codes: np.ndarray, bit_depth: int) -> np.ndarray:
    """Codes to the 16-bit PNG values ``code << (16 - bit_depth)``, uint16."""
    return (np.asarray(codes, np.uint16) << (16 - bit_depth)).astype(np.uint16)


def png_to_codes(png: np.ndarray, bit_depth: int) -> np.ndarray:
    """Inverse of :func:`codes_to_png`."""
    return (np.asarray(png, np.uint16) >> (16 - bit_depth)).astype(np.uint16)


def codes_to_linear(codes: np.ndarray, bit_depth: int, gain: float, gamma: float) -> np.ndarray:
    """Codes back to the (vignetted, exposed) signal ``s`` = ``(code / top) ** gamma / gain``, float64."""
    top = (1 << bit_depth) - 1
    return inverse_response(np.asarray(codes, np.float64) / top, gain, gamma)


def add_noise(s: np.ndarray, full_well_e: float, read_noise_e: float, rng=None) -> np.ndarray:
    """Poisson-Gaussian noise on the signal ``s`` (1 = full well).

    Parameters
    ----------
    s : (...) float, signal (dimensionless, 1 = ``full_well_e`` electrons).
    full_well_e, read_noise_e : float, electrons.
    rng : numpy Generator, int or None.

    Returns
    -------
    (...) float64 noisy signal.
    """
    rng = np.random.default_rng(rng)
    e = np.asarray(s, np.float64) * full_well_e
    np.clip(e, 0, 1e12, out=e)
    noisy = rng.poisson(e).astype(np.float64)
    if read_noise_e > 0:
        noisy += rng.normal(0.0, read_noise_e, size=noisy.shape)
    noisy /= full_well_e
    return noisy


def sensor_image(radiance: np.ndarray, camera, vignetting: np.ndarray | None = None, rng=None,
                 noise: bool | None = None) -> np.ndarray:
    """What the capsule delivers: vignetted, noisy, gamma-encoded 10-bit codes.

    Parameters
    ----------
    radiance : (H, W, 3) float, linear radiance.
    camera : simgi.camera.CameraModel (exposure, gain, gamma, full_well_e, read_noise_e, noise, bit_depth).
    vignetting : (H, W) float V field, default ``camera.vignetting_field()``.
    rng : Generator / int / None, the frame's noise stream (``simgi.rng.stream(seed, "noise", i)``).
    noise : override ``camera.noise``.

    Returns
    -------
    (H, W, 3) uint16 codes in ``[0, 2**bit_depth - 1]``.
    """
    V = camera.vignetting_field() if vignetting is None else np.asarray(vignetting, np.float64)
    s = (camera.exposure * V)[..., None] * np.asarray(radiance, np.float64)
    if camera.noise if noise is None else noise:
        s = add_noise(s, camera.full_well_e, camera.read_noise_e, rng)
    return quantize(response(s, camera.gain, camera.gamma), camera.bit_depth)


def clean_image(radiance: np.ndarray, camera) -> np.ndarray:
    """Same response and quantisation as :func:`sensor_image` with ``V = 1`` and no noise; (H, W, 3) uint16."""
    s = camera.exposure * np.asarray(radiance, np.float64)
    return quantize(response(s, camera.gain, camera.gamma), camera.bit_depth)
