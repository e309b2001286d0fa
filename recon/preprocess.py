"""The preprocessing chain of Turan et al.: specular suppression, vignetting correction, undistortion,
unsharp masking, as pure functions over arrays and camera parameters (``K``, ``dist``, ``gamma``).

Order, and why (each step can be switched off in :class:`PreprocessParams`):

1. **specular detection** on the image as delivered (distorted, gamma-encoded display values): the
   detectors' thresholds are on display brightness, and the mask is then in the INPUT geometry, the
   geometry of the dataset's ground-truth masks;
2. **linearise** ``L = y ** gamma`` (the camera's response): vignetting multiplies linear signal;
3. **inpaint** the (dilated) specular mask in the linear image, still in the input geometry;
4. **vignetting correction** ``L / V`` in the input geometry, where the lens' radial field is centred on the
   principal point (after undistortion it would no longer be a radial polynomial);
5. **undistort** (remap to the pinhole camera ``K_new``, ``dist = 0``; ``alpha`` 1 = full view, 0 = cropped);
6. **re-encode** ``y = clip(L, 0, 1) ** (1 / gamma)`` and **unsharp-mask** last, so the remap's bilinear
   interpolation does not soften the sharpened detail.

The output frame is gamma-encoded like the input (same ``gamma``), so downstream modules linearise it the
same way; its camera is ``K_new`` with zero distortion and (when corrected) no vignetting.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from recon import specular as spec
from recon import undistort as und
from recon import unsharp as ush
from recon import vignetting as vig


@dataclass(frozen=True)
class PreprocessParams:
    """Switches and parameters of the chain (defaults: everything on, the intensity-ratio detector)."""

    undistort: bool = True
    """Remap to the undistorted pinhole camera."""
    specular: bool = True
    """Detect and inpaint specular highlights."""
    vignetting: bool = True
    """Divide the linear image by the (estimated or given) vignetting field."""
    unsharp: bool = True
    """Unsharp-mask the output."""
    alpha: float = 1.0
    """Undistortion field of view in [0, 1]: 1 keeps the whole distorted image, 0 crops to valid pixels."""
    detector: str = "ratio"
    """Specular detector: ``"ratio"`` (intensity ratio on linear colour, Shen & Zheng 2013; F1 0.7 against the
    renderer's masks where the paper's reaches 0.1-0.3, see :class:`recon.specular.RatioParams`), ``"turan"``
    (the seed paper's) or ``"arnold"`` (Arnold et al. 2010)."""
    turan: spec.TuranParams = field(default_factory=spec.TuranParams)
    """Parameters of the ``turan`` detector."""
    arnold: spec.ArnoldParams = field(default_factory=spec.ArnoldParams)
    """Parameters of the ``arnold`` detector."""
    ratio: spec.RatioParams = field(default_factory=spec.RatioParams)
    """Parameters of the ``ratio`` detector (its ``gamma`` is replaced by the chain's ``gamma`` argument)."""
    detect_max_side: int | None = None
    """Run the specular detector on the frame area-averaged (in linear light) by the smallest integer factor
    that brings its longer side to at most this many px, and bring the mask back by bilinear interpolation
    (>= 0.5); None (default) = full resolution. A speed option for large frames that costs some recall.
    Measurements: docs/notes.md#specular-detection-at-reduced-resolution"""
    inpaint_method: str = "telea"
    """``cv2.inpaint`` method: ``"telea"`` or ``"ns"``."""
    inpaint_radius_px: float = 3.0
    """Inpainting neighbourhood radius (px)."""
    inpaint_dilate_px: int = 2
    """The mask is dilated by this much (px) before inpainting, to replace the highlights' halo too."""
    rgs: vig.RGSParams = field(default_factory=vig.RGSParams)
    """Radial-gradient-symmetry vignetting estimate (when no field is given)."""
    unsharp_params: ush.UnsharpParams = field(default_factory=ush.UnsharpParams)
    """Unsharp-masking radius and amount."""
    channel_order: str = "rgb"
    """Channel order of the colour images passed in (``"rgb"`` as :mod:`simgi.dataset` returns them,
    ``"bgr"`` as ``cv2.imread`` does); outputs keep it."""

    def detector_params(self):
        return {"turan": self.turan, "arnold": self.arnold, "ratio": self.ratio}.get(self.detector)


@dataclass(frozen=True)
class PreprocessResult:
    """One processed frame."""

    frame: np.ndarray
    """(h', w', 3) float32 in [0, 1], gamma-encoded, undistorted (if on), same channel order as the input."""
    specular_mask: np.ndarray
    """(h, w) bool detected highlights, INPUT geometry (all False when specular is off)."""
    K: np.ndarray
    """(3, 3) float64 camera of ``frame`` (distortion zero when undistorted, else the input's)."""
    timings_s: dict
    """Seconds spent in each step."""


@dataclass(frozen=True)
class Undistorter:
    """Precomputed undistortion for one camera (the remap tables are the expensive part)."""

    K_new: np.ndarray
    """(3, 3) float64 undistorted camera."""
    maps: tuple[np.ndarray, np.ndarray]
    """Remap tables, see :func:`recon.undistort.undistort_maps`."""
    size: tuple[int, int]
    """(width, height) of the output."""


def make_undistorter(K: np.ndarray, dist: np.ndarray, image_size: tuple[int, int], alpha: float = 1.0,
                     new_size: tuple[int, int] | None = None) -> Undistorter:
    """Undistortion tables for a camera (``image_size`` = (width, height), ``alpha`` see recon.undistort)."""
    size = new_size or image_size
    K_new = und.undistorted_camera(K, dist, image_size, alpha, size)
    return Undistorter(K_new, und.undistort_maps(K, dist, K_new, size), size)


def _bgr(image: np.ndarray, order: str) -> np.ndarray:
    if order not in ("rgb", "bgr"):
        raise ValueError(f"channel order '{order}': expected 'rgb' or 'bgr'")
    return image[..., ::-1] if (order == "rgb" and image.ndim == 3) else image


def detect(image: np.ndarray, params: PreprocessParams = PreprocessParams()) -> np.ndarray:
    """Step 1: the specular mask of a delivered (display-value) image, input geometry.

    Parameters
    ----------
    image : (h, w, 3) float in [0, 1], display values, ``params.channel_order``.
    params : PreprocessParams.

    Returns
    -------
    (h, w) bool.
    """
    img = np.ascontiguousarray(_bgr(np.asarray(image, np.float32), params.channel_order))
    return spec.detect_specular(img, params.detector, params.detector_params())


def estimate_vignetting(images: list[np.ndarray], K: np.ndarray, gamma: float,
                        masks: list[np.ndarray] | None = None,
                        params: PreprocessParams = PreprocessParams()) -> vig.VignettingEstimate:
    """The vignetting field of a camera from some of its delivered frames (radial gradient symmetry).

    Parameters
    ----------
    images : list of (h, w, 3) float display values in [0, 1] (pooled).
    K : (3, 3) float, the distorted camera (its principal point is the centre of the field).
    gamma : the camera response exponent (``L = y ** gamma``).
    masks : specular masks to exclude (default: detected with ``params``).
    params : PreprocessParams.

    Returns
    -------
    VignettingEstimate (field in the input geometry).
    """
    if masks is None:
        masks = [detect(im, params) for im in images]
    lin = [np.asarray(im, np.float32) ** np.float32(gamma) for im in images]
    excl = [spec.dilate_mask(m, params.inpaint_dilate_px) for m in masks]
    K = np.asarray(K, np.float64)
    return vig.estimate_rgs(lin, center=(K[0, 2], K[1, 2]), exclude=excl, params=params.rgs)


def _in_unit_range(img: np.ndarray) -> bool:
    return bool(img.size) and float(img.min()) >= 0.0 and float(img.max()) <= 1.0


def _detect_factor(w: int, h: int, max_side: int | None) -> int:
    """The integer downsampling factor of :attr:`PreprocessParams.detect_max_side` (1 = full resolution)."""
    if max_side is None:
        return 1
    if int(max_side) < 16:
        raise ValueError(f"PreprocessParams.detect_max_side = {max_side}: expected None or at least 16 px")
    return max(1, -(-max(w, h) // int(max_side)))


def _detect_downsampled(img: np.ndarray, lin: np.ndarray, gamma: float, params: PreprocessParams, f: int
                        ) -> np.ndarray:
    """Specular mask detected on the frame area-averaged by ``f`` in linear light, back at (h, w): bool."""
    h, w = img.shape[:2]
    src = lin if _in_unit_range(img) else np.clip(img, 0.0, 1.0) ** np.float32(gamma)
    size = (max(1, round(w / f)), max(1, round(h / f)))
    small_lin = cv2.resize(np.ascontiguousarray(_bgr(src, params.channel_order)), size, interpolation=cv2.INTER_AREA)
    np.clip(small_lin, 0.0, 1.0, out=small_lin)
    small = small_lin ** np.float32(1.0 / gamma)  # BGR display values of the small frame
    if params.detector == "ratio":
        ms = spec.detect_ratio(small, params.ratio, linear=small_lin)
    else:
        ms = spec.detect_specular(small, params.detector, params.detector_params())
    return cv2.resize(ms.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR) >= 0.5


def preprocess_frame(image: np.ndarray, K: np.ndarray, dist: np.ndarray, gamma: float,
                     params: PreprocessParams = PreprocessParams(), field: np.ndarray | None = None,
                     undistorter: Undistorter | None = None, mask: np.ndarray | None = None) -> PreprocessResult:
    """Run the chain on one delivered frame.

    Parameters
    ----------
    image : (h, w, 3) float in [0, 1], display values (gamma-encoded), ``params.channel_order``.
    K : (3, 3) float, px, intrinsics.
    dist : (5,) float, OpenCV distortion coefficients.
    gamma : float, response exponent (``L = y ** gamma``).
    params : PreprocessParams.
    field : (h, w) float in (0, 1], the vignetting field (input geometry); None = estimate it from this
        frame alone (pool several frames with :func:`estimate_vignetting` for a better field).
    undistorter : Undistorter or None, precomputed tables (:func:`make_undistorter`), else computed here.
    mask : (h, w) bool or None, precomputed specular mask (input geometry), else detected here.

    Returns
    -------
    PreprocessResult
    """
    p = params
    img = np.asarray(image, np.float32)
    h, w = img.shape[:2]
    K = np.asarray(K, np.float64)
    t: dict[str, float] = {}
    t0 = time.perf_counter()
    lin = img ** np.float32(gamma)  # step 2, done first: the ratio detector reuses it (same values)
    t_lin = time.perf_counter() - t0
    t0 = time.perf_counter()
    if p.specular:
        pg = replace(p, ratio=replace(p.ratio, gamma=float(gamma))) if p.detector == "ratio" else p
        if mask is not None:
            m = np.asarray(mask, bool)
        elif _detect_factor(w, h, p.detect_max_side) > 1 and img.ndim == 3:
            m = _detect_downsampled(img, lin, gamma, pg, _detect_factor(w, h, p.detect_max_side))
        elif p.detector == "ratio" and img.ndim == 3:
            shared = None  # the detector's clip(image, 0, 1) ** gamma is this lin where the image is in [0, 1]
            if _in_unit_range(img):
                shared = np.ascontiguousarray(_bgr(lin, p.channel_order))
            m = spec.detect_ratio(np.ascontiguousarray(_bgr(img, p.channel_order)), pg.ratio, linear=shared)
        else:
            m = detect(img, pg)
    else:
        m = np.zeros((h, w), bool)
    t["specular_detect"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if p.specular and m.any():
        lin = spec.inpaint(lin, spec.dilate_mask(m, p.inpaint_dilate_px), p.inpaint_method, p.inpaint_radius_px)
    t["specular_inpaint"] = time.perf_counter() - t0 + t_lin
    t0 = time.perf_counter()
    if p.vignetting:
        if field is None:
            excl = spec.dilate_mask(m, p.inpaint_dilate_px)
            field = vig.estimate_rgs(lin, center=(K[0, 2], K[1, 2]), exclude=excl, params=p.rgs).field
        lin = vig.correct(lin, field)
    t["vignetting"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    if p.undistort:
        u = undistorter or make_undistorter(K, dist, (w, h), p.alpha)
        lin = und.remap(np.ascontiguousarray(lin), u.maps)
        K_out = u.K_new
    else:
        K_out = K.copy()
    t["undistort"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = np.clip(lin, 0.0, 1.0, out=lin if lin is not img else None)  # lin is this function's own array
    np.power(out, np.float32(1.0 / gamma), out=out)
    if p.unsharp:
        out = ush.unsharp_mask(out, p.unsharp_params)
    t["unsharp"] = time.perf_counter() - t0
    return PreprocessResult(out.astype(np.float32, copy=False), m, K_out, t)


def params_dict(params: PreprocessParams) -> dict:
    """The resolved parameters as plain JSON-able data (saved beside every run)."""
    return dataclasses.asdict(params)


def to_uint8(frame: np.ndarray) -> np.ndarray:
    """A [0, 1] float frame as 8-bit (rounded)."""
    return np.clip(np.round(np.asarray(frame, np.float32) * 255.0), 0, 255).astype(np.uint8)


def mask_to_uint8(mask: np.ndarray) -> np.ndarray:
    """A bool mask as 0/255 uint8."""
    return np.where(np.asarray(mask, bool), 255, 0).astype(np.uint8)


def field_to_uint16(field: np.ndarray) -> np.ndarray:
    """A field in (0, 1] as 16-bit (``V = value / 65535``)."""
    return np.clip(np.round(np.asarray(field, np.float64) * 65535.0), 1, 65535).astype(np.uint16)


__all__ = ["PreprocessParams", "PreprocessResult", "Undistorter", "detect", "estimate_vignetting",
           "field_to_uint16", "make_undistorter", "mask_to_uint8", "params_dict", "preprocess_frame", "to_uint8"]
