"""Exporters: parse the exported files back (independent parsers) and compare with the dataset to 1e-9."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import simgi.dataset
from simgi.cli import main
from simgi.config import load_scene
from simgi.dataset import analytic, render_dataset
from simgi.dataset.export import export
from tests.tolerances import POSE_ROUNDTRIP


def _quat_wxyz_to_R(qw, qx, qy, qz) -> np.ndarray:
    """Hamilton quaternion -> rotation (written out here, independent of simgi.poses)."""
    n = np.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@pytest.fixture(scope="module")
def ds_root(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("exp") / "plane"
    cfg = load_scene(None, ["seed=5"])
    sf, rf = analytic.factories()
    render_dataset(cfg, out, frames=5, quiet=True, sequence_factory=sf, renderer_factory=rf)
    return out


@pytest.fixture(scope="module")
def ds(ds_root):
    return simgi.dataset.open(ds_root)


def _data_lines(path: Path) -> list[list[str]]:
    return [ln.split() for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("#")]


def test_colmap_roundtrip(ds_root, ds, tmp_path):
    out = tmp_path / "colmap"
    assert main(["export", str(ds_root), "--to", "colmap", "-o", str(out), "--quiet"]) == 0
    (cam,) = _data_lines(out / "cameras.txt")
    assert cam[:4] == ["1", "OPENCV", str(ds.width), str(ds.height)]
    fx, fy, cx, cy, k1, k2, p1, p2 = map(float, cam[4:])
    K = np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]])  # COLMAP pixel centres at +0.5
    np.testing.assert_allclose(K, ds.K, atol=1e-9, rtol=0)
    np.testing.assert_allclose([k1, k2, p1, p2], ds.dist[:4], atol=1e-12, rtol=0)
    assert ds.dist[4] == 0
    lines = (out / "images.txt").read_text().splitlines()
    data = [ln for ln in lines if not ln.startswith("#")]
    assert len(data) == 2 * len(ds) and all(d == "" for d in data[1::2])  # empty POINTS2D lines
    for k, (line, f) in enumerate(zip(data[0::2], ds, strict=True), 1):
        p = line.split()
        assert int(p[0]) == k and p[8] == "1" and p[9] == f"rgb/{f.index:06d}.png"
        assert (ds_root / p[9]).is_file()
        R_cw = _quat_wxyz_to_R(*map(float, p[1:5]))
        t_cw = np.array(p[5:8], float)
        T_wc = np.eye(4)
        T_wc[:3, :3] = R_cw.T
        T_wc[:3, 3] = -R_cw.T @ t_cw
        np.testing.assert_allclose(T_wc, f.pose, atol=POSE_ROUNDTRIP, rtol=0)
        # the exported extrinsics project a world point where the dataset's pose does
        X = f.pose[:3, :3] @ [1.0, 2.0, 20.0] + f.pose[:3, 3]
        np.testing.assert_allclose(R_cw @ X + t_cw, [1.0, 2.0, 20.0], atol=1e-9)
    assert _data_lines(out / "points3D.txt") == []


def test_nerfstudio_roundtrip(ds_root, ds, tmp_path):
    out = tmp_path / "ns"
    assert main(["export", str(ds_root), "--to", "nerfstudio", "-o", str(out), "--quiet"]) == 0
    meta = json.loads((out / "transforms.json").read_text())
    assert meta["camera_model"] == "OPENCV" and (meta["w"], meta["h"]) == (ds.width, ds.height)
    K = np.array([[meta["fl_x"], 0, meta["cx"] - 0.5], [0, meta["fl_y"], meta["cy"] - 0.5], [0, 0, 1]])
    np.testing.assert_allclose(K, ds.K, atol=1e-9, rtol=0)
    np.testing.assert_allclose([meta[k] for k in ("k1", "k2", "p1", "p2", "k3")], ds.dist, atol=1e-12, rtol=0)
    assert len(meta["frames"]) == len(ds)
    for fr, f in zip(meta["frames"], ds, strict=True):
        assert (out / fr["file_path"]).resolve() == (ds_root / f"rgb/{f.index:06d}.png").resolve()
        assert (out / fr["depth_file_path"]).is_file()
        T = np.array(fr["transform_matrix"])
        # OpenGL camera: looks down -z, y up. The OpenCV camera's +z (forward) is the GL camera's -z.
        np.testing.assert_allclose(T[:3, 2], -f.pose[:3, 2], atol=1e-12)
        np.testing.assert_allclose(T[:3, 1], -f.pose[:3, 1], atol=1e-12)
        np.testing.assert_allclose(T[:3, 0], f.pose[:3, 0], atol=1e-12)
        np.testing.assert_allclose(T @ np.diag([1.0, -1, -1, 1]), f.pose, atol=POSE_ROUNDTRIP, rtol=0)


def test_tum_roundtrip(ds_root, ds, tmp_path):
    out = tmp_path / "tum"
    assert main(["export", str(ds_root), "--to", "tum", "-o", str(out), "--quiet"]) == 0
    rgb, depth, assoc = (_data_lines(out / n) for n in ("rgb.txt", "depth.txt", "associations.txt"))
    assert len(rgb) == len(depth) == len(assoc) == len(ds)
    for f, r, d, a in zip(ds, rgb, depth, assoc, strict=True):
        assert float(r[0]) == f.time and float(d[0]) == f.time and a == r + d
        assert (out / r[1]).resolve() == (ds_root / f"rgb/{f.index:06d}.png").resolve()
        assert (out / d[1]).resolve() == (ds_root / f"depth/{f.index:06d}.png").resolve()
    assert (out / "groundtruth.txt").read_bytes() == (ds_root / "poses.txt").read_bytes()
    for f, row in zip(ds, _data_lines(out / "groundtruth.txt"), strict=True):
        t, tx, ty, tz, qx, qy, qz, qw = map(float, row)
        assert t == f.time
        np.testing.assert_allclose(_quat_wxyz_to_R(qw, qx, qy, qz), f.pose[:3, :3], atol=POSE_ROUNDTRIP)
        np.testing.assert_allclose([tx, ty, tz], f.pose[:3, 3], atol=POSE_ROUNDTRIP, rtol=0)


def test_full_opencv_when_k3_is_set(tmp_path):
    import dataclasses

    cam = dataclasses.replace(analytic.small_camera(), dist=(-0.2, 0.05, 1e-4, 2e-4, 0.01))
    sf, rf = analytic.factories(cam)
    root = tmp_path / "k3"
    render_dataset(load_scene(None), root, frames=2, quiet=True, sequence_factory=sf, renderer_factory=rf)
    out = tmp_path / "colmap"
    export(root, "colmap", out)
    (cam_line,) = _data_lines(out / "cameras.txt")
    assert cam_line[1] == "FULL_OPENCV" and len(cam_line) == 4 + 12
    np.testing.assert_allclose(np.array(cam_line[8:13], float), cam.dist_array, atol=1e-15)


def test_export_refuses_bad_targets(ds_root, tmp_path, capsys):
    with pytest.raises(ValueError, match="must not be inside the dataset"):
        export(ds_root, "tum", ds_root / "tum")
    with pytest.raises(ValueError, match="unknown export format 'ply'"):
        export(ds_root, "ply")
    assert main(["export", str(tmp_path / "missing"), "--to", "tum"]) == 2
    assert "dataset folder not found" in capsys.readouterr().err


def test_default_export_folder_is_beside_the_dataset(ds_root):
    files = export(ds_root, "nerfstudio")
    assert files == [ds_root.parent / "plane_nerfstudio" / "transforms.json"]
    assert simgi.dataset.verify(ds_root) == []


def test_tum_benchmark_units_roundtrip(ds_root, ds, tmp_path, capsys):
    """``--tum-benchmark``: metres in groundtruth.txt, depth PNGs of 5000 counts per metre, 8-bit RGB, read back
    as the TUM tools read them (depth_m = png / 5000) and compared with the dataset."""
    out = tmp_path / "tumb"
    assert main(["export", str(ds_root), "--to", "tum", "--tum-benchmark", "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert "metres" in said and "5000" in said and str(out / "rgb.txt") in said
    rgb, depth, assoc = (_data_lines(out / n) for n in ("rgb.txt", "depth.txt", "associations.txt"))
    assert len(rgb) == len(depth) == len(assoc) == len(ds)
    top = 2 ** ds.bit_depth - 1
    for f, r, d, a in zip(ds, rgb, depth, assoc, strict=True):
        assert float(r[0]) == f.time and a == r + d
        assert (out / r[1]).parent == out / "rgb" and (out / d[1]).parent == out / "depth"
        im = cv2.imread(str(out / r[1]), cv2.IMREAD_UNCHANGED)
        assert im.dtype == np.uint8 and im.shape == (ds.height, ds.width, 3)
        np.testing.assert_allclose(im[..., ::-1] / 255.0, f.rgb_codes / top, atol=0.5 / 255 + 1e-12)
        dm = cv2.imread(str(out / d[1]), cv2.IMREAD_UNCHANGED)
        assert dm.dtype == np.uint16
        z_m = dm.astype(np.float64) / 5000.0
        np.testing.assert_array_equal(dm == 0, f.depth == 0)
        np.testing.assert_allclose(z_m[f.depth > 0], f.depth[f.depth > 0] / 1000.0, atol=0.5 / 5000 + 1e-9)
    rows = _data_lines(out / "groundtruth.txt")
    assert len(rows) == len(ds)
    for f, row in zip(ds, rows, strict=True):
        t, tx, ty, tz, qx, qy, qz, qw = map(float, row)
        assert t == f.time
        np.testing.assert_allclose(_quat_wxyz_to_R(qw, qx, qy, qz), f.pose[:3, :3], atol=POSE_ROUNDTRIP)
        np.testing.assert_allclose(np.array([tx, ty, tz]) * 1000.0, f.pose[:3, 3], atol=POSE_ROUNDTRIP, rtol=0)
    assert main(["export", str(ds_root), "--to", "colmap", "--tum-benchmark", "-o", str(tmp_path / "c")]) == 2
    assert "--to tum only" in capsys.readouterr().err


def test_export_help_says_the_tum_default():
    from simgi.cli import build_parser

    p = build_parser("simgi", "simgi.commands", "")
    sub = next(a for a in p._actions if a.dest == "command").choices["export"]
    text = " ".join(sub.format_help().split())
    assert "Default: the dataset's units, millimetres" in text and "5000 counts per metre" in text
