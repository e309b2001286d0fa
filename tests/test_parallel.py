"""simgi.parallel: serial, local-pool and cluster runs give the same files; lost tasks are retried.

Everything runs on loopback (127.0.0.1). The task functions live at module level so that the Dask worker
processes (spawned, with this process's ``sys.path``) can import them.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simgi.errors import ConfigError
from simgi.io import atomic_write_bytes
from simgi.parallel import TasksFailed, clear_process_cache, local_cluster, process_cache, run_tasks

#: A broken cluster must fail a test, never hang it (seconds).
RUN_TIMEOUT_S = 60
N_ITEMS = 6
SEED = 11


# ---- deterministic fake frame task (stands in for "render frame i and write its files") ----------------


def fake_image(seed: int, i: int) -> np.ndarray:
    """(48, 64, 3) uint8: seeded noise plus a gradient, a known answer per (seed, i)."""
    rng = np.random.default_rng([seed, i])
    ramp = np.linspace(0, 128, 64)[None, :, None]
    return np.clip(rng.integers(0, 128, (48, 64, 3)) + ramp, 0, 255).astype(np.uint8)


def fake_frame(i: int, *, out: str, seed: int = SEED) -> str:
    """Write rgb/NNNNNN.png (atomic) and depth/NNNNNN.png for frame ``i``; return the rgb file's sha256."""
    img = fake_image(seed, i)
    rgb = cv2.imencode(".png", img)[1].tobytes()
    depth = cv2.imencode(".png", (img[..., 0].astype(np.uint16) * 100))[1].tobytes()
    atomic_write_bytes(Path(out) / "rgb" / f"{i:06d}.png", rgb)
    atomic_write_bytes(Path(out) / "depth" / f"{i:06d}.png", depth)
    return hashlib.sha256(rgb).hexdigest()


def _first_time(markers: str, i: int) -> bool:
    """True exactly once per (markers, i) across processes (O_EXCL marker file)."""
    try:
        fd = os.open(Path(markers) / f"ran-{i}", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return False
    os.close(fd)
    return True


def crash_once(i: int, *, out: str, markers: str, victim: int) -> str:
    """Frame task whose process is SIGKILLed the first time it runs item ``victim``."""
    if i == victim and _first_time(markers, i):
        os.kill(os.getpid(), signal.SIGKILL)
    return fake_frame(i, out=out)


def raise_once(i: int, *, out: str, markers: str, victim: int) -> str:
    """Frame task that raises the first time it runs item ``victim``."""
    if i == victim and _first_time(markers, i):
        raise RuntimeError(f"transient failure of item {i}")
    return fake_frame(i, out=out)


def always_fail(i: int, *, out: str, attempts: str, bad: int) -> str:
    """Frame task that always raises for item ``bad``, recording one file per attempt."""
    if i == bad:
        (Path(attempts) / f"attempt-{uuid.uuid4().hex}").touch()
        raise ValueError(f"item {i} is broken")
    return fake_frame(i, out=out)


def whoami(i: int) -> int:
    time.sleep(0.3)
    return os.getpid()


def cached_token(i: int) -> tuple[int, str]:
    """(pid, token of this process's cached object): one token per process if the cache works."""
    return os.getpid(), process_cache(("token",), lambda: uuid.uuid4().hex)


def tree(root: Path) -> dict[str, bytes]:
    """relative path -> bytes of every file under ``root``."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def expected_tree(seed: int = SEED, n: int = N_ITEMS) -> set[str]:
    return {f"{kind}/{i:06d}.png" for kind in ("rgb", "depth") for i in range(n)}


# ---- fixtures -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    """Reference: the serial run's files and results."""
    out = tmp_path_factory.mktemp("serial")
    results = run_tasks(functools.partial(fake_frame, out=str(out)), range(N_ITEMS), progress=False)
    return tree(out), results


@pytest.fixture(scope="module")
def cluster():
    """An 'existing' 2-worker cluster on loopback (tests reach it through its tcp:// address)."""
    with local_cluster(2, retries=2, start_timeout=RUN_TIMEOUT_S) as client:
        yield client


@pytest.fixture
def cluster_address(cluster):
    """The cluster's address, once both workers are up (a test before may have killed one)."""
    cluster.wait_for_workers(2, timeout=RUN_TIMEOUT_S)
    return cluster.scheduler.address


class Recorder:
    def __init__(self):
        self.calls: list = []

    def __call__(self, item, result):
        self.calls.append((item, result))


# ---- serial -------------------------------------------------------------------------------------------


def test_serial_writes_the_known_images(serial_run):
    files, results = serial_run
    assert set(files) == expected_tree()
    for i in range(N_ITEMS):
        decoded = cv2.imdecode(np.frombuffer(files[f"rgb/{i:06d}.png"], np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(decoded, fake_image(SEED, i))
        assert results[i] == hashlib.sha256(files[f"rgb/{i:06d}.png"]).hexdigest()
    assert list(results) == list(range(N_ITEMS))


def test_serial_retries_an_exception(tmp_path, serial_run):
    out, markers = tmp_path / "out", tmp_path / "m"
    markers.mkdir()
    rec = Recorder()
    res = run_tasks(functools.partial(raise_once, out=str(out), markers=str(markers), victim=3),
                    range(N_ITEMS), retries=1, on_result=rec, progress=False)
    assert (markers / "ran-3").exists()  # the failure really happened
    assert res == serial_run[1]
    assert sorted(i for i, _ in rec.calls) == list(range(N_ITEMS))
    assert tree(out) == serial_run[0]


def test_serial_reports_a_permanent_failure_and_keeps_the_rest(tmp_path, serial_run):
    out, attempts = tmp_path / "out", tmp_path / "a"
    attempts.mkdir()
    rec = Recorder()
    with pytest.raises(TasksFailed) as ei:
        run_tasks(functools.partial(always_fail, out=str(out), attempts=str(attempts), bad=4),
                  range(N_ITEMS), retries=2, on_result=rec, progress=False)
    assert list(ei.value.failed) == [4] and isinstance(ei.value.failed[4], ValueError)
    assert len(list(attempts.iterdir())) == 3  # 1 run + 2 retries
    assert sorted(ei.value.results) == [0, 1, 2, 3, 5]
    assert sorted(i for i, _ in rec.calls) == [0, 1, 2, 3, 5]


# ---- local pool ---------------------------------------------------------------------------------------


def test_local_pool_is_byte_identical_to_serial(tmp_path, serial_run):
    rec = Recorder()
    res = run_tasks(functools.partial(fake_frame, out=str(tmp_path)), range(N_ITEMS), workers=2,
                    on_result=rec, progress=False, timeout=RUN_TIMEOUT_S)
    assert tree(tmp_path) == serial_run[0]
    assert res == serial_run[1] and list(res) == list(range(N_ITEMS))
    assert sorted(rec.calls) == sorted(serial_run[1].items())  # each item reported exactly once


def test_cluster_survives_a_killed_worker(tmp_path, serial_run, cluster_address):
    out, markers = tmp_path / "out", tmp_path / "m"
    markers.mkdir()
    rec = Recorder()
    res = run_tasks(functools.partial(crash_once, out=str(out), markers=str(markers), victim=2),
                    range(N_ITEMS), scheduler=cluster_address, retries=2, on_result=rec, progress=False,
                    timeout=RUN_TIMEOUT_S)
    assert (markers / "ran-2").exists()  # a worker really died running item 2
    assert res == serial_run[1]
    assert sorted(i for i, _ in rec.calls) == list(range(N_ITEMS))  # none lost, none duplicated
    files = tree(out)
    assert files == serial_run[0]  # every frame exactly once, same bytes, no stray temp files


def test_results_lost_with_a_dead_worker_are_recomputed(tmp_path, serial_run, cluster_address):
    """Tasks finished on a worker that dies before the parent fetched their results are not lost.

    The parent is held up in its first ``on_result`` call while the other tasks finish on the workers
    and item 5 then kills its worker, taking the results held there with it.
    """
    out, markers = tmp_path / "out", tmp_path / "m"
    markers.mkdir()
    calls = []

    def slow_first(item, result):
        if not calls:
            time.sleep(2.0)
        calls.append(item)

    res = run_tasks(functools.partial(crash_once, out=str(out), markers=str(markers), victim=5),
                    range(N_ITEMS), scheduler=cluster_address, retries=2, on_result=slow_first, progress=False,
                    timeout=RUN_TIMEOUT_S)
    assert (markers / "ran-5").exists()
    assert res == serial_run[1] and sorted(calls) == list(range(N_ITEMS))
    assert tree(out) == serial_run[0]


def test_local_pool_reports_a_lost_task_when_retries_are_spent(tmp_path):
    out, markers = tmp_path / "out", tmp_path / "m"
    markers.mkdir()
    rec = Recorder()
    with pytest.raises(TasksFailed) as ei:
        run_tasks(functools.partial(crash_once, out=str(out), markers=str(markers), victim=5),
                  range(N_ITEMS), workers=2, retries=0, on_result=rec, progress=False, timeout=RUN_TIMEOUT_S)
    failed, done = set(ei.value.failed), set(ei.value.results)
    assert 5 in failed and not failed & done and failed | done == set(range(N_ITEMS))
    assert sorted(i for i, _ in rec.calls) == sorted(done)
    assert type(ei.value.failed[5]).__name__ == "KilledWorker"


def test_cluster_uses_separate_processes(cluster, cluster_address):
    pids = run_tasks(whoami, range(4), scheduler=cluster, progress=False, timeout=RUN_TIMEOUT_S)  # a Client
    assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()


# ---- existing cluster (tcp address) -------------------------------------------------------------------


def test_cluster_by_address_is_byte_identical_to_serial(tmp_path, serial_run, cluster_address):
    assert cluster_address.startswith("tcp://127.0.0.1:")
    res = run_tasks(functools.partial(fake_frame, out=str(tmp_path)), range(N_ITEMS),
                    scheduler=cluster_address, progress=False, timeout=RUN_TIMEOUT_S)
    assert tree(tmp_path) == serial_run[0] and res == serial_run[1]


def test_cluster_retries_an_exception(tmp_path, serial_run, cluster_address):
    out, markers = tmp_path / "out", tmp_path / "m"
    markers.mkdir()
    res = run_tasks(functools.partial(raise_once, out=str(out), markers=str(markers), victim=0),
                    range(N_ITEMS), scheduler=cluster_address, retries=1, progress=False,
                    timeout=RUN_TIMEOUT_S)
    assert (markers / "ran-0").exists()
    assert res == serial_run[1] and tree(out) == serial_run[0]


def test_cluster_reports_a_permanent_failure_and_keeps_the_rest(tmp_path, cluster_address):
    out, attempts = tmp_path / "out", tmp_path / "a"
    attempts.mkdir()
    rec = Recorder()
    with pytest.raises(TasksFailed) as ei:
        run_tasks(functools.partial(always_fail, out=str(out), attempts=str(attempts), bad=1),
                  range(N_ITEMS), scheduler=cluster_address, retries=1, on_result=rec, progress=False,
                  timeout=RUN_TIMEOUT_S)
    assert list(ei.value.failed) == [1] and isinstance(ei.value.failed[1], ValueError)
    assert len(list(attempts.iterdir())) == 2  # 1 run + 1 retry
    assert sorted(i for i, _ in rec.calls) == [0, 2, 3, 4, 5]
    assert set(tree(out)) == expected_tree() - {"rgb/000001.png", "depth/000001.png"}


def two_sequences_frame(item: tuple[int, int], *, out: str) -> str:
    """Frame ``i`` of sequence ``s`` (seed ``SEED + s``) into out/seq{s}/."""
    s, i = item
    return fake_frame(i, out=str(Path(out) / f"seq{s}"), seed=SEED + s)


def test_frames_of_several_sequences_in_one_run(tmp_path, cluster_address):
    items = [(s, i) for s in (0, 1) for i in range(N_ITEMS)]
    serial = run_tasks(functools.partial(two_sequences_frame, out=str(tmp_path / "a")), items, progress=False)
    pool = run_tasks(functools.partial(two_sequences_frame, out=str(tmp_path / "b")), items,
                     scheduler=cluster_address, progress=False, timeout=RUN_TIMEOUT_S)
    assert list(pool) == items and pool == serial
    assert tree(tmp_path / "a") == tree(tmp_path / "b") and len(tree(tmp_path / "b")) == 4 * N_ITEMS
    assert serial[(0, 2)] != serial[(1, 2)]  # the sequences differ


def user_mistake(i: int, *, out: str) -> str:
    if i == 2:
        raise ConfigError("scene.toml", "camera.preset", "nope", "naneye, potensic or voyager")
    return fake_frame(i, out=out)


@pytest.mark.parametrize("engine", ["serial", "cluster"])
def test_a_user_error_in_a_task_reaches_the_caller(tmp_path, engine, request):
    kw = {"scheduler": request.getfixturevalue("cluster_address")} if engine == "cluster" else {}
    rec = Recorder()
    with pytest.raises(ValueError, match="camera.preset"):
        run_tasks(functools.partial(user_mistake, out=str(tmp_path)), range(N_ITEMS), on_result=rec,
                  progress=False, timeout=RUN_TIMEOUT_S, **kw)
    assert sorted(i for i, _ in rec.calls) == [0, 1, 3, 4, 5]


def flaky_square(item: int, *, markers: str, flaky: frozenset) -> int:
    """item**2, after raising once for every item in ``flaky``."""
    if item in flaky and _first_time(markers, item):
        raise OSError(f"transient failure of {item}")
    return item * item


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(items=st.lists(st.integers(-50, 50), unique=True, max_size=12), data=st.data())
def test_every_item_reported_once_whatever_fails_transiently(tmp_path_factory, cluster_address, items, data):
    flaky = frozenset(data.draw(st.sets(st.sampled_from(items))) if items else ())
    markers = tmp_path_factory.mktemp("flaky")
    rec = Recorder()
    res = run_tasks(functools.partial(flaky_square, markers=str(markers), flaky=flaky), items,
                    scheduler=cluster_address, retries=1, on_result=rec, progress=False, timeout=RUN_TIMEOUT_S)
    assert res == {i: i * i for i in items} and list(res) == items
    assert sorted(rec.calls) == sorted(res.items())
    assert {int(p.name.removeprefix("ran-")) for p in markers.iterdir()} == set(flaky)


def test_process_cache_builds_once_per_worker(cluster_address):
    res = run_tasks(cached_token, range(8), scheduler=cluster_address, progress=False, timeout=RUN_TIMEOUT_S)
    tokens_by_pid: dict[int, set] = {}
    for pid, token in res.values():
        tokens_by_pid.setdefault(pid, set()).add(token)
    assert all(len(t) == 1 for t in tokens_by_pid.values())
    assert len({t for ts in tokens_by_pid.values() for t in ts}) == len(tokens_by_pid)


# ---- a cluster started with the `dask` command line, one worker killed from outside ----------------------


def slow_frame(i: int, *, out: str) -> str:
    time.sleep(0.3)
    return fake_frame(i, out=out)


def _dask_cli(*args: str, env: dict) -> subprocess.Popen:
    dask = Path(sys.executable).parent / "dask"
    cmd = [str(dask), *args] if dask.exists() else [sys.executable, "-m", "dask", *args]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)


def test_dask_cli_cluster_survives_a_worker_killed_from_outside(tmp_path, serial_run):
    """`dask scheduler` + 2 `dask worker --no-nanny` on 127.0.0.1; SIGKILL one worker after the first result.

    Without a nanny the killed worker never comes back: its running task and the results it held are
    rescheduled on the survivor, and every frame still arrives exactly once with the serial run's bytes.
    """
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO / "tests"), str(REPO)]))
    sched_file = tmp_path / "scheduler.json"
    procs = [_dask_cli("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                       "--scheduler-file", str(sched_file), env=env)]
    try:
        deadline = time.monotonic() + RUN_TIMEOUT_S
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        workers = [_dask_cli("worker", "--scheduler-file", str(sched_file), "--nthreads", "1", "--no-nanny",
                             "--host", "127.0.0.1", "--no-dashboard", env=env) for _ in range(2)]
        procs += workers
        from distributed import Client

        with Client(address, timeout=RUN_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=RUN_TIMEOUT_S)
            calls = []

            def kill_one(item, result):
                if not calls:
                    os.kill(workers[0].pid, signal.SIGKILL)
                calls.append(item)

            res = run_tasks(functools.partial(slow_frame, out=str(tmp_path / "out")), range(N_ITEMS),
                            scheduler=address, retries=2, on_result=kill_one, progress=False,
                            timeout=RUN_TIMEOUT_S)
            assert workers[0].wait(timeout=10) == -signal.SIGKILL
            assert len(client.scheduler_info()["workers"]) == 1
        assert res == serial_run[1] and sorted(calls) == list(range(N_ITEMS))
        # a worker killed inside an atomic write leaves its temp file (never a partial frame); the next render
        # into the folder deletes such files (simgi.dataset.output.stale_tmp_files)
        from simgi.dataset.output import stale_tmp_files

        leftovers = stale_tmp_files(tmp_path / "out")
        assert len(leftovers) <= 1, leftovers
        for t in leftovers:
            t.unlink()
        assert tree(tmp_path / "out") == serial_run[0]
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except Exception:  # last resort: never leave processes behind
                p.kill()


# ---- process cache, validation ------------------------------------------------------------------------


def test_process_cache_is_lru():
    clear_process_cache()
    builds = []

    def make(k):
        return lambda: builds.append(k) or f"obj-{k}"

    assert process_cache("a", make("a"), maxsize=2) == "obj-a"
    assert process_cache("b", make("b"), maxsize=2) == "obj-b"
    assert process_cache("a", make("a"), maxsize=2) == "obj-a"  # hit; "a" now most recent
    assert process_cache("c", make("c"), maxsize=2) == "obj-c"  # evicts "b"
    assert process_cache("a", make("a"), maxsize=2) == "obj-a"
    assert process_cache("b", make("b"), maxsize=2) == "obj-b"  # rebuilt
    assert builds == ["a", "b", "c", "b"]
    clear_process_cache()


@pytest.mark.parametrize("kwargs, fragment", [
    ({"workers": 0}, "--workers"),
    ({"workers": 2.5}, "--workers"),
    ({"retries": -1}, "--retries"),
    ({"scheduler": "localhost:8786"}, "--scheduler"),
])
def test_bad_options_are_user_errors(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        run_tasks(whoami, [0], progress=False, **kwargs)


def test_unreachable_scheduler_is_a_user_error():
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="cannot connect"):
        run_tasks(whoami, [0], scheduler="tcp://127.0.0.1:9", start_timeout=2, progress=False)
    assert time.monotonic() - t0 < 20


def test_no_items_start_nothing():
    t0 = time.monotonic()
    assert run_tasks(whoami, [], workers=4, progress=False) == {}
    assert time.monotonic() - t0 < 0.5


def test_duplicate_items_are_rejected():
    with pytest.raises(ValueError, match="duplicate item 3"):
        run_tasks(whoami, [1, 3, 3], progress=False)


# ---- bench runner (bench/run.py) ----------------------------------------------------------------------

REPO = Path(__file__).resolve().parents[1]


def test_bench_runner_collects_outputs_and_reports_failures(tmp_path):
    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "bench_ok.py").write_text("print('| metric | value |\\n|---|---|\\n| answer | 42 |')\n")
    (bench / "bench_bad.py").write_text(
        "import sys\nprint('| partial | 1 |')\nprint('boom: the reason', file=sys.stderr)\nsys.exit(3)\n")
    (bench / "bench_hang.py").write_text("import time\nprint('started', flush=True)\ntime.sleep(60)\n")
    (bench / "helper.py").write_text("raise SystemExit('not a bench script; must not run')\n")
    out = tmp_path / "results.md"
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, str(REPO / "bench" / "run.py"), "--bench-dir", str(bench), "-o", str(out),
                        "--timeout", "3", "--no-variant-probe", "-q"], capture_output=True, text=True, timeout=60)
    assert time.monotonic() - t0 < 30  # the hanging script was stopped at its timeout
    assert p.returncode == 1, p.stderr
    text = out.read_text()
    assert "| CPU cores |" in text and "| mitsuba |" in text and "| Python |" in text
    assert "| bench_ok.py | ok |" in text and "| answer | 42 |" in text
    assert "| bench_bad.py | FAILED (exit 3) |" in text and "boom: the reason" in text and "| partial | 1 |" in text
    assert "| bench_hang.py | TIMEOUT |" in text and "started" in text
    assert "helper.py" not in text
    # sections in sorted order; a clean selection exits 0
    assert text.index("## bench_bad.py") < text.index("## bench_hang.py") < text.index("## bench_ok.py")
    p = subprocess.run([sys.executable, str(REPO / "bench" / "run.py"), "ok", "--bench-dir", str(bench), "-o",
                        str(out), "--no-variant-probe", "-q"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "bench_bad.py" not in out.read_text()
    p = subprocess.run([sys.executable, str(REPO / "bench" / "run.py"), "nosuch", "--bench-dir", str(bench),
                        "--no-variant-probe"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "nosuch" in p.stderr


# ---- real Mitsuba renders -----------------------------------------------------------------------------


#: The scene of the real-renderer test: default stomach with peristalsis, NanEye, preview, 1 spp, coarse.
TINY_SCENE = ("render.spp=1", "render.quality=preview", "camera.preset=naneye", "anatomy.resolution_mm=4.0",
              "material.texture_px_per_mm=2.0")


def _sequence_renderer(cfg_dict: dict, frames: int):
    from simgi.config import scene_from_dict
    from simgi.render import Renderer
    from simgi.sequence import Sequence

    return Renderer(Sequence.from_config(scene_from_dict(cfg_dict), frames=frames))


def scene_frame(i: int, *, cfg: dict, frames: int, out: str) -> dict[str, str]:
    """Render frame ``i`` of the scene ``cfg`` (one Renderer per process); write rgb/depth/normal/specular."""
    from simgi.config import scene_from_dict
    from simgi.dataset import format as fmt
    from simgi.dataset.writer import encode_frame_files

    key = ("test-renderer", scene_from_dict(cfg).hash(), frames)
    renderer = process_cache(key, lambda: _sequence_renderer(cfg, frames))
    t = renderer.render(i)
    files = encode_frame_files(("rgb", "depth", "normal", "specular"), i, t, bit_depth=renderer.camera.bit_depth)
    for rel, data in files.items():
        atomic_write_bytes(Path(out) / rel, data)
    return {"variant": renderer.variant, **{rel: fmt.sha256(data) for rel, data in files.items()}}


def test_renderer_frames_on_two_workers_are_byte_identical_to_serial(tmp_path, cluster_address):
    """simgi.render.Renderer on a simgi.sequence.Sequence (stomach, peristalsis on): 4 frames, same bytes."""
    pytest.importorskip("simgi.sequence")
    from simgi.config import load_scene
    from simgi.mitsuba import choose_variant

    # the parent resolves the variant once and hands it to the workers (as a dataset writer should):
    # a fresh worker could otherwise pick llvm where this process, if drjit was imported before
    # simgi.mitsuba, can only use scalar_rgb
    variant = choose_variant("auto").variant
    if variant == "scalar_rgb":  # measured: ~170 s here instead of ~15 s with llvm_ad_rgb
        pytest.skip("only scalar_rgb is usable in this process: too slow for the default suite")
    cfg = load_scene(REPO / "scenes" / "stomach.toml", (*TINY_SCENE, f"render.variant={variant}"))
    assert cfg.peristalsis.enabled  # every frame moves the mesh's vertices (BVH rebuild) on each worker
    task = functools.partial(scene_frame, cfg=cfg.to_dict(), frames=4)
    serial = run_tasks(functools.partial(task, out=str(tmp_path / "serial")), range(4), progress=False)
    clear_process_cache()
    pool = run_tasks(functools.partial(task, out=str(tmp_path / "pool")), [3, 1, 2, 0],
                     scheduler=cluster_address, progress=False, timeout=RUN_TIMEOUT_S * 3)
    a, b = tree(tmp_path / "serial"), tree(tmp_path / "pool")
    assert len(a) == 16 and a == b and serial == pool
    assert len({serial[i][f"rgb/{i:06d}.png"] for i in range(4)}) == 4  # four different frames


def test_command_line_options_are_validated():
    import argparse

    from simgi.parallel import add_arguments, options_from_args

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert options_from_args(p.parse_args(["--workers", "3", "--retries", "0"])) == {
        "workers": 3, "scheduler": None, "retries": 0}
    assert options_from_args(p.parse_args(["--scheduler", "tcp://10.0.0.5:8786"]))["scheduler"] == "tcp://10.0.0.5:8786"
    with pytest.raises(ValueError, match="--workers: 0"):
        options_from_args(p.parse_args(["--workers", "0"]))
    with pytest.raises(ValueError, match="--scheduler: 'http://x:1/a'"):
        options_from_args(p.parse_args(["--scheduler", "http://x:1/a"]))
