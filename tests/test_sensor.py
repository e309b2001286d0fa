"""Sensor model: response, quantisation, PNG encoding, Poisson-Gaussian noise statistics, vignetting ratio."""

from __future__ import annotations

import dataclasses

import numpy as np

from simgi import sensor
from simgi.camera import preset
from simgi.rng import stream


def test_response_inverse_and_quantisation():
    s = np.linspace(0.001, 1.0, 200)
    y = sensor.response(s, 1.0, 2.2)
    np.testing.assert_allclose(sensor.inverse_response(y, 1.0, 2.2), s, rtol=1e-12)
    assert sensor.response(np.array([2.0]), 1.0, 2.2)[0] == 1.0  # clipped
    codes = sensor.quantize(np.array([0.0, 0.5, 1.0, 1.5, -1.0]), 10)
    np.testing.assert_array_equal(codes, [0, 512, 1023, 1023, 0])  # round(0.5 * 1023) = 511.5 -> 512
    png = sensor.codes_to_png(codes, 10)
    np.testing.assert_array_equal(png, codes.astype(np.uint32) * 64)
    np.testing.assert_array_equal(sensor.png_to_codes(png, 10), codes)
    back = sensor.codes_to_linear(np.array([1023]), 10, 1.0, 2.2)
    np.testing.assert_allclose(back, [1.0])


def test_poisson_gaussian_statistics():
    fw, rn = 2000.0, 5.0
    s = np.full(400_000, 0.3)
    out = sensor.add_noise(s, fw, rn, rng=1)
    # mean s, variance s / fw + (rn / fw)^2
    var = 0.3 / fw + (rn / fw) ** 2
    assert abs(out.mean() - 0.3) < 5 * np.sqrt(var / out.size)
    assert abs(out.var() / var - 1) < 0.02
    # same stream, same draws; different frame index, different draws
    a = sensor.add_noise(s[:1000], fw, rn, stream(0, "noise", 3))
    b = sensor.add_noise(s[:1000], fw, rn, stream(0, "noise", 3))
    c = sensor.add_noise(s[:1000], fw, rn, stream(0, "noise", 4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_clean_image_has_no_vignetting_or_noise():
    cam = preset("naneye")
    rad = np.full((cam.height, cam.width, 3), 0.2)
    clean = sensor.clean_image(rad, cam)
    assert (clean == clean[0, 0, 0]).all()
    assert clean[0, 0, 0] == round(0.2 ** (1 / 2.2) * 1023)


def test_sensor_over_clean_equals_vignetting_within_noise():
    """Linearised sensor image / linearised clean image = V, in block means, within the noise's standard error."""
    cam = preset("naneye")
    L = 0.5
    rad = np.full((cam.height, cam.width, 3), L)
    V = cam.vignetting_field()
    rgb = sensor.sensor_image(rad, cam, V, rng=stream(7, "noise", 0))
    clean = sensor.clean_image(rad, cam)
    lin_rgb = sensor.codes_to_linear(rgb, cam.bit_depth, cam.gain, cam.gamma)
    lin_clean = sensor.codes_to_linear(clean, cam.bit_depth, cam.gain, cam.gamma)
    ratio = lin_rgb / lin_clean
    b = 10  # 10 x 10 pixel blocks, 3 channels
    h, w = (cam.height // b) * b, (cam.width // b) * b
    rb = ratio[:h, :w].reshape(h // b, b, w // b, b, 3).mean((1, 3, 4))
    vb = V[:h, :w].reshape(h // b, b, w // b, b).mean((1, 3))
    # per-pixel noise: Poisson-Gaussian in s, plus 10-bit quantisation in y
    s = L * vb
    sd_s = np.sqrt(s / cam.full_well_e + (cam.read_noise_e / cam.full_well_e) ** 2)
    dsdy = cam.gamma * np.maximum(s, 1e-6) ** (1 - 1 / cam.gamma)
    sd_q = dsdy / 1023 / np.sqrt(12)
    sd_block = np.sqrt(sd_s ** 2 + sd_q ** 2) / L / np.sqrt(3 * b * b)
    # the clean image is quantised too: its relative error (at most half a code) is a common factor
    q_clean = cam.gamma * L ** (1 - 1 / cam.gamma) / 1023 / 2 / L
    assert (np.abs(rb - vb) < 5.0 * sd_block + q_clean * vb).all(), np.abs((rb - vb) / sd_block).max()
    rel = rb / vb - 1
    assert abs(rel.mean()) < q_clean + 5.0 * np.sqrt(np.mean(sd_block ** 2) / rel.size)


def test_noise_off_is_deterministic_and_vignetted():
    cam = dataclasses.replace(preset("voyager"), noise=False)
    rad = np.full((cam.height, cam.width, 3), 0.4)
    a = sensor.sensor_image(rad, cam, rng=1)
    b = sensor.sensor_image(rad, cam, rng=2)
    np.testing.assert_array_equal(a, b)
    V = cam.vignetting_field()
    expect = sensor.quantize(sensor.response(0.4 * V, cam.gain, cam.gamma), 10)
    np.testing.assert_array_equal(a[..., 0], expect)


def _reference_codes(rad, cam, V, rng):
    """The sensor model written out step by step (module docstring), one operation per line, float64."""
    s = (cam.exposure * V)[..., None] * rad.astype(np.float64)
    if cam.noise:
        rng = np.random.default_rng(rng)
        e = np.clip(s * cam.full_well_e, 0, 1e12)
        n = rng.poisson(e).astype(np.float64)  # draw order: all Poisson counts (C order), then all normals
        if cam.read_noise_e > 0:
            n = n + rng.normal(0.0, cam.read_noise_e, size=n.shape)
        s = n / cam.full_well_e
    y = np.clip(cam.gain * s, 0.0, 1.0) ** (1.0 / cam.gamma)
    top = (1 << cam.bit_depth) - 1
    return np.clip(np.rint(y * top), 0, top).astype(np.uint16)


def test_sensor_image_bytes_match_the_written_out_model():
    """The in-place fast path gives exactly the codes of the step-by-step model (same stream, same draws)."""
    rng = np.random.default_rng(11)
    for name, changes in (("naneye", {}), ("voyager", {"gain": 1.3}), ("naneye", {"read_noise_e": 0.0}),
                          ("naneye", {"noise": False})):
        cam = dataclasses.replace(preset(name), **changes).resized(64)
        V = cam.vignetting_field()
        rad = rng.uniform(-0.05, 1.2, (cam.height, cam.width, 3)).astype(np.float32)
        rad[0, :4] = np.array([0.0, 1e-9, 1.0, 5.0])[:, None]  # zero, tiny, saturating
        got = sensor.sensor_image(rad, cam, V, rng=stream(3, "noise", 2))
        np.testing.assert_array_equal(got, _reference_codes(rad, cam, V, stream(3, "noise", 2)))
        clean = sensor.clean_image(rad, cam)
        np.testing.assert_array_equal(clean, _reference_codes(rad, dataclasses.replace(cam, noise=False),
                                                              np.ones_like(V), None))
        noisy = sensor.add_noise(rad[..., 0].astype(np.float64), cam.full_well_e, cam.read_noise_e, rng=5)
        ref = np.random.default_rng(5)
        e = np.clip(rad[..., 0].astype(np.float64) * cam.full_well_e, 0, 1e12)
        want = ref.poisson(e).astype(np.float64)
        if cam.read_noise_e > 0:
            want += ref.normal(0.0, cam.read_noise_e, size=e.shape)
        np.testing.assert_array_equal(noisy, want / cam.full_well_e)
