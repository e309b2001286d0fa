"""Specular-highlight detection and inpainting for capsule images.

Images are float arrays in [0, 1] as delivered by the camera (gamma-encoded display values), colour in
OpenCV's BGR order, ``(h, w, 3)``; grey ``(h, w)`` is accepted by the detectors that need only brightness.

Detectors
---------
``turan`` (the seed paper's, Turan et al.): the gradient-magnitude map of the brightness image is
thresholded adaptively (``mean + k std`` of the map), closed morphologically and hole-filled, so regions
enclosed by strong edges become solid; that is intersected with the intensity peaks above the paper's
eq. 2 threshold ``T = mean(I) + std(I)`` (``intensity_k = 1``). Enclosed regions larger than
``max_region_frac`` of the image are not filled (they are the lumen or the field stop, not highlights).

``arnold`` (Arnold et al. 2010, "Automatic segmentation and inpainting of specular highlights for
endoscopic imaging", EURASIP J. Image Video Process.): module 1 marks absolutely bright pixels of the
colour-balanced image, ``E > T1`` or ``G > r_GE T1`` or ``B > r_BE T1`` with ``E`` the grey image and
``r_GE = P95(G) / P95(E)``, ``r_BE = P95(B) / P95(E)`` the colour-balance ratios; module 2 marks
relatively bright pixels: candidates at a lower threshold are dilated and filled with the mean colour of
their surroundings, the filled image is median filtered into a specular-free reference, and a pixel is
specular where its contrast ratio ``max_i tau_i c_i / ref_i`` over the channels i = E, G, B exceeds ``T3``,
with the contrast coefficients ``tau_i = mean_i / (mean_i + std_i)`` (high-contrast channels count less);
the union of both modules is dilated.

``ratio`` (intensity ratio, Shen & Zheng 2013, "Real-time highlight removal using intensity ratio", Applied
Optics 52(19):4483-4493; dichromatic model as in Tan & Ikeuchi 2005): on LINEAR colour, a diffuse pixel is
``I_c = m_d Lambda_c`` and a specular one adds a neutral ``m_s`` to every channel (white film lobe under
white LEDs). The range ``I_max - I_min`` is then free of the specular term, and the diffuse ratio
``rho_d = Lambda_min / (Lambda_max - Lambda_min)`` depends on chromaticity alone, so
``m_s = I_min - rho_d (I_max - I_min)``. Shen & Zheng estimate ``rho_d`` per chromaticity cluster; here it is
the range-weighted mean of ``rho`` over a local window (the mucosa's chromaticity drifts smoothly with
interreflections and albedo), re-estimated ``iterations`` times without the pixels found specular. A pixel
is a highlight where ``m_s`` (its share of the pixel's luminance median-filtered over 3 x 3 px) exceeds
``rel_threshold`` and an absolute floor (the renderer's criterion is the glossy share of the pixel's light),
with hysteresis: a connected region counts only where part of it exceeds ``seed_threshold``. Vignetting
multiplies all channels alike, so the vignetted linear image serves.

Inpainting: ``cv2.inpaint`` (Telea or Navier-Stokes) per channel (Telea through a 16-bit copy).

One module of about 500 lines on purpose: the three detectors share its mask helpers and are chosen by
name in :func:`detect_specular`, and the scores are what their defaults were tuned against.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Detector names understood by :func:`detect_specular`.
DETECTORS = ("ratio", "turan", "arnold")


@dataclass(frozen=True)
class TuranParams:
    """Parameters of the seed paper's detector.

    Defaults chosen on data generated for the purpose, never the scoring scenes: the synthetic frames of
    tests/test_specular.py and NanEye renders of the stomach with anatomy seed 3, seed 21. On renders the
    score is capped by eq. 2 itself: much of the renderer's specular sheen (broad and faint on the rough
    film) is not brighter than ``mean + std``. Known failure mode (the method's, not the tuning's): bright
    albedo patches enclosed by strong albedo edges, e.g. the analytic checkerboard plane. Figures:
    docs/notes.md#specular-detector-tuning
    """

    intensity_k: float = 1.0
    """Intensity threshold ``T = mean(I) + intensity_k * std(I)`` (the paper's eq. 2 has 1)."""
    gradient_sigma: float = 1.0
    """Gaussian pre-smoothing of the brightness image before the Sobel gradient (px)."""
    gradient_k: float = 2.0
    """Adaptive gradient threshold ``mean(G) + gradient_k * std(G)`` of the gradient magnitude map."""
    close_radius: int = 1
    """Radius (px) of the disk used for the morphological closing of the edge map."""
    max_region_frac: float = 0.005
    """Enclosed regions larger than this fraction of the image are not hole-filled."""
    min_area_px: int = 3
    """Detected components smaller than this are dropped (px)."""
    dilate_px: int = 0
    """Final dilation of the mask (px); the inpainting step dilates separately (preprocess params)."""


@dataclass(frozen=True)
class ArnoldParams:
    """Parameters of Arnold et al. (2010); thresholds are on the [0, 1] display scale.

    Defaults chosen on the same generated data as :class:`TuranParams` (synthetic F1 0.85, rendered 0.62).
    """

    t1: float = 0.92
    """Module 1 absolute brightness threshold (grey, and green/blue scaled by the colour-balance ratios)."""
    t2_frac: float = 0.7
    """Module 2 candidate threshold as a fraction of ``t1`` (pixels masked before building the reference)."""
    t3: float = 1.2
    """Module 2 contrast-ratio threshold: specular where ``max_i tau_i c_i / ref_i > t3``."""
    candidate_dilate_px: int = 2
    """Dilation of the module 2 candidates before filling (px)."""
    median_frac: float = 0.08
    """Median-filter size of the reference image as a fraction of the smaller image side."""
    min_brightness: float = 0.3
    """Module 2 only marks pixels at least this bright (grey), so dark texture never counts."""
    max_candidate_frac: float = 0.01
    """Module 2 candidate regions larger than this fraction of the field are bright tissue, not highlights:
    they are not replaced in the reference image (so they are not detected as relatively bright)."""
    dilate_px: int = 1
    """Final dilation of the mask (px), as Arnold et al. do."""


@dataclass(frozen=True)
class RatioParams:
    """Parameters of the intensity-ratio detector (Shen & Zheng 2013 on linear colour, see the module docstring).

    Defaults chosen on renders generated for the purpose, never the scoring scenes (stomach anatomy seed 3,
    seed 21, production quality), by grids over ``window_frac``, ``rel_threshold``, ``min_specular``,
    ``iterations``, ``pre_sigma``, ``median_px``, ``seed_threshold`` and ``min_area_frac``; film-off false
    positives checked on a NanEye preview frame. Scored by ``bench/bench_specular.py`` on the default scene.
    NanEye scores lowest: its small full well makes the min channel, hence ``m_s``, the noisiest. Figures:
    docs/notes.md#specular-detector-tuning
    """

    gamma: float = 2.2
    """Camera response exponent, ``L = y ** gamma`` (camera.json ``response.gamma``; 2.2 for every preset)."""
    pre_sigma: float = 0.7
    """Gaussian smoothing of the linear image before the ratio (px): the min channel is the noisiest."""
    window_frac: float = 0.165
    """Side of the square window of the local diffuse-ratio estimate, as a fraction of the smaller image side
    (41 px on NanEye, 79 px on Voyager)."""
    iterations: int = 3
    """Re-estimations of the diffuse ratio with the pixels found specular left out."""
    median_px: int = 3
    """Median filter (1 = none, 3 or 5) of the specular share ``m_s / lum(I)`` before the threshold: removes
    isolated noise pixels and keeps the highlights' edges."""
    rel_threshold: float = 0.15
    """A pixel is specular where the share ``m_s / lum(I)`` exceeds this (linear luminance of the pixel)."""
    min_specular: float = 0.003
    """... and ``m_s`` exceeds this absolute linear signal (full scale 1)."""
    min_specular_rel: float = 0.05
    """... and this fraction of the frame's 99th-percentile linear luminance (0 = no such bound): a highlight
    is among the brightest light of its frame, however the frame is exposed. Chosen on preview renders of
    seeds 2 and 3 (not the scoring seeds), where it mainly removes the dark lumen's noise and pale tissue
    read as neutral (docs/notes.md#specular-detector-tuning)."""
    min_signal: float = 0.01
    """Pixels whose brightest linear channel is below this carry no chromaticity and are never specular."""
    seed_threshold: float = 0.25
    """Hysteresis: a connected region above ``rel_threshold`` is kept only where some of its pixels exceed
    this share (pale albedo patches reach a small neutral share, highlights a large one at their core)."""
    min_area_frac: float = 0.0
    """Detected components smaller than this fraction of the image are dropped (0 = keep all)."""
    dilate_px: int = 0
    """Final dilation of the mask (px)."""


def _gray(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        return img
    b, g, r = img[..., 0], img[..., 1], img[..., 2]
    out = np.multiply(r, 0.2989)  # = 0.2989 * r + 0.5870 * g + 0.1140 * b, same operations, two buffers
    tmp = np.multiply(g, 0.5870)
    out += tmp
    np.multiply(b, 0.1140, out=tmp)
    out += tmp
    return out


def _disk(radius: int) -> np.ndarray:
    r = int(radius)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def dilate_mask(mask: np.ndarray, px: int) -> np.ndarray:
    """Dilate a bool mask (h, w) by a disk of radius ``px`` (0 = unchanged)."""
    if px <= 0:
        return mask
    return cv2.dilate(mask.astype(np.uint8), _disk(px)).astype(bool)


def _drop_small(mask: np.ndarray, min_area: int) -> np.ndarray:
    if min_area <= 1 or not mask.any():
        return mask
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= min_area
    keep[0] = False
    return keep[lab]


def field_of_view(image: np.ndarray, level: float = 0.04, erode_px: int = 7) -> np.ndarray:
    """The lens' field of view: pixels inside the (possibly circular) field stop.

    Real capsule images are black outside a circular aperture; statistics and gradients there (the stop's
    edge) must not count. The field is the hole-filled largest connected region brighter than ``level``
    (after a 2 px blur), eroded by ``erode_px``; an image with no dark surround gives all pixels.

    Parameters
    ----------
    image : (h, w) or (h, w, 3) float display values in [0, 1].
    level : float, brightness below which a pixel may be outside the stop.
    erode_px : int, px removed along the stop's edge.

    Returns
    -------
    (h, w) bool.
    """
    gray = cv2.GaussianBlur(_gray(image), (0, 0), 2.0)
    bright = gray > level
    n, lab, stats, _ = cv2.connectedComponentsWithStats(bright.astype(np.uint8), connectivity=8)
    if n <= 1:
        return np.ones(gray.shape, bool)
    big = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    fov = _fill_holes(lab == big)
    if fov.mean() > 0.98:  # no field stop: keep every pixel (dark scene content is not outside the lens)
        return np.ones(gray.shape, bool)
    return ~dilate_mask(~fov, erode_px)


def _valid(image: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    return field_of_view(image) if valid is None else np.asarray(valid, bool)


def detect_turan(image: np.ndarray, params: TuranParams = TuranParams(),
                 valid: np.ndarray | None = None) -> np.ndarray:
    """The seed paper's specular detector (gradient map + eq. 2 intensity threshold).

    Parameters
    ----------
    image : (h, w, 3) BGR or (h, w) grey float in [0, 1], display values.
    params : TuranParams.
    valid : (h, w) bool, pixels that take part in the statistics (default :func:`field_of_view`).

    Returns
    -------
    (h, w) bool specular mask.
    """
    p = params
    gray = _gray(image)
    ok = _valid(image, valid)
    t_int = gray[ok].mean() + p.intensity_k * gray[ok].std()
    bright = (gray > t_int) & ok
    sm = cv2.GaussianBlur(gray, (0, 0), p.gradient_sigma) if p.gradient_sigma > 0 else gray
    gx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)
    gmag = np.hypot(gx, gy)
    t_grad = gmag[ok].mean() + p.gradient_k * gmag[ok].std()
    edges = (gmag > t_grad) & ok
    closed = cv2.morphologyEx(edges.astype(np.uint8), cv2.MORPH_CLOSE, _disk(p.close_radius)).astype(bool)
    holes = _fill_holes(closed) & ~closed
    if holes.any():
        n, lab, stats, _ = cv2.connectedComponentsWithStats(holes.astype(np.uint8), connectivity=4)
        small = stats[:, cv2.CC_STAT_AREA] <= p.max_region_frac * gray.size
        small[0] = False
        holes = small[lab]
    mask = (closed | holes) & bright
    mask = _drop_small(mask, p.min_area_px)
    return dilate_mask(mask, p.dilate_px) & ok


def _fill_holes(mask: np.ndarray) -> np.ndarray:
    """Binary hole filling (as ``scipy.ndimage.binary_fill_holes``, 4-connected background) by a flood fill of
    the background from outside the image."""
    h, w = mask.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = mask.astype(np.uint8)
    ff = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(pad, ff, (0, 0), 2, flags=4)
    return pad[1:-1, 1:-1] != 2


def _balance_test(bgr: np.ndarray, gray: np.ndarray, t: float, r_ge: float, r_be: float) -> np.ndarray:
    return (gray > t) | (bgr[..., 1] > r_ge * t) | (bgr[..., 0] > r_be * t)


def _fill_with_surround(bgr: np.ndarray, mask: np.ndarray, ring_px: int = 3) -> np.ndarray:
    """Replace each masked component by the mean colour of a ring of pixels around it."""
    out = bgr.copy()
    if not mask.any():
        return out
    n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    ring = dilate_mask(mask, ring_px) & ~mask
    ring_lab = cv2.dilate(lab.astype(np.float32), _disk(ring_px)).astype(np.int32) * ring
    counts = np.bincount(ring_lab.ravel(), minlength=n).astype(np.float64)
    for c in range(3):
        sums = np.bincount(ring_lab.ravel(), weights=bgr[..., c].ravel(), minlength=n)
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), bgr[..., c][~mask].mean())
        out[..., c][mask] = mean[lab[mask]]
    return out


def detect_arnold(image: np.ndarray, params: ArnoldParams = ArnoldParams(),
                  valid: np.ndarray | None = None) -> np.ndarray:
    """Arnold et al. (2010) two-module specular detector.

    Parameters
    ----------
    image : (h, w, 3) BGR float in [0, 1], display values (grey input is treated as B = G = R).
    params : ArnoldParams.
    valid : (h, w) bool, pixels that take part in the statistics (default :func:`field_of_view`).

    Returns
    -------
    (h, w) bool specular mask.
    """
    p = params
    img = np.asarray(image, np.float32)
    bgr = np.repeat(img[..., None], 3, 2) if img.ndim == 2 else img[..., :3]
    gray = _gray(bgr)
    ok = _valid(bgr, valid)
    p95e = max(float(np.percentile(gray[ok], 95)), 1e-6)
    r_ge = float(np.percentile(bgr[..., 1][ok], 95)) / p95e
    r_be = float(np.percentile(bgr[..., 0][ok], 95)) / p95e
    m1 = _balance_test(bgr, gray, p.t1, r_ge, r_be) & ok
    # module 2: specular-free reference from the candidates at a lower threshold
    cand = dilate_mask(_balance_test(bgr, gray, p.t1 * p.t2_frac, r_ge, r_be) & ok, p.candidate_dilate_px)
    if cand.any():
        n, lab, stats, _ = cv2.connectedComponentsWithStats(cand.astype(np.uint8), connectivity=8)
        small = stats[:, cv2.CC_STAT_AREA] <= p.max_candidate_frac * ok.sum()
        small[0] = False
        cand = small[lab]
    filled = _fill_with_surround(bgr, cand)
    filled[~ok] = np.median(bgr[ok], axis=0)  # outside the field stop: neutral, not black
    k = max(3, int(round(p.median_frac * min(gray.shape))) | 1)
    ref8 = cv2.medianBlur(np.clip(filled * 255 + 0.5, 0, 255).astype(np.uint8), k)
    ref = ref8.astype(np.float32) / 255.0
    ref_e = _gray(ref)
    chans = [(gray, ref_e), (bgr[..., 1], ref[..., 1]), (bgr[..., 0], ref[..., 0])]  # E, G, B
    ratios = []
    for c, r in chans:
        mu, sd = float(c[ok].mean()), float(c[ok].std())
        ratios.append(mu / max(mu + sd, 1e-6) * c / np.maximum(r, 1.0 / 255.0))
    ratio = np.max(np.stack(ratios, -1), -1)
    m2 = (ratio > p.t3) & (gray > p.min_brightness) & ok
    return dilate_mask(m1 | m2, p.dilate_px) & ok


def specular_component(image: np.ndarray, params: RatioParams = RatioParams(),
                       valid: np.ndarray | None = None, linear: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """The neutral (specular) component ``m_s`` of each pixel by the intensity ratio, and the detected mask.

    Parameters
    ----------
    image : (h, w, 3) BGR float in [0, 1], display values.
    params : RatioParams.
    valid : (h, w) bool, pixels that take part (default :func:`field_of_view`).
    linear : (h, w, 3) float32 BGR, ``clip(image, 0, 1) ** params.gamma`` when the caller has it already
        (:func:`recon.preprocess.preprocess_frame` linearises the frame anyway); not modified.

    Returns
    -------
    m_s : (h, w) float32, linear specular signal (full scale 1; can be negative where noise wins).
    mask : (h, w) bool specular mask.
    """
    p = params
    img = np.asarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"ratio specular detector: expected an (h, w, 3) colour image, got shape {img.shape}")
    ok = _valid(img, valid)
    if p.median_px not in (1, 3, 5):
        raise ValueError(f"RatioParams.median_px = {p.median_px}: expected 1, 3 or 5")
    if linear is None:
        lin = np.clip(img[..., :3], 0.0, 1.0)
        np.power(lin, np.float32(p.gamma), out=lin)
    else:
        lin = np.asarray(linear, np.float32)[..., :3]
        if lin.shape != img[..., :3].shape:
            raise ValueError(f"ratio specular detector: linear image of shape {lin.shape}, "
                            f"expected {img[..., :3].shape}")
    if p.pre_sigma > 0:
        lin = cv2.GaussianBlur(np.ascontiguousarray(lin), (0, 0), p.pre_sigma)
    c0, c1, c2 = lin[..., 0], lin[..., 1], lin[..., 2]
    mx = np.maximum(np.maximum(c0, c1), c2)  # = lin.max(-1), 20x faster than a reduction over 3 channels
    mn = np.minimum(np.minimum(c0, c1), c2)
    rng_ = np.maximum(mx - mn, 1e-6)
    rho = mn / rng_
    ok = ok & (mx > p.min_signal)
    lum = lin @ np.float32([0.0722, 0.7152, 0.2126])  # BGR Rec. 709 luminance
    lum_floor = np.maximum(lum, 1e-6)
    win = max(3, int(round(p.window_frac * min(mn.shape))))
    floor = p.min_specular
    if p.min_specular_rel > 0 and ok.any():  # the percentile on every 2nd row and column: 4x cheaper, same level
        sub = lum[::2, ::2][ok[::2, ::2]]
        floor = max(floor, p.min_specular_rel * float(np.percentile(sub if sub.size else lum[ok], 99)))
    mask = np.zeros(mn.shape, bool)
    m_s = np.zeros(mn.shape, np.float32)
    share = m_s
    for _ in range(max(0, int(p.iterations)) + 1):
        w = rng_ * np.logical_xor(ok, mask)  # float32; = ok & ~mask, as the mask lies inside ok
        rw = rho * w
        num = cv2.blur(rw, (win, win), borderType=cv2.BORDER_REFLECT)
        den = cv2.blur(w, (win, win), borderType=cv2.BORDER_REFLECT)
        glob = float(rw.sum() / max(float(w.sum()), 1e-12))
        enough = den > 1e-2 * max(float(w.max()), 1e-12)  # box sums carry float32 rounding: no 0 test
        np.maximum(den, 1e-12, out=den)
        rho_d = np.divide(num, den, out=num)
        np.copyto(rho_d, np.float32(glob), where=~enough)
        m_s = mn - rho_d * rng_
        share = m_s / lum_floor
        if p.median_px > 1:
            share = cv2.medianBlur(share, int(p.median_px))
        new = (share > p.rel_threshold) & (m_s > floor) & ok
        if np.array_equal(new, mask):  # converged: a further round would compute exactly this again
            break
        mask = new
    if p.seed_threshold > p.rel_threshold and mask.any():
        n, lab = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        keep = np.zeros(n, bool)
        keep[np.unique(lab[mask & (share > p.seed_threshold)])] = True
        keep[0] = False
        mask = keep[lab]
    mask = _drop_small(mask, int(round(p.min_area_frac * mask.size)))
    return m_s, dilate_mask(mask, p.dilate_px) & ok


def detect_ratio(image: np.ndarray, params: RatioParams = RatioParams(),
                 valid: np.ndarray | None = None, linear: np.ndarray | None = None) -> np.ndarray:
    """Intensity-ratio specular detector (Shen & Zheng 2013 on linear colour); see :func:`specular_component`.

    Returns
    -------
    (h, w) bool specular mask.
    """
    return specular_component(image, params, valid, linear)[1]


def detect_specular(image: np.ndarray, detector: str = "turan", params=None,
                    valid: np.ndarray | None = None) -> np.ndarray:
    """Detect specular highlights with the named detector.

    Parameters
    ----------
    image : (h, w, 3) BGR float in [0, 1].
    detector : ``"turan"`` (the seed paper's), ``"arnold"`` or ``"ratio"`` (intensity ratio, linear colour).
    params : TuranParams, ArnoldParams or RatioParams (default: the detector's defaults).
    valid : (h, w) bool or None.

    Returns
    -------
    (h, w) bool.
    """
    if detector == "turan":
        return detect_turan(image, params or TuranParams(), valid)
    if detector == "arnold":
        return detect_arnold(image, params or ArnoldParams(), valid)
    if detector == "ratio":
        return detect_ratio(image, params or RatioParams(), valid)
    raise ValueError(f"specular detector '{detector}': expected one of {', '.join(DETECTORS)}")


def inpaint(image: np.ndarray, mask: np.ndarray, method: str = "telea", radius_px: float = 3.0) -> np.ndarray:
    """Fill masked pixels from their surroundings (``cv2.inpaint``, per channel, float32).

    Parameters
    ----------
    image : (h, w) or (h, w, c) float image (any range).
    mask : (h, w) bool, pixels to replace.
    method : ``"telea"`` or ``"ns"`` (Navier-Stokes).
    radius_px : neighbourhood radius of the inpainting (px).

    Returns
    -------
    float32 array of ``image``'s shape; unmasked pixels unchanged.
    """
    flags = {"telea": cv2.INPAINT_TELEA, "ns": cv2.INPAINT_NS}
    if method not in flags:
        raise ValueError(f"inpainting method '{method}': expected one of {', '.join(flags)}")
    img = np.asarray(image, np.float32)
    m = np.asarray(mask, bool)
    if not m.any():
        return img.copy()
    r = int(np.ceil(radius_px)) + 2
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m.astype(np.uint8), connectivity=8)
    res = img.copy()
    if n - 1 > 4000 or stats[1:, cv2.CC_STAT_AREA].sum() > 0.1 * m.size:
        boxes = [(0, 0, img.shape[1], img.shape[0])]
    else:  # inpaint each highlight in its own small window (the cost is then that of the highlights)
        boxes = [(max(x - r, 0), max(y - r, 0), min(x + bw + r, img.shape[1]), min(y + bh + r, img.shape[0]))
                 for x, y, bw, bh, _ in stats[1:]]
    for x0, y0, x1, y1 in boxes:
        sub, sm = img[y0:y1, x0:x1], m[y0:y1, x0:x1]
        m8 = sm.astype(np.uint8)
        chans = [sub] if img.ndim == 2 else [sub[..., c] for c in range(img.shape[2])]
        out = [_inpaint_channel(np.ascontiguousarray(c), m8, float(radius_px), flags[method]) for c in chans]
        filled = out[0] if img.ndim == 2 else np.stack(out, -1)
        res[y0:y1, x0:x1][sm] = filled[sm]
    return res


def _inpaint_channel(chan: np.ndarray, m8: np.ndarray, radius: float, flag: int) -> np.ndarray:
    """One channel. Telea runs on a 16-bit copy: OpenCV 5.1's float32 Telea returns garbage (values far
    outside the neighbours' range on smooth input), its 16-bit and Navier-Stokes float paths are correct."""
    if flag == cv2.INPAINT_NS:
        return cv2.inpaint(chan, m8, radius, flag)
    lo = float(chan[m8 == 0].min()) if (m8 == 0).any() else 0.0
    hi = float(chan[m8 == 0].max()) if (m8 == 0).any() else 1.0
    scale = 65535.0 / max(hi - lo, 1e-12)
    c16 = np.clip(np.round((chan - lo) * scale), 0, 65535).astype(np.uint16)
    return cv2.inpaint(c16, m8, radius, flag).astype(np.float32) / scale + lo


def mask_scores(pred: np.ndarray, gt: np.ndarray) -> dict:
    """Precision, recall and F1 of a predicted mask against a ground-truth mask.

    Parameters
    ----------
    pred : (h, w) bool, the predicted mask (or an array whose nonzero pixels count as set).
    gt : (h, w) bool, the ground-truth mask (likewise).

    Returns
    -------
    dict with ``tp, fp, fn`` (pixel counts) and ``precision, recall, f1`` (1.0 where both masks are empty).
    """
    p, g = np.asarray(pred) > 0, np.asarray(gt) > 0
    tp, fp, fn = int((p & g).sum()), int((p & ~g).sum()), int((~p & g).sum())
    return scores_from_counts(tp, fp, fn)


def scores_from_counts(tp: int, fp: int, fn: int) -> dict:
    """Precision, recall and F1 from pixel counts (e.g. summed over frames)."""
    prec = tp / (tp + fp) if tp + fp else (1.0 if fn == 0 else 0.0)
    rec = tp / (tp + fn) if tp + fn else (1.0 if fp == 0 else 0.0)
    f1 = 2 * prec * rec / (prec + rec) if prec + rec else 0.0
    return {"tp": tp, "fp": fp, "fn": fn, "precision": prec, "recall": rec, "f1": f1}
