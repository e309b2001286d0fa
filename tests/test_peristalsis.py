"""Peristalsis: wave speed and amplitude profile measured on the deformed mesh; amplitude 0 is the identity."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.signal import find_peaks

from simgi.anatomy import build_anatomy
from simgi.config import AnatomyConfig, PeristalsisConfig
from simgi.errors import ConfigError
from simgi.peristalsis import PEAK_FRACTION, WaveParams, deform, displacement, sample_wave
from simgi.rng import stream
from tests.tolerances import WAVE_AMPLITUDE_ATOL, WAVE_SPEED_RTOL


@pytest.fixture(scope="module")
def anatomy():
    return build_anatomy(AnatomyConfig(seed=2, resolution_mm=3.0), stream(2, "anatomy"))


def measured_contraction(anatomy, idx, t, params):
    """Contraction fraction of vertices ``idx`` at time t, measured from the deformed positions."""
    v = anatomy.mesh.vertices[idx]
    c = anatomy.vertex_axis_point[idx]
    d = deform(v, anatomy.vertex_arclength[idx], c, t, params)
    return 1.0 - np.linalg.norm(d - c, axis=1) / np.linalg.norm(v - c, axis=1)


def ring_vertices(anatomy, frac):
    """Vertices of the ring nearest to ``frac`` of the length (and that ring's arc length)."""
    s_all = anatomy.vertex_arclength
    rings = np.unique(s_all)
    s = rings[np.argmin(np.abs(rings - frac * anatomy.length_mm))]
    return np.flatnonzero(s_all == s), s


def peak_times(anatomy, idx, params, t_max, dt=0.05):
    ts = np.arange(0.0, t_max, dt)
    a = np.array([np.median(measured_contraction(anatomy, idx, t, params)) for t in ts])
    pk, _ = find_peaks(a)
    # parabolic refinement
    y0, y1, y2 = a[pk - 1], a[pk], a[pk + 1]
    return ts[pk] + dt * 0.5 * (y0 - y2) / (y0 - 2 * y1 + y2)


@pytest.mark.parametrize("jitter", [0.0, 0.2])
def test_wave_speed_measured_on_mesh(anatomy, jitter):
    cfg = PeristalsisConfig(enabled=True, amplitude=0.3, speed_mm_s=3.0, frequency_hz=0.05, width_mm=20.0,
                            jitter=jitter)
    params = sample_wave(cfg, anatomy.length_mm, stream(7, "wave"))
    i1, s1 = ring_vertices(anatomy, 0.6)
    i2, s2 = ring_vertices(anatomy, 0.8)
    t1 = peak_times(anatomy, i1, params, 30.0)
    t2 = peak_times(anatomy, i2, params, 50.0)
    t1 = t1[t1 > 1.0][0]
    t2 = t2[t2 > t1][0]
    speed = (s2 - s1) / (t2 - t1)
    expected = cfg.speed_mm_s if jitter == 0 else params.speed_mm_s
    assert speed == pytest.approx(expected, rel=WAVE_SPEED_RTOL)
    if jitter == 0:
        assert params.speed_mm_s == cfg.speed_mm_s
    else:
        assert abs(params.speed_mm_s / cfg.speed_mm_s - 1) <= jitter
    # the period between successive rings at one place is 1 / frequency
    t1_all = peak_times(anatomy, i1, params, 50.0)
    assert np.diff(t1_all).mean() == pytest.approx(1 / params.frequency_hz, rel=0.01)


def test_amplitude_profile(anatomy):
    cfg = PeristalsisConfig(enabled=True, amplitude=0.25, jitter=0.0, onset=0.35, width_mm=25.0)
    params = sample_wave(cfg, anatomy.length_mm, stream(1, "wave"))
    fracs = [0.2, 0.34, 0.5, 0.65, 0.8, 0.9, 0.95]
    ts = np.arange(0.0, 1 / params.frequency_hz, 0.1)
    peak = []
    for f in fracs:
        idx, s = ring_vertices(anatomy, f)
        peak.append((s, max(np.median(measured_contraction(anatomy, idx, t, params)) for t in ts)))
    s_on, s_pk = cfg.onset * anatomy.length_mm, PEAK_FRACTION * anatomy.length_mm
    for s, a in peak:
        x = np.clip((s - s_on) / (s_pk - s_on), 0, 1)
        assert a == pytest.approx(cfg.amplitude * x * x * (3 - 2 * x), abs=WAVE_AMPLITUDE_ATOL)
    assert peak[0][1] == 0.0 and peak[1][1] == 0.0  # before the onset: no contraction at all
    a_vals = [a for _, a in peak]
    assert np.all(np.diff(a_vals) >= -1e-4)  # grows towards the antrum (1e-4: sampling of the period)
    assert a_vals[-1] == pytest.approx(cfg.amplitude, abs=WAVE_AMPLITUDE_ATOL)


def test_amplitude_zero_is_identity_bit_for_bit(anatomy):
    params = sample_wave(PeristalsisConfig(enabled=True, amplitude=0.0), anatomy.length_mm, stream(0, "wave"))
    assert params.amplitude == 0.0
    v = anatomy.mesh.vertices
    for t in (0.0, 3.7, 100.0):
        out = deform(v, anatomy.vertex_arclength, anatomy.vertex_axis_point, t, params)
        assert out is not v and out.dtype == v.dtype and out.tobytes() == np.asarray(v).tobytes()
        assert not displacement(v, anatomy.vertex_arclength, anatomy.vertex_axis_point, t, params).any()
    out = deform(v, anatomy.vertex_arclength, anatomy.vertex_axis_point, 1.0, None)
    assert out.tobytes() == np.asarray(v).tobytes()


def test_deformed_mesh_contracts_towards_centreline(anatomy):
    params = sample_wave(PeristalsisConfig(enabled=True, amplitude=0.5, jitter=0.0), anatomy.length_mm,
                         stream(3, "wave"))
    v = np.asarray(anatomy.mesh.vertices)
    c = anatomy.vertex_axis_point
    d = displacement(v, anatomy.vertex_arclength, c, 12.0, params)
    new = deform(v, anatomy.vertex_arclength, c, 12.0, params)
    assert np.allclose(new - v, d, atol=1e-9)
    assert np.all(np.einsum("ij,ij->i", d, c - v) >= -1e-12)  # towards the centreline
    assert np.abs(d).max() > 5.0
    import trimesh

    m = trimesh.Trimesh(new, anatomy.mesh.faces, process=False)
    assert m.is_watertight and m.volume < 0 and -m.volume < -anatomy.mesh.volume


def test_sampling_is_deterministic_and_jittered():
    cfg = PeristalsisConfig(enabled=True, jitter=0.3)
    a = sample_wave(cfg, 150.0, stream(5, "wave"))
    b = sample_wave(cfg, 150.0, stream(5, "wave"))
    c = sample_wave(cfg, 150.0, stream(6, "wave"))
    assert a == b and a != c
    assert isinstance(a, WaveParams) and dataclasses.is_dataclass(a)
    for name, key in (("speed_mm_s", "speed_mm_s"), ("frequency_hz", "frequency_hz"), ("width_mm", "width_mm"),
                      ("amplitude", "amplitude")):
        assert abs(getattr(a, name) / getattr(cfg, key) - 1) <= cfg.jitter + 1e-12
    assert 0 <= a.t0_s < 1 / a.frequency_hz


def test_open_patch_has_no_peristalsis():
    with pytest.raises(ConfigError, match="peristalsis.enabled"):
        sample_wave(PeristalsisConfig(enabled=True), 100.0, 0, kind="open")
