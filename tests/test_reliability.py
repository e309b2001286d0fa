"""Issue 14 (reliability): regression tests of each defect found by probing the CLI as a hostile user.

Each test reproduces one defect (it failed before the fix): ``--force`` deleting user files is in
test_dataset_io.py; here are file modes, OS errors as ``error: <file>: <reason>`` (exit 2, no traceback),
the output-folder lock with two concurrent writers, output-path errors and ``-o ""``.
The renders use the exact analytic plane scene (:mod:`simgi.dataset.analytic`): no Mitsuba.
"""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from simgi.cli import main
from simgi.commands import render as render_cmd
from simgi.dataset import analytic, verify
from simgi.io import atomic_write_bytes, output_lock

REPO = Path(__file__).resolve().parents[1]
STOMACH = REPO / "scenes" / "stomach.toml"
DRIVER = """
import sys
from simgi.commands import render
from simgi.dataset import analytic
render.SEQUENCE_FACTORY, render.RENDERER_FACTORY = analytic.factories(delay_s=float(sys.argv[1]))
from simgi.cli import main
sys.exit(main(sys.argv[2:]))
"""
#: Seconds a subprocess may take (the analytic scene renders a frame in milliseconds plus the delay).
SUBPROCESS_TIMEOUT_S = 120
IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0
#: Seconds per frame of the first of two concurrent writers (12 frames: it must still be writing while the
#: second writers start, each a Python start-up of a few seconds on a loaded machine).
FIRST_WRITER_DELAY_S = 2.0


@pytest.fixture()
def plane_scene(tmp_path) -> Path:
    p = tmp_path / "plane.toml"
    p.write_text('name = "plane"\nseed = 11\n[render]\nspp = 4\n')
    return p


@pytest.fixture()
def analytic_cli(monkeypatch):
    sf, rf = analytic.factories()
    monkeypatch.setattr(render_cmd, "SEQUENCE_FACTORY", sf)
    monkeypatch.setattr(render_cmd, "RENDERER_FACTORY", rf)


def user_error(capsys, *argv) -> str:
    """Run the CLI in process; expect exit 2 (returned, or argparse's usage exit) and exactly one ``error:``
    line, no traceback; return it."""
    try:
        rc = main([str(a) for a in argv])
    except SystemExit as e:
        rc = e.code
    assert rc == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    return lines[0]


# ---- 3. file modes ------------------------------------------------------------------------------------------
def test_written_files_get_the_mode_the_umask_gives(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "a.bin", b"x")
        os.umask(0o027)
        atomic_write_bytes(tmp_path / "b.bin", b"x")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.bin").stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.bin").stat().st_mode) == 0o640


def test_a_rendered_dataset_is_readable_by_others(capsys, plane_scene, analytic_cli, tmp_path):
    old = os.umask(0o022)
    try:
        assert main(["render", str(plane_scene), "-o", str(tmp_path / "d"), "--frames", "2", "-q"]) == 0
    finally:
        os.umask(old)
    modes = {p.relative_to(tmp_path).as_posix(): stat.S_IMODE(p.stat().st_mode)
             for p in (tmp_path / "d").rglob("*") if p.is_file()}
    assert modes and set(modes.values()) == {0o644}, modes


# ---- 3. read errors reported as error: <file>: <reason> -----------------------------------------------------
def test_an_os_error_anywhere_is_one_error_line_naming_the_file(capsys, monkeypatch, tmp_path):
    """Root ignores file modes, so the PermissionError is injected where the scene file is read."""
    scene = tmp_path / "s.toml"
    scene.write_text("seed = 1\n")
    real = Path.read_text

    def deny(self, *a, **kw):
        if self == scene:
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, *a, **kw)

    monkeypatch.setattr(Path, "read_text", deny)
    line = user_error(capsys, "trajectory", scene, "-o", tmp_path / "p.txt")
    assert line == f"simgi: error: {scene}: Permission denied"


@pytest.mark.skipif(IS_ROOT, reason="root reads files whatever their mode: no PermissionError to provoke")
def test_an_unreadable_scene_file_is_a_clear_error(capsys, tmp_path):  # pragma: no cover - CI runs as root
    scene = tmp_path / "s.toml"
    scene.write_text("seed = 1\n")
    scene.chmod(0)
    line = user_error(capsys, "trajectory", scene, "-o", tmp_path / "p.txt")
    assert line == f"simgi: error: {scene}: Permission denied"


def test_a_folder_given_as_the_scene_file(capsys, tmp_path):
    line = user_error(capsys, "trajectory", tmp_path, "-o", tmp_path / "p.txt")
    assert str(tmp_path) in line


# ---- 4. output-path errors ----------------------------------------------------------------------------------
@pytest.mark.parametrize("cmd", ["trajectory", "mesh"])
def test_output_file_in_proc_or_a_folder_is_a_clear_error(capsys, tmp_path, cmd):
    args = [cmd, STOMACH, "--set", "anatomy.resolution_mm=8", "-q"] + (["--frames", "2"] if cmd == "trajectory"
                                                                      else [])
    line = user_error(capsys, *args, "-o", "/proc/x.txt" if cmd == "trajectory" else "/proc/x.ply")
    assert "/proc/x." in line and "cannot write" in line
    folder = tmp_path / "a_folder.ply"
    folder.mkdir()
    line = user_error(capsys, *args, "-o", folder)
    assert line == f"simgi: error: {folder}: is a folder, expected a file path"


@pytest.mark.parametrize("argv", [
    ["render", "{scene}", "-o", ""], ["trajectory", "{scene}", "-o", ""], ["mesh", "{scene}", "-o", ""],
    ["export", "{ds}", "--to", "tum", "-o", ""],
])
def test_an_empty_output_path_is_refused(capsys, tmp_path, plane_scene, argv):
    """``-o ""`` used to mean the current folder."""
    argv = [a.format(scene=plane_scene, ds=tmp_path) for a in argv]
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    assert "expected a path, got an empty string" in capsys.readouterr().err


# ---- 2. the output-folder lock ------------------------------------------------------------------------------
def test_the_lock_refuses_a_second_holder_and_is_released(tmp_path):
    with output_lock(tmp_path / "o"):
        with pytest.raises(ValueError, match="another process is writing into this output folder"):
            with output_lock(tmp_path / "o"):
                pass  # pragma: no cover - never reached
    with output_lock(tmp_path / "o"):  # released: a later writer gets it
        pass
    assert list((tmp_path / "o").iterdir()) == []  # no lock file left behind


def _done_frames(out: Path) -> int:
    try:
        return sum(fr["status"] == "done" for fr in json.loads((out / "manifest.json").read_text())["frames"])
    except (FileNotFoundError, json.JSONDecodeError):
        return 0


def test_two_concurrent_renders_into_one_folder(tmp_path, plane_scene):
    """The reported defect: both used to print success and leave a 'complete' dataset that fails verify."""
    driver = tmp_path / "driver.py"
    driver.write_text(DRIVER)
    out = tmp_path / "c"
    cmd = [sys.executable, str(driver), "0.6", "render", str(plane_scene), "-o", str(out), "--frames", "12", "-q"]
    # the first writer is slow enough (2 s a frame) to outlive three refused writers on a loaded machine
    slow = [sys.executable, str(driver), str(FIRST_WRITER_DELAY_S), *cmd[3:]]
    first = subprocess.Popen(slow + ["--seed", "1"], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    t0 = time.monotonic()
    while _done_frames(out) < 1 and first.poll() is None and time.monotonic() - t0 < SUBPROCESS_TIMEOUT_S:
        time.sleep(0.01)
    for extra in (["--seed", "2", "--force"], ["--seed", "2", "--resume"], ["--seed", "1", "--resume"]):
        second = subprocess.run(cmd + extra, cwd=REPO, capture_output=True, text=True,
                                timeout=SUBPROCESS_TIMEOUT_S)
        assert second.returncode == 2, second.stderr
        assert "Traceback" not in second.stderr
        assert second.stderr.strip() == (f"simgi: error: {out}: another process is writing into this output folder "
                                         "(it holds the folder's lock); wait for it to finish or choose another "
                                         "folder")
        assert first.poll() is None  # the first writer was still writing
    _, err = first.communicate(timeout=SUBPROCESS_TIMEOUT_S)
    assert first.returncode == 0, err
    assert verify(out) == []
    assert json.loads((out / "manifest.json").read_text())["seed"] == 1


# ---- 5. every scene key has a range; pre-flight estimate ----------------------------------------------------
@pytest.mark.parametrize("override, expected", [
    ("anatomy.patch_size_mm=[0.0,0.0]", "expected a value >= 10.0 and <= 1000.0"),
    ("anatomy.patch_size_mm=[-10,0]", "expected a value >= 10.0 and <= 1000.0"),
    ("anatomy.patch_size_mm=[1e6,1e6]", "expected a value <= 1000.0 and >= 10.0"),
    ("trajectory.duration_s=1e9", "expected a value <= 36000.0 and > 0.0"),
    ("material.albedo_mean=[-1,50,0.3]", "expected a value >= 0.0 and <= 1.0"),
    ("material.albedo_mean=[0.5,1.5,0.3]", "expected a value <= 1.0 and >= 0.0"),
    ("camera.exposure=1e300", "expected a value <= 1000.0"),
    ("lights.intensity=1e300", "expected a value <= 1000000.0"),
])
def test_out_of_range_scene_keys_are_refused_before_any_work(capsys, tmp_path, override, expected):
    """Reported: these gave a ValueError, a 3 TiB allocation, a MemoryError, or were silently clamped."""
    line = user_error(capsys, "render", STOMACH, "-o", tmp_path / "o", "--set", override, "-q")
    assert f"key '{override.split('=')[0]}'" in line and expected in line, line
    assert not (tmp_path / "o").exists()


def test_a_huge_frame_count_is_refused_with_the_limit(capsys, tmp_path):
    line = user_error(capsys, "render", STOMACH, "-o", tmp_path / "o", "--frames", "10000000000", "-q")
    assert "--frames: expected a frame count from 1 to 2000000, got 10000000000" in line
    line = user_error(capsys, "trajectory", STOMACH, "-o", tmp_path / "p.txt", "--frames", "10000000000", "-q")
    assert "--frames: expected a frame count from 1 to 2000000, got 10000000000" in line
    assert not (tmp_path / "o").exists() and not (tmp_path / "p.txt").exists()


def test_preflight_refuses_a_render_that_cannot_fit_on_disk(capsys, tmp_path):
    line = user_error(capsys, "render", STOMACH, "-o", tmp_path / "o", "--camera", "potensic", "--frames",
                      "1900000", "-q")
    assert "this render needs at least" in line and "GiB of disk (estimate: 1900000 frames of 1280x720)" in line
    assert "GiB is free there" in line
    assert not (tmp_path / "o").exists()


def test_preflight_refuses_a_render_that_cannot_fit_in_memory(capsys, monkeypatch, tmp_path):
    from simgi.dataset import resources

    monkeypatch.setattr(resources, "_available_memory", lambda: 100 * 2 ** 20)
    line = user_error(capsys, "render", STOMACH, "-o", tmp_path / "o", "--set", "anatomy.resolution_mm=0.2", "-q")
    assert "GiB of memory (estimate: " in line and "0.0977 GiB is available" in line, line
    est = resources.estimate_render(__import__("simgi.config", fromlist=["load_scene"]).load_scene(
        STOMACH, ["anatomy.resolution_mm=0.2"]))
    assert est["memory_bytes"] > 100 * 2 ** 20 and est["vertices"] > 10 ** 6
    assert not (tmp_path / "o").exists()


# ---- recon: 0 registered frames, argument checks, output paths ----------------------------------------------
@pytest.fixture()
def blank_plain_dataset(tmp_path) -> Path:
    """A dataset of 3 all-black frames: nothing can be registered."""
    from tests.synth_plane import serpentine_sequence, write_dataset

    s = serpentine_sequence(3, size=(120, 120), f_px=60.0, rng=42)
    s.images = [np.zeros_like(im) for im in s.images]
    return write_dataset(s, tmp_path / "blank")


def test_recon_stitch_registering_nothing_exits_2_with_metrics_saying_why(capsys, tmp_path, blank_plain_dataset):
    """Reported: `recon stitch` exited 0 after registering 0 frames."""
    from recon.cli import main as recon_main

    out = tmp_path / "o"
    assert recon_main(["stitch", str(blank_plain_dataset), "-o", str(out), "-q", "--no-score"]) == 2
    err = capsys.readouterr().err
    assert "no frame of 3 could be registered (too few features" in err and "Traceback" not in err
    text = (out / "metrics.json").read_text()
    m = json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert m["registered"] == 0 and m["status"] == "failed" and "too few features" in m["reason"]
    assert sorted(m["unregistered"]) == ["000000", "000001", "000002"]
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json"]  # no empty mosaic, no transforms


def test_strict_json_writes_nan_as_null():
    from simgi.io import json_text

    text = json_text({"a": float("nan"), "b": [np.float32("inf"), np.int64(3)], "c": np.array([1.0, np.nan])})
    assert json.loads(text) == {"a": None, "a_note": "not finite (nan)", "b": [None, 3], "c": [1.0, None]}
    assert "NaN" not in text and "Infinity" not in text


@pytest.mark.parametrize("argv, expected", [
    (["stitch", "{ds}", "-o", "{o}", "--frames", "0:2:0"], "the step must be a positive integer"),
    (["features", "{ds}", "-o", "{o}", "--frames", "0:2:0"], "the step must be a positive integer"),
    (["stitch", "{ds}", "-o", "{o}", "--frames", "a:b"], "expected A:B or A:B:STEP"),
    (["validate", "-o", "{o}", "--max-side", "0"], "expected a positive integer, got 0"),
    (["validate", "-o", "{o}", "--max-side", "-5"], "expected a positive integer, got -5"),
    (["preprocess", "{ds}", "-o", "{o}", "--frames", "0"], "expected a positive integer, got 0"),
    (["preprocess", "{ds}", "-o", "{o}", "--alpha", "nan"], "expected a number in [0, 1]"),
    (["features", "{ds}", "-o", "{o}", "--pairs-per-gap", "0"], "expected a positive integer, got 0"),
    (["stitch", "{ds}", "-o", ""], "expected a path, got an empty string"),
])
def test_recon_argument_checks_are_usage_errors(capsys, tmp_path, argv, expected):
    from recon.cli import main as recon_main

    argv = [a.format(ds=tmp_path / "ds", o=tmp_path / "o") for a in argv]
    with pytest.raises(SystemExit) as e:
        recon_main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("cmd", ["preprocess", "stitch", "features"])
def test_recon_output_in_proc_or_on_a_file_is_a_clear_error(capsys, tmp_path, blank_plain_dataset, cmd):
    from recon.cli import main as recon_main

    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    for out, expected in (("/proc/x", "/proc/x: cannot create the output folder"),
                          (a_file, f"{a_file}: output path exists and is not a folder")):
        assert recon_main([cmd, str(blank_plain_dataset), "-o", str(out), "-q"]) == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and expected in err, err
    assert a_file.read_text() == "x"


# ---- 6, 7, 10, 11: camera.json meaning, verify never crashes, closed datasets -------------------------------
@pytest.fixture(scope="module")
def moving_ds(tmp_path_factory) -> Path:
    """A complete 3-frame analytic dataset with per-frame meshes (made once; tests work on copies)."""
    from tests.conftest import analytic_moving_dataset

    return analytic_moving_dataset(tmp_path_factory.mktemp("rel") / "moving", seed=5)


@pytest.fixture()
def ds(moving_ds, tmp_path) -> Path:
    import shutil

    return Path(shutil.copytree(moving_ds, tmp_path / "ds"))


def edit_json(path: Path, edit, *, resum: Path | None = None) -> None:
    """Edit a JSON file; with ``resum`` (the dataset) its manifest checksum is updated, so only the edit is wrong."""
    from simgi.dataset import format as fmt

    d = json.loads(path.read_text())
    edit(d)
    path.write_text(json.dumps(d))
    if resum is not None:
        rel = path.relative_to(resum).as_posix()
        edit_json(resum / "manifest.json", lambda m: m["files"].__setitem__(rel, fmt.sha256(path.read_bytes())))


def set_camera(key, value):
    def edit(d):
        node = d
        parts = key.split(".")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = value
    return edit


@pytest.mark.parametrize("key, value, expected", [
    ("K", [[float("nan"), 0, 1], [0, 1, 1], [0, 0, 1]], "K = [[nan, 0, 1], [0, 1, 1], [0, 0, 1]]: expected a 3x3 "
                                                         "matrix of finite numbers"),
    ("K", [[0, 0, 10], [0, 0, 10], [0, 0, 1]], "expected focal lengths fx = K[0][0] and fy = K[1][1] > 0"),
    ("K", [[10, 10, 10], [10, 10, 10], [0, 0, 1]], "expected an invertible matrix"),
    ("width", -5, "width = -5: expected an integer in [1, 16384] (px)"),
    ("height", 0, "height = 0: expected an integer in [1, 16384] (px)"),
    ("bit_depth", 17, "bit_depth = 17: expected an integer in [1, 16]"),
    ("dist", [0, 0, 0, 0, float("inf")], "dist = [0, 0, 0, 0, inf]: expected 5 finite numbers [k1, k2, p1, p2, k3]"),
    ("response.gamma", 0, "response.gamma = 0: expected a finite number > 0"),
])
def test_camera_json_is_checked_for_meaning_by_verify_open_and_export(capsys, ds, tmp_path, key, value, expected):
    """Reported: K = NaN gave nonsense or crashes downstream, width = -5 crashed verify."""
    import simgi.dataset

    edit_json(ds / "camera.json", set_camera(key, value), resum=ds)
    problems = verify(ds)
    assert any(p.startswith("camera.json: ") and p.endswith(expected) for p in problems), problems
    with pytest.raises(ValueError, match=re.escape(expected)):
        simgi.dataset.open(ds)
    line = user_error(capsys, "export", ds, "--to", "colmap", "-o", tmp_path / "exp")
    assert expected in line
    assert not (tmp_path / "exp").exists() or not any((tmp_path / "exp").iterdir())


def test_verify_reports_a_wrong_size_png_among_other_problems(capsys, ds):
    """Reported: a depth PNG of the wrong size crashed verify, losing every problem found so far."""
    import cv2

    from simgi.dataset import format as fmt

    small = fmt.png_bytes(np.zeros((5, 7), np.uint16))
    (ds / "depth" / "000001.png").write_bytes(small)
    edit_json(ds / "manifest.json", lambda m: m["files"].__setitem__("depth/000001.png", fmt.sha256(small)))
    (ds / "rgb" / "000002.png").unlink()
    vig = fmt.png_bytes(np.full((4, 4), 65535, np.uint16))
    (ds / "vignetting.png").write_bytes(vig)
    edit_json(ds / "manifest.json", lambda m: m["files"].__setitem__("vignetting.png", fmt.sha256(vig)))
    problems = verify(ds)
    w, h = json.loads((ds / "camera.json").read_text())["width"], json.loads((ds / "camera.json").read_text())[
        "height"]
    assert f"depth/000001.png: size 7x5, camera.json says {w}x{h}" in problems
    assert f"vignetting.png: size 4x4, camera.json says {w}x{h}" in problems
    assert "rgb/000002.png: missing (listed in manifest.json)" in problems
    assert main(["verify", str(ds)]) == 1
    assert "FAILED" in capsys.readouterr().out
    del cv2


def test_a_truncated_mesh_with_a_correct_checksum_fails_verify(ds):
    """Reported: verify read only the PLY header."""
    from simgi.dataset import format as fmt

    b = (ds / "mesh" / "000001.ply").read_bytes()[:-100]
    (ds / "mesh" / "000001.ply").write_bytes(b)
    edit_json(ds / "manifest.json", lambda m: m["files"].__setitem__("mesh/000001.ply", fmt.sha256(b)))
    problems = verify(ds, decode=False)
    assert any(p.startswith("mesh/000001.ply: PLY body is") and "(truncated or padded)" in p for p in problems)


def test_a_nan_frame_time_is_refused(ds):
    edit_json(ds / "manifest.json", lambda m: m["frames"][1].__setitem__("time_s", float("nan")))
    problems = verify(ds)
    assert len(problems) == 1 and problems[0].startswith("manifest.json: frames[1] malformed (expected index 1, "
                                                          "a finite time_s")


@pytest.mark.parametrize("rel", ["../outside.png", "/etc/passwd", "rgb/../../outside.png", "rgb//000000.png"])
def test_manifest_paths_outside_the_dataset_are_refused_unread(ds, tmp_path, rel):
    """Reported: verify used to read absolute or ../ paths listed in manifest.json."""
    (tmp_path / "outside.png").write_bytes(b"secret")
    edit_json(ds / "manifest.json", lambda m: m["files"].__setitem__(rel, "0" * 64))
    problems = verify(ds)
    assert problems == [f"manifest.json: files: {rel!r}: " + (
        "path is absolute (a dataset lists only paths inside itself)" if rel.startswith("/") else
        "path has a '..', '.' or empty component (a dataset lists only paths inside itself)")]


def test_a_symlinked_frame_folder_leaving_the_dataset_is_refused(ds, tmp_path):
    """Reported: frames symlinked outside were read silently, and the folder was called an 'extra file'."""
    import shutil

    import simgi.dataset

    outside = tmp_path / "outside_rgb"
    shutil.move(ds / "rgb", outside)
    (ds / "rgb").symlink_to(outside, target_is_directory=True)
    problems = verify(ds)
    assert f"rgb: a symlink to a folder (leaves the dataset through a symlink (resolves to {outside})); a " \
           "dataset's folders must be real folders" in problems
    assert f"rgb/000000.png: leaves the dataset through a symlink (resolves to {outside / '000000.png'}); " \
           "not read" in problems
    assert not any("extra file" in p for p in problems)
    with pytest.raises(ValueError, match="leaves the dataset through a symlink"):
        simgi.dataset.open(ds, verify_checksums=False)


def test_a_symlinked_frame_file_leaving_the_dataset_is_refused(ds, tmp_path):
    (tmp_path / "elsewhere.png").write_bytes((ds / "rgb" / "000001.png").read_bytes())
    (ds / "rgb" / "000001.png").unlink()
    (ds / "rgb" / "000001.png").symlink_to(tmp_path / "elsewhere.png")
    assert f"rgb/000001.png: leaves the dataset through a symlink (resolves to {tmp_path / 'elsewhere.png'}); " \
           "not read" in verify(ds)


def test_resume_never_writes_through_a_symlinked_folder(capsys, analytic_cli, tmp_path, plane_scene):
    """Reported: --resume wrote through a symlinked rgb/ into a folder outside -o."""
    import shutil

    out = tmp_path / "d"
    assert main(["render", str(plane_scene), "-o", str(out), "--frames", "3", "-q"]) == 0
    edit_json(out / "manifest.json", lambda m: (m["frames"][2].__setitem__("status", "pending"),
                                                m.__setitem__("complete", False)))
    outside = tmp_path / "outside"
    shutil.move(out / "rgb", outside)
    (outside / "000002.png").unlink()
    (out / "rgb").symlink_to(outside, target_is_directory=True)
    before = sorted(p.name for p in outside.iterdir())
    line = user_error(capsys, "render", plane_scene, "-o", out, "--frames", "3", "--resume", "-q")
    assert "refusing to write: the path leaves the dataset through a symlink" in line
    assert sorted(p.name for p in outside.iterdir()) == before


def test_an_error_about_the_centreline_file_never_prints_its_contents(capsys, tmp_path):
    """Reported: the error about anatomy.centreline_path echoed the first line of the file it names."""
    secret = tmp_path / "secret.txt"
    secret.write_text("root:x:0:0:root:/root:/bin/bash\n")
    mesh = tmp_path / "tube.ply"
    import trimesh

    trimesh.creation.capsule(height=60.0, radius=15.0).export(mesh)
    scene = tmp_path / "m.toml"
    scene.write_text(f'[anatomy]\nkind = "mesh"\npath = "{mesh}"\ncentreline_path = "{secret}"\n')
    line = user_error(capsys, "mesh", scene, "-o", tmp_path / "m.ply", "-q")
    assert f"{secret}:1: expected 'x y z' (three finite numbers, mm), got 1 fields (0 finite numbers)" in line
    assert "root" not in line.replace(str(tmp_path), "")


@pytest.mark.parametrize("argv", [["preprocess", "{ds}", "-o", "{o}", "-q"], ["stitch", "{ds}", "-o", "{o}", "-q"],
                                  ["features", "{ds}", "-o", "{o}", "-q"], ["validate", "-o", "{o}", "--merge",
                                                                             "{ds}"]])
def test_recon_commands_refuse_an_output_folder_another_writer_holds(capsys, tmp_path, blank_plain_dataset, argv):
    from recon.cli import main as recon_main

    out = tmp_path / "o"
    with output_lock(out):
        assert recon_main([a.format(ds=blank_plain_dataset, o=out) for a in argv]) == 2
    err = capsys.readouterr().err
    line = err.strip()
    assert line.endswith("folder (it holds the folder's lock); wait for it to finish or choose another folder")
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert list(out.iterdir()) == []


def test_verify_ok_summary_survives_a_manifest_without_informative_keys(capsys, ds):
    """Found by tests/test_fuzz.py: a byte flipped in the key 'camera' of manifest.json crashed `simgi verify`."""
    edit_json(ds / "manifest.json", lambda m: [m.pop(k) for k in ("camera", "width", "height")])
    assert main(["verify", str(ds)]) == 0
    assert capsys.readouterr().out.startswith(f"OK {ds}: 3/3 frames, ? ?x?, ")
