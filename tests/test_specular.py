"""Specular detection and inpainting: known-answer tests on synthetic capsule-like frames.

The frames are generated here (never the scoring scenes): reddish mucosa albedo with vessels under a smooth,
off-centre illumination falloff, plus white highlights of known shape; the ground-truth mask is where the
specular term exceeds ``SPEC_GT_LEVEL`` of linear signal. Display values are gamma 2.2, noisy, 10-bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from recon.specular import (
    ArnoldParams,
    TuranParams,
    detect_specular,
    inpaint,
    mask_scores,
    scores_from_counts,
)
from simgi.presets import STOMACH_FORMER_LOOK as FORMER_LOOK
from tests import tolerances as tol

#: A pixel is specular in the synthetic ground truth where the specular term exceeds this (linear).
SPEC_GT_LEVEL = 0.1


def _smooth_noise(shape, scale_px, rng):
    import cv2

    n = rng.standard_normal(shape).astype(np.float32)
    n = cv2.GaussianBlur(n, (0, 0), scale_px)
    return (n - n.mean()) / (n.std() + 1e-9)


def synthetic_frame(shape=(250, 250), n_blobs=12, rng=0, gamma=2.2, noise=0.004, shading=None):
    """A capsule-like frame with known highlights.

    Parameters
    ----------
    shape : (h, w).
    n_blobs : number of highlights.
    rng : seed or Generator.
    gamma : display encoding ``y = L ** (1 / gamma)``.
    noise : std of additive Gaussian noise on display values.
    shading : optional (h, w) multiplicative field on the diffuse term (default: random falloff).

    Returns
    -------
    display : (h, w, 3) float32 BGR in [0, 1], 10-bit quantised.
    gt : (h, w) bool specular ground truth.
    linear_diffuse : (h, w, 3) float32 linear signal without highlights (inpainting reference).
    """
    import cv2

    rng = np.random.default_rng(rng)
    h, w = shape
    s = min(h, w) / 250.0
    base = np.array([0.30, 0.38, 0.80], np.float32)  # BGR mucosa
    alb = base[None, None, :] * (1 + 0.12 * _smooth_noise(shape, 12 * s, rng))[..., None]
    alb *= (1 + 0.05 * _smooth_noise(shape, 1.5 * s, rng))[..., None]
    vessels = np.zeros(shape, np.float32)
    for _ in range(6):
        pts = np.cumsum(rng.normal(0, 6 * s, (40, 2)), 0) + rng.uniform([0, 0], [w, h])
        cv2.polylines(vessels, [pts.astype(np.int32)], False, 1.0, max(1, int(round(1.5 * s))))
    vessels = cv2.GaussianBlur(vessels, (0, 0), 0.8 * s)
    alb *= (1 - 0.45 * vessels[..., None] * np.array([0.4, 1.0, 0.7], np.float32))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if shading is None:
        c = rng.uniform([0.3 * w, 0.3 * h], [0.7 * w, 0.7 * h])
        d2 = ((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (0.45 * min(h, w)) ** 2
        shading = 0.25 + 0.75 / (1 + d2)
    diffuse = alb * shading[..., None].astype(np.float32)
    spec = np.zeros(shape, np.float32)
    for _ in range(n_blobs):
        cx, cy = rng.uniform([0.08 * w, 0.08 * h], [0.92 * w, 0.92 * h])
        a, b = rng.uniform(1.5, 7.0, 2) * s
        th = rng.uniform(0, np.pi)
        u = (xx - cx) * np.cos(th) + (yy - cy) * np.sin(th)
        v = -(xx - cx) * np.sin(th) + (yy - cy) * np.cos(th)
        d = np.sqrt((u / a) ** 2 + (v / b) ** 2)
        amp = rng.uniform(0.6, 1.6)
        spec = np.maximum(spec, amp * np.clip((1.0 - d) / 0.35, 0, 1) ** 1.5)
    lin = diffuse + spec[..., None]
    disp = np.clip(lin, 0, 1) ** (1 / gamma) + rng.normal(0, noise, lin.shape)
    disp = np.round(np.clip(disp, 0, 1) * 1023) / 1023
    return disp.astype(np.float32), spec > SPEC_GT_LEVEL, diffuse


def _aggregate(detector, params=None, frames=6, shape=(250, 250), seed=100):
    tp = fp = fn = 0
    for i in range(frames):
        img, gt, _ = synthetic_frame(shape, rng=seed + i)
        s = mask_scores(detect_specular(img, detector, params), gt)
        tp, fp, fn = tp + s["tp"], fp + s["fp"], fn + s["fn"]
    return scores_from_counts(tp, fp, fn)


def test_mask_scores_known_counts():
    gt = np.zeros((10, 10), bool)
    gt[2:6, 2:6] = True  # 16 px
    pred = np.zeros_like(gt)
    pred[4:8, 2:6] = True  # 16 px, 8 overlap
    s = mask_scores(pred, gt)
    assert (s["tp"], s["fp"], s["fn"]) == (8, 8, 8)
    assert s["precision"] == pytest.approx(0.5) and s["recall"] == pytest.approx(0.5)
    assert s["f1"] == pytest.approx(0.5)
    assert mask_scores(np.zeros_like(gt), np.zeros_like(gt))["f1"] == 1.0


@pytest.mark.parametrize("detector", ["turan", "arnold"])
def test_detector_f1_on_synthetic(detector):
    s = _aggregate(detector)
    print(detector, s)
    assert s["f1"] >= tol.SPECULAR_F1_MIN, s


@pytest.mark.parametrize("detector", ["turan", "arnold"])
def test_detector_finds_nothing_without_highlights(detector):
    img, gt, _ = synthetic_frame(n_blobs=0, rng=7)
    assert not gt.any()
    m = detect_specular(img, detector)
    assert m.mean() < tol.SPECULAR_FP_FRAC_MAX, m.mean()


def test_detector_large_frame():
    s = _aggregate("turan", frames=1, shape=(480, 720), seed=300)
    assert s["f1"] >= tol.SPECULAR_F1_MIN, s


def test_params_change_result():
    img, gt, _ = synthetic_frame(rng=3)
    strict = detect_specular(img, "turan", TuranParams(intensity_k=3.0))
    loose = detect_specular(img, "turan", TuranParams(intensity_k=0.5))
    assert strict.sum() < loose.sum()
    a = detect_specular(img, "arnold", ArnoldParams(t1=0.99, t3=5.0))
    b = detect_specular(img, "arnold", ArnoldParams(t1=0.8, t3=1.1))
    assert a.sum() < b.sum()


def test_unknown_detector_is_user_error():
    with pytest.raises(ValueError, match="detector 'bogus'"):
        detect_specular(np.zeros((8, 8, 3), np.float32), "bogus")
    with pytest.raises(ValueError, match="inpainting method"):
        inpaint(np.zeros((8, 8), np.float32), np.ones((8, 8), bool), "bogus")


@pytest.mark.parametrize("method", ["telea", "ns"])
def test_inpainting_recovers_diffuse_signal(method):
    img, gt, diffuse = synthetic_frame(rng=11, noise=0.0)
    lin = img.astype(np.float32) ** 2.2
    mask = gt.copy()
    import cv2

    mask = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    out = inpaint(lin, mask, method)
    assert np.array_equal(out[~mask], lin[~mask])
    err_in = np.sqrt(np.mean((out[mask] - diffuse[mask]) ** 2))
    err_raw = np.sqrt(np.mean((lin[mask] - diffuse[mask]) ** 2))
    rel = err_in / diffuse[mask].mean()
    assert rel < tol.INPAINT_REL_RMS_MAX, (rel, err_raw)
    assert err_in < 0.2 * err_raw


def test_fill_holes_matches_scipy():
    from scipy import ndimage

    from recon.specular import _fill_holes

    rng = np.random.default_rng(0)
    for _ in range(10):
        m = rng.random((60, 80)) < 0.45
        np.testing.assert_array_equal(_fill_holes(m), ndimage.binary_fill_holes(m))


def test_inpaint_per_highlight_windows_match_whole_image():
    """Small highlights are inpainted in their own windows; the result must equal inpainting the whole image
    (Telea only looks ``radius`` pixels around the hole)."""
    img, gt, _ = synthetic_frame(rng=21, n_blobs=5)
    lin = img ** 2.2
    win = inpaint(lin, gt, "ns")
    import cv2

    whole = np.stack([cv2.inpaint(np.ascontiguousarray(lin[..., c]), gt.astype(np.uint8), 3.0, cv2.INPAINT_NS)
                      for c in range(3)], -1)
    np.testing.assert_allclose(win[gt], whole[gt], atol=2e-3)


@pytest.mark.parametrize("detector", ["turan", "arnold"])
def test_circular_field_stop(detector):
    """Real capsule images are black outside a circular aperture: its edge must not be detected."""
    from recon.specular import field_of_view

    tp = fp = fn = 0
    for seed in (40, 41, 42):
        img, gt, _ = synthetic_frame(rng=seed)
        yy, xx = np.mgrid[0:250, 0:250]
        inside = (xx - 124.5) ** 2 + (yy - 124.5) ** 2 < 118 ** 2
        img = img * inside[..., None]
        gt = gt & inside
        fov = field_of_view(img)
        assert fov[inside].mean() > 0.9 and not fov[~inside].any()
        s = mask_scores(detect_specular(img, detector), gt)
        tp, fp, fn = tp + s["tp"], fp + s["fp"], fn + s["fn"]
    s = scores_from_counts(tp, fp, fn)
    assert s["f1"] >= tol.SPECULAR_F1_MIN, s


# --- intensity-ratio detector (Shen & Zheng 2013 on linear colour) ---------------------------------------

#: Specular amplitudes (linear) of the blobs of :func:`dichromatic_frame`, strong to faint.
BLOB_AMPS = (1.2, 0.4, 0.12, 0.06)


def dichromatic_frame(rng=0, noise=0.004):
    """Diffuse mucosa texture (as :func:`synthetic_frame`) plus 16 white specular blobs on a 4 x 4 grid with
    known amplitudes cycling through :data:`BLOB_AMPS` (radius 5 px, flat top, 2 px soft edge).

    The ground truth follows the renderer's criterion: ``lum(S) > 0.25 lum(D + S)`` (linear).

    Returns
    -------
    display : (250, 250, 3) float32 BGR display values (gamma 2.2, noisy, 10-bit).
    gt : (250, 250) bool.
    amp_map : (250, 250) float32, the amplitude of the blob each pixel belongs to (0 outside blobs).
    """
    rng = np.random.default_rng(rng)
    _, _, diffuse = synthetic_frame(n_blobs=0, rng=rng, noise=0.0)
    h, w = diffuse.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    spec = np.zeros((h, w), np.float32)
    amp_map = np.zeros((h, w), np.float32)
    for i in range(16):
        cy, cx = 35 + 60 * (i // 4) + rng.uniform(-5, 5), 35 + 60 * (i % 4) + rng.uniform(-5, 5)
        a = BLOB_AMPS[i % 4]
        prof = np.clip((7.0 - np.hypot(xx - cx, yy - cy)) / 2.0, 0, 1)
        spec = np.maximum(spec, a * prof)
        amp_map[prof > 0] = a
    lin = diffuse + spec[..., None]
    lum_w = np.array([0.0722, 0.7152, 0.2126], np.float32)  # BGR
    gt = spec > 0.25 * (lin @ lum_w)
    disp = np.clip(lin, 0, 1) ** (1 / 2.2) + rng.normal(0, noise, lin.shape)
    disp = np.round(np.clip(disp, 0, 1) * 1023) / 1023
    return disp.astype(np.float32), gt, amp_map


def test_ratio_recovers_faint_highlights_that_mean_std_misses():
    """Known answer: the ratio detector finds the faint blobs (amplitude <= 0.12 linear, far below the
    paper's ``mean + std`` brightness threshold) and scores well overall; the paper's detector does not."""
    faint_tp = {"ratio": 0, "turan": 0}
    faint_gt = 0
    counts = [0, 0, 0]
    for seed in (500, 501, 502):
        img, gt, amp = dichromatic_frame(rng=seed)
        faint = gt & (amp > 0) & (amp <= 0.12)
        faint_gt += int(faint.sum())
        for det in faint_tp:
            m = detect_specular(img, det)
            faint_tp[det] += int((m & faint).sum())
            if det == "ratio":
                s = mask_scores(m, gt)
                counts = [counts[0] + s["tp"], counts[1] + s["fp"], counts[2] + s["fn"]]
    rec = {d: v / faint_gt for d, v in faint_tp.items()}
    s = scores_from_counts(*counts)
    assert faint_gt > 500
    assert rec["ratio"] >= tol.SPECULAR_RATIO_FAINT_RECALL_MIN, rec
    assert rec["turan"] < 0.2, rec  # eq. 2 cannot see them: that is what the ratio detector adds
    assert s["f1"] >= tol.SPECULAR_F1_MIN, s


def test_ratio_specular_component_known_value():
    """On a noise-free uniform diffuse colour with a flat white patch of known amplitude, ``m_s`` recovers the
    amplitude inside the patch and 0 outside (the diffuse ratio is estimated from the surround; the patch is
    smaller than the 20 px estimation window, as highlights must be)."""
    from recon.specular import RatioParams, specular_component

    lin = np.ones((120, 120, 3), np.float32) * np.array([0.08, 0.12, 0.40], np.float32)  # BGR
    lin[55:65, 55:65] += 0.05
    disp = lin ** (1 / 2.2)
    m_s, mask = specular_component(disp, RatioParams(pre_sigma=0.0, median_px=1, seed_threshold=0.0))
    np.testing.assert_allclose(m_s[55:65, 55:65], 0.05, atol=1e-3)
    np.testing.assert_allclose(m_s[:40], 0.0, atol=1e-3)
    assert mask[55:65, 55:65].all() and mask.sum() == 100


def test_ratio_needs_colour():
    with pytest.raises(ValueError, match="colour image"):
        detect_specular(np.zeros((8, 8), np.float32), "ratio")


def test_ratio_finds_nothing_without_highlights():
    img, gt, _ = synthetic_frame(n_blobs=0, rng=7)
    assert not gt.any()
    m = detect_specular(img, "ratio")
    assert m.mean() < tol.SPECULAR_FP_FRAC_MAX, m.mean()


@pytest.fixture(scope="module")
def naneye_film_frames(fast_variant):
    """A NanEye preview frame of the stomach (anatomy seed 5, seed 7: neither tuning nor scoring data) in the
    former look (a lumen view with ample highlights: simgi.presets.STOMACH_FORMER_LOOK; the detectors on the
    default look are measured in bench/results/specular_looks.md), film on and film off. Returns [(display
    BGR (h, w, 3) float32, gt mask (h, w) bool)] for on, off."""
    from simgi.config import load_scene
    from simgi.render import Renderer
    from simgi.sequence import Sequence

    variant = fast_variant
    out = []
    for film in ("true", "false"):
        cfg = load_scene("scenes/stomach.toml", ["render.spp=4", "seed=7", "anatomy.seed=5",
                                                 "peristalsis.enabled=false", f"material.film={film}",
                                                 f"render.variant={variant}", *FORMER_LOOK])
        fr = Renderer(Sequence.from_config(cfg, frames=1)).render(0)
        img = (fr.rgb.astype(np.float32) / 1023.0)[..., ::-1]
        out.append((np.ascontiguousarray(img), fr.specular))
    return out


def test_ratio_on_rendered_frame(naneye_film_frames):
    """Rendered NanEye frame, film on: F1 against the renderer's mask above the floor (and above the paper's
    detector); film off: (almost) nothing detected."""
    (on, gt_on), (off, gt_off) = naneye_film_frames
    assert gt_on.mean() > 0.01 and not gt_off.any()
    s = mask_scores(detect_specular(on, "ratio"), gt_on)
    s_t = mask_scores(detect_specular(on, "turan"), gt_on)
    print("ratio", s, "turan", s_t)
    assert s["f1"] >= tol.SPECULAR_RATIO_RENDER_F1_MIN, s
    assert s["f1"] > s_t["f1"]
    assert detect_specular(off, "ratio").mean() < tol.SPECULAR_RATIO_FILM_OFF_FRAC_MAX


def test_ratio_ignores_neutral_light_far_below_the_frames_brightest():
    """A dark, pale (little chroma) corner reads as neutral light to the ratio alone; the relative floor
    (``min_specular_rel``: the specular component must reach 5 % of the frame's 99th-percentile luminance)
    leaves it out and keeps the frame's bright highlights."""
    from recon.specular import RatioParams, specular_component

    img, gt, _ = synthetic_frame(rng=7)
    lin = np.clip(img, 0, 1) ** 2.2
    corner = (slice(0, 60), slice(0, 60))
    grey = lin[corner].mean(-1, keepdims=True)
    lin[corner] = 0.02 * (0.5 * lin[corner] / lin[corner].mean() + 0.5 * grey / grey.mean())  # dark, half grey
    disp = np.ascontiguousarray(lin ** (1 / 2.2), np.float32)
    gt = gt.copy()
    gt[corner] = False
    _, off = specular_component(disp, RatioParams(min_specular_rel=0.0))
    _, on = specular_component(disp, RatioParams())
    assert off[corner].mean() > 0.05  # the ratio alone marks the dark pale corner
    assert on[corner].mean() < 0.25 * off[corner].mean()
    assert mask_scores(on, gt)["recall"] >= mask_scores(off, gt)["recall"] - 0.05
