"""End-to-end regression gate: render a small NanEye sequence, reconstruct it with the pipeline every
command uses (:func:`recon.pipeline.reconstruct`: estimated camera path, near-light SfS, fusion), score it
against ground truth, and fail when an error exceeds the threshold stored in tests/e2e_gate.toml (see the
rule there).

The gate is shown to be sensitive: the same gate with vignetting correction switched off must fail, and so
must the gate whose pose estimation is replaced by identity poses.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
GATE = tomllib.loads((REPO / "tests" / "e2e_gate.toml").read_text())


def exceeded(result: dict, thresholds: dict) -> list[str]:
    """Names (with value and threshold) of the gate figures that exceed their thresholds (NaN exceeds)."""
    bad = []
    for key, limit in thresholds.items():
        v = float(result.get(key, float("nan")))  # a figure the run did not produce exceeds
        if not v <= float(limit):
            bad.append(f"{key} = {v:.4g} > {limit}")
    return bad


@pytest.fixture(scope="module")
def gate_dataset(tmp_path_factory) -> Path:
    from recon.validate.cache import ensure_rendered
    from simgi.config import load_scene

    s = GATE["scene"]
    cfg = load_scene(REPO / s["file"], s["overrides"])
    path, rendered = ensure_rendered(cfg, int(s["frames"]), tmp_path_factory.mktemp("gate-cache"))
    assert rendered
    return path


def _run(dataset: Path, out: Path, **switches) -> dict:
    from recon.pipeline import RunConfig
    from recon.sfm import SfmOptions
    from recon.validate.pipeline import reconstruct_and_score

    cfg = dataclasses.replace(RunConfig(**GATE["pipeline"], sfm=SfmOptions(deterministic=True)), **switches)
    r = reconstruct_and_score(dataset, list(range(int(GATE["scene"]["frames"]))), cfg, out)
    for k, v in (r.get("path") or {}).items():  # camera-path figures beside the depth and map ones
        r[f"path_{k}"] = v
    if "path_scale_error_pct" in r:
        r["path_abs_scale_error_pct"] = abs(r["path_scale_error_pct"])
    return r


@pytest.fixture(scope="module")
def gate_full(gate_dataset, tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("gate-full") / "full"
    return _run(gate_dataset, out), out


def test_path_error_matches_evo_on_the_gate_run(gate_dataset, gate_full):
    """ATE / RPE of the path SfM estimated on a rendered sequence: recon.pose_error equals evo's to 1e-6."""
    from recon.evaluate import read_run_poses
    from simgi.dataset import open as open_dataset
    from tests.test_pose_error import assert_matches_evo

    ds = open_dataset(gate_dataset, verify_checksums=False)
    est = read_run_poses(gate_full[1] / "poses.txt", ds)
    frames = sorted(est)
    assert len(frames) >= 10
    assert_matches_evo(np.array([est[f] for f in frames]), np.array([ds.frame(f).pose for f in frames]))


def test_gate(gate_full):
    r = gate_full[0]
    print(f"gate: depth {r['depth_rms_pct']:.3f} % ({r['depth_alignment']}), map {r['map_rms_mm']:.4f} mm "
          f"({r['map_alignment']}), path: {r['registered']}/{r['of']} registered, ATE Sim(3) "
          f"{r.get('path_ate_sim3_mm', float('nan')):.4f} mm, scale error "
          f"{r.get('path_scale_error_pct', float('nan')):.3f} %")
    assert r["error"] is None and r["poses"] == "estimate" and not r["oracle"]
    assert r["depth_alignment"] == "none" and r["map_alignment"] == "icp-rigid"
    bad = exceeded(r, GATE["thresholds"])
    assert not bad, "end-to-end gate failed: " + "; ".join(bad)


def test_gate_sensitive(gate_dataset, tmp_path):
    """Vignetting correction off in the pipeline: the gate must fail (it would catch that regression)."""
    r = _run(gate_dataset, tmp_path / "novig", vignetting=False)
    print(f"gate without vignetting correction: depth {r['depth_rms_pct']:.3f} %, map {r['map_rms_mm']:.4f} mm")
    bad = exceeded(r, GATE["thresholds"])
    assert bad, f"the gate did not notice vignetting correction switched off: {r}"
    assert r["depth_rms_pct"] > GATE["thresholds"]["depth_rms_pct"]


def test_gate_fails_with_identity_poses(gate_dataset, tmp_path):
    """Pose estimation replaced by identity poses (every frame at the first camera): the gate must fail."""
    from simgi.dataset import open as open_dataset
    from simgi.poses import write_tum

    ds = open_dataset(gate_dataset, verify_checksums=False)
    n = int(GATE["scene"]["frames"])
    tum = tmp_path / "identity.txt"
    write_tum(tum, ds.times[:n], np.tile(np.eye(4), (n, 1, 1)))
    r = _run(gate_dataset, tmp_path / "identity", poses=str(tum))
    print(f"gate with identity poses: depth {r['depth_rms_pct']:.3f} %, map {r['map_rms_mm']:.4f} mm")
    bad = exceeded(r, GATE["thresholds"])
    assert bad, f"the gate did not notice identity poses: {r}"
    assert r["path_ate_sim3_mm"] > GATE["thresholds"]["path_ate_sim3_mm"]


def test_exceeded_names_each_figure():
    assert exceeded({"a": 1.0, "b": 3.0}, {"a": 2.0, "b": 2.0}) == ["b = 3 > 2.0"]
    assert exceeded({"a": float("nan")}, {"a": 2.0}) == ["a = nan > 2.0"]
    assert exceeded({"a": 2.0}, {"a": 2.0}) == []


def test_anchored_depth_on_the_gate_run(gate_dataset, gate_full, tmp_path):
    """RunConfig.anchors on the gate's frames (their SfS depth reused): every frame is corrected by the points of
    the estimated path, the uncorrected maps are kept in depth_sfs/, and the per-frame depth error goes down."""
    import json

    r0, out0 = gate_full
    r = _run(gate_dataset, tmp_path / "anchored", anchors=True, depth_dir=str(out0 / "depth"))
    meta = json.loads((tmp_path / "anchored" / "run.json").read_text())
    n = int(GATE["scene"]["frames"])
    assert r["error"] is None and "+anchors" in r["label"]
    assert meta["anchors"]["frames"] == n and len(list((tmp_path / "anchored" / "depth_sfs").glob("*.png"))) == n
    assert all(f["anchors"]["applied"] for f in meta["per_frame"].values())
    print(f"anchored gate: depth {r['depth_rms_pct']:.3f} % (without: {r0['depth_rms_pct']:.3f} %), map "
          f"{r['map_rms_mm']:.4f} mm (without: {r0['map_rms_mm']:.4f} mm)")
    assert r["depth_rms_pct"] < r0["depth_rms_pct"]
