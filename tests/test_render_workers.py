"""``simgi render --workers N`` / ``--scheduler ADDR``: the same bytes as a serial render, retries, resume.

The CLI runs in a subprocess (its Dask workers are *spawned*, so the driver script has the ``__main__``
guard) with the exact analytic plane scene of :mod:`simgi.dataset.analytic` as its sequence and renderer
factories; the workers receive those factories pickled by value (cloudpickle). Everything is loopback.
The reference is a serial render in this process: every parallel result must equal it byte for byte,
``manifest.json`` included. One slow test does the same with the real Mitsuba renderer (NanEye preview).
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from simgi.cli import main
from simgi.commands import render as render_cmd
from simgi.dataset import analytic, verify
from simgi.dataset.writer import frame_task

REPO = Path(__file__).resolve().parents[1]
FRAMES = 12
#: A broken cluster must fail the test, never hang it (seconds per CLI run).
RUN_TIMEOUT_S = 240

# argv: delay_s markers_dir victim_frame CLI-args...; victim -1 = no crash. Each render attempt of frame i
# leaves a file attempt-i-<pid>-<n> in markers_dir; the first attempt of the victim SIGKILLs its process.
DRIVER = """
import itertools, os, signal, sys

from simgi.commands import render
from simgi.dataset import analytic

_count = itertools.count()


def factories(delay_s, markers, victim):
    seq_f, ren_f = analytic.factories(delay_s=delay_s)

    def renderer_factory(seq):
        r = ren_f(seq)
        inner = r.render

        def render_frame(i):
            if markers:
                open(os.path.join(markers, f"attempt-{i}-{os.getpid()}-{next(_count)}"), "w").close()
            if i == victim:
                try:
                    fd = os.open(os.path.join(markers, f"killed-{i}"), os.O_CREAT | os.O_EXCL | os.O_WRONLY)
                except FileExistsError:
                    pass
                else:
                    os.close(fd)
                    os.kill(os.getpid(), signal.SIGKILL)
            return inner(i)

        r.render = render_frame
        return r

    return seq_f, renderer_factory


if __name__ == "__main__":
    render.SEQUENCE_FACTORY, render.RENDERER_FACTORY = factories(float(sys.argv[1]), sys.argv[2],
                                                                 int(sys.argv[3]))
    from simgi.cli import main
    sys.exit(main(sys.argv[4:]))
"""


def tree_bytes(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _done_frames(out: Path) -> int:
    try:
        m = json.loads((out / "manifest.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return 0
    return sum(fr["status"] == "done" for fr in m["frames"])


def _attempts(markers: Path) -> dict[int, int]:
    out: dict[int, int] = {}
    for p in markers.glob("attempt-*"):
        i = int(p.name.split("-")[1])
        out[i] = out.get(i, 0) + 1
    return out


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("scene") / "plane.toml"
    p.write_text('name = "plane"\nseed = 11\n[render]\nspp = 4\n')
    return p


def _serial_in_process(scene: Path, out: Path, *extra: str) -> None:
    mp = pytest.MonkeyPatch()
    sf, rf = analytic.factories()
    mp.setattr(render_cmd, "SEQUENCE_FACTORY", sf)
    mp.setattr(render_cmd, "RENDERER_FACTORY", rf)
    try:
        assert main(["render", str(scene), "-o", str(out), "--frames", str(FRAMES), "--quiet", *extra]) == 0
    finally:
        mp.undo()


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory) -> Path:
    """An uninterrupted serial render, in process."""
    out = tmp_path_factory.mktemp("ref") / "ref"
    _serial_in_process(scene, out)
    return out


@pytest.fixture
def driver(tmp_path) -> Path:
    p = tmp_path / "driver.py"
    p.write_text(DRIVER)
    return p


def _cli(driver: Path, *args: str, delay: float = 0.0, markers: Path | str = "", victim: int = -1,
         **kw) -> list[str]:
    return [sys.executable, str(driver), str(delay), str(markers), str(victim), *args]


def _render_args(scene: Path, out: Path, *extra: str) -> list[str]:
    return ["render", str(scene), "-o", str(out), "--frames", str(FRAMES), *extra]


# ---- the worker's task, in process (no cluster): the same bytes as the serial writer ---------------------
def test_frame_task_returns_the_serial_render_files(reference):
    sf, rf = analytic.factories()
    m = json.loads((reference / "manifest.json").read_text())
    task = functools.partial(frame_task, cfg=m["config"], frames=FRAMES, kinds=m["frame_kinds"], bit_depth=10,
                             variant="analytic", version=m["generator"]["version"], cache_key="test-analytic",
                             sequence_factory=sf, renderer_factory=rf)
    for i in (0, 7):
        files, exposure = task(i)
        assert exposure == 1.0  # the analytic scene's fixed exposure
        assert sorted(files) == sorted(fr for fr in m["frames"][i]["files"])
        assert {rel: (reference / rel).read_bytes() for rel in files} == files


def test_frame_task_refuses_another_variant_or_version(reference):

    sf, rf = analytic.factories()
    m = json.loads((reference / "manifest.json").read_text())
    kw = dict(cfg=m["config"], frames=FRAMES, kinds=m["frame_kinds"], bit_depth=10, cache_key="test-refuse",
              sequence_factory=sf, renderer_factory=rf)
    with pytest.raises(ValueError, match="variant 'analytic', the manifest says 'llvm_ad_rgb'"):
        frame_task(0, variant="llvm_ad_rgb", version=m["generator"]["version"], **kw)
    with pytest.raises(ValueError, match="the render was started with simgi 0.0.0-other"):
        frame_task(0, variant="analytic", version="0.0.0-other", **kw)


def test_bad_parallel_options_are_user_errors(capsys, scene, tmp_path):
    for args, msg in ((["--workers", "0"], "--workers: 0: expected an integer >= 1"),
                      (["--retries", "-1"], "--retries: -1: expected an integer >= 0"),
                      (["--scheduler", "host:8786"], "--scheduler: 'host:8786': expected a Dask scheduler")):
        assert main(["render", str(scene), "-o", str(tmp_path / "o"), "--frames", "2", *args]) == 2
        err = capsys.readouterr().err
        assert msg in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()  # refused before any work


def test_unreachable_scheduler_fails_before_any_work(capsys, scene, tmp_path):
    import socket

    with socket.socket() as sock:  # a port that nothing listens on (bound, never listening)
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
        out = tmp_path / "o"
        assert main(["render", str(scene), "-o", str(out), "--scheduler", f"tcp://127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert f"--scheduler: 'tcp://127.0.0.1:{port}': nothing accepts connections at 127.0.0.1:{port}" in err, err
    assert "Traceback" not in err and not out.exists()


def test_frames_failing_after_retries_exit_1_and_point_to_resume(capsys, scene, tmp_path, monkeypatch):
    from simgi.parallel import TasksFailed

    def fails(*a, **kw):
        assert (kw["workers"], kw["scheduler"], kw["retries"]) == (3, None, 4)  # the options reach the writer
        raise TasksFailed({7: RuntimeError("boom")}, {0: {}, 1: {}})

    monkeypatch.setattr(render_cmd, "render_dataset", fails)
    out = tmp_path / "o"
    assert main(["render", str(scene), "-o", str(out), "--workers", "3", "--retries", "4"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"simgi: error: {out}: 1 of 3 tasks failed after retries (first: item 7: RuntimeError: boom)" in err
    assert "the 2 frames that finished are kept: run the same command with --resume" in err


def test_help_describes_parallel_rendering(capsys):
    with pytest.raises(SystemExit):
        main(["render", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    for text in ("--workers N", "--scheduler ADDRESS", "--retries N", "equal a serial render's"):
        assert text in out, text


# ---- local workers ------------------------------------------------------------------------------------------
def test_two_workers_give_the_serial_bytes(scene, reference, driver, tmp_path):
    out = tmp_path / "par"
    r = subprocess.run(_cli(driver, *_render_args(scene, out, "--workers", "2")), cwd=REPO, capture_output=True,
                       text=True, timeout=RUN_TIMEOUT_S)
    assert r.returncode == 0, r.stderr
    assert f"{FRAMES} rendered" in r.stdout and "2 local workers" in r.stdout, r.stdout
    assert tree_bytes(out) == tree_bytes(reference)
    assert verify(out) == []


def test_worker_killed_mid_frame_is_retried_every_frame_once(scene, reference, driver, tmp_path):
    out, markers = tmp_path / "crash", tmp_path / "markers"
    markers.mkdir()
    victim = 5
    r = subprocess.run(_cli(driver, *_render_args(scene, out, "--workers", "2"), markers=markers, victim=victim),
                       cwd=REPO, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert r.returncode == 0, r.stderr
    assert (markers / f"killed-{victim}").exists()  # the victim's worker really died
    attempts = _attempts(markers)
    assert sorted(attempts) == list(range(FRAMES))
    assert attempts[victim] >= 2  # rendered again after its worker died
    assert f"{FRAMES} frames ({FRAMES} rendered, 0 kept" in r.stdout, r.stdout
    m = json.loads((out / "manifest.json").read_text())
    assert [fr["status"] for fr in m["frames"]] == ["done"] * FRAMES and m["complete"]
    assert tree_bytes(out) == tree_bytes(reference)


def _kill_group_after(proc: subprocess.Popen, out: Path, frames_done: int, limit_s: float = 120) -> None:
    t0 = time.monotonic()
    while _done_frames(out) < frames_done and proc.poll() is None and time.monotonic() - t0 < limit_s:
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)  # the parent and its worker processes, at once
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def test_parallel_render_sigkilled_then_resumed_serially_gives_identical_bytes(scene, reference, driver,
                                                                              tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(_cli(driver, *_render_args(scene, out, "--workers", "2", "--quiet"), delay=0.3),
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    _kill_group_after(proc, out, 2)
    assert 2 <= _done_frames(out) < FRAMES
    assert any("not rendered" in p for p in verify(out))
    _serial_in_process(scene, out, "--resume")
    assert tree_bytes(out) == tree_bytes(reference)


@pytest.mark.slow
def test_serial_render_sigkilled_then_resumed_on_a_cluster_gives_identical_bytes(scene, reference, driver,
                                                                                 tmp_path):
    """Vice versa, and through ``--scheduler``: the cluster is started here, the CLI connects to it."""
    from simgi.parallel import local_cluster

    out = tmp_path / "killed"
    proc = subprocess.Popen(_cli(driver, *_render_args(scene, out, "--quiet"), delay=0.2), cwd=REPO,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    _kill_group_after(proc, out, 3)
    assert 3 <= _done_frames(out) < FRAMES
    with local_cluster(2) as client:
        address = client.scheduler.address
        r = subprocess.run(_cli(driver, *_render_args(scene, out, "--resume", "--scheduler", address)), cwd=REPO,
                           capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert r.returncode == 0, r.stderr
    assert f"cluster {address}" in r.stdout and "kept from before" in r.stdout, r.stdout
    assert tree_bytes(out) == tree_bytes(reference)


# ---- the real renderer ----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_real_naneye_preview_two_workers_equal_serial(tmp_path):
    pytest.importorskip("simgi.sequence")
    pytest.importorskip("simgi.render")
    scene = tmp_path / "tiny.toml"
    scene.write_text('name = "tiny"\nseed = 2\n[camera]\npreset = "naneye"\n[render]\nspp = 4\n'
                     'quality = "preview"\n[anatomy]\nresolution_mm = 6.0\n')
    base = [sys.executable, "-m", "simgi.cli", "render", str(scene), "--frames", "4"]
    a, b = tmp_path / "serial", tmp_path / "workers"
    r = subprocess.run([*base, "-o", str(a)], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([*base, "-o", str(b), "--workers", "2"], cwd=REPO, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr
    assert "2 local workers" in r.stdout, r.stdout
    assert json.loads((b / "manifest.json").read_text())["variant"] in ("llvm_ad_rgb", "scalar_rgb", "cuda_ad_rgb")
    assert tree_bytes(b) == tree_bytes(a)


# ---- per-frame meshes and frames that keep failing (in process; the workers import this module) ----------
class FailingRenderer:
    """The analytic renderer, except that frame ``bad`` always raises (picklable: module level)."""

    def __init__(self, seq, bad: int):
        self.inner, self.bad = analytic.PlaneRenderer(seq), bad
        self.variant = self.inner.variant

    def describe(self) -> dict:
        return self.inner.describe()

    def render(self, i: int):
        if i == self.bad:
            raise RuntimeError(f"frame {i} cannot be rendered")
        return self.inner.render(i)


@pytest.mark.slow
def test_moving_plane_meshes_and_a_failing_frame_with_workers(scene, tmp_path):
    """Per-frame meshes come back from the workers like the images; a frame that fails after its retries
    stops the command with exit 1 naming it, keeps every other frame, and ``--resume`` completes the
    dataset to the serial bytes."""
    from simgi.config import load_scene
    from simgi.dataset.writer import render_dataset
    from simgi.parallel import TasksFailed

    cfg = load_scene(scene)
    sf, rf = analytic.factories(moving_plane=True)
    ref, par = tmp_path / "ref", tmp_path / "par"
    render_dataset(cfg, ref, frames=6, quiet=True, sequence_factory=sf, renderer_factory=rf)
    assert (ref / "mesh" / "000005.ply").is_file()
    with pytest.raises(TasksFailed) as e:
        render_dataset(cfg, par, frames=6, quiet=True, sequence_factory=sf, workers=2, retries=1,
                       renderer_factory=functools.partial(FailingRenderer, bad=4))
    assert list(e.value.failed) == [4] and sorted(e.value.results) == [0, 1, 2, 3, 5]
    assert _done_frames(par) == 5
    s = render_dataset(cfg, par, frames=6, quiet=True, resume=True, sequence_factory=sf, renderer_factory=rf,
                       workers=2)
    assert (s.rendered, s.reused, s.engine) == (1, 5, "serial")  # one frame left: no cluster for it
    assert tree_bytes(par) == tree_bytes(ref)
