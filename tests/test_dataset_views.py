"""Contact sheet and 3D preview of a dataset: geometry of the frusta, tile contents, images written."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

import simgi.dataset
from simgi.cli import main
from simgi.config import load_scene
from simgi.dataset import analytic, render_dataset
from simgi.dataset.preview import frustum_lines, preview_image
from simgi.dataset.sheet import (
    COLORBAR_ROWS,
    LEGEND_H,
    contact_sheet,
    depth_colorbar,
    depth_colormap,
    normals_legend,
    normals_rgb,
    pick_frames,
    rgb_gain_note,
)


@pytest.fixture(scope="module")
def ds_root(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("views") / "plane"
    sf, rf = analytic.factories()
    render_dataset(load_scene(None, ["seed=3"]), out, frames=9, quiet=True, sequence_factory=sf,
                   renderer_factory=rf)
    return out


def test_pick_frames_spreads_first_to_last():
    assert pick_frames(10, 4) == [0, 3, 6, 9]
    assert pick_frames(3, 8) == [0, 1, 2]
    assert pick_frames(5, 1) == [0]
    assert pick_frames(0, 4) == []


def test_colour_maps_keep_no_surface_black_and_order_depth():
    d = np.array([[0.0, 10.0, 20.0, 30.0]])
    rgb = depth_colormap(d, 10.0, 30.0)
    assert tuple(rgb[0, 0]) == (0, 0, 0)
    assert rgb[0, 1, 0] > rgb[0, 1, 2] and rgb[0, 3, 2] > rgb[0, 3, 0]  # near red, far blue
    n = np.array([[[0.0, 0, 0], [0, 0, -1.0], [1.0, 0, 0]]])
    np.testing.assert_array_equal(normals_rgb(n), [[[0, 0, 0], [128, 128, 0], [255, 128, 128]]])


def test_frustum_corners_project_to_the_image_corners():
    cam = analytic.small_camera()
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0]
    T[:3, 3] = [5.0, -2.0, 7.0]
    segs = frustum_lines(cam, T, 6.0)
    assert segs.shape == (8, 2, 3)
    np.testing.assert_allclose(segs[:4, 0], np.broadcast_to(T[:3, 3], (4, 3)), atol=1e-12)
    far = segs[:4, 1]
    cam_pts = (far - T[:3, 3]) @ T[:3, :3]
    np.testing.assert_allclose(cam_pts[:, 2], 6.0, atol=1e-9)
    w, h = cam.width - 1, cam.height - 1
    np.testing.assert_allclose(cam.project(cam_pts), [[0, 0], [w, 0], [w, h], [0, h]], atol=1e-6)
    np.testing.assert_allclose(segs[4:, 0], far, atol=1e-12)  # the far rectangle closes
    np.testing.assert_allclose(segs[4:, 1], np.roll(far, -1, axis=0), atol=1e-12)


def test_contact_sheet_tiles_hold_the_frame_data(ds_root):
    ds = simgi.dataset.open(ds_root)
    sheet = contact_sheet(ds, count=3, min_tile=80, gap=4)
    scale = 2  # ceil(80 / 40)
    th, tw = 30 * scale, 40 * scale
    assert sheet.shape == (28 + 3 * (4 + th) + 4 + LEGEND_H, 4 * tw + 3 * 4, 3) and sheet.dtype == np.uint8
    for r, k in enumerate(pick_frames(len(ds), 3)):
        f = ds[k]
        y0 = 28 + 4 + r * (th + 4)

        def tile(c, y0=y0):
            return sheet[y0:y0 + th, c * (tw + 4): c * (tw + 4) + tw]

        def up(a):
            return np.kron(a, np.ones((scale, scale, 1), a.dtype))

        spec = tile(3)[25:, :]  # below the label
        np.testing.assert_array_equal(spec[..., 0], up(f.specular[..., None].astype(np.uint8) * 255)[25:, :, 0])
        np.testing.assert_array_equal(tile(2)[25:], up(normals_rgb(f.normals))[25:])
        no_surface = up((~f.valid)[..., None].astype(np.uint8))[25:, :, 0].astype(bool)
        assert np.all(tile(1)[25:][no_surface] == 0)


def test_sheet_legend_depth_colour_bar_and_normal_key(ds_root):
    """The legend row under the frames: the depth column's colour bar runs from the sheet's near depth (red)
    to its far depth (blue) in the sheet's own colour map; the normals column shows a sphere in the normal
    encoding (centre facing the camera, x to the right in red, y down in green); the rgb gain is explained."""
    ds = simgi.dataset.open(ds_root)
    sheet = contact_sheet(ds, count=2, min_tile=240, gap=4)
    tw = 40 * 6
    legend = sheet[-LEGEND_H:]
    picks = [ds[k] for k in pick_frames(len(ds), 2)]
    vals = np.concatenate([f.depth[f.depth > 0] for f in picks])
    lo, hi = np.percentile(vals, [1, 99])
    depth_tile = legend[:, tw + 4: 2 * tw + 4]
    np.testing.assert_array_equal(depth_tile, depth_colorbar(lo, hi, tw))
    bar = depth_tile[(COLORBAR_ROWS[0] + COLORBAR_ROWS[1]) // 2, 6:tw - 6].astype(int)
    np.testing.assert_array_equal(bar, depth_colormap(np.linspace(lo, hi, tw - 12)[None], lo, hi)[0])
    assert bar[0, 0] > bar[0, 2] and bar[-1, 2] > bar[-1, 0]  # near red, far blue
    ntile = legend[:, 2 * (tw + 4): 3 * (tw + 4) - 4]
    np.testing.assert_array_equal(ntile, normals_legend(tw))
    r = max(4, min(LEGEND_H // 2 - 6, tw // 4))
    cy, cx = LEGEND_H // 2, 6 + r
    assert tuple(ntile[cy, cx]) == tuple(normals_rgb(np.array([[[0.0, 0.0, -1.0]]]))[0, 0])  # faces the camera
    assert ntile[cy, cx + r // 2, 0] > ntile[cy, cx - r // 2, 0]  # +x to the right: more red
    assert ntile[cy + r // 2, cx, 1] > ntile[cy - r // 2, cx, 1]  # +y down: more green
    assert rgb_gain_note(1.6)[0].startswith("x1.6 = display gain") and "no display gain" in " ".join(rgb_gain_note(1))


def test_preview_draws_mesh_trajectory_and_frusta(ds_root):
    ds = simgi.dataset.open(ds_root)
    for backend in ("pyvista", "matplotlib"):
        img, used = preview_image(ds, every=3, size=(400, 300), backend=backend)
        assert used == backend and img.shape == (300, 400, 3) and img.dtype == np.uint8
        r, g, b = (img[..., c].astype(int) for c in range(3))
        assert np.sum((r > 180) & (g < 90) & (b < 90)) > 20, backend  # the red trajectory
        assert np.sum((b > 150) & (r < 100) & (g < 100)) > 20, backend  # blue frusta


def test_sheet_and_preview_commands_write_pngs(ds_root, tmp_path, capsys):
    assert main(["sheet", str(ds_root), "-o", str(tmp_path / "s.png"), "--frames", "2", "--min-tile", "40"]) == 0
    s = cv2.imread(str(tmp_path / "s.png"))
    assert s.shape == (28 + 2 * (4 + 30) + 4 + LEGEND_H, 4 * 40 + 12, 3)
    assert main(["preview", str(ds_root), "-o", str(tmp_path / "p.png"), "--size", "320", "240"]) == 0
    assert cv2.imread(str(tmp_path / "p.png")).shape == (240, 320, 3)
    assert "wrote" in capsys.readouterr().out
    assert main(["sheet", str(tmp_path / "nothing"), "-o", str(tmp_path / "x.png")]) == 2


def test_preview_closeup_shows_the_open_patch_with_mm_axes():
    """The open scene (camera 20 mm above the wall, frusta far shorter): the close-up box reaches the wall,
    the close-up mesh holds faces all inside it, and the right panel of the picture shows mesh-coloured pixels
    and the dark tick labels of its mm axes (lower half, away from the title)."""
    from simgi.dataset.preview import closeup_box, closeup_mesh
    from simgi.sequence import Sequence

    seq = Sequence.from_config(load_scene("scenes/open_stomach.toml", ["anatomy.resolution_mm=2.0"]), frames=40)
    class OpenDataset:  # what preview_image reads of a dataset, from the open scene's sequence
        poses, indices, camera = seq.poses, list(range(seq.n_frames)), seq.camera

        def mesh(self):
            return seq.anatomy.mesh

        def __len__(self):
            return seq.n_frames

    ds = OpenDataset()
    mesh, centres = seq.anatomy.mesh, seq.poses[:, :3, 3]
    frusta = [frustum_lines(seq.camera, T, 6.0) for T in seq.poses[::10]]
    box = closeup_box(mesh, centres, frusta)
    assert box[4] < float(np.median(mesh.vertices[:, 2])) < box[5]  # the wall, 20 mm below, is inside
    near = closeup_mesh(mesh, box)
    c = near.triangles_center
    assert len(near.faces) > 100 and np.all((c >= box[0::2]) & (c <= box[1::2]))
    img, used = preview_image(ds, every=10, size=(800, 400), backend="pyvista")
    right = img[:, 400:].astype(int)
    r, g, b = right[..., 0], right[..., 1], right[..., 2]
    assert np.sum((r > 150) & (r > g + 25) & (r > b + 25) & (r < 250)) > 0.02 * r.size, used  # the mesh
    lower = right[200:]
    assert np.sum(lower.max(axis=2) < 80) > 50  # axis lines and tick labels
