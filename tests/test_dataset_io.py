"""Writer, reader and verifier of dataset format v1, on the exact analytic plane scene (no Mitsuba)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import simgi.dataset
from simgi.config import load_scene
from simgi.dataset import analytic, render_dataset, verify
from simgi.dataset import format as fmt
from tests.tolerances import DEPTH_ON_MESH_MM, POSE_ROUNDTRIP

N = 4


def tree_bytes(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative posix path -> bytes)."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def render(out: Path, n: int = N, moving: bool = False, **kw):
    cfg = load_scene(None, ["seed=7", "name='plane'"])
    sf, rf = analytic.factories(moving_plane=moving)
    kw.setdefault("quiet", True)
    return render_dataset(cfg, out, frames=n, sequence_factory=kw.pop("sf", sf),
                          renderer_factory=kw.pop("rf", rf), **kw)


@pytest.fixture(scope="module")
def plane_ds(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ds") / "plane"
    render(out)
    return out


@pytest.fixture()
def ds_copy(plane_ds, tmp_path) -> Path:
    import shutil

    dst = tmp_path / "copy"
    shutil.copytree(plane_ds, dst)
    return dst


def rewrite_manifest(root: Path, edit) -> None:
    m = json.loads((root / "manifest.json").read_text())
    edit(m)
    (root / "manifest.json").write_text(json.dumps(m))


def replace_file(root: Path, rel: str, data: bytes) -> None:
    """Replace a file and its checksum, so that only the content problem remains."""
    (root / rel).write_bytes(data)
    rewrite_manifest(root, lambda m: m["files"].__setitem__(rel, fmt.sha256(data)))


# ---- writer + reader: ground truth survives the files ---------------------------------------------------
def test_written_dataset_has_the_v1_layout_and_verifies(plane_ds):
    names = set(tree_bytes(plane_ds))
    for static in ("manifest.json", "camera.json", "poses.txt", "vignetting.png", "mesh/rest.ply"):
        assert static in names
    for kind in ("rgb", "clean", "depth", "normal", "specular", "albedo"):
        assert {f"{kind}/{i:06d}.png" for i in range(N)} <= names
    assert not any(n.startswith("mesh/0") for n in names)  # static scene: no per-frame meshes
    m = json.loads((plane_ds / "manifest.json").read_text())
    assert m["format_version"] == 1 and m["depth_scale_mm"] == 0.01 and m["complete"] is True
    assert m["seed"] == 7 and m["config"]["name"] == "plane" and m["variant"] == "analytic"
    assert m["encodings"]["rgb"]["shift"] == 6 and m["encodings"]["albedo"]["present"] is True
    assert set(m["files"]) == names - {"manifest.json"}
    assert all(m["files"][k] == fmt.sha256((plane_ds / k).read_bytes()) for k in m["files"])
    assert verify(plane_ds) == []


def test_reader_depth_backprojects_onto_the_plane_and_normals_match(plane_ds):
    ds = simgi.dataset.open(plane_ds)
    seq = analytic.PlaneSequence(analytic.small_camera(), N, seed=7)
    assert len(ds) == N and [f.index for f in ds] == list(range(N))
    np.testing.assert_allclose(ds.K, seq.camera.K_array, atol=0)
    np.testing.assert_allclose(ds.dist, seq.camera.dist_array, atol=0)
    for f in ds:
        assert f.depth.dtype == np.float32 and f.valid.mean() > 0.9
        np.testing.assert_allclose(f.pose, seq.poses[f.index], atol=POSE_ROUNDTRIP)
        assert f.time == pytest.approx(f.index / seq.camera.fps, abs=1e-12)
        pts = f.points_world()
        assert np.abs(pts[:, 2]).max() < DEPTH_ON_MESH_MM  # plane z = 0
        n_expected = f.pose[:3, :3].T @ [0, 0, 1]
        np.testing.assert_allclose(f.normals[f.valid], np.broadcast_to(n_expected, (f.valid.sum(), 3)), atol=1e-4)
        assert np.all(f.normals[~f.valid] == 0) and np.all(np.isnan(f.depth_nan[~f.valid]))
        img = f.image
        assert img.dtype == np.float32 and 0 <= img.min() and img.max() <= 1
        np.testing.assert_array_equal(img, f.rgb_codes / np.float32(1023))
        assert f.specular.dtype == bool and f.albedo.shape == (30, 40, 3)
    np.testing.assert_allclose(ds.vignetting, seq.camera.vignetting_field(), atol=0.5 / 65535 + 1e-7)
    rest = ds.mesh()
    np.testing.assert_array_equal(rest.vertices, seq.anatomy.mesh.vertices)
    assert ds[2].mesh().vertices.shape == rest.vertices.shape  # static: the rest mesh
    with pytest.raises(IndexError):
        ds[N]


def test_frames_match_the_renderer_output_exactly(plane_ds):
    seq = analytic.PlaneSequence(analytic.small_camera(), N, seed=7)
    truth = analytic.PlaneRenderer(seq).render(3)
    f = simgi.dataset.open(plane_ds)[3]
    np.testing.assert_array_equal(f.rgb_codes, truth.rgb)
    np.testing.assert_array_equal(f.clean_codes, truth.clean)
    np.testing.assert_array_equal(f.specular, truth.specular)
    np.testing.assert_allclose(f.depth, truth.depth_mm, atol=fmt.DEPTH_SCALE_MM / 2 + 1e-5)
    np.testing.assert_allclose(f.albedo, truth.albedo, atol=0.5 / 65535 + 1e-7)


def test_moving_mesh_gets_one_ply_per_frame_and_depth_lies_on_it(tmp_path):
    out = tmp_path / "moving"
    render(out, n=3, moving=True)
    assert verify(out) == []
    ds = simgi.dataset.open(out)
    assert "mesh" in ds.frame_kinds
    for f in ds:
        z = 0.05 * f.index
        np.testing.assert_allclose(f.mesh().vertices[:, 2], z, atol=0)
        assert np.abs(f.points_world()[:, 2] - z).max() < DEPTH_ON_MESH_MM
    assert np.all(ds.mesh().vertices[:, 2] == 0)  # rest mesh


# ---- verify: each problem named with its file -----------------------------------------------------------
def test_verify_names_a_corrupted_file(ds_copy):
    p = ds_copy / "depth" / "000001.png"
    b = bytearray(p.read_bytes())
    b[-20] ^= 0xFF
    p.write_bytes(bytes(b))
    problems = verify(ds_copy)
    assert problems == ["depth/000001.png: sha256 mismatch (corrupt or modified since it was written)"]


def test_verify_names_a_missing_frame_file_and_a_missing_frame(ds_copy):
    (ds_copy / "rgb" / "000002.png").unlink()
    rewrite_manifest(ds_copy, lambda m: m["frames"][3].__setitem__("status", "pending"))
    problems = verify(ds_copy)
    assert any(p.startswith("rgb/000002.png: missing") for p in problems)
    assert any(p.startswith("frame 000003: not rendered") for p in problems)
    assert len(problems) == 2


def test_verify_names_wrong_size_wrong_dtype_and_extra_files(ds_copy):
    replace_file(ds_copy, "clean/000000.png", fmt.png_bytes(np.zeros((30, 20, 3), np.uint16)))
    replace_file(ds_copy, "depth/000002.png", fmt.png_bytes(np.zeros((30, 40), np.uint8)))
    (ds_copy / "rgb" / "000099.png").write_bytes(b"x")
    problems = verify(ds_copy)
    assert "clean/000000.png: size 20x30, camera.json says 40x30" in problems
    assert "depth/000002.png: 8-bit grey PNG, depth must be 16-bit grey" in problems
    assert "rgb/000099.png: extra file (not listed in manifest.json)" in problems
    assert len(problems) == 3


def test_verify_checks_pixel_encodings(ds_copy):
    codes = fmt.png_decode((ds_copy / "rgb/000001.png").read_bytes())
    replace_file(ds_copy, "rgb/000001.png", fmt.png_bytes(codes >> 6))  # forgot the << 6
    spec = np.zeros((30, 40), np.uint8)
    spec[0, 0] = 1
    replace_file(ds_copy, "specular/000000.png", fmt.png_bytes(spec))
    d = fmt.png_decode((ds_copy / "depth/000003.png").read_bytes()).copy()
    d[5, 5] = 0
    replace_file(ds_copy, "depth/000003.png", fmt.png_bytes(d))
    problems = verify(ds_copy)
    assert any(p.startswith("rgb/000001.png: values are not 10-bit codes << 6") for p in problems)
    assert "specular/000000.png: specular mask has values other than 0 and 255" in problems
    assert any(p.startswith("normal/000003.png: normals present at 1 pixels without depth") for p in problems)
    assert len(problems) == 3
    assert verify(ds_copy, decode=False) == []


def test_verify_checks_vignetting_against_camera_and_mesh_topology(ds_copy, tmp_path):
    v = fmt.decode_unit(fmt.png_decode((ds_copy / "vignetting.png").read_bytes()))
    replace_file(ds_copy, "vignetting.png", fmt.png_bytes(fmt.encode_unit(v * 0.9)))
    (problem,) = verify(ds_copy)
    assert problem.startswith("vignetting.png: differs from the vignetting model in camera.json by up to 0.1")
    moving = tmp_path / "moving"
    render(moving, n=2, moving=True)
    replace_file(moving, "mesh/000001.ply", fmt.ply_bytes(np.zeros((3, 3)), [[0, 1, 2]]))
    assert verify(moving) == ["mesh/000001.ply: (3, 1) (vertices, faces) but mesh/rest.ply has (25, 32): "
                              "per-frame meshes must be the rest mesh deformed"]


def test_verify_poses_and_manifest(ds_copy):
    lines = (ds_copy / "poses.txt").read_text().splitlines()
    replace_file(ds_copy, "poses.txt", ("\n".join(lines[:-1]) + "\n").encode())
    assert verify(ds_copy) == [f"poses.txt: {N - 1} poses for {N} frames"]
    rewrite_manifest(ds_copy, lambda m: m.__setitem__("format_version", 2))
    assert verify(ds_copy) == ["manifest.json: format_version is 2; this simgi reads format_version 1"]
    (ds_copy / "manifest.json").write_text("{")
    assert verify(ds_copy)[0].startswith("manifest.json: not valid JSON")


def test_reader_refuses_an_invalid_dataset_and_checks_lazily_without_checksums(ds_copy):
    p = ds_copy / "normal" / "000000.png"
    b = bytearray(p.read_bytes())
    b[-20] ^= 0xFF
    p.write_bytes(bytes(b))
    with pytest.raises(ValueError, match=r"normal/000000.png: sha256 mismatch"):
        simgi.dataset.open(ds_copy)
    ds = simgi.dataset.open(ds_copy, verify_checksums=False)
    assert ds[1].normals.shape == (30, 40, 3)
    with pytest.raises(ValueError, match=r"normal/000000.png: checksum does not match"):
        _ = ds[0].normals


def test_reader_tolerates_a_file_the_manifest_does_not_list_but_verify_names_it(ds_copy):
    (ds_copy / "sheet.png").write_bytes(b"a user's own file")
    assert any("sheet.png: extra file" in p for p in verify(ds_copy))
    ds = simgi.dataset.open(ds_copy)
    assert len(ds) == N and ds[0].depth.shape == (30, 40)


# ---- writer: refusals, failures, resume -----------------------------------------------------------------
def test_non_empty_folder_is_refused_and_force_refuses_foreign_files(plane_ds, tmp_path):
    with pytest.raises(ValueError, match="not empty; use --resume .* or --force"):
        render(plane_ds)
    other = tmp_path / "mine"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    with pytest.raises(ValueError, match="--force refused.*thesis.tex"):
        render(other, force=True)
    assert (other / "thesis.tex").read_text() == "precious"
    with pytest.raises(ValueError, match="--resume needs a simgi dataset"):
        render(other, resume=True)


class _Boom(Exception):
    pass


def _failing_renderer(fail_at: int):
    _, rf = analytic.factories()

    def make(seq):
        r = rf(seq)
        real = r.render

        def render_frame(i):
            if i == fail_at:
                raise _Boom(f"failure at frame {i}")
            return real(i)

        r.render = render_frame
        return r

    return make


def test_failure_mid_render_counts_only_finished_frames_and_resume_gives_same_bytes(plane_ds, tmp_path):
    out = tmp_path / "interrupted"
    with pytest.raises(_Boom):
        render(out, rf=_failing_renderer(2))
    m = json.loads((out / "manifest.json").read_text())
    assert [fr["status"] for fr in m["frames"]] == ["done", "done", "pending", "pending"]
    assert m["complete"] is False
    assert [p for p in verify(out) if "not rendered" in p] == [
        "frames 000002-000003 (2 frames): not rendered (status 'pending': the render was interrupted; run "
        "`simgi render ... --resume`)"]
    assert verify(out, allow_incomplete=True) == []
    part = simgi.dataset.open(out, allow_incomplete=True)
    assert len(part) == 2 and part.indices == [0, 1] and part.frame(1).index == 1
    with pytest.raises(IndexError, match="no finished frame 2"):
        part.frame(2)
    with pytest.raises(ValueError, match="not rendered"):
        simgi.dataset.open(out)
    s = render(out, resume=True)
    assert (s.rendered, s.reused) == (2, 2)
    assert tree_bytes(out) == tree_bytes(plane_ds)


def test_write_failure_is_a_user_error_and_the_frame_is_not_done(tmp_path, monkeypatch):
    import simgi.dataset.writer as w

    real = w.atomic_write_bytes

    def flaky(path, data):
        if str(path).endswith("depth/000001.png"):
            raise OSError(28, "No space left on device")
        real(path, data)

    monkeypatch.setattr(w, "atomic_write_bytes", flaky)
    out = tmp_path / "full"
    with pytest.raises(ValueError, match=r"depth/000001.png: cannot write \(No space left on device\)"):
        render(out)
    m = json.loads((out / "manifest.json").read_text())
    assert [fr["status"] for fr in m["frames"]] == ["done", "pending", "pending", "pending"]
    assert (out / "rgb/000001.png").exists() and "rgb/000001.png" not in m["files"]  # written, not counted
    assert verify(out, allow_incomplete=True) == []


def test_resume_rerenders_a_done_frame_whose_file_was_damaged(plane_ds, tmp_path):
    import shutil

    out = tmp_path / "damaged"
    shutil.copytree(plane_ds, out)
    (out / "specular/000001.png").write_bytes(b"garbage")
    s = render(out, resume=True)
    assert (s.rendered, s.reused) == (1, N - 1)
    assert tree_bytes(out) == tree_bytes(plane_ds)


def test_resume_with_a_different_config_or_frame_count_is_refused(plane_ds, tmp_path):
    import shutil

    out = tmp_path / "other"
    shutil.copytree(plane_ds, out)
    cfg = load_scene(None, ["seed=8", "name='plane'"])
    sf, rf = analytic.factories()
    with pytest.raises(ValueError, match=r"config differs.*seed \(7 -> 8\)"):
        render_dataset(cfg, out, frames=N, resume=True, quiet=True, sequence_factory=sf, renderer_factory=rf)
    with pytest.raises(ValueError, match=r"--resume refused.*n_frames \(4 -> 5\)"):
        render(out, n=N + 1, resume=True)
    assert tree_bytes(out) == tree_bytes(plane_ds)  # nothing touched


def test_force_replaces_a_dataset(plane_ds, tmp_path):
    import shutil

    out = tmp_path / "forced"
    shutil.copytree(plane_ds, out)
    (out / "rgb" / ".000001.png.k3j2x_9q.tmp").write_text("x")  # a temp file of ours left by a kill
    render(out, n=2, force=True)
    assert verify(out) == []
    assert json.loads((out / "manifest.json").read_text())["n_frames"] == 2


@pytest.mark.parametrize("foreign", ["rgb/holiday.jpg", "mesh/model.obj", "rgb/stale.tmp", "depth/notes/a.txt"])
def test_force_never_deletes_a_file_the_format_does_not_name(plane_ds, tmp_path, foreign):
    """Reported: --force used to check top-level names only and then delete whole folders."""
    import shutil

    out = tmp_path / "forced"
    shutil.copytree(plane_ds, out)
    (out / foreign).parent.mkdir(parents=True, exist_ok=True)
    (out / foreign).write_text("the user's own file\n")
    before = tree_bytes(out)
    with pytest.raises(ValueError, match=rf"--force refused: .*{foreign.split('/')[0]}/.*nothing was deleted"):
        render(out, n=2, force=True)
    assert tree_bytes(out) == before


def test_force_on_a_fresh_user_folder_keeps_the_users_files(tmp_path):
    """The reported defect: u/rgb/holiday.jpg and u/mesh/model.obj survive --force."""
    out = tmp_path / "u"
    (out / "rgb").mkdir(parents=True)
    (out / "mesh").mkdir()
    (out / "rgb" / "holiday.jpg").write_text("x\n")
    (out / "mesh" / "model.obj").write_text("y\n")
    with pytest.raises(ValueError, match="--force refused"):
        render(out, n=1, force=True)
    assert (out / "rgb" / "holiday.jpg").read_text() == "x\n"
    assert (out / "mesh" / "model.obj").read_text() == "y\n"
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*")) == [
        "mesh", "mesh/model.obj", "rgb", "rgb/holiday.jpg"]


def test_force_does_not_follow_a_symlinked_frame_folder(plane_ds, tmp_path):
    import shutil

    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "000000.png").write_bytes(b"precious")
    out = tmp_path / "forced"
    shutil.copytree(plane_ds, out)
    shutil.rmtree(out / "rgb")
    (out / "rgb").symlink_to(elsewhere, target_is_directory=True)
    with pytest.raises(ValueError, match=r"--force refused: .*rgb \(a symlink to a folder\)"):
        render(out, n=2, force=True)
    assert (elsewhere / "000000.png").read_bytes() == b"precious"


def test_ctrl_c_keeps_the_frame_being_written(tmp_path):
    """KeyboardInterrupt while frame 2 renders: frame 1 (written in the worker thread) is still completed."""
    _, rf = analytic.factories()

    def make(seq):
        r = rf(seq)
        real = r.render

        def render_frame(i):
            if i == 2:
                raise KeyboardInterrupt
            return real(i)

        r.render = render_frame
        return r

    out = tmp_path / "ctrl_c"
    with pytest.raises(KeyboardInterrupt):
        render(out, rf=make)
    m = json.loads((out / "manifest.json").read_text())
    assert [fr["status"] for fr in m["frames"]] == ["done", "done", "pending", "pending"]
    assert verify(out, allow_incomplete=True) == []
