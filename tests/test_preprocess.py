"""The preprocessing chain and ``recon preprocess``: invariants, known answers, outputs and scores."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from recon import preprocess as pp
from recon.cli import main as recon_main
from recon.specular import mask_scores
from recon.undistort import undistorted_camera
from recon.vignetting import relative_rms
from simgi.camera import CameraModel, preset
from tests import tolerances as tol
from tests.test_specular import synthetic_frame

REPO = Path(__file__).resolve().parents[1]
OFF = pp.PreprocessParams(undistort=False, specular=False, vignetting=False, unsharp=False)


def _vignetted(name="naneye", seed=5):
    cam = preset(name)
    shape = (cam.height, cam.width)
    disp, gt, diffuse = synthetic_frame(shape, rng=seed, shading=np.full(shape, 0.8, np.float32), noise=0.0)
    V = cam.vignetting_field().astype(np.float32)
    lin = (disp.astype(np.float32) ** 2.2) * V[..., None]
    return cam, (lin ** (1 / 2.2)).astype(np.float32), gt, diffuse, V


def test_all_steps_off_is_identity():
    cam, img, *_ = _vignetted()
    r = pp.preprocess_frame(img, cam.K_array, cam.dist_array, 2.2, OFF)
    np.testing.assert_allclose(r.frame, img, atol=2e-6)
    np.testing.assert_array_equal(r.K, cam.K_array)
    assert not r.specular_mask.any()


def test_vignetting_and_specular_steps_recover_diffuse_signal():
    cam, img, gt, diffuse, V = _vignetted()
    p = pp.PreprocessParams(undistort=False, unsharp=False, channel_order="bgr")
    r = pp.preprocess_frame(img, cam.K_array, cam.dist_array, 2.2, p, field=V)
    s = mask_scores(r.specular_mask, gt)
    assert s["f1"] >= tol.SPECULAR_F1_MIN, s
    lin = r.frame.astype(np.float64) ** 2.2
    # outside highlights: V removed exactly (up to the 10-bit quantisation of the synthetic frame)
    far = ~cv2.dilate(gt.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    rel = np.abs(lin[far] / np.maximum(diffuse[far], 1e-6) - 1)
    assert np.median(rel) < 0.01
    # under highlights: inpainted close to the diffuse signal
    inside = np.sqrt(np.mean((lin[gt] - diffuse[gt]) ** 2)) / diffuse[gt].mean()
    assert inside < tol.INPAINT_REL_RMS_MAX


def test_estimated_field_close_to_true_field():
    cam, img, gt, _, V = _vignetted()
    est = pp.estimate_vignetting([img], cam.K_array, 2.2, params=pp.PreprocessParams(channel_order="bgr"))
    assert relative_rms(est.field, V) <= tol.VIGNETTING_REL_RMS_MAX


def test_undistort_step_geometry():
    cam, img, *_ = _vignetted("voyager")
    p = pp.PreprocessParams(specular=False, vignetting=False, unsharp=False, alpha=0.0)
    r = pp.preprocess_frame(img, cam.K_array, cam.dist_array, 2.2, p)
    np.testing.assert_allclose(r.K, undistorted_camera(cam.K_array, cam.dist_array, (cam.width, cam.height), 0.0))
    assert r.frame.shape == img.shape
    assert (r.frame.max(-1) > 0).mean() > 0.99  # cropped: no black border


# ---- the command on a dataset ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def naneye_ds(tmp_path_factory) -> Path:
    """A 4-frame NanEye dataset of the exact analytic plane scene (simgi.dataset.analytic, no Mitsuba)."""
    from simgi.config import load_scene
    from simgi.dataset import analytic, render_dataset

    out = tmp_path_factory.mktemp("pp") / "plane"
    cfg = load_scene(None, ["seed=7", "name='plane'"])
    sf, rf = analytic.factories(camera=preset("naneye"))
    render_dataset(cfg, out, frames=4, sequence_factory=sf, renderer_factory=rf, quiet=True)
    return out


def test_preprocess_command_outputs(naneye_ds, tmp_path):
    out = tmp_path / "out"
    assert recon_main(["preprocess", str(naneye_ds), "-o", str(out), "-q"]) == 0
    frames = sorted((out / "frames").glob("*.png"))
    masks = sorted((out / "specular").glob("*.png"))
    assert [f.name for f in frames] == [f"{i:06d}.png" for i in range(4)] == [m.name for m in masks]
    f0 = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
    assert f0.dtype == np.uint8 and f0.shape == (250, 250, 3)
    m0 = cv2.imread(str(masks[0]), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(m0)) <= {0, 255}
    valid = cv2.imread(str(out / "valid.png"), cv2.IMREAD_UNCHANGED) > 0
    assert 0.8 < valid.mean() < 1.0 and not valid[0, 0] and valid[125, 125]  # full view: black corners
    v = cv2.imread(str(out / "vignetting.png"), cv2.IMREAD_UNCHANGED)
    assert v.dtype == np.uint16 and v.max() == 65535
    cam_in = CameraModel.load(naneye_ds / "camera.json")
    cam = CameraModel.load(out / "camera.json")
    assert cam.dist == (0.0,) * 5 and cam.vignetting == (0.0, 0.0, 0.0) and cam.gamma == cam_in.gamma
    np.testing.assert_allclose(cam.K_array, undistorted_camera(cam_in.K_array, cam_in.dist_array, (250, 250), 1.0))
    m = json.loads((out / "metrics.json").read_text())
    agg = m["specular"]["aggregate"]
    print("analytic naneye: specular", {d: round(agg[d]["f1"], 3) for d in agg}, "RGS rel RMS",
          m["vignetting"]["rel_rms"])
    # the checkerboard's bright squares are enclosed by strong albedo edges: the paper's detector (gradient
    # map + hole filling + eq. 2) fills some of them (measured F1 0.57); Arnold's colour/contrast test does not
    assert agg["arnold"]["f1"] >= tol.SPECULAR_F1_MIN and agg["turan"]["f1"] >= 0.5
    assert np.isfinite(m["vignetting"]["rel_rms"])
    assert set(m["timing_s_per_frame"]) >= {"specular_detect", "vignetting", "undistort", "unsharp"}


def test_preprocess_switches_off(naneye_ds, tmp_path):
    import simgi.dataset as sds

    out = tmp_path / "off"
    assert recon_main(["preprocess", str(naneye_ds), "-o", str(out), "-q", "--no-undistort", "--no-specular",
                       "--no-vignetting", "--no-unsharp", "--frames", "2"]) == 0
    ds = sds.open(naneye_ds)
    got = cv2.imread(str(out / "frames" / "000001.png"))[..., ::-1]
    np.testing.assert_array_equal(got, pp.to_uint8(ds[1].image))
    assert len(list((out / "frames").glob("*.png"))) == 2
    assert not cv2.imread(str(out / "specular" / "000000.png"), cv2.IMREAD_UNCHANGED).any()
    assert CameraModel.load(out / "camera.json").dist == CameraModel.load(naneye_ds / "camera.json").dist


def test_preprocess_flat_field_rendered(naneye_ds, tmp_path):
    """Flat-field correction from a rendered white target (simgi calib --flat) against the true field."""
    try:
        import simgi.commands.calib  # noqa: F401
    except ImportError:
        pytest.skip("simgi calib not available")
    flat = tmp_path / "flat"
    p = subprocess.run([sys.executable, "-m", "simgi.cli", "calib", "--camera", "naneye", "--flat", "--views", "2",
                        "-o", str(flat), "-q"], capture_output=True, text=True, cwd=REPO)
    if p.returncode != 0:
        pytest.skip(f"simgi calib --flat failed here: {p.stderr[-300:]}")
    out = tmp_path / "ff"
    assert recon_main(["preprocess", str(naneye_ds), "-o", str(out), "-q", "--flat-field", str(flat)]) == 0
    m = json.loads((out / "metrics.json").read_text())["vignetting"]
    print("flat field rel RMS", m["rel_rms"], "uncorrected", m["rel_rms_no_correction"])
    assert m["method"] == "flat_field" and m["rel_rms"] <= tol.VIGNETTING_REL_RMS_MAX
    assert m["flat_field"]["rel_rms"] == m["rel_rms"] and np.isfinite(m["rgs"]["rel_rms"])


def test_preprocess_user_errors(tmp_path):
    p = subprocess.run([sys.executable, "-m", "recon.cli", "preprocess", str(tmp_path / "nope"), "-o",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=REPO)
    assert p.returncode == 2 and "Traceback" not in p.stderr and "nope" in p.stderr


@pytest.mark.parametrize("detector", ["ratio", "turan"])
def test_downsampled_detection_keeps_the_highlights(detector):
    """detect_max_side: the mask from the half-resolution frame finds the synthetic highlights (F1 against the
    truth) and agrees with the full-resolution mask; None (default) is the full-resolution detector itself."""
    cam, img, gt, _, V = _vignetted("voyager")
    base = pp.PreprocessParams(undistort=False, unsharp=False, vignetting=False, channel_order="bgr",
                               detector=detector)
    full = pp.preprocess_frame(img, cam.K_array, cam.dist_array, 2.2, base).specular_mask
    half = pp.preprocess_frame(img, cam.K_array, cam.dist_array, 2.2,
                               pp.PreprocessParams(**{**base.__dict__, "detect_max_side": 360})).specular_mask
    assert half.shape == full.shape
    assert mask_scores(half, gt)["f1"] >= tol.SPECULAR_F1_MIN
    assert mask_scores(half, full)["f1"] >= 0.8
    same = pp.preprocess_frame(img, cam.K_array, cam.dist_array, 2.2,
                               pp.PreprocessParams(**{**base.__dict__, "detect_max_side": 720})).specular_mask
    np.testing.assert_array_equal(same, full)  # 720 px already fits: factor 1, the same detector
    assert pp._detect_factor(1280, 720, 720) == 2 and pp._detect_factor(1280, 720, 600) == 3
    assert pp._detect_factor(250, 250, None) == 1
    with pytest.raises(ValueError, match="detect_max_side"):
        pp.preprocess_frame(img, cam.K_array, cam.dist_array, 2.2,
                            pp.PreprocessParams(**{**base.__dict__, "detect_max_side": 4}))


def _chessboard_png(path: Path, shape=(250, 250), square=25) -> None:
    v, u = np.mgrid[0:shape[0], 0:shape[1]]
    board = (((u // square) + (v // square)) % 2).astype(np.float64)
    img = np.rint((0.1 + 0.8 * board) * 65535).astype(np.uint16)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.repeat(img[..., None], 3, axis=2))


def test_flat_field_structure_tells_a_flat_field_from_a_chessboard():
    from recon.vignetting import FLAT_FIELD_STRUCTURE_MAX, flat_field_structure

    field = preset("naneye").vignetting_field()  # the strongest preset vignetting, (250, 250)
    v, u = np.mgrid[0:field.shape[0], 0:field.shape[1]]
    noisy = field * (1 + 0.02 * np.random.default_rng(0).standard_normal(field.shape))
    assert flat_field_structure(noisy) < 0.05 < FLAT_FIELD_STRUCTURE_MAX  # noise level only
    board = (((u // 25) + (v // 25)) % 2) * 0.8 + 0.1
    assert flat_field_structure(board * field) > 5 * FLAT_FIELD_STRUCTURE_MAX


def test_preprocess_refuses_a_chessboard_as_flat_field(naneye_ds, tmp_path, capsys):
    """``--flat-field`` given simgi calib's chessboard folder (board.json), its images/ folder, or a single
    chessboard image: refused with exit 2 and a message saying what a flat field is, never used."""
    cal = tmp_path / "cal"
    _chessboard_png(cal / "images" / "000000.png")
    (cal / "board.json").write_text(json.dumps({"kind": "chessboard", "pattern": [9, 6], "square_mm": 1.5}))
    for spec in (cal, cal / "images"):
        assert recon_main(["preprocess", str(naneye_ds), "-o", str(tmp_path / "o1"), "-q",
                           "--flat-field", str(spec)]) == 2
        err = capsys.readouterr().err
        assert "chessboard calibration set" in err and "simgi calib" in err and "--flat" in err, err
        assert "Traceback" not in err
    loose = tmp_path / "loose" / "board.png"
    _chessboard_png(loose)
    for spec in (loose, loose.parent):
        assert recon_main(["preprocess", str(naneye_ds), "-o", str(tmp_path / "o2"), "-q",
                           "--flat-field", str(spec)]) == 2
        err = capsys.readouterr().err
        assert "not a flat field" in err and "white target" in err, err
    assert not (tmp_path / "o1" / "metrics.json").exists() and not (tmp_path / "o2" / "metrics.json").exists()
