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

    Draw order (part of the bytes contract: same stream, same values): one ``rng.poisson`` over all of
    ``s`` in C order, then, if ``read_noise_e > 0``, one standard-normal draw per element in C order
    (``rng.normal(0, read_noise_e)`` draws exactly these).

    Parameters
    ----------
    s : (...) float, signal (dimensionless, 1 = ``full_well_e`` electrons).
    full_well_e : float, electrons, full-well capacity (the signal's 1).
    read_noise_e : float, electrons, standard deviation of the read noise.
    rng : numpy Generator, int or None.

    Returns
    -------
    (...) float64 noisy signal (a new array).
    """
    rng = np.random.default_rng(rng)
    e = np.multiply(s, full_well_e, dtype=np.float64)
    return _noisy_electrons(e, full_well_e, read_noise_e, rng)


def _noisy_electrons(e: np.ndarray, full_well_e: float, read_noise_e: float, rng: np.random.Generator
                     ) -> np.ndarray:
    """``(Poisson(max(e, 0)) + Normal(0, read_noise_e)) / full_well_e``; ``e`` (...) float64, overwritten.

    Costs (NanEye frame, 250 x 250 x 3 = 187 500 draws, this machine): the Poisson draws about 7 ms
    (numpy's PTRS sampler, ~38 ns a draw), the normal draws about 2 ms; everything else here is in-place
    arithmetic. The values are those of ``rng.poisson(e).astype(float) + rng.normal(0, read_noise_e, e.shape)``.
    """
    np.clip(e, 0, 1e12, out=e)
    counts = rng.poisson(e.reshape(-1))  # 1-D: numpy's broadcast iterator is cheaper than over (H, W, 3)
    if read_noise_e > 0:
        out = rng.standard_normal(size=e.shape)  # normal(0, r) = 0 + r * z, the same z
        out *= read_noise_e
        np.add(counts.reshape(e.shape), out, out=out)
    else:
        out = counts.reshape(e.shape).astype(np.float64)
    out /= full_well_e
    return out


def _codes_inplace(s: np.ndarray, gain: float, gamma: float, bit_depth: int) -> np.ndarray:
    """``quantize(response(s, gain, gamma), bit_depth)`` computed in place in the float64 ``s`` (overwritten).

    Same operations in the same order as :func:`response` then :func:`quantize` (so the same codes), without
    their temporaries; the final clip of :func:`quantize` is a no-op here (``y`` is in [0, 1] after the
    response's clip, NaN stays NaN either way).
    """
    if gain != 1.0:
        s *= gain
    np.clip(s, 0.0, 1.0, out=s)
    np.power(s, 1.0 / gamma, out=s)
    s *= (1 << bit_depth) - 1
    codes = np.empty(s.shape, np.uint16)
    np.rint(s, out=codes, casting="unsafe")
    return codes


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

    Notes
    -----
    The same codes as ``quantize(response(add_noise(exposure * V * L, ...)))``, computed with one float64
    buffer (the noise draws dominate: see :func:`_noisy_electrons`).
    """
    V = camera.vignetting_field() if vignetting is None else np.asarray(vignetting, np.float64)
    s = np.multiply((camera.exposure * V)[..., None], radiance, dtype=np.float64)
    if camera.noise if noise is None else noise:
        s *= camera.full_well_e
        s = _noisy_electrons(s, camera.full_well_e, camera.read_noise_e, np.random.default_rng(rng))
    return _codes_inplace(s, camera.gain, camera.gamma, camera.bit_depth)


def clean_image(radiance: np.ndarray, camera) -> np.ndarray:
    """Same response and quantisation as :func:`sensor_image` with ``V = 1`` and no noise; (H, W, 3) uint16."""
    s = np.multiply(camera.exposure, radiance, dtype=np.float64)
    return _codes_inplace(s, camera.gain, camera.gamma, camera.bit_depth)
