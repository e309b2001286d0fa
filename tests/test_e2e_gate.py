"""End-to-end regression gate: render a small NanEye sequence, reconstruct it, score it against ground
truth, and fail when an error exceeds the threshold stored in tests/e2e_gate.toml (see the rule there).

The gate is shown to be sensitive: the same gate with vignetting correction switched off must fail.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
GATE = tomllib.loads((REPO / "tests" / "e2e_gate.toml").read_text())


def exceeded(result: dict, thresholds: dict) -> list[str]:
    """Names (with value and threshold) of the gate figures that exceed their thresholds (NaN exceeds)."""
    bad = []
    for key, limit in thresholds.items():
        v = float(result[key])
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
    from recon.validate.pipeline import PipelineConfig, reconstruct_and_score

    cfg = dataclasses.replace(PipelineConfig(**GATE["pipeline"]), **switches)
    return reconstruct_and_score(dataset, list(range(int(GATE["scene"]["frames"]))), cfg, out)


def test_gate(gate_dataset, tmp_path):
    r = _run(gate_dataset, tmp_path / "full")
    print(f"gate: depth {r['depth_rms_pct']:.3f} % ({r['depth_alignment']}), map {r['map_rms_mm']:.4f} mm "
          f"({r['map_alignment']})")
    assert r["error"] is None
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


def test_exceeded_names_each_figure():
    assert exceeded({"a": 1.0, "b": 3.0}, {"a": 2.0, "b": 2.0}) == ["b = 3 > 2.0"]
    assert exceeded({"a": float("nan")}, {"a": 2.0}) == ["a = nan > 2.0"]
    assert exceeded({"a": 2.0}, {"a": 2.0}) == []
