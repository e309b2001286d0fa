"""``simgi render`` / ``simgi verify`` from the command line: SIGKILL + --resume, refusals, bad input.

The kill tests run the real CLI (``simgi.cli.main``) in a subprocess whose render command uses the exact
analytic plane scene (:mod:`simgi.dataset.analytic`, slowed down per frame), so they do not depend on
Mitsuba; :func:`test_real_scene_render_verify_and_resume` runs the real renderer on a tiny scene.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from simgi.cli import main
from simgi.commands import render as render_cmd
from simgi.dataset import analytic, verify

REPO = Path(__file__).resolve().parents[1]
FRAMES = 12
DRIVER = """
import sys
from simgi.commands import render
from simgi.dataset import analytic
render.SEQUENCE_FACTORY, render.RENDERER_FACTORY = analytic.factories(delay_s=float(sys.argv[1]))
from simgi.cli import main
sys.exit(main(sys.argv[2:]))
"""


def tree_bytes(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("scene") / "plane.toml"
    p.write_text('name = "plane"\nseed = 11\n[render]\nspp = 4\n')
    return p


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory) -> Path:
    """An uninterrupted render, in process."""
    out = tmp_path_factory.mktemp("ref") / "ref"
    mp = pytest.MonkeyPatch()
    mp.setattr(render_cmd, "SEQUENCE_FACTORY", analytic.factories()[0])
    mp.setattr(render_cmd, "RENDERER_FACTORY", analytic.factories()[1])
    try:
        assert main(["render", str(scene), "-o", str(out), "--frames", str(FRAMES), "--quiet"]) == 0
    finally:
        mp.undo()
    return out


def _driver(tmp_path: Path) -> Path:
    p = tmp_path / "driver.py"
    p.write_text(DRIVER)
    return p


def _run(tmp_path, delay, *args, **kw):
    return subprocess.run([sys.executable, str(_driver(tmp_path)), str(delay), *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120, **kw)


def _done_frames(out: Path) -> int:
    try:
        m = json.loads((out / "manifest.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return 0
    return sum(fr["status"] == "done" for fr in m["frames"])


def test_sigkill_mid_render_then_resume_gives_identical_bytes(scene, reference, tmp_path):
    out = tmp_path / "killed"
    args = ["render", str(scene), "-o", str(out), "--frames", str(FRAMES), "--quiet"]
    proc = subprocess.Popen([sys.executable, str(_driver(tmp_path)), "0.15", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while _done_frames(out) < 2 and time.monotonic() - t0 < 60 and proc.poll() is None:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    done = _done_frames(out)
    assert 2 <= done < FRAMES
    assert any("not rendered" in p for p in verify(out))
    r = _run(tmp_path, 0, *args, "--resume")
    assert r.returncode == 0, r.stderr
    assert tree_bytes(out) == tree_bytes(reference)
    v = subprocess.run([sys.executable, "-m", "simgi.cli", "verify", str(out)], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert v.returncode == 0 and v.stdout.startswith(f"OK {out}: {FRAMES}/{FRAMES} frames"), v.stdout


def _manifest_exists(out: Path) -> bool:
    return (out / "manifest.json").exists()


def _static_written(out: Path) -> bool:
    return (out / "mesh" / "rest.ply").exists()


def _frame_files_before_done(out: Path) -> bool:
    return (out / "rgb" / "000003.png").exists()


@pytest.mark.parametrize("moment", [_manifest_exists, _static_written, _frame_files_before_done])
def test_sigkill_at_any_moment_then_resume_gives_identical_bytes(scene, reference, tmp_path, moment):
    """Kills as soon as the folder reaches a state: manifest just written, static files written, a frame's
    first file written (before the frame is done)."""
    out = tmp_path / "killed"
    args = ["render", str(scene), "-o", str(out), "--frames", str(FRAMES), "--quiet"]
    proc = subprocess.Popen([sys.executable, str(_driver(tmp_path)), "0.05", *args], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while not moment(out) and proc.poll() is None and time.monotonic() - t0 < 60:
        time.sleep(0.001)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert _done_frames(out) < FRAMES
    r = _run(tmp_path, 0, *args, "--resume")
    assert r.returncode == 0, r.stderr
    assert tree_bytes(out) == tree_bytes(reference)


def test_resume_of_a_complete_dataset_changes_nothing(scene, reference, tmp_path):
    import shutil

    out = tmp_path / "again"
    shutil.copytree(reference, out)
    r = _run(tmp_path, 0, "render", str(scene), "-o", str(out), "--frames", str(FRAMES), "--resume")
    assert r.returncode == 0, r.stderr
    assert f"0 rendered, {FRAMES} kept" in r.stdout
    assert tree_bytes(out) == tree_bytes(reference)


# ---- bad input: exit 2, a clear message, no traceback ----------------------------------------------------
def _expect_user_error(capsys, *args, match: str):
    """In process (the same dispatch as the installed command); one subprocess test checks the real exit."""
    assert main(list(args)) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert match in err, err
    return err


def test_missing_scene_file_in_a_real_process(tmp_path):
    r = subprocess.run([sys.executable, "-m", "simgi.cli", "render", str(tmp_path / "nope.toml"), "-o",
                        str(tmp_path / "o")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.startswith(f"simgi: error: {tmp_path / 'nope.toml'}: key '<file>'"), r.stderr
    assert not (tmp_path / "o").exists()


def test_malformed_scene_file(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("seed = = 3\n")
    _expect_user_error(capsys, "render", str(bad), "-o", str(tmp_path / "o"), match="bad.toml: key '<syntax>'")
    bad.write_text("[trajectory]\nspeed_mm_s = 'fast'\n")
    _expect_user_error(capsys, "render", str(bad), "-o", str(tmp_path / "o"),
                       match="key 'trajectory.speed_mm_s' = 'fast': expected a number")
    assert not (tmp_path / "o").exists()


def test_unknown_camera(capsys, scene, tmp_path):
    _expect_user_error(capsys, "render", str(scene), "-o", str(tmp_path / "o"), "--camera", "gopro",
                       match="key 'camera.preset' = 'gopro': expected one of 'naneye', 'potensic', 'voyager'")
    assert not (tmp_path / "o").exists()


def test_unwritable_output(capsys, scene, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    _expect_user_error(capsys, "render", str(scene), "-o", str(blocker / "out"), "--frames", "2",
                       match="cannot create the output folder")
    _expect_user_error(capsys, "render", str(scene), "-o", str(blocker), "--frames", "2",
                       match="output path exists and is not a folder")


def test_non_empty_output_without_resume_or_force(capsys, scene, reference):
    before = tree_bytes(reference)
    _expect_user_error(capsys, "render", str(scene), "-o", str(reference), "--frames", str(FRAMES),
                       match="output folder is not empty; use --resume")
    _expect_user_error(capsys, "render", str(scene), "-o", str(reference), "--resume", "--force",
                       match="--resume and --force exclude each other")
    assert tree_bytes(reference) == before


def test_resume_with_other_settings_is_refused(capsys, scene, reference, monkeypatch):
    monkeypatch.setattr(render_cmd, "SEQUENCE_FACTORY", analytic.factories()[0])
    monkeypatch.setattr(render_cmd, "RENDERER_FACTORY", analytic.factories()[1])
    _expect_user_error(capsys, "render", str(scene), "-o", str(reference), "--frames", str(FRAMES), "--resume",
                       "--spp", "8", match="config differs from the one in the folder (render.spp (4 -> 8))")
    _expect_user_error(capsys, "render", str(scene), "-o", str(reference), "--frames", "3", "--resume",
                       match="n_frames (12 -> 3)")


def test_bad_frame_count_is_a_usage_error(capsys, scene, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["render", str(scene), "-o", str(tmp_path / "o"), "--frames", "0"])
    assert e.value.code == 2
    assert "--frames: expected a frame count from 1 to 2000000, got 0" in capsys.readouterr().err


def test_verify_command_names_each_problem(reference, tmp_path):
    import shutil

    out = tmp_path / "broken"
    shutil.copytree(reference, out)
    (out / "rgb" / "000003.png").unlink()
    (out / "depth" / "000005.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    assert main(["verify", str(out)]) == 1
    r = subprocess.run([sys.executable, "-m", "simgi.cli", "verify", str(out)], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 1
    assert f"{out}: rgb/000003.png: missing (listed in manifest.json)" in r.stdout
    assert f"{out}: depth/000005.png: sha256 mismatch" in r.stdout
    assert r.stdout.strip().endswith("FAILED " + str(out) + ": 2 problems")


# ---- the real renderer ------------------------------------------------------------------------------------
TINY = 'name = "tiny"\nseed = 2\n[render]\nspp = 1\nquality = "preview"\n[anatomy]\nresolution_mm = 6.0\n'


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """(scene path, cfg, factories sharing one Sequence and one Renderer): the renderer's set-up is slow."""
    try:
        from simgi.render import Renderer
        from simgi.sequence import Sequence
    except ImportError as e:
        pytest.skip(f"simgi.sequence / simgi.render not available ({e})")
    from simgi.config import load_scene

    scene = tmp_path_factory.mktemp("real") / "tiny.toml"
    scene.write_text(TINY)
    cfg = load_scene(scene)
    seq = Sequence.from_config(cfg, frames=3)
    renderer = Renderer(seq)
    return scene, cfg, (lambda c, f: seq), (lambda s: renderer)


def test_real_scene_render_verify_resume_and_depth_on_mesh(real, tmp_path):
    import trimesh

    import simgi.dataset
    from simgi.dataset import render_dataset
    from tests.tolerances import DEPTH_ON_MESH_MM

    scene, cfg, sf, rf = real
    a, b = tmp_path / "a", tmp_path / "b"
    s = render_dataset(cfg, a, frames=3, quiet=True, sequence_factory=sf, renderer_factory=rf)
    assert s.rendered == 3 and s.variant in ("llvm_ad_rgb", "scalar_rgb", "cuda_ad_rgb")
    assert verify(a) == []

    class Stop(Exception):
        pass

    renderer = rf(None)

    class Failing:
        variant = renderer.variant
        describe = staticmethod(renderer.describe)

        def render(self, i):
            if i == 1:
                raise Stop
            return renderer.render(i)

    with pytest.raises(Stop):
        render_dataset(cfg, b, frames=3, quiet=True, sequence_factory=sf, renderer_factory=lambda s: Failing())
    render_dataset(cfg, b, frames=3, resume=True, quiet=True, sequence_factory=sf, renderer_factory=rf)
    assert tree_bytes(b) == tree_bytes(a)

    ds = simgi.dataset.open(a)
    mesh = ds.mesh()
    assert len(mesh.faces) == len(sf(cfg, 3).anatomy.mesh.faces)
    for f in ds:
        pts = f.points_world()
        assert len(pts) > 0.5 * ds.width * ds.height
        sample = pts[:: max(1, len(pts) // 2000)]
        _, dist, _ = trimesh.proximity.closest_point(mesh, sample)
        assert np.percentile(dist, 99) < DEPTH_ON_MESH_MM, np.percentile(dist, [50, 99, 100])


@pytest.mark.slow
def test_real_scene_sigkill_and_resume_in_new_processes(tmp_path):
    pytest.importorskip("simgi.sequence")
    pytest.importorskip("simgi.render")
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY)
    a, b = tmp_path / "a", tmp_path / "b"
    base = [sys.executable, "-m", "simgi.cli", "render", str(scene), "--frames", "6", "--quiet"]
    r = subprocess.run([*base, "-o", str(a)], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    proc = subprocess.Popen([*base, "-o", str(b)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while _done_frames(b) < 2 and proc.poll() is None and time.monotonic() - t0 < 900:
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    assert 2 <= _done_frames(b) < 6
    r = subprocess.run([*base, "-o", str(b), "--resume"], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    assert tree_bytes(b) == tree_bytes(a)


def test_real_peristalsis_writes_per_frame_meshes_that_the_depth_lies_on(real, tmp_path):
    import trimesh

    import simgi.dataset
    from tests.tolerances import DEPTH_ON_MESH_MM

    scene = real[0]
    out = tmp_path / "peri"
    assert main(["render", str(scene), "-o", str(out), "--frames", "2", "--quiet", "--no-albedo",
                 "--set", "peristalsis.enabled=true", "--set", "peristalsis.amplitude=0.5"]) == 0
    assert verify(out) == []
    ds = simgi.dataset.open(out)
    assert ds.frame_kinds[-1] == "mesh" and (out / "mesh" / "000001.ply").is_file()
    rest = ds.mesh()
    for f in ds:
        mesh = f.mesh()
        assert np.abs(mesh.vertices - rest.vertices).max() > 1.0  # the wave moved the wall
        sample = f.points_world()[::40]
        _, d, _ = trimesh.proximity.closest_point(mesh, sample)
        _, d_rest, _ = trimesh.proximity.closest_point(rest, sample)
        assert np.percentile(d, 99) < DEPTH_ON_MESH_MM < np.percentile(d_rest, 99)


def test_frame_counts_over_the_limit_are_refused_before_any_work(scene, tmp_path, capsys, monkeypatch):
    """``--frames`` above MAX_FRAMES is a usage error, and render_dataset refuses it for any sequence factory.

    Regression: the analytic factories skip the real scene's preflight, so ``--frames 2000001`` built and
    started rendering two million frames (a fuzz case that ran for hours in CI).
    """
    from simgi.config import MAX_FRAMES
    from simgi.dataset.writer import render_dataset
    from simgi.errors import DatasetError

    sf, rf = analytic.factories()
    monkeypatch.setattr(render_cmd, "SEQUENCE_FACTORY", sf)
    monkeypatch.setattr(render_cmd, "RENDERER_FACTORY", rf)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        main(["render", str(scene), "-o", str(out), "--frames", str(MAX_FRAMES + 1), "-q"])
    assert e.value.code == 2
    assert f"from 1 to {MAX_FRAMES}" in capsys.readouterr().err
    assert not out.exists()
    from simgi.config import load_scene

    with pytest.raises(DatasetError, match="frame count"):
        render_dataset(load_scene(scene), out, frames=MAX_FRAMES + 1, quiet=True, sequence_factory=sf,
                       renderer_factory=rf)
    assert not out.exists()
