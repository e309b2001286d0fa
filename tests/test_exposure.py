"""Auto-exposure: known answers of the metering, the per-frame exposure in the dataset, and recon dividing it out."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from simgi.camera import preset
from simgi.exposure import LUMA, auto_exposure, meter_stride


def mean_display_luma(signal: np.ndarray, exposure: float, gain: float, gamma: float) -> float:
    """Reference: mean Rec. 709 luma of ``clip(gain * exposure * signal, 0, 1) ** (1 / gamma)``, (..., 3) signal."""
    y = np.clip(np.asarray(signal, np.float64) * (gain * exposure), 0.0, 1.0) ** (1.0 / gamma)
    return float((y @ LUMA).mean())


def clipped_percent(signal: np.ndarray, exposure: float, gain: float) -> float:
    """Reference: percentage of the (n, 3) signal's pixels whose brightest channel saturates."""
    return 100.0 * float(np.mean(np.asarray(signal, np.float64).max(-1) * (gain * exposure) >= 1.0))


#: Relative accuracy of the bisection's exposure (24 halvings of a 2 log(16) interval: ~3e-7 in log).
EXPOSURE_RTOL = 1e-5


def _camera(exposure: float = 1.0):
    return dataclasses.replace(preset("naneye"), exposure=exposure)


def test_a_uniform_grey_frame_gets_the_closed_form_exposure():
    """Uniform radiance c, no vignetting, no clipping: mean display luma (g e c)^(1/gamma) = target, so
    e = target^gamma / (g c), times nothing else."""
    cam = _camera(2.0)
    c, target = 0.01, 0.4
    L = np.full((60, 80, 3), c)
    e = auto_exposure(L, np.ones((60, 80)), cam, target, max_gain=100.0)
    assert e == pytest.approx(target ** cam.gamma / (cam.gain * c), rel=EXPOSURE_RTOL)


def test_the_metered_frame_reaches_the_target_mean_luma():
    rng = np.random.default_rng(3)
    L = rng.gamma(2.0, 0.05, (90, 120, 3))  # some pixels clip at the answer
    V = np.linspace(0.5, 1.0, 120)[None, :].repeat(90, 0)
    cam = _camera()
    e = auto_exposure(L, V, cam, 0.35, max_gain=16.0, meter_px=1000)  # every pixel metered
    assert mean_display_luma(L * V[..., None], e, cam.gain, cam.gamma) == pytest.approx(0.35, abs=1e-5)


def test_the_clipping_limit_lowers_the_exposure_of_a_bright_patch_beside_a_dark_lumen():
    """A frame of which 10 % is a bright near wall and the rest dark: the mean target alone would saturate
    the wall; with at most 1 % clipped pixels the exposure is the one at which exactly 1 % saturate."""
    L = np.full((100, 100, 3), 1e-4)
    L[:10] = np.linspace(0.02, 0.04, 100)[None, :, None]  # the wall's brightest channel ranges over 2x
    cam = _camera()
    V = np.ones((100, 100))
    e_mean = auto_exposure(L, V, cam, 0.4, max_gain=1000.0, meter_px=1000)  # every pixel metered
    e_clip = auto_exposure(L, V, cam, 0.4, max_gain=1000.0, clip_pct=1.0, meter_px=1000)
    assert clipped_percent(L.reshape(-1, 3), e_mean, cam.gain) > 5.0
    assert e_clip < e_mean
    assert clipped_percent(L.reshape(-1, 3), e_clip, cam.gain) <= 1.0
    assert clipped_percent(L.reshape(-1, 3), e_clip * (1 + 1e-3), cam.gain) > 1.0  # and no lower than needed


def test_exposure_stays_within_its_limits():
    cam = _camera(0.5)
    V = np.ones((20, 20))
    assert auto_exposure(np.zeros((20, 20, 3)), V, cam, 0.4, max_gain=8.0) == pytest.approx(0.5 * 8.0)
    assert auto_exposure(np.full((20, 20, 3), 1e3), V, cam, 0.4, max_gain=8.0) == pytest.approx(0.5 / 8.0)


@pytest.mark.parametrize("bad", [dict(target=0.0), dict(target=1.0), dict(max_gain=0.5), dict(clip_pct=0.0)])
def test_bad_settings_are_refused(bad):
    kw = dict(target=0.4, max_gain=16.0, clip_pct=1.0) | bad
    with pytest.raises(ValueError, match="auto-exposure"):
        auto_exposure(np.ones((4, 4, 3)), np.ones((4, 4)), _camera(), **kw)


def test_metering_grid_stride():
    assert meter_stride(250, 250) == 4
    assert meter_stride(720, 1280) == 20
    assert meter_stride(480, 720) == 11
    assert meter_stride(40, 30) == 1


@pytest.fixture(scope="module")
def exposed_datasets(tmp_path_factory, fast_variant):
    """Two frames of the near-wall view rendered with auto-exposure, and the same frames at a fixed exposure."""
    from simgi.config import load_scene
    from simgi.dataset.writer import render_dataset

    root = tmp_path_factory.mktemp("ae")
    keys = ["render.spp=4", "trajectory.look=mixed", "lights.intensity=50", "peristalsis.enabled=false",
            f"render.variant={fast_variant}"]
    out = {}
    for name, extra in (("auto", ["camera.auto_exposure=true"]), ("fixed", ["camera.auto_exposure=false"])):
        cfg = load_scene("scenes/stomach.toml", keys + extra)
        render_dataset(cfg, root / name, frames=2, quiet=True)
        out[name] = root / name
    return out


def test_auto_exposure_is_recorded_per_frame_and_verified(exposed_datasets):
    import simgi.dataset
    from simgi.dataset.verify import verify

    m = json.loads((exposed_datasets["auto"] / "manifest.json").read_text())
    assert m["renderer"]["exposure"]["control"] == "auto"
    e = [fr["exposure"] for fr in m["frames"]]
    assert all(x > 0 for x in e) and len(set(e)) == 2  # each frame metered on its own
    ds = simgi.dataset.open(exposed_datasets["auto"])
    assert [ds.frame(i).exposure for i in range(2)] == e
    assert verify(exposed_datasets["auto"]) == []
    fixed = json.loads((exposed_datasets["fixed"] / "manifest.json").read_text())
    assert "exposure" not in fixed["renderer"] and all("exposure" not in fr for fr in fixed["frames"])
    assert simgi.dataset.open(exposed_datasets["fixed"]).frame(0).exposure == 1.0


def test_recon_divides_the_frame_exposure_out(exposed_datasets):
    """The SfS radiance of a frame is the same whatever exposure it was taken with (up to noise and clipping):
    the auto-exposed and the fixed-exposure render of the same view agree after recon's preprocessing."""
    import simgi.dataset
    from recon.pipeline import RunConfig, preprocess

    cfg = RunConfig(specular=False, unsharp=False)
    rad = {}
    for name, path in exposed_datasets.items():
        ds = simgi.dataset.open(path)
        field = ds.vignetting.astype(np.float64)
        fr = ds.frame(1)
        rad[name], mask, _ = preprocess(fr.rgb_codes, ds.camera, field, cfg, fr.exposure)
        rad[name + "_mask"] = mask & (fr.rgb_codes.max(-1) < 2 ** ds.bit_depth - 1)  # unclipped
    ok = rad["auto_mask"] & rad["fixed_mask"] & (rad["fixed"] > np.percentile(rad["fixed"], 50))
    ratio = rad["auto"][ok] / rad["fixed"][ok]
    assert ok.sum() > 1000
    assert np.median(ratio) == pytest.approx(1.0, abs=0.02)


def test_a_corrupt_per_frame_exposure_is_named(tmp_path, exposed_datasets):
    import shutil

    from simgi.dataset.format import validate_manifest

    d = tmp_path / "bad"
    shutil.copytree(exposed_datasets["auto"], d)
    m = json.loads((d / "manifest.json").read_text())
    m["frames"][1]["exposure"] = -3.0
    problems = validate_manifest(m)
    assert any("frames[1].exposure = -3.0" in p for p in problems), problems
    del m["frames"][0]["exposure"]
    assert any("frames[0] has no exposure" in p for p in validate_manifest(m)), validate_manifest(m)


def test_resume_keeps_the_exposure_of_the_frames_it_keeps(tmp_path, exposed_datasets, fast_variant):
    import shutil

    from simgi.config import load_scene
    from simgi.dataset.writer import render_dataset

    d = tmp_path / "again"
    shutil.copytree(exposed_datasets["auto"], d)
    before = json.loads((d / "manifest.json").read_text())
    cfg = load_scene("scenes/stomach.toml", ["render.spp=4", "trajectory.look=mixed", "lights.intensity=50",
                                             "peristalsis.enabled=false", f"render.variant={fast_variant}",
                                             "camera.auto_exposure=true"])
    summary = render_dataset(cfg, d, frames=2, resume=True, quiet=True)
    assert summary.rendered == 0 and summary.reused == 2
    assert json.loads((d / "manifest.json").read_text())["frames"] == before["frames"]


def test_the_coarse_metering_grid_gives_the_full_frames_exposure():
    """A smooth frame (a bright near wall falling off to a dark side) metered on the default grid (every 4th
    NanEye pixel) gets the exposure of metering every pixel, within 1 %."""
    cam = _camera()
    h = w = 250
    yy, xx = np.mgrid[0:h, 0:w]
    L = (0.05 * np.exp(-((xx - 60) ** 2 + (yy - 80) ** 2) / (2 * 70.0 ** 2)))[..., None] * [1.0, 0.5, 0.45]
    V = cam.vignetting_field()
    for clip in (100.0, 1.0):
        full = auto_exposure(L, V, cam, 0.4, 16.0, clip_pct=clip, meter_px=1000)
        assert auto_exposure(L, V, cam, 0.4, 16.0, clip_pct=clip) == pytest.approx(full, rel=0.01)
