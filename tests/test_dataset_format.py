"""Known-answer tests of the dataset format v1 encodings (simgi.dataset.format)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from simgi.dataset import format as fmt
from tests.tolerances import POSE_ROUNDTRIP


def test_depth_png_stores_round_z_times_100_and_zero_for_no_surface():
    z = np.array([[0.0, 12.346, 12.3449], [np.nan, -3.0, 655.35], [0.001, 100.0, 0.004999]])
    png = fmt.encode_depth(z)
    assert png.dtype == np.uint16
    np.testing.assert_array_equal(png, [[0, 1235, 1234], [0, 0, 65535], [1, 10000, 1]])
    back = fmt.decode_depth(fmt.png_decode(fmt.png_bytes(png)))
    assert back.dtype == np.float32
    np.testing.assert_allclose(back[0, 1], 12.35, atol=1e-5)
    assert back[1, 0] == 0 and back[1, 1] == 0


def test_depth_roundtrip_error_is_half_a_count():
    z = np.random.default_rng(1).uniform(0.5, 600.0, (50, 40))
    back = fmt.decode_depth(fmt.png_decode(fmt.png_bytes(fmt.encode_depth(z))))
    assert np.max(np.abs(back - z)) <= fmt.DEPTH_SCALE_MM / 2 + 1e-4  # float32 at 600 mm: 3e-5


def test_depth_beyond_the_format_limit_is_refused_not_clipped():
    with pytest.raises(ValueError, match="655.35"):
        fmt.encode_depth(np.array([[700.0]]))


def test_normals_file_holds_x_y_z_in_r_g_b():
    n = np.zeros((1, 3, 3))
    n[0, 0] = [1, 0, 0]
    n[0, 1] = [0, 0, -1]
    data = fmt.png_bytes(fmt.encode_normals(n))
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    r, g, b = bgr[..., 2], bgr[..., 1], bgr[..., 0]
    assert (r[0, 0], g[0, 0], b[0, 0]) == (65535, 32768, 32768)  # round(2 * 32767.5), round(32767.5)
    assert (r[0, 1], g[0, 1], b[0, 1]) == (32768, 32768, 0)
    assert (r[0, 2], g[0, 2], b[0, 2]) == (0, 0, 0)  # no surface
    back = fmt.decode_normals(bgr)
    np.testing.assert_allclose(back[0, :2], n[0, :2], atol=3e-5)
    np.testing.assert_array_equal(back[0, 2], 0)


def test_normals_roundtrip_angle_error_is_tiny():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(30, 30, 3))
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    back = fmt.decode_normals(fmt.png_decode(fmt.png_bytes(fmt.encode_normals(n))))
    b64 = back.astype(np.float64)
    ang = np.arctan2(np.linalg.norm(np.cross(b64, n), axis=2), np.sum(b64 * n, axis=2))
    assert np.degrees(ang).max() < 0.005  # 16-bit quantisation: about 0.002 deg
    np.testing.assert_allclose(np.linalg.norm(back, axis=2), 1, atol=1e-6)


def test_rgb_png_is_code_shifted_by_six_and_roundtrips_exactly():
    codes = np.random.default_rng(3).integers(0, 1024, (8, 9, 3)).astype(np.uint16)
    codes[0, 0] = [1023, 1, 0]
    data = fmt.png_bytes(fmt.encode_rgb(codes, 10))
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert bgr.dtype == np.uint16
    assert tuple(bgr[0, 0]) == (0, 64, 1023 << 6)  # B, G, R
    np.testing.assert_array_equal(fmt.decode_rgb(bgr, 10), codes)
    with pytest.raises(ValueError, match="outside"):
        fmt.encode_rgb(np.full((2, 2, 3), 1024), 10)


def test_png_encoding_is_deterministic_and_header_is_read_without_decoding():
    img = fmt.encode_unit(np.random.default_rng(4).random((7, 11)))
    a, b = fmt.png_bytes(img), fmt.png_bytes(img.copy())
    assert a == b
    assert fmt.png_header(a) == (11, 7, 16, 0)
    assert fmt.png_header(fmt.png_bytes(fmt.encode_mask(np.ones((3, 5), bool)))) == (5, 3, 8, 0)
    assert fmt.png_header(b"not a png at all, definitely not one") is None
    with pytest.raises(ValueError, match="x.png"):
        fmt.png_decode(a[:40] + b"\0" * 10, "x.png")


def test_mask_and_unit_encodings():
    m = np.array([[True, False]])
    np.testing.assert_array_equal(fmt.encode_mask(m), [[255, 0]])
    np.testing.assert_array_equal(fmt.decode_mask(fmt.encode_mask(m)), m)
    x = np.array([[0.0, 0.5, 1.0]])
    np.testing.assert_array_equal(fmt.encode_unit(x), [[0, 32768, 65535]])
    np.testing.assert_allclose(fmt.decode_unit(fmt.encode_unit(x)), x, atol=1 / 65535)


def test_poses_text_roundtrips_poses_exactly():
    from simgi.poses import parse_tum, quaternion_to_matrix

    rng = np.random.default_rng(6)
    poses = np.tile(np.eye(4), (20, 1, 1))
    for T in poses:
        q = rng.normal(size=4)
        T[:3, :3] = quaternion_to_matrix(q / np.linalg.norm(q))
        T[:3, 3] = rng.normal(0, 100, 3)
    times = np.arange(20) / 44.0
    text = fmt.poses_text(times, poses)
    lines = text.splitlines()
    assert lines[0].startswith("#") and len(lines) == 21 and len(lines[1].split()) == 8
    t2, p2 = parse_tum(text)
    np.testing.assert_array_equal(t2, times)
    np.testing.assert_allclose(p2, poses, atol=POSE_ROUNDTRIP)


def test_ply_roundtrip_is_exact_float64():
    rng = np.random.default_rng(7)
    v = rng.normal(0, 50, (30, 3))
    f = rng.integers(0, 30, (40, 3))
    mesh = fmt.ply_decode(fmt.ply_bytes(v, f))
    np.testing.assert_array_equal(mesh.vertices, v)
    np.testing.assert_array_equal(mesh.faces, f)
    assert fmt.ply_bytes(v, f) == fmt.ply_bytes(v.copy(), f.copy())


def test_manifest_validation_names_version_and_missing_keys():
    assert fmt.validate_manifest({"format_version": 2}) == [
        "manifest.json: format_version is 2; this simgi reads format_version 1"]
    problems = fmt.validate_manifest({"format_version": 1})
    assert any("missing key 'frames'" in p for p in problems)
    assert fmt.validate_manifest([1, 2])[0].startswith("manifest.json: expected a JSON object")
