"""recon import (frames without ground truth) and the reconstruction of such a dataset: the same estimated
path and map, bit for bit, as from the full rendered dataset; frames without signal are left out and named."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory) -> Path:
    from recon.validate.cache import ensure_rendered
    from simgi.config import load_scene

    cfg = load_scene(REPO / "scenes" / "open_stomach.toml",
                     ["camera.preset=naneye", "render.quality=preview", "render.spp=2", "seed=0", "anatomy.seed=0",
                      "lights.intensity=150.0"])
    path, _ = ensure_rendered(cfg, 8, tmp_path_factory.mktemp("import-cache"))
    return path


def _import(src: Path, camera: Path, out: Path, *extra: str) -> int:
    from recon.cli import main

    return main(["import", str(src), "--camera", str(camera), "-o", str(out), "-q", *extra])


def test_stripped_dataset_gives_the_same_path_and_map_bit_for_bit(rendered, tmp_path, capsys):
    from recon.cli import main
    from simgi.dataset.verify import verify

    stripped = tmp_path / "stripped"
    assert _import(rendered / "rgb", rendered / "camera.json", stripped) == 0
    assert verify(stripped) == []
    m = json.loads((stripped / "manifest.json").read_text())
    assert m["ground_truth"] is False and m["frame_kinds"] == ["rgb"]
    for i in range(8):  # the codes survive the import exactly
        assert (stripped / "rgb" / f"{i:06d}.png").read_bytes() == (rendered / "rgb" / f"{i:06d}.png").read_bytes()
    runs = {}
    for name, ds in (("full", rendered), ("stripped", stripped)):
        runs[name] = tmp_path / f"run-{name}"
        assert main(["run", str(ds), "-o", str(runs[name]), "--max-side", "16", "--deterministic", "-q"]) == 0
    a, b = runs["full"], runs["stripped"]
    assert (a / "poses.txt").read_bytes() == (b / "poses.txt").read_bytes()
    assert (a / "map.ply").read_bytes() == (b / "map.ply").read_bytes()
    for i in range(8):
        assert (a / "depth" / f"{i:06d}.png").read_bytes() == (b / "depth" / f"{i:06d}.png").read_bytes()
    run = json.loads((b / "run.json").read_text())
    assert run["path"]["registered"] >= 7 and run["config"]["sfm"]["deterministic"] is True
    assert run["path"]["sfm"]["num_threads"] == 1 and run["oracle_inputs"] == []
    assert (b / "sparse" / "images.txt").exists()
    capsys.readouterr()
    assert main(["evaluate", str(stripped), str(b), "-q"]) == 2
    assert "no ground truth" in capsys.readouterr().err


def test_black_frames_are_left_out_and_nothing_built_is_exit_2(rendered, tmp_path, capsys):
    from recon.cli import main

    frames = tmp_path / "black"
    frames.mkdir()
    for i in range(3):
        cv2.imwrite(str(frames / f"{i:03d}.png"), np.zeros((250, 250, 3), np.uint8))
    ds = tmp_path / "ds"
    assert _import(frames, rendered / "camera.json", ds) == 0
    out = tmp_path / "run"
    assert main(["run", str(ds), "-o", str(out), "-q"]) == 2
    err = capsys.readouterr().err
    assert "no frame gave depth" in err and "black frame" in err and "Traceback" not in err
    m = json.loads((out / "metrics.json").read_text())
    assert len(m["left_out"]) == 3 and all(v.startswith("black frame") for v in m["left_out"].values())


def test_one_frame_is_its_own_world_frame(rendered, tmp_path):
    from recon.cli import main

    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(rendered / "rgb" / "000003.png", one / "a.png")
    ds = tmp_path / "ds"
    assert _import(one, rendered / "camera.json", ds) == 0
    out = tmp_path / "run"
    assert main(["run", str(ds), "-o", str(out), "--max-side", "16", "-q"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["path"]["registered"] == 1 and "one frame" in run["path"]["method"]
    assert (out / "map.ply").exists()


def test_import_refuses_bad_input(rendered, tmp_path, capsys):
    src = tmp_path / "small"
    src.mkdir()
    cv2.imwrite(str(src / "a.png"), np.zeros((10, 12, 3), np.uint8))
    assert _import(src, rendered / "camera.json", tmp_path / "o1") == 2
    assert "12x10 px, camera.json says 250x250" in capsys.readouterr().err
    assert _import(tmp_path / "nothing", rendered / "camera.json", tmp_path / "o2") == 2
    assert "no such folder or video file" in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    assert _import(src, rendered / "camera.json", tmp_path / "full") == 2
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine"


def test_import_a_video(rendered, tmp_path):
    from simgi.dataset import open as open_dataset

    video = tmp_path / "v.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (250, 250))
    if not w.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for i in range(4):
        w.write(np.full((250, 250, 3), 40 + 10 * i, np.uint8))
    w.release()
    ds = tmp_path / "ds"
    assert _import(video, rendered / "camera.json", ds) == 0
    d = open_dataset(ds)
    assert len(d) == 4 and d.frame(1).time == pytest.approx(1 / 25.0)


def test_every_recon_command_reads_an_imported_dataset(rendered, tmp_path):
    from recon.cli import main

    ds = tmp_path / "ds"
    assert _import(rendered / "rgb", rendered / "camera.json", ds) == 0
    assert main(["preprocess", str(ds), "-o", str(tmp_path / "pp"), "-q"]) == 0
    assert main(["stitch", str(ds), "--frames", "0:4", "--no-blend", "-o", str(tmp_path / "st"), "-q"]) == 0
    assert main(["features", str(ds), "--frames", "0:4", "--gaps", "1", "--methods", "SIFT", "-o",
                 str(tmp_path / "ft"), "-q"]) == 0
    assert "No ground truth" in (tmp_path / "ft" / "features.md").read_text()


@pytest.mark.parametrize("args, needle", [
    (["--frames", "0:2:0"], "step must be a positive integer"),
    (["--voxel", "0"], "voxel_mm 0.0: expected a positive number"),
    (["--max-side", "0"], "max_side 0: expected at least 8"),
    (["--warm-start", "-1"], "warm_start -1: expected an integer >= 0"),
    (["--albedo", "nan"], "albedo nan"),
    (["--sfs", "tsai-shah", "--map", "fusion"], "fusion needs metric depth"),
    (["--poses", "no/such/file.txt"], "expected estimate, gt, none or an existing TUM file"),
])
def test_recon_run_argument_checks_are_one_error_line(rendered, tmp_path, capsys, args, needle):
    from recon.cli import main

    assert main(["run", str(rendered), "-o", str(tmp_path / "r"), "-q", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and err.count("error:") == 1


def test_warm_started_sfs_restarts_on_schedule_and_keeps_the_depth(rendered, tmp_path):
    """``warm_start=3``: frames 0, 3, 6 start afresh, the others from the previous depth; the depth error stays
    within :data:`tests.tolerances.SFS_WARM_START_EXTRA_PCT` of every-frame-afresh on the same frames."""
    import simgi.dataset
    from recon.evaluate import evaluate_run
    from recon.pipeline import RunConfig, reconstruct

    ds = simgi.dataset.open(rendered, verify_checksums=False)
    err = {}
    for warm in (0, 3):
        out = tmp_path / f"warm{warm}"
        reconstruct(ds, RunConfig(map="none", poses="none", warm_start=warm, sfs_solver="cg"), out)
        meta = json.loads((out / "run.json").read_text())
        flags = [meta["per_frame"][f"{i:06d}"]["warm_start"] for i in range(8)]
        assert flags == ([False] * 8 if warm == 0 else [False, True, True, False, True, True, False, True])
        err[warm] = evaluate_run(rendered, out)["depth"]["mean_rms_pct"]
    from tests import tolerances as tol

    assert err[3] <= err[0] + tol.SFS_WARM_START_EXTRA_PCT, err


def test_saturated_and_flat_frames_are_named(tmp_path, rendered):
    from recon.pipeline import signal_problem

    assert "saturated" in signal_problem(np.full((20, 20, 3), 1023, np.uint16), 10, 0)
    assert "flat frame" in signal_problem(np.full((20, 20, 3), 400, np.uint16), 10, 0)
    assert signal_problem(np.random.default_rng(0).integers(50, 900, (20, 20, 3)).astype(np.uint16), 10, 0) is None
    frames = tmp_path / "flat"
    frames.mkdir()
    for i in range(2):
        cv2.imwrite(str(frames / f"{i}.png"), np.full((250, 250, 3), 255, np.uint8))
    ds = tmp_path / "ds"
    assert _import(frames, rendered / "camera.json", ds) == 0
    from recon.cli import main

    assert main(["run", str(ds), "-o", str(tmp_path / "r"), "-q"]) == 2
    m = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert all(v.startswith("saturated frame") for v in m["left_out"].values())


def test_a_pose_file_far_from_any_stomach_is_refused(rendered, tmp_path, capsys):
    from recon.cli import main
    from simgi.dataset import open as open_dataset
    from simgi.poses import write_tum

    ds = open_dataset(rendered, verify_checksums=False)
    P = np.array([ds.frame(i).pose for i in range(8)])
    P[:, 0, 3] = 1e300
    write_tum(tmp_path / "far.txt", ds.times, P)
    assert main(["run", str(rendered), "-o", str(tmp_path / "r"), "--poses", str(tmp_path / "far.txt"), "-q"]) == 2
    assert "expected less than 1e+06 mm" in capsys.readouterr().err
