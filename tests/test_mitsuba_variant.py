"""Variant choice: libLLVM discovery, subprocess probing, explicit variants, the doctor command."""

from __future__ import annotations

import os

import pytest

from simgi.cli import main
from simgi.mitsuba import variant


def test_llvm_major_parsing():
    assert variant.llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM-19.so") == 19
    assert variant.llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert variant.llvm_major("/usr/lib/llvm-15/lib/libLLVM.so") == 15
    assert variant.llvm_major("/usr/lib/llvm-14/lib/libLLVM-14.0.6.so") == 14
    assert variant.llvm_major("/opt/x/libfoo.so") is None


def test_find_libllvm_is_new_enough():
    p = variant.find_libllvm()
    if p is None:
        pytest.skip("no libLLVM >= 16 on this machine")
    assert os.path.isfile(p) and variant.llvm_major(p) >= 16


def test_old_llvm_is_refused_without_loading_it(monkeypatch):
    """LLVM 14/15 abort Mitsuba's llvm variant: they are rejected by version, never loaded."""
    old = "/usr/lib/llvm-14/lib/libLLVM-14.so"
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", old)
    called = []
    monkeypatch.setattr(variant, "probe_variant", lambda v, **k: called.append(v) or (True, "x"))
    ok, detail = variant._llvm_status()
    assert not ok and "LLVM 14" in detail and not called


def test_probe_survives_an_aborting_variant(monkeypatch, tmp_path):
    """A probe that aborts (here: a bogus LLVM library) is reported as unusable; this process survives."""
    bogus = tmp_path / "libLLVM-19.so"
    bogus.write_bytes(b"not a library")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(bogus))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(variant, "_probe_cache", {})
    ok, detail = variant.probe_variant("llvm_ad_rgb", timeout_s=120)
    assert not ok and "probe failed" in detail


def test_auto_and_explicit_choices():
    rep = variant.choose_variant("auto")
    assert rep.variant in variant.VARIANTS and rep.reason
    assert variant.choose_variant("scalar_rgb").variant == "scalar_rgb"
    with pytest.raises(ValueError, match="expected 'auto' or one of"):
        variant.choose_variant("foo_rgb")
    if not variant._gpu_present()[0]:
        with pytest.raises(ValueError, match="cuda_ad_rgb.*not usable"):
            variant.choose_variant("cuda_ad_rgb")
        assert rep.variant != "cuda_ad_rgb"
    if variant.find_libllvm() and "llvm_ad_rgb" in variant.available_variants():
        assert rep.variant in ("llvm_ad_rgb", "cuda_ad_rgb")


def test_doctor_prints_versions_and_variant(capsys):
    assert main(["doctor"]) == 0
    out = capsys.readouterr().out
    for key in ("python", "simgi", "mitsuba", "drjit", "numpy", "opencv", "trimesh", "pyvista", "variant",
                "libLLVM"):
        assert key in out
    assert variant.choose_variant("auto").variant in out


def test_doctor_rejects_unknown_variant(capsys):
    assert main(["doctor", "--variant", "nope"]) == 2
    assert "expected 'auto'" in capsys.readouterr().err


def test_probe_of_llvm15_aborts_in_the_child_only(monkeypatch, tmp_path):
    """The real failure: Mitsuba's llvm variant on LLVM 15 aborts ("Cannot select ... fminimum")."""
    old = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so"
    if not os.path.exists(old):
        pytest.skip("libLLVM-15 not installed")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", old)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setattr(variant, "_probe_cache", {})
    ok, detail = variant.probe_variant("llvm_ad_rgb", timeout_s=120)
    assert not ok, detail


def test_scalar_fallback_is_the_first_thing_render_says_with_the_fix(monkeypatch, tmp_path, capsys):
    """Without a usable GPU or libLLVM (simulated), ``simgi render`` names scalar_rgb and the fix on its first
    line of output, before the scene is built (here the sequence factory stops the render right there)."""
    from simgi.commands import render as render_cmd

    monkeypatch.setattr(variant, "_gpu_present", lambda: (False, "no nvidia-smi / libcuda"))
    monkeypatch.setattr(variant, "_llvm_status", lambda: (False, "no libLLVM >= 16 found (install libllvm19)"))
    monkeypatch.setattr(variant, "_choice_cache", {})
    monkeypatch.setattr(variant, "_warned_fallback", False)
    seen = []

    def stop_before_building(cfg, frames):
        seen.append(capsys.readouterr())
        raise ValueError("stopped before building the scene (test)")

    monkeypatch.setattr(render_cmd, "SEQUENCE_FACTORY", stop_before_building)
    scene = tmp_path / "s.toml"
    scene.write_text("seed = 1\n")
    assert main(["render", str(scene), "-o", str(tmp_path / "out"), "--frames", "1"]) == 2
    assert len(seen) == 1 and seen[0].out == ""
    first = seen[0].err.splitlines()[0]
    assert "scalar_rgb" in first and "slow" in first and "libllvm19" in first and "make setup" in first
    assert "no libLLVM >= 16 found" in seen[0].err.splitlines()[1]
    assert variant.choose_variant("auto").variant == "scalar_rgb"  # what the renderer then gets


def test_fallback_message_keeps_one_line_per_reason():
    msg = variant.fallback_message([("cuda_ad_rgb", False, "no gpu"), ("llvm_ad_rgb", False, "probe failed\nx\ny"),
                                    ("scalar_rgb", True, "always available")])
    lines = msg.splitlines()
    assert len(lines) == 2 and "scalar_rgb" in lines[0] and variant.FALLBACK_FIX in lines[0]
    assert lines[1].endswith("cuda_ad_rgb: no gpu; llvm_ad_rgb: probe failed")


def test_plugins_stay_with_the_variant_they_were_registered_with(fast_variant):
    """Each variant constructs its own plugin classes, whatever variant registered last (the plugin
    modules are re-executed per variant)."""
    if fast_variant == "scalar_rgb":
        pytest.skip("needs scalar_rgb and a JIT variant")
    import mitsuba as mi

    for v in ("scalar_rgb", fast_variant, "scalar_rgb", fast_variant):
        variant.set_variant(v)
        film = {"type": "hdrfilm", "width": 4, "height": 4}
        cam = mi.load_dict({"type": "simgi_camera", "width_px": 4, "height_px": 4, "film": film})
        integ = mi.load_dict({"type": "simgi_integrator"})
        assert isinstance(cam, getattr(mi, v).Sensor) and cam.scalar == v.startswith("scalar")
        assert isinstance(integ, getattr(mi, v).SamplingIntegrator) and integ.scalar == v.startswith("scalar")
