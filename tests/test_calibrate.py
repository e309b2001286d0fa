"""Calibration and undistortion: real chessboards against published figures, rendered boards against the
camera that rendered them (once ``simgi calib`` exists), undistortion against analytic images."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon.calibrate import (
    calibrate,
    corner_hull_mask,
    distortion_displacement,
    distortion_field_error,
    parse_pattern,
)
from recon.undistort import undistort_image, undistorted_camera, valid_mask
from simgi.camera import CameraModel, preset
from tests import tolerances as tol

REPO = Path(__file__).resolve().parents[1]


def _read(paths, flag=cv2.IMREAD_GRAYSCALE):
    return [cv2.imread(str(p), flag) for p in paths]


# ---- real data ---------------------------------------------------------------------------------------------
def test_opencv_chessboard_reproduces_opencv_regression(shared_data):
    """OpenCV's own procedure and tolerances (modules/python/test/test_calibration.py)."""
    paths = sorted((shared_data / "opencv_chessboard").glob("left*.jpg"))
    assert len(paths) == 13
    r = calibrate(_read(paths), (9, 6), 1.0, method="classic", names=[p.name for p in paths])
    K_ref = np.array([[532.80992189, 0, 342.4952186], [0, 532.93346422, 233.8879292], [0, 0, 1]])
    d_ref = np.array([-2.81325576e-01, 2.91130406e-02, 1.21234330e-03, -1.40825372e-04, 1.54865844e-01])
    print("opencv", r.rms_px, np.abs(r.K - K_ref).sum(), np.abs(r.dist - d_ref).sum())
    assert len(r.used) == 13 and not r.failed
    assert abs(r.rms_px - 0.196334638034) < tol.OPENCV_CALIB_RMS_ATOL
    assert np.abs(r.K - K_ref).sum() < tol.OPENCV_CALIB_K_L1
    assert np.abs(r.dist - d_ref).sum() < tol.OPENCV_CALIB_DIST_L1


def test_pillcam_cam1_against_published(shared_data):
    """Real capsule camera: mean reprojection error at most the published 0.44 px (MATLAB)."""
    folder = shared_data / "capsule_calibration" / "PillCam" / "Cam1"
    paths = sorted(folder.iterdir())
    pub = json.loads((shared_data / "capsule_calibration" / "intrinsics.json").read_text())["PillCam_Cam1"]
    pub = pub["pinhole"]
    r = calibrate(_read(paths), (8, 6), 2.0, names=[p.name for p in paths])
    print("pillcam 5-term", r.mean_error_px, r.rms_px, r.K.round(2).tolist(), r.dist.round(3), r.failed)
    assert r.failed == ("01781OutRGB.bmp",)  # a pen mark covers that board's corner
    assert r.mean_error_px <= tol.PILLCAM_MEAN_REPROJ_PX
    # the published model (k1, k2 only), unrefined SB corners (cornerSubPix does not help on these blurred
    # 256 px views: mean 0.49 px with it): intrinsics within 1 %, k1/k2 within 0.015 of the published
    r2 = calibrate(_read(paths), (8, 6), 2.0, method="sb", flags=cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
    Kp = np.array(pub["K_opencv_0based"])
    print("pillcam k1k2", r2.mean_error_px, r2.K.round(2).tolist(), r2.dist.round(3))
    assert r2.mean_error_px <= tol.PILLCAM_MEAN_REPROJ_PX + 0.01
    np.testing.assert_allclose([r2.K[0, 0], r2.K[1, 1], r2.K[0, 2], r2.K[1, 2]],
                               [Kp[0, 0], Kp[1, 1], Kp[0, 2], Kp[1, 2]], rtol=0.01)
    np.testing.assert_allclose(r2.dist[:2], pub["radial_k1_k2"], atol=0.015)


# ---- errors ------------------------------------------------------------------------------------------------
def test_parse_pattern():
    assert parse_pattern("9x6") == (9, 6)
    assert parse_pattern(" 8X6 ") == (8, 6)
    for bad in ["9", "9x", "axb", "1x6", "9x6x2"]:
        with pytest.raises(ValueError, match="--pattern"):
            parse_pattern(bad)


def test_no_board_lists_failed_views():
    blank = [np.full((120, 160), 128, np.uint8)] * 4
    with pytest.raises(ValueError, match=r"not found in: a, b, c, d"):
        calibrate(blank, (9, 6), 1.0, names=["a", "b", "c", "d"])
    with pytest.raises(ValueError, match="no calibration images"):
        calibrate([], (9, 6), 1.0)


def test_cli_errors(tmp_path, shared_data):
    run = [sys.executable, "-m", "recon.cli", "calibrate"]
    p = subprocess.run(run + [str(tmp_path / "nothing*.png"), "--pattern", "9x6", "--square", "1", "-o",
                              str(tmp_path / "c.json")], capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 2 and "no images" in p.stderr and "Traceback" not in p.stderr
    src = shared_data / "opencv_chessboard"
    p = subprocess.run(run + [str(src / "left01.jpg"), "--pattern", "nine", "--square", "1", "-o",
                              str(tmp_path / "c.json")], capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 2 and "--pattern" in p.stderr


def test_cli_writes_camera_json(tmp_path, shared_data):
    src = shared_data / "opencv_chessboard"
    out = tmp_path / "camera.json"
    p = subprocess.run([sys.executable, "-m", "recon.cli", "calibrate", str(src), "--pattern", "9x6",
                        "--square", "1", "--method", "classic", "-o", str(out), "-q"],
                       capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 0, p.stderr
    cam = CameraModel.load(out)
    assert (cam.width, cam.height) == (640, 480)
    assert cam.K[0][0] == pytest.approx(532.81, abs=1.0)
    d = json.loads(out.read_text())
    assert d["calibration"]["rms_px"] == pytest.approx(0.196, abs=0.01)
    assert d["vignetting"]["coeffs"] == [0.0, 0.0, 0.0] and d["response"]["gamma"] == 1.0


# ---- undistortion ------------------------------------------------------------------------------------------
def _pattern(x, y):
    """A smooth analytic pattern of undistorted normalised coordinates."""
    return 0.5 + 0.4 * np.sin(9 * x) * np.cos(7 * y)


@pytest.mark.parametrize("name", ["naneye", "potensic"])
@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_undistort_image_known_answer(name, alpha):
    cam = preset(name)
    rays = cam.pixel_rays()  # exact undistorted normalised coordinates of each distorted pixel
    distorted = _pattern(rays[..., 0], rays[..., 1]).astype(np.float32)
    out, K_new = undistort_image(distorted, cam.K_array, cam.dist_array, alpha)
    h, w = out.shape
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    expect = _pattern((u - K_new[0, 2]) / K_new[0, 0], (v - K_new[1, 2]) / K_new[1, 1])
    ok = valid_mask(cam.K_array, cam.dist_array, K_new, (cam.width, cam.height))
    ok = cv2.erode(ok.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)  # bilinear border
    err = np.abs(out - expect)[ok]
    assert np.percentile(err, 99) < 0.03 and err.mean() < 0.005, (err.mean(), err.max())
    if alpha == 0.0:
        assert ok.mean() > 0.97  # cropped: every pixel valid (up to the eroded border)
        assert valid_mask(cam.K_array, cam.dist_array, K_new, (cam.width, cam.height)).all()
    else:
        # full view: every distorted border pixel lands inside the output
        border = np.concatenate([rays[0], rays[-1], rays[:, 0], rays[:, -1]])
        pu = K_new[0, 0] * border[:, 0] + K_new[0, 2]
        pv = K_new[1, 1] * border[:, 1] + K_new[1, 2]
        assert pu.min() >= -1e-6 and pu.max() <= w - 1 + 1e-6 and pv.min() >= -1e-6 and pv.max() <= h - 1 + 1e-6
        assert min(pu.min(), pv.min()) < 0.5 or max(w - 1 - pu.max(), h - 1 - pv.max()) < 0.5  # tight


def test_undistorted_camera_alpha_range():
    cam = preset("voyager")
    K1 = undistorted_camera(cam.K_array, cam.dist_array, (cam.width, cam.height), 1.0)
    K0 = undistorted_camera(cam.K_array, cam.dist_array, (cam.width, cam.height), 0.0)
    assert K1[0, 0] < K0[0, 0]  # the full view needs a shorter focal length
    assert K1[1, 1] / K1[0, 0] == pytest.approx(cam.K[1][1] / cam.K[0][0])
    with pytest.raises(ValueError, match="alpha"):
        undistorted_camera(cam.K_array, cam.dist_array, (cam.width, cam.height), 1.5)


def test_distortion_field_metric():
    cam = preset("naneye")
    uv = np.array([[cam.K[0][2], cam.K[1][2]], [0.0, 0.0]])
    d = distortion_displacement(cam.K_array, cam.dist_array, uv)
    assert np.linalg.norm(d[0]) < 1e-9  # no displacement at the principal point
    # barrel distortion pulls the corner towards the centre: the undistorted corner lies further out
    assert d[1, 0] > 5 and d[1, 1] > 5
    mask = np.zeros((cam.height, cam.width), bool)
    mask[50:200, 50:200] = True
    assert distortion_field_error(cam.K_array, cam.dist_array, cam.K_array, cam.dist_array, mask).max() < 1e-9
    hull = corner_hull_mask([np.array([[10, 10], [100, 10], [100, 50], [10, 50]], np.float32)], (cam.width,
                                                                                                   cam.height))
    assert hull.sum() == 91 * 41


# ---- rendered chessboards (simgi calib) --------------------------------------------------------------------
def _simgi_calib_available() -> bool:
    try:
        import importlib

        importlib.import_module("simgi.commands.calib")
        return True
    except ImportError:
        return False


@pytest.mark.parametrize("name", ["naneye", pytest.param("potensic", marks=pytest.mark.slow),
                                  pytest.param("voyager", marks=pytest.mark.slow)])
def test_calibration_recovers_rendered_camera(tmp_path, name):
    if not _simgi_calib_available():
        pytest.skip("simgi calib (rendered chessboards) does not exist yet: simgi/commands/calib.py missing")
    out = tmp_path / name
    p = subprocess.run([sys.executable, "-m", "simgi.cli", "calib", "--camera", name, "-o", str(out)],
                       capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 0, p.stderr
    true = CameraModel.load(out / "camera.json")
    board = json.loads((out / "board.json").read_text())
    pattern = tuple(board["pattern"]) if not isinstance(board["pattern"], str) else parse_pattern(board["pattern"])
    paths = sorted((out / "images").glob("*.png"))
    r = calibrate(_read(paths, cv2.IMREAD_UNCHANGED), pattern, float(board["square_mm"]))
    Kt = true.K_array
    for (i, j) in [(0, 0), (1, 1), (0, 2), (1, 2)]:
        assert r.K[i, j] == pytest.approx(Kt[i, j], rel=tol.CALIB_INTRINSICS_RTOL), (i, j, r.K, Kt)
    hull = corner_hull_mask(r.image_points, r.image_size)
    field = distortion_field_error(r.K, r.dist, Kt, true.dist_array, hull)
    print(name, "rms", r.rms_px, "field max", field.max())
    assert field.max() <= tol.CALIB_DISTORTION_FIELD_PX
    assert r.rms_px <= tol.CALIB_RMS_PX
    # the command on simgi calib's folder (pattern and square from board.json) writes the same camera
    from recon.cli import main as recon_main

    assert recon_main(["calibrate", str(out), "-o", str(tmp_path / "est.json"), "-q"]) == 0
    est = CameraModel.load(tmp_path / "est.json")
    np.testing.assert_allclose(est.K_array, r.K, rtol=1e-9)
    assert (est.width, est.height) == (true.width, true.height)
    shutil.rmtree(out, ignore_errors=True)


def test_mirocam_poorly_constrained_views_are_flagged(shared_data):
    """MiroCam's 10 published views barely constrain the focal length: the 5-term model trades fx against
    k3/tangential terms. The std estimate must say so (the CLI warns), and the published two-coefficient
    model recovers the published fx."""
    folder = shared_data / "capsule_calibration" / "MiroCam"
    paths = sorted(folder.iterdir())
    pub = json.loads((shared_data / "capsule_calibration" / "intrinsics.json").read_text())["MiroCam"]["pinhole"]
    full = calibrate(_read(paths), (7, 6), 2.0)
    print("mirocam full", full.K[0, 0], full.intrinsics_std, full.mean_error_px)
    assert full.intrinsics_std[0] > 0.02 * full.K[0, 0]
    assert abs(full.K[0, 0] - pub["fx"]) < 3 * full.intrinsics_std[0]
    r2 = calibrate(_read(paths), (7, 6), 2.0, method="sb", flags=cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3)
    print("mirocam k1k2", r2.K[0, 0], r2.K[1, 1], r2.K[0, 2], r2.K[1, 2], r2.dist[:2], r2.mean_error_px)
    assert r2.mean_error_px <= pub["mean_reprojection_error_px"]
    assert r2.K[0, 0] == pytest.approx(pub["fx"], rel=0.01) and r2.K[1, 1] == pytest.approx(pub["fy"], rel=0.01)
    pillcam = calibrate(_read(sorted((shared_data / "capsule_calibration" / "PillCam" / "Cam1").iterdir())),
                        (8, 6), 2.0)
    assert pillcam.intrinsics_std[0] < 0.02 * pillcam.K[0, 0]


def test_cli_finds_board_json_one_folder_up(tmp_path, shared_data):
    """simgi calib's layout (cal/board.json beside cal/images/): ``recon calibrate cal/images`` and
    ``cal/images/*.jpg`` take pattern and square from cal/board.json, like ``recon calibrate cal``."""
    from recon.cli import main as recon_main

    src = sorted((shared_data / "opencv_chessboard").glob("left*.jpg"))
    if not src:
        pytest.skip("opencv chessboard images not available")
    cal = tmp_path / "cal"
    (cal / "images").mkdir(parents=True)
    for p in src:
        shutil.copy(p, cal / "images" / p.name)
    (cal / "board.json").write_text(json.dumps({"kind": "chessboard", "pattern": [9, 6], "square_mm": 2.5}))
    cams = {}
    for name, spec in (("dir", cal), ("images", cal / "images"), ("glob", cal / "images" / "left*.jpg")):
        out = tmp_path / f"{name}.json"
        assert recon_main(["calibrate", str(spec), "--method", "classic", "-o", str(out), "-q"]) == 0, name
        d = json.loads(out.read_text())
        assert d["calibration"]["pattern"] == "9x6" and d["calibration"]["square_mm"] == 2.5, name
        cams[name] = CameraModel.load(out).K_array
    np.testing.assert_allclose(cams["images"], cams["dir"], rtol=1e-12)
    np.testing.assert_allclose(cams["glob"], cams["dir"], rtol=1e-12)
    assert cams["dir"][0, 0] == pytest.approx(532.81, abs=1.0)
    (cal / "board.json").unlink()
    assert recon_main(["calibrate", str(cal / "images"), "-o", str(tmp_path / "x.json"), "-q"]) == 2
