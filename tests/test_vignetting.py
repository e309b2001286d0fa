"""Vignetting: radial-gradient-symmetry and flat-field estimates against known fields.

Known answers: a synthetic mucosa texture (no illumination falloff) times the preset's true radial field;
a noisy white target times the true field; ``relative_rms`` on fields with a known error.
"""

from __future__ import annotations

import numpy as np
import pytest

from recon.vignetting import (
    RGSParams,
    correct,
    estimate_flat_field,
    estimate_rgs,
    radial_poly_field,
    relative_rms,
)
from simgi.camera import preset
from tests import tolerances as tol
from tests.test_specular import synthetic_frame


def _vignetted_frames(name, n, seed=50):
    cam = preset(name)
    shape = (cam.height, cam.width)
    V = cam.vignetting_field()
    frames, masks = [], []
    for i in range(n):
        disp, gt, _ = synthetic_frame(shape, rng=seed + i, shading=np.full(shape, 0.9, np.float32))
        frames.append((disp.astype(np.float32) ** 2.2) * V[..., None].astype(np.float32))
        masks.append(gt)
    return cam, V, frames, masks


def test_radial_poly_field_matches_camera_model():
    cam = preset("voyager")
    V = radial_poly_field(cam.vignetting, (cam.height, cam.width), cam.principal_point, cam.norm_radius_px)
    np.testing.assert_allclose(V, cam.vignetting_field(), rtol=0, atol=1e-12)


def test_relative_rms_known_answers():
    cam = preset("naneye")
    V = cam.vignetting_field()
    assert relative_rms(0.5 * V, V) == pytest.approx(0.0, abs=1e-12)
    rng = np.random.default_rng(0)
    e = rng.choice([-0.03, 0.03], V.shape)  # +-3 % everywhere, zero mean: the best scale is ~1
    assert relative_rms(V * (1 + e), V) == pytest.approx(0.03, rel=0.01)


def test_correct_inverts_field():
    cam = preset("naneye")
    V = cam.vignetting_field()
    L = np.random.default_rng(1).uniform(0.1, 0.9, (*V.shape, 3)).astype(np.float32)
    np.testing.assert_allclose(correct(L * V[..., None], V), L, rtol=1e-5)


@pytest.mark.parametrize("name", ["naneye", "voyager"])
def test_rgs_single_frame_recovers_field(name):
    cam, V, frames, masks = _vignetted_frames(name, 1)
    est = estimate_rgs(frames[0], center=cam.principal_point, exclude=masks[0])
    err = relative_rms(est.field, V)
    print(name, "RGS odd, 1 frame: rel RMS", err, "coeffs", est.coeffs)
    assert err <= tol.VIGNETTING_REL_RMS_MAX
    assert est.field.max() == pytest.approx(1.0) and est.field.min() > 0


def test_rgs_pooled_frames_and_kl_objective():
    cam, V, frames, masks = _vignetted_frames("naneye", 3)
    est = estimate_rgs(frames, center=cam.principal_point, exclude=masks)
    assert relative_rms(est.field, V) <= tol.VIGNETTING_REL_RMS_MAX
    kl = estimate_rgs(frames, center=cam.principal_point, exclude=masks, params=RGSParams(objective="kl"))
    print("RGS pooled 3: odd", relative_rms(est.field, V), "kl", relative_rms(kl.field, V))
    assert relative_rms(kl.field, V) <= tol.VIGNETTING_REL_RMS_MAX


def test_rgs_without_vignetting_is_flat():
    cam = preset("naneye")
    shape = (cam.height, cam.width)
    disp, gt, _ = synthetic_frame(shape, rng=9, shading=np.full(shape, 0.9, np.float32))
    est = estimate_rgs(disp.astype(np.float32) ** 2.2, exclude=gt)
    assert relative_rms(est.field, np.ones(shape)) <= tol.VIGNETTING_REL_RMS_MAX


@pytest.mark.parametrize("fit", ["smooth", "radial_poly"])
def test_flat_field(fit):
    cam = preset("voyager")
    V = cam.vignetting_field()
    rng = np.random.default_rng(3)
    flat = 0.8 * V + rng.normal(0, 0.01, V.shape)  # white target, 1 % noise
    est = estimate_flat_field(flat, fit=fit, center=cam.principal_point, norm_radius=cam.norm_radius_px)
    err = relative_rms(est.field, V)
    print("flat field", fit, err)
    assert err <= tol.VIGNETTING_REL_RMS_MAX / 5
    if fit == "radial_poly":
        np.testing.assert_allclose(est.coeffs, cam.vignetting, atol=0.02)


def test_bad_inputs_are_user_errors():
    with pytest.raises(ValueError, match="objective"):
        estimate_rgs(np.ones((32, 32)), params=RGSParams(objective="nope"))
    with pytest.raises(ValueError, match="usable pixels"):
        estimate_rgs(np.zeros((32, 32)))
    with pytest.raises(ValueError, match="fit"):
        estimate_flat_field(np.ones((8, 8)), fit="nope")
