"""Camera model: exact lens inversion, camera.json round trip, vignetting field, resizing."""

from __future__ import annotations

import numpy as np
import pytest

from simgi.camera import PRESETS, CameraModel, preset

#: Projecting the undistorted ray of a pixel centre must land back on it (px).
PIXEL_ROUNDTRIP_PX = 1e-9


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_pixel_rays_project_back_to_every_pixel_centre(name):
    cam = preset(name)
    rays = cam.pixel_rays()
    assert np.all(rays[..., 2] == 1.0)
    uv = cam.project(rays.reshape(-1, 3) * 17.0)  # any depth along the ray
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    assert np.abs(uv - np.stack([u.ravel(), v.ravel()], 1)).max() < PIXEL_ROUNDTRIP_PX


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_camera_json_round_trip(name, tmp_path):
    cam = preset(name)
    cam.save(tmp_path / "camera.json")
    assert CameraModel.load(tmp_path / "camera.json") == cam


def test_malformed_camera_json_is_a_user_error(tmp_path):
    p = tmp_path / "camera.json"
    p.write_text('{"width": 10, "height": 10, "K": [[1, 0, 0]], "dist": [0, 0, 0, 0, 0]}')
    with pytest.raises(ValueError, match="camera.json"):
        CameraModel.load(p)
    with pytest.raises(ValueError, match="unknown camera"):
        preset("gopro")


def test_vignetting_field_is_one_at_the_principal_point_and_the_model_at_the_far_corner():
    cam = preset("naneye")  # principal point at the image centre, so every corner is farthest
    V = cam.vignetting_field()
    a1, a2, a3 = cam.vignetting
    cx, cy = cam.principal_point
    assert V[int(cy), int(cx)] == pytest.approx(1.0, abs=1e-4)  # half a pixel from the principal point
    assert V[0, 0] == pytest.approx(1 + a1 + a2 + a3)
    assert np.all((V > 0) & (V <= 1))


def test_resized_camera_keeps_the_field_of_view():
    cam = preset("voyager")
    small = cam.resized(180)
    assert (small.width, small.height) == (180, 120)
    X = np.array([[3.0, -2.0, 20.0], [-9.0, 5.0, 12.0]])
    uv, uv_s = cam.project(X), small.project(X)
    c = np.array(cam.principal_point)
    c_s = np.array(small.principal_point)
    np.testing.assert_allclose((uv_s - c_s), (uv - c) * 180 / 720, rtol=1e-12)
