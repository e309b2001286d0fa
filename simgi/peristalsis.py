"""Peristalsis: a travelling contraction wave along the stomach's centreline.

Model. Contraction rings are born at the onset point ``s_on = onset * L`` every ``1 / frequency_hz``
seconds and travel towards the pylorus at ``speed_mm_s``; ring ``k`` is at
``s_k(t) = s_on + c (t - t0 - k / f)``. The radial contraction (fraction of the distance from the vertex
to its centreline point) is

    a(s, t) = A(s) * W(s, t),
    W(s, t) = sum_k exp(-(s - s_k(t))^2 / (2 w^2)) / sum_k exp(-(k c / f)^2 / (2 w^2)),

normalised so that W is 1 under a ring's centre even where neighbouring rings overlap, and the amplitude
profile ``A(s) = amplitude * smoothstep((s - s_on) / (s_peak - s_on))`` grows from 0 at the onset to
``amplitude`` at the antrum (``s_peak = 0.85 L``) and stays there to the pylorus. A vertex ``v`` with
centreline point ``c`` moves to ``c + (1 - a) (v - c)``: the displacement ``-a (v - c)`` points towards
the centreline. With ``amplitude = 0`` the input is returned unchanged (a bit-for-bit copy).

The wave parameters (speed, frequency, width, amplitude, phase ``t0``) are sampled once from the scene's
``"wave"`` stream into :class:`WaveParams` (relative jitter ``peristalsis.jitter``, uniform in
``[-jitter, +jitter]``; the phase is uniform over one period); applying them is a pure function, so any
frame can be replayed from the stored parameters.

Not applicable to ``anatomy.kind = "open"`` (a flat patch has no lumen): :func:`sample_wave` raises
:class:`simgi.errors.ConfigError` for it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from simgi.config import PeristalsisConfig
from simgi.errors import ConfigError

#: Fraction of the centreline where the amplitude profile reaches its peak (the antrum).
PEAK_FRACTION = 0.85


@dataclass(frozen=True)
class WaveParams:
    """Sampled parameters of one sequence's peristaltic wave (all in mm and s).

    Attributes
    ----------
    amplitude : peak contraction fraction of the local radius (0..1), reached at ``s_peak``.
    speed_mm_s : propagation speed towards the pylorus (mm/s).
    frequency_hz : rings born per second at the onset.
    width_mm : axial standard deviation of one ring (mm).
    s_onset_mm : arc length where rings are born and the amplitude starts to grow (mm).
    s_peak_mm : arc length where the amplitude profile reaches ``amplitude`` (mm).
    t0_s : birth time of ring 0 at the onset (s), the wave's phase.
    length_mm : centreline length (mm).
    """

    amplitude: float
    speed_mm_s: float
    frequency_hz: float
    width_mm: float
    s_onset_mm: float
    s_peak_mm: float
    t0_s: float
    length_mm: float

    def to_dict(self) -> dict:
        return asdict(self)


def sample_wave(cfg: PeristalsisConfig, length_mm: float, rng: np.random.Generator | int | None = None,
                kind: str = "stomach") -> WaveParams:
    """Sample the wave parameters once.

    Parameters
    ----------
    cfg : PeristalsisConfig
    length_mm : float, centreline length of the anatomy (mm).
    rng : Generator, int or None; :class:`simgi.sequence.Sequence` passes ``simgi.rng.stream(seed, "wave")``.
    kind : str, the anatomy kind; ``"open"`` raises.

    Returns
    -------
    WaveParams

    Raises
    ------
    ConfigError
        For ``kind = "open"``.
    """
    if kind == "open":
        raise ConfigError("scene", "peristalsis.enabled", True,
                          "false for anatomy.kind = 'open' (a flat wall patch has no lumen to contract)")
    rng = np.random.default_rng(rng)
    j = float(cfg.jitter)
    u = rng.uniform(-1.0, 1.0, 4) * j
    freq = float(cfg.frequency_hz) * (1 + u[1])
    period = 1.0 / freq if freq > 0 else 0.0
    t0 = float(rng.uniform(0.0, period)) if period > 0 else 0.0
    return WaveParams(
        amplitude=float(np.clip(cfg.amplitude * (1 + u[0]), 0.0, 0.95)) if cfg.amplitude > 0 else 0.0,
        speed_mm_s=float(cfg.speed_mm_s) * (1 + u[2]),
        frequency_hz=freq,
        width_mm=float(cfg.width_mm) * (1 + u[3]),
        s_onset_mm=float(cfg.onset) * float(length_mm),
        s_peak_mm=max(PEAK_FRACTION, float(cfg.onset) + 1e-3) * float(length_mm),
        t0_s=t0,
        length_mm=float(length_mm),
    )


def amplitude_profile(s: np.ndarray, params: WaveParams) -> np.ndarray:
    """The amplitude envelope ``A(s)`` (fraction of the local radius).

    Parameters
    ----------
    s : (n,) float, mm, arc length.
    params : WaveParams

    Returns
    -------
    (n,) float in [0, amplitude].
    """
    x = np.clip((np.asarray(s, float) - params.s_onset_mm) / (params.s_peak_mm - params.s_onset_mm), 0.0, 1.0)
    return params.amplitude * x * x * (3 - 2 * x)


def ring_positions(t: float, params: WaveParams) -> np.ndarray:
    """Arc lengths (mm) of the contraction rings alive at time ``t`` (between onset and pylorus, +-4 w)."""
    if params.frequency_hz <= 0 or params.speed_mm_s <= 0:
        return np.array([params.s_onset_mm])
    lam = params.speed_mm_s / params.frequency_hz
    base = params.s_onset_mm + params.speed_mm_s * (t - params.t0_s)
    lo = params.s_onset_mm - 4 * params.width_mm
    hi = params.length_mm + 4 * params.width_mm
    k_lo = int(np.floor((base - hi) / lam))
    k_hi = int(np.ceil((base - lo) / lam))
    pos = base - lam * np.arange(k_lo, k_hi + 1)
    return pos[(pos >= lo) & (pos <= hi)]


def contraction(s: np.ndarray, t: float, params: WaveParams) -> np.ndarray:
    """Contraction fraction ``a(s, t)`` (0 = rest, 1 = closed onto the centreline).

    Parameters
    ----------
    s : (n,) float, mm, arc length.
    t : float, s.
    params : WaveParams

    Returns
    -------
    (n,) float in [0, amplitude].
    """
    s = np.asarray(s, float)
    env = amplitude_profile(s, params)
    if params.amplitude == 0:
        return env
    w = params.width_mm
    pos = ring_positions(t, params)
    W = np.exp(-0.5 * ((s[:, None] - pos[None, :]) / w) ** 2).sum(1)
    if params.frequency_hz > 0 and params.speed_mm_s > 0:
        lam = params.speed_mm_s / params.frequency_hz
        k = np.arange(-int(8 * w / lam) - 2, int(8 * w / lam) + 3)
        W /= np.exp(-0.5 * (k * lam / w) ** 2).sum()
    return env * np.minimum(W, 1.0)


def displacement(vertices: np.ndarray, arclength: np.ndarray, axis_points: np.ndarray, t: float,
                 params: WaveParams | None) -> np.ndarray:
    """Per-vertex displacement at time ``t`` (scene-flow ground truth relative to the rest mesh).

    Parameters
    ----------
    vertices : (n, 3) float, mm, rest positions.
    arclength : (n,) float, mm, arc length of each vertex's centreline point.
    axis_points : (n, 3) float, mm, that centreline point.
    t : float, s.
    params : WaveParams or None (None: no wave, zero displacement).

    Returns
    -------
    (n, 3) float64, mm, ``deformed - rest``; points towards the centreline.
    """
    v = np.asarray(vertices, np.float64)
    if params is None or params.amplitude == 0:
        return np.zeros_like(v)
    a = contraction(arclength, t, params)
    return -a[:, None] * (v - np.asarray(axis_points, np.float64))


def deform(vertices: np.ndarray, arclength: np.ndarray, axis_points: np.ndarray, t: float,
           params: WaveParams | None) -> np.ndarray:
    """Vertex positions at time ``t``: ``c + (1 - a(s, t)) (v - c)``.

    Parameters
    ----------
    vertices : (n, 3) float, mm, rest positions.
    arclength : (n,) float, mm.
    axis_points : (n, 3) float, mm.
    t : float, s.
    params : WaveParams or None

    Returns
    -------
    (n, 3) float64, mm. With ``params`` None or ``amplitude == 0``: an exact copy of ``vertices``.
    """
    if params is None or params.amplitude == 0:
        return np.array(vertices, dtype=np.float64, copy=True)
    v = np.asarray(vertices, np.float64)
    c = np.asarray(axis_points, np.float64)
    a = contraction(arclength, t, params)
    return c + (1.0 - a)[:, None] * (v - c)
