"""A procedural adult stomach: a J-shaped tube around a 3D centreline, from a seed.

Shape (world frame, mm): the J lies in the x-z plane (z up = cranial), y is anterior-posterior.

- Centreline: the heading angle in the x-z plane turns monotonically by about 190 deg (jittered 6 %),
  a little in the fundus, little along the body and most in the antral bend, so the curve is a J from the
  cardia (at the origin, heading down and left) to the pylorus (heading up and right); a smooth
  out-of-plane (y) wander of 2-6 mm makes it 3D. Length about 145 mm (jittered 6 %) times ``size_scale``.
- Radius profile along the normalised arc length: cardia inlet 11 mm, a quick flare into the fundus dome
  (about 63-66 mm, rising above the cardia), body 61-49 mm, antrum 36 mm narrowing to the pyloric canal and an
  8 mm pylorus; knots jittered 6 % by the seed; scaled by ``size_scale`` and mildly by ``distension``
  (``0.8 + 0.2 * distension``).
- Non-circular cross-sections: about 12 % flattened antero-posteriorly, the greater-curvature side
  bulging by up to 10 % in the body.
- No self-intersection, by construction: where the inner (lesser-curvature) side would fold over itself at
  a bend, the radius is smoothly limited to 85 % of the local radius of curvature; where one part of the
  J would reach into another (the body into the antrum, across the angular incisura) the radius is limited
  so that every wall point stays at most 0.9 times as far from its own centreline point as from any other
  part of the centreline (a Voronoi-cell bound, smoothed). Tested by the sign of the exact wall distance
  seen from interior points (a fold would show its back face).
- Rugae: 10-16 longitudinal folds, concentrated on the greater curvature (angular spread about 25 deg
  around it, three more anywhere on the anterior and posterior walls), meandering slowly, Gaussian cross
  profile of standard deviation ``rugae_width_mm`` (times 0.8-1.3 per fold; 3.5 mm by default, folds about
  8 mm wide at half height), protruding into the lumen by up to ``rugae_height_mm * (1 - 0.8 *
  distension)`` (per-fold factor 0.6-1, slow modulation 0.5-1, overlapping folds combine by their maximum),
  fading out towards the cardia and the pylorus.
- Mucosal relief (areae gastricae): a 3D Worley (cellular) field with cell size ``relief_scale_mm``,
  sampled on the surface: raised polygonal areas separated by furrows, radial offsets within
  ``+-relief_mm / 2``. With 1.5 mm edges a 2.5 mm cell is not resolved by the mesh (it aliases into
  streaks along the tube), so the default is 0 and the areae gastricae are a bump map of the material
  (``material.bump_mm``, :func:`simgi.texture.relief_tile`).
- Ends: the cardia and pylorus rings are closed with triangle fans to a centre vertex on the centreline,
  so the cavity is closed and the mesh watertight.

Why these sizes: anatomy texts give an adult stomach of about 25-30 cm along the greater curvature and a
capacity of about 1-1.5 L when distended. A tube cannot have both a short greater curvature and a large
volume: for a J that turns by Theta, ``greater curvature ~ L + r Theta`` while ``volume ~ pi r^2 L``; 1 L
at 280 mm needs a bag about 110 mm wide and only 90 mm long. We chose a slightly longer, realistic J-shape
instead: the tests accept 310-370 mm along the greater curvature and 0.8-1.5 L for seeds 0-4 at the
defaults (``size_scale = 1``, ``distension = 0.7``; ``tests/test_anatomy.py``); ``size_scale = 0.85`` gives
a shorter, smaller stomach. Figures per seed: docs/notes.md#stomach-size-and-mesh

Mesh: ``n_rings = ceil(length / resolution_mm) + 1`` rings of ``n_around = ceil(2 pi r_max /
resolution_mm)`` (even) vertices, quads split into two triangles; the default 1.5 mm keeps the mesh small
enough to render at NanEye frame rate (face counts: docs/notes.md#stomach-size-and-mesh).

Winding: faces are wound so that normals point into the lumen. Checked by the sign of the enclosed volume
(``trimesh.Trimesh.volume < 0``) together with ``is_watertight`` and ``is_winding_consistent``; the
tests also check that each face normal points towards the centreline.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage
from scipy.interpolate import PchipInterpolator
from scipy.spatial import cKDTree

from simgi.anatomy import Anatomy, tube_faces, tube_render_arrays
from simgi.anatomy.centreline import arclength
from simgi.config import AnatomyConfig

#: Centreline model: heading angle in the x-z plane turns monotonically from ``_HEADING0`` by ``_TURN``
#: (radians), with the turning concentrated in the fundus and in the antral bend.
_HEADING0 = np.radians(-150.0)
_TURN = np.radians(190.0)
_LENGTH_MM = 145.0
#: Radius profile knots: (normalised arc length, radius mm).
_RADIUS_KNOTS = np.array([
    [0, 11.0], [0.05, 42.0], [0.12, 63.0], [0.22, 66.0], [0.4, 61.0],
    [0.58, 49.0], [0.74, 36.0], [0.87, 23.0], [0.95, 14.0], [1, 8.0],
])


def smoothstep(x: np.ndarray) -> np.ndarray:
    """C1 smoothstep on [0, 1] (clipped)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _bump(x: np.ndarray, centre: float, width: float) -> np.ndarray:
    return np.exp(-0.5 * ((x - centre) / width) ** 2)


def stomach_centreline(rng: np.random.Generator, scale: float = 1.0, n: int = 4000):
    """A jittered J-shaped stomach centreline, densely sampled.

    The heading angle in the x-z plane turns monotonically (so the lesser curvature is always on the
    same side): a little in the fundus, little along the body, most in the antral bend. A small smooth
    out-of-plane (y) wander makes the curve 3D.

    Parameters
    ----------
    rng : Generator
    scale : float, uniform scale.
    n : int, number of samples.

    Returns
    -------
    points : (n, 3) float, mm, starting at the origin (the cardia).
    s : (n,) float, mm, arc length.
    """
    length = _LENGTH_MM * scale * (1 + 0.06 * rng.standard_normal())
    turn = _TURN * (1 + 0.06 * rng.standard_normal())
    sig = np.linspace(0.0, 1.0, n)
    w = (0.25 * _bump(sig, 0.12 + 0.03 * rng.standard_normal(), 0.08) + 0.1
         + 1.4 * _bump(sig, 0.72 + 0.02 * rng.standard_normal(), 0.11))
    phi = _HEADING0 + turn * np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]))]) / np.trapezoid(w, sig) / (n - 1)
    ds = length / (n - 1)
    dx = np.cos(phi) * ds
    dz = np.sin(phi) * ds
    x = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]))])
    z = np.concatenate([[0.0], np.cumsum(0.5 * (dz[1:] + dz[:-1]))])
    amp = 6.0 * scale * rng.uniform(0.3, 1.0)
    y = amp * np.sin(np.pi * sig * rng.uniform(1.0, 2.0) + rng.uniform(0, 2 * np.pi))
    y -= y[0]
    pts = np.stack([x, y, z], 1)
    return pts, arclength(pts)


def _worley_relief(points: np.ndarray, cell_mm: float, rng: np.random.Generator) -> np.ndarray:
    """Cellular relief in [-0.5, 0.5]: +0.5 in the middle of a cell, -0.5 on the furrows between cells.

    Parameters
    ----------
    points : (n, 3) float, mm, where to sample.
    cell_mm : float, mean cell size (mm).
    rng : Generator

    Returns
    -------
    (n,) float
    """
    lo = points.min(0) - 2 * cell_mm
    # Feature points only in the cells of a grid that the surface passes through (plus neighbours).
    cell = cell_mm
    occupied = np.unique(np.floor((points - lo) / cell).astype(np.int64), axis=0)
    offs = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), -1).reshape(-1, 3)
    grid = np.unique((occupied[:, None, :] + offs[None]).reshape(-1, 3), axis=0)
    feats = (grid + rng.random(grid.shape)) * cell + lo
    d, _ = cKDTree(feats).query(points, k=2)
    f = (d[:, 1] - d[:, 0]) / cell  # 0 on a cell border, up to ~0.6 in the middle
    return np.clip(f / 0.35, 0.0, 1.0) - 0.5


def _arm_limit(C: np.ndarray, s: np.ndarray, U: np.ndarray, r0: np.ndarray, ratio: float = 0.9) -> np.ndarray:
    """Largest radius per (ring, angle) that keeps the wall in its own part of the lumen.

    A wall point ``p = c(s) + r u`` must stay at most ``ratio`` times as far from its own centreline point
    as from any centreline point ``c(s')`` of another part of the tube (``|s' - s| > 0.8 r0(s) + 5 mm``;
    nearer parts are handled by the local curvature limit). Per pair this is a quadratic in ``r``:
    ``(1 - ratio^2) r^2 + 2 ratio^2 (u . w) r - ratio^2 |w|^2 <= 0`` with ``w = c(s') - c(s)``.

    Parameters
    ----------
    C : (k, 3) float, mm, ring centres (centreline points).
    s : (k,) float, mm, arc length of each ring along the centreline.
    U : (k, m, 3) float, unit directions from each ring centre to its ``m`` wall points.
    r0 : (k,) float, mm, the mean radius profile.
    ratio : float, largest ratio of the distance to the own centreline point over that to another part's.

    Returns
    -------
    (k, m) float, mm (``inf`` where nothing limits).
    """
    q2 = ratio * ratio
    step = max(1, int(round(1.0 / max(s[1] - s[0], 1e-9))))
    idx = np.arange(0, len(s), step)
    Cs, ss = C[idx], s[idx]
    out = np.full(U.shape[:2], np.inf)
    for i in range(len(s)):
        far = np.abs(ss - s[i]) > 0.8 * r0[i] + 5.0
        if not far.any():
            continue
        w = Cs[far] - C[i]  # (p, 3)
        b = U[i] @ w.T  # (m, p)
        w2 = np.sum(w * w, 1)[None]
        a2 = 1.0 - q2
        root = (-q2 * b + np.sqrt(q2 * q2 * b * b + a2 * q2 * w2)) / a2
        out[i] = root.min(1)
    # smooth the limit along the surface (a softened minimum, never above the hard limit)
    lim = np.minimum(out, 1e6)
    sm = ndimage.gaussian_filter(ndimage.minimum_filter(lim, size=5, mode=("nearest", "wrap")), 1.5,
                                 mode=("nearest", "wrap"))
    return np.where(out < 1e6, np.minimum(out, sm), np.inf)


def build_stomach(cfg: AnatomyConfig, rng: np.random.Generator) -> Anatomy:
    """Build the procedural stomach of ``cfg`` (see the module docstring for the model).

    Parameters
    ----------
    cfg : AnatomyConfig, ``kind = "stomach"``.
    rng : Generator, the anatomy stream.

    Returns
    -------
    Anatomy, closed, inward normals.
    """
    rng = np.random.default_rng(rng)
    res = float(cfg.resolution_mm)
    scale = float(cfg.size_scale)
    dense, dense_s = stomach_centreline(rng, scale)
    length = float(dense_s[-1])
    n_rings = int(np.ceil(length / res)) + 1
    s = np.linspace(0.0, length, n_rings)
    C = np.stack([np.interp(s, dense_s, dense[:, d]) for d in range(3)], 1)
    # Tangent and curvature from the dense curve, then interpolated onto the rings.
    T_d = np.gradient(dense, dense_s, axis=0)
    T_d /= np.linalg.norm(T_d, axis=1, keepdims=True)
    K_d = np.gradient(T_d, dense_s, axis=0)
    T = np.stack([np.interp(s, dense_s, T_d[:, d]) for d in range(3)], 1)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    Kv = np.stack([np.interp(s, dense_s, K_d[:, d]) for d in range(3)], 1)
    # Frame: e2 = anterior-posterior (world y projected), e1 = e2 x T, flipped so that e1 points to the
    # lesser curvature (the side the curve turns towards).
    yref = np.array([0.0, 1.0, 0.0])
    e2 = yref - (T @ yref)[:, None] * T
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    e1 = np.cross(e2, T)
    if np.sum(np.einsum("ij,ij->i", Kv, e1)) < 0:
        e1 = -e1
        e2 = -e2
    k1 = np.einsum("ij,ij->i", Kv, e1)
    k2 = np.einsum("ij,ij->i", Kv, e2)

    # Radius profile.
    knots = _RADIUS_KNOTS.copy()
    knots[1:-1, 1] *= 1.0 + 0.06 * rng.standard_normal(len(knots) - 2)
    sig = s / length
    r0 = PchipInterpolator(knots[:, 0], knots[:, 1])(sig) * scale * (0.8 + 0.2 * cfg.distension)
    r_max = float(r0.max()) * 1.12
    n_around = int(np.ceil(2 * np.pi * r_max / res))
    n_around += n_around % 2
    theta = 2 * np.pi * np.arange(n_around) / n_around  # 0 = lesser curvature, pi = greater curvature
    cos_t, sin_t = np.cos(theta)[None], np.sin(theta)[None]
    ell = 0.12 * (1 + 0.2 * rng.standard_normal())
    bulge = 0.10 * smoothstep((sig - 0.05) / 0.2) * smoothstep((0.9 - sig) / 0.3)
    U = cos_t[..., None] * e1[:, None, :] + sin_t[..., None] * e2[:, None, :]  # (n_rings, n_around, 3)
    r_gross = r0[:, None] * (1 + ell * np.cos(2 * theta)[None] + bulge[:, None] * np.maximum(0.0, -cos_t) ** 2)
    # Limit the radius where the tube would fold over itself on the inside of a bend ...
    a = r_gross * (cos_t * k1[:, None] + sin_t * k2[:, None])
    lim = 0.85
    r_gross = r_gross * np.where(a > 1e-9, lim * np.tanh(np.maximum(a, 1e-9) / lim) / np.maximum(a, 1e-9), 1.0)
    # ... and where one arm of the J would reach into another (body into antrum).
    r_gross = np.minimum(r_gross, _arm_limit(C, s, U, r0))
    base = C[:, None, :] + r_gross[..., None] * U  # gross anatomy (before rugae and relief)

    # Rugae: longitudinal folds near the greater curvature (they only protrude into the lumen).
    h_rugae = float(cfg.rugae_height_mm) * (1.0 - 0.8 * float(cfg.distension))
    n_folds = int(rng.integers(10, 17))
    fold = np.zeros_like(r_gross)
    ends = smoothstep((sig - 0.08) / 0.12) * smoothstep((0.93 - sig) / 0.12)
    for k in range(n_folds):
        th0 = np.pi + (rng.normal(0.0, 0.45) if k < n_folds - 3 else rng.uniform(-1.6, 1.6))
        period = rng.uniform(40.0, 90.0) * scale
        wander = rng.uniform(0.03, 0.10) * np.sin(2 * np.pi * s / period + rng.uniform(0, 2 * np.pi))
        th_k = th0 + wander
        width = float(cfg.rugae_width_mm) * rng.uniform(0.8, 1.3)
        amp = h_rugae * rng.uniform(0.6, 1.0)
        mod = 0.75 + 0.25 * np.sin(2 * np.pi * s / rng.uniform(30, 70) + rng.uniform(0, 2 * np.pi))
        dth = np.angle(np.exp(1j * (theta[None] - th_k[:, None])))
        fold = np.maximum(fold, (amp * ends * mod)[:, None] * np.exp(-0.5 * (dth * r0[:, None] / width) ** 2))
    r = r_gross - fold

    if cfg.relief_mm > 0:
        surf = (C[:, None, :] + r[..., None] * U).reshape(-1, 3)
        relief = _worley_relief(surf, float(cfg.relief_scale_mm), rng).reshape(r.shape)
        r = r + float(cfg.relief_mm) * relief * np.minimum(1.0, 0.25 * r)  # furrows push outward
    ring = C[:, None, :] + r[..., None] * U

    vertices = np.concatenate([ring.reshape(-1, 3), C[:1], C[-1:]])
    faces = tube_faces(n_rings, n_around)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    r_faces, r_uv, r2m = tube_render_arrays(n_rings, n_around, sig)
    if mesh.volume > 0:
        faces = faces[:, ::-1].copy()
        r_faces = r_faces[:, ::-1].copy()
        mesh = trimesh.Trimesh(vertices, faces, process=False)
    v_s = np.concatenate([np.repeat(s, n_around), [0.0, length]])
    v_axis = np.concatenate([np.repeat(C, n_around, axis=0), C[:1], C[-1:]])
    gc = base[:, n_around // 2]  # gross anatomy: before rugae and relief
    circ = np.linalg.norm(ring - np.roll(ring, 1, axis=1), axis=2).sum(1)
    info = {
        "length_mm": length,
        "greater_curvature_mm": float(arclength(gc)[-1]),
        "lesser_curvature_mm": float(arclength(base[:, 0])[-1]),
        "volume_ml": float(-mesh.volume) / 1000.0,
        "n_rings": n_rings,
        "n_around": n_around,
        "rugae_height_mm": h_rugae,
        "n_folds": n_folds,
        "max_circumference_mm": float(circ.max()),
    }
    return Anatomy(
        kind="stomach", mesh=mesh, centreline=C, centreline_arclength=s, centreline_up=e2,
        vertex_arclength=v_s, vertex_axis_point=v_axis, render_vertices=vertices[r2m], render_faces=r_faces,
        render_uv=r_uv, render_to_mesh=r2m, uv_extent_mm=(length, float(circ.max())), closed=True,
        vertex_uv=np.concatenate([np.stack([np.repeat(sig, n_around), np.tile(theta / (2 * np.pi), n_rings)], 1),
                                  [[0.0, 0.5], [1.0, 0.5]]]), info=info)
