"""Calibration renders: OpenCV finds the chessboard corners where cv2.projectPoints puts them; flat field = V."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from simgi import sensor
from simgi.calib import Board, sample_views, write_calibration
from simgi.camera import CameraModel, preset
from simgi.cli import main
from tests.tolerances import CALIB_CORNER_PX


def detect(path, pattern):
    im = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert im.dtype == np.uint16 and im.ndim == 3
    g = cv2.cvtColor((im >> 8).astype(np.uint8), cv2.COLOR_BGR2GRAY)
    ok, c = cv2.findChessboardCornersSB(g, pattern, flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
    return c.reshape(-1, 2) if ok else None


def corner_rms(found, truth):
    """RMS distance, allowing OpenCV's 180-degree ordering ambiguity of a symmetric corner grid."""
    return min(np.sqrt(((found - truth) ** 2).sum(1).mean()), np.sqrt(((found[::-1] - truth) ** 2).sum(1).mean()))


def _check_views(out, cam_name, variant):
    doc = json.loads((out / "board.json").read_text())
    cam = CameraModel.load(out / "camera.json")
    ref = preset(cam_name)
    np.testing.assert_allclose(cam.K_array, ref.K_array)
    np.testing.assert_allclose(cam.dist_array, ref.dist_array)
    pattern = tuple(doc["pattern"])
    b = Board(pattern[0], pattern[1], doc["square_mm"])
    for v in doc["views"]:
        # the stored pose reproduces the stored corners through OpenCV's own projection
        obj = b.corners().reshape(-1, 1, 3)
        proj, _ = cv2.projectPoints(obj, np.array(v["rvec"]), np.array(v["tvec"]), cam.K_array, cam.dist_array)
        np.testing.assert_allclose(proj.reshape(-1, 2), v["corners_px"], atol=1e-6)
        found = detect(out / v["image"], pattern)
        assert found is not None, v["image"]
        rms = corner_rms(found, np.array(v["corners_px"]))
        assert rms < CALIB_CORNER_PX, (v["image"], rms)
    return doc


@pytest.mark.parametrize("cam_name,views,spp", [("naneye", 5, 32), ("voyager", 3, 16), ("potensic", 3, 16)])
def test_chessboard_corners_match_projection(tmp_path, cam_name, views, spp, fast_variant):
    """The first views aim at the image corners, where the distortion is strongest."""
    doc = write_calibration(tmp_path, preset(cam_name), n_views=views, seed=1, spp=spp, variant=fast_variant,
                            quiet=True)
    _check_views(tmp_path, cam_name, fast_variant)
    assert doc["n_views"] == views and (tmp_path / "images" / f"{views - 1:06d}.png").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("cam_name", ["naneye", "voyager", "potensic"])
def test_chessboard_corners_many_views(tmp_path, cam_name, fast_variant):
    write_calibration(tmp_path, preset(cam_name), n_views=12, seed=2, spp=64, variant=fast_variant, quiet=True)
    _check_views(tmp_path, cam_name, fast_variant)


@pytest.mark.slow
def test_chessboard_corners_scalar(tmp_path):
    write_calibration(tmp_path, preset("naneye"), n_views=2, seed=3, spp=16, variant="scalar_rgb", quiet=True)
    _check_views(tmp_path, "naneye", "scalar_rgb")


@pytest.mark.parametrize("cam_name,reach", [("naneye", 0.55), ("voyager", 0.75), ("potensic", 0.75)])
def test_views_cover_the_image_corners(cam_name, reach):
    """The four corner views put inner corners far out towards each image corner (in units of the
    centre-to-corner distance; NanEye's corners are so stretched by the lens that a board cannot get closer)."""
    cam = preset(cam_name)
    b = Board()
    poses = sample_views(cam, b, 4, rng=0)
    cx, cy = cam.principal_point
    for T, (sx, sy) in zip(poses, [(-1, -1), (1, -1), (-1, 1), (1, 1)], strict=True):
        uv = cam.project(b.corners() @ T[:3, :3].T + T[:3, 3])
        in_quadrant = (np.sign(uv[:, 0] - cx) == sx) & (np.sign(uv[:, 1] - cy) == sy)
        r = np.hypot(uv[:, 0] - cx, uv[:, 1] - cy)[in_quadrant] / cam.norm_radius_px
        assert r.max() > reach, (sx, sy, r.max())


def test_flat_field_equals_vignetting(tmp_path, fast_variant):
    cam = preset("naneye")
    doc = write_calibration(tmp_path, cam, n_views=4, seed=0, flat=True, variant=fast_variant, quiet=True)
    assert (tmp_path / "flat.json").is_file()
    ims = [cv2.imread(str(tmp_path / v["image"]), cv2.IMREAD_UNCHANGED)[..., ::-1] for v in doc["views"]]
    lin = np.mean([sensor.codes_to_linear(sensor.png_to_codes(im, 10), 10, cam.gain, cam.gamma) for im in ims], 0)
    V = cam.vignetting_field()
    est = lin.mean(-1) / (cam.exposure * doc["L0"])
    # 4 views x 3 channels of Poisson-Gaussian noise; 8x8 blocks
    b = 5
    eb = est[:250, :250].reshape(50, b, 50, b).mean((1, 3))
    vb = V[:250, :250].reshape(50, b, 50, b).mean((1, 3))
    np.testing.assert_allclose(eb, vb, rtol=0.02)
    assert abs((eb / vb).mean() - 1) < 0.003


def test_same_seed_same_bytes_and_cli(tmp_path, capsys, fast_variant):
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        assert main(["calib", "--camera", "naneye", "-o", str(d), "--views", "2", "--spp", "8", "-q",
                     "--variant", fast_variant]) == 0
    for k in range(2):
        assert (a / "images" / f"{k:06d}.png").read_bytes() == (b / "images" / f"{k:06d}.png").read_bytes()
    assert (a / "board.json").read_text() == (b / "board.json").read_text()
    assert main(["calib", "--camera", "naneye", "-o", str(a), "--pattern", "9by6"]) == 2
    assert "--pattern" in capsys.readouterr().err
    assert main(["calib", "--camera", "nope", "-o", str(a)]) == 2
