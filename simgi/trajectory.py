"""Capsule trajectories: camera-to-world poses ``T_wc`` (OpenCV camera axes, mm) at the camera's frame rate.

Closed anatomies (``stomach``, ``mesh``): the camera centre moves along the centreline at
``trajectory.speed_mm_s`` from ``trajectory.start`` (fraction of the length), with a smooth random lateral
wander of amplitude ``jitter_mm`` and a smooth random tumbling whose angular rate stays below
``tumble_deg_s``. Orientation ``look = "lumen"``: the optical axis along the centreline tangent (towards
the pylorus); ``look = "wall"``: perpendicular to it, slowly sweeping around the lumen (15 deg/s);
``look = "mixed"`` (the default): the capsule lies near the wall, about ``wall_distance_mm`` from it
(the distance to the rest wall along ``d``, Gaussian-smoothed over 0.5 s so that folds passing by do not
jolt the path) along a direction ``d`` around the lumen that turns at 10 deg/s from a random start, and
its optical axis is ``cos(a) t + sin(a) d`` (``t`` the tangent) with ``a`` swinging smoothly (raised
cosine, random phase) over
``look_angle_deg`` with period ``look_period_s``: frames range from down the lumen along the near wall
(bright wall, dark lumen) to looking straight at the wall; wander and tumbling are added as above.
If the path would run past the usable part of the centreline (where the lumen is wide enough for the
clearance) it turns back with a smooth cosine ping-pong (speed then varies, peaking at pi/2 * speed); the
optical axis keeps pointing towards the pylorus on the way back. Tumbling is a bounded oscillation (three
sinusoids per axis of the rotation vector, 0.1-0.5 Hz), not a free spin.

Open patch: a serpentine (boustrophedon) over the patch at height ``working_distance_mm`` above z = 0,
rows along x, row spacing ``(1 - overlap)`` times the camera's footprint in y (through the distorting
lens, :func:`camera_footprint`), rows and turns kept so that the footprint stays on the patch where the
patch is large enough, U-turns as
semicircles; the polyline is interpolated by a cubic spline (C2). The camera looks down (-z), image-up
towards +y (``look`` does not apply; ``tumble_deg_s`` and ``jitter_mm`` do, the wander also in height).

Every position is a C2 function of time (splines and sums of sinusoids). Clearance: every pose's camera
centre is checked against the wall at that frame's time (the deformed mesh when peristalsis is on) with
an exact point-to-triangle distance (:class:`WallQuery`); where it is too close the lateral offset is
pulled smoothly towards the centreline, and if even the centreline point lacks the clearance a
``ValueError`` names the keys to change.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d, minimum_filter1d
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from simgi.anatomy import Anatomy
from simgi.camera import CameraModel
from simgi.config import TrajectoryConfig
from simgi.poses import look_at_rotation


class WallQuery:
    """Exact signed distance from points to a triangle mesh whose vertices move (fixed topology).

    The sign is positive on the side the face normals point to: the lumen for closed anatomies (inward
    normals), the camera side (+z) for the open patch.

    Parameters
    ----------
    faces : (f, 3) int
    rest_vertices : (n, 3) float, mm; later positions are bounded against these (same topology).
    """

    def __init__(self, faces: np.ndarray, rest_vertices: np.ndarray):
        self.faces = np.asarray(faces, np.int64)
        self.rest = np.asarray(rest_vertices, np.float64)
        F, V = self.faces, self.rest
        self.rest_edge_max = max(float(np.linalg.norm(V[F[:, a]] - V[F[:, b]], axis=1).max())
                                 for a, b in ((0, 1), (1, 2), (2, 0)))
        self._last: tuple | None = None  # (vertices array, tree, max edge bound) of the last call

    def _tree(self, V: np.ndarray) -> tuple[cKDTree, float]:
        if self._last is not None and self._last[0] is V:
            return self._last[1], self._last[2]
        tree = cKDTree(V)
        # every edge is at most its rest length plus twice the largest vertex displacement
        moved = 0.0 if V is self.rest else float(np.sqrt(np.max(np.sum((V - self.rest) ** 2, axis=1))))
        e_max = self.rest_edge_max + 2 * moved
        self._last = (V, tree, e_max)
        return tree, e_max

    def signed_distance(self, vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Signed distance (mm) of each point to the surface with these vertex positions.

        Parameters
        ----------
        vertices : (n, 3) float, mm
        points : (p, 3) float, mm

        Returns
        -------
        (p,) float, mm; positive on the normals' side.
        """
        V = np.asarray(vertices, np.float64)
        P = np.atleast_2d(np.asarray(points, np.float64))
        tree, e_max = self._tree(V)
        d_v, _ = tree.query(P)
        out = np.empty(len(P))
        for k, (p, dv) in enumerate(zip(P, d_v, strict=True)):
            mark = np.zeros(len(V), bool)
            mark[np.asarray(tree.query_ball_point(p, dv + e_max + 1e-9), np.int64)] = True
            cand = np.flatnonzero(mark[self.faces].any(1))  # faces with a vertex that could beat dv
            tri = V[self.faces[cand]]
            q = trimesh.triangles.closest_point(tri, np.repeat(p[None], len(cand), 0))
            diff = p[None] - q
            d = np.linalg.norm(diff, axis=1)
            dmin = d.min()
            near = np.flatnonzero(d <= dmin + 1e-9)
            n = np.cross(tri[near, 1] - tri[near, 0], tri[near, 2] - tri[near, 0])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            cos = np.einsum("ij,ij->i", n, diff[near]) / max(dmin, 1e-300)
            sign = np.sign(cos[np.argmax(np.abs(cos))]) if dmin > 0 else 0.0
            out[k] = sign * dmin
        return out


def smooth_noise(times: np.ndarray, dims: int, peak_rate: float, rng: np.random.Generator,
                 freq_range: tuple[float, float] = (0.1, 0.5), terms: int = 3) -> np.ndarray:
    """A smooth random signal: per dimension a sum of ``terms`` sinusoids with random phases.

    Each sinusoid's amplitude is ``peak_rate / (terms * omega)``, so the signal's derivative never exceeds
    ``peak_rate`` in any dimension (and the signal itself is C-infinity).

    Parameters
    ----------
    times : (n,) float, s.
    dims : int
    peak_rate : float, bound on |d signal / dt| per dimension (units / s).
    rng : Generator
    freq_range : (lo, hi) Hz.
    terms : int

    Returns
    -------
    (n, dims) float
    """
    f = rng.uniform(*freq_range, (terms, dims))
    ph = rng.uniform(0, 2 * np.pi, (terms, dims))
    om = 2 * np.pi * f
    amp = peak_rate / (terms * om)
    return np.sum(amp[None] * np.sin(om[None] * np.asarray(times)[:, None, None] + ph[None]), axis=1)


def smooth_offsets(times: np.ndarray, dims: int, amplitude: float, rng: np.random.Generator,
                   freq_range: tuple[float, float] = (0.05, 0.3), terms: int = 3) -> np.ndarray:
    """A smooth random signal bounded by ``amplitude`` per dimension (sum of sinusoids), ``(n, dims)``."""
    f = rng.uniform(*freq_range, (terms, dims))
    ph = rng.uniform(0, 2 * np.pi, (terms, dims))
    return np.sum((amplitude / terms) * np.sin(2 * np.pi * f[None] * np.asarray(times)[:, None, None] + ph[None]),
                  axis=1)


def path_parameter(times: np.ndarray, start: float, lo: float, hi: float, speed: float) -> np.ndarray:
    """Distance along a path of usable range ``[lo, hi]``: ``start + speed t``, or a smooth ping-pong.

    If ``start + speed * t_max`` stays within ``hi`` the motion is uniform; otherwise
    ``lo + (hi - lo) (1 - cos(pi x / (hi - lo))) / 2`` with ``x = start - lo + speed t`` (C-infinity,
    turning back smoothly at both ends).

    Parameters
    ----------
    times : (n,) float, s.
    start : float, mm, distance at ``t = 0`` (clipped to ``[lo, hi]``).
    lo : float, mm, start of the usable range.
    hi : float, mm, end of the usable range.
    speed : float, mm/s.

    Returns
    -------
    (n,) float, mm.
    """
    t = np.asarray(times, np.float64)
    start = float(np.clip(start, lo, hi))
    if len(t) == 0 or start + speed * t.max() <= hi or hi - lo <= 0:
        return np.minimum(start + speed * t, hi) if hi > lo else np.full_like(t, lo)
    span = hi - lo
    x0 = np.arccos(np.clip(1 - 2 * (start - lo) / span, -1, 1)) * span / np.pi
    x = x0 + speed * t
    return lo + span * (1 - np.cos(np.pi * x / span)) / 2


def _interp_rows(s: np.ndarray, grid_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    return np.stack([np.interp(s, grid_s, values[:, d]) for d in range(values.shape[1])], 1)


def _enforce_clearance(centres: np.ndarray, positions: np.ndarray, clearance: float,
                       distance: Callable[[int, np.ndarray], float], fps: float) -> np.ndarray:
    """Pull positions towards their centres (smoothly over time) until every one keeps ``clearance``.

    ``distance(i, p)`` is the signed wall distance of point ``p`` at frame ``i``.
    """
    n = len(positions)
    off = positions - centres
    alpha = np.ones(n)
    need = alpha.copy()
    for _ in range(12):
        p = centres + alpha[:, None] * off
        d = np.array([distance(i, p[i]) for i in range(n)])
        bad = d < clearance
        if not bad.any():
            return p
        for i in np.flatnonzero(bad):
            d0 = distance(i, centres[i])
            if d0 < clearance:
                raise ValueError(
                    f"trajectory: at frame {i} even the centreline point is only {d0:.2f} mm from the wall, "
                    f"less than trajectory.clearance_mm = {clearance}; lower trajectory.clearance_mm, "
                    "peristalsis.amplitude or trajectory.start, or raise anatomy.size_scale")
            need[i] = min(need[i], alpha[i] * 0.7)
        win = max(1, int(round(0.3 * fps)))
        a = minimum_filter1d(need, size=2 * win + 1, mode="nearest")
        alpha = np.minimum(need, gaussian_filter1d(a, sigma=max(win / 2, 0.5), mode="nearest"))
        alpha[need <= 0.01] = 0.0
    p = centres + alpha[:, None] * off
    d = np.array([distance(i, p[i]) for i in range(n)])
    if (d < clearance).any():
        i = int(np.argmin(d))
        raise ValueError(f"trajectory: could not keep trajectory.clearance_mm = {clearance} at frame {i} "
                        f"({d[i]:.2f} mm); lower the clearance or trajectory.jitter_mm")
    return p


#: Sphere tracing of the wall: a ray is on the wall once its signed distance is below this (mm) ...
REACH_TOL_MM = 1e-4
#: ... within this many steps; rays that are not (grazing a fold) are marched and bisected instead.
REACH_TRACE_STEPS = 40


def _wall_reach(wall: WallQuery, vertices: np.ndarray, origins: np.ndarray, dirs: np.ndarray,
                iters: int = 24, step_mm: float = 2.0) -> np.ndarray:
    """Distance (mm) from each origin along its unit direction to the wall: the first hit.

    Sphere tracing (each step advances by the signed distance, which no surface lies within, so the first hit
    is never stepped over) ends within :data:`REACH_TOL_MM` of the wall in a few steps on the near-normal rays
    from the centreline; a ray still open after :data:`REACH_TRACE_STEPS` steps is marched on in ``step_mm``
    steps up to 200 mm to a sign change of the signed distance, then bisected ``iters`` times.

    Parameters
    ----------
    wall : WallQuery, the wall's signed distance.
    vertices : (m, 3) float, mm, the mesh positions to use.
    origins : (n, 3) float, mm, ray origins inside the cavity.
    dirs : (n, 3) float, unit ray directions.
    iters : int, bisection steps.
    step_mm : float, marching step (mm); a wall thinner than this along the ray may be stepped over.

    Returns
    -------
    (n,) float, mm (0 where the origin is not inside).
    """
    n = len(origins)
    t = np.zeros(n)
    open_ = np.ones(n, bool)
    for _ in range(REACH_TRACE_STEPS):
        idx = np.flatnonzero(open_)
        if not len(idx):
            return t
        d = wall.signed_distance(vertices, origins[idx] + t[idx, None] * dirs[idx])
        done = d < REACH_TOL_MM
        t[idx[~done]] += d[~done]
        open_[idx[done]] = False
        t[idx[done & (d < 0)]] = 0.0  # an origin outside the cavity: no reach (as the march below gives)
    idx = np.flatnonzero(open_)
    t[idx] = _march_reach(wall, vertices, origins[idx], dirs[idx], t[idx], iters, step_mm)
    return t


def _march_reach(wall: WallQuery, vertices: np.ndarray, origins: np.ndarray, dirs: np.ndarray,
                 start: np.ndarray, iters: int, step_mm: float) -> np.ndarray:
    """:func:`_wall_reach` of the rays sphere tracing left open, from ``start`` (mm, inside the cavity)."""
    n = len(origins)
    lo = np.asarray(start, np.float64).copy()
    hi = np.full(n, np.nan)
    for t in np.arange(step_mm, 200.0 + step_mm, step_mm):
        open_ = np.isnan(hi)
        if not open_.any():
            break
        idx = np.flatnonzero(open_)
        d = wall.signed_distance(vertices, origins[idx] + (start[idx] + t)[:, None] * dirs[idx])
        out = d <= 0
        hi[idx[out]] = start[idx[out]] + t
        lo[idx[~out]] = start[idx[~out]] + t
    hi = np.where(np.isnan(hi), lo, hi)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        inside = wall.signed_distance(vertices, origins + mid[:, None] * dirs) > 0
        lo = np.where(inside, mid, lo)
        hi = np.where(inside, hi, mid)
    return lo


def closed_trajectory(anatomy: Anatomy, cfg: TrajectoryConfig, times: np.ndarray, rng: np.random.Generator,
                      vertices_at: Callable[[float], np.ndarray] | None = None) -> np.ndarray:
    """Poses along the centreline of a closed anatomy.

    Parameters
    ----------
    anatomy : Anatomy, closed (inward normals).
    cfg : TrajectoryConfig
    times : (n,) float, s.
    rng : Generator, the ``"trajectory"`` stream.
    vertices_at : callable t -> (n_v, 3) deformed vertices, or None for the rest mesh.

    Returns
    -------
    (n, 4, 4) float64 ``T_wc``.
    """
    rng = np.random.default_rng(rng)
    times = np.asarray(times, np.float64)
    n = len(times)
    C, cs, up = anatomy.centreline, anatomy.centreline_arclength, anatomy.centreline_up
    L = float(cs[-1])
    wall = WallQuery(anatomy.mesh.faces, anatomy.mesh.vertices)
    rest = wall.rest
    # Usable range: centreline points whose rest wall distance exceeds the clearance plus the wander.
    probe_s = np.linspace(0.0, L, 81)
    probe = _interp_rows(probe_s, cs, C)
    d_probe = wall.signed_distance(rest, probe)
    ok = d_probe >= cfg.clearance_mm + cfg.jitter_mm + 1.0
    if not ok.any():
        raise ValueError(f"trajectory: no part of the centreline keeps trajectory.clearance_mm = {cfg.clearance_mm} "
                        f"+ jitter_mm = {cfg.jitter_mm} from the wall (widest point {d_probe.max():.1f} mm)")
    good = np.flatnonzero(ok)
    # the longest run of usable probes
    runs = np.split(good, np.flatnonzero(np.diff(good) > 1) + 1)
    run = max(runs, key=len)
    lo, hi = float(probe_s[run[0]]), float(probe_s[run[-1]])
    s = path_parameter(times, cfg.start * L, lo, hi, cfg.speed_mm_s)
    # C2 interpolation of the centreline polyline (cubic spline over arc length)
    spline = CubicSpline(cs, C)
    centres = spline(s)
    T = spline(s, 1)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    U = CubicSpline(cs, up)(s)
    U -= np.sum(U * T, 1, keepdims=True) * T
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    side = np.cross(U, T)
    wander = smooth_offsets(times, 2, cfg.jitter_mm, rng)
    positions = centres + wander[:, :1] * side + wander[:, 1:] * U
    if cfg.look == "mixed":
        # the side of the lumen the capsule lies against turns slowly; the capsule sits wall_distance_mm
        # from the rest wall in that direction; the axis swings between the tangent and that wall
        psi = rng.uniform(0, 2 * np.pi) + np.radians(10.0) * times
        dirn = np.cos(psi)[:, None] * U + np.sin(psi)[:, None] * side
        reach = _wall_reach(wall, rest, centres, dirn)
        fps_ = 1.0 / (times[1] - times[0]) if n > 1 else 1.0
        reach = gaussian_filter1d(reach, sigma=max(0.5 * fps_, 1e-3), mode="nearest")  # smooth: folds pass by
        offset = np.maximum(reach - max(cfg.wall_distance_mm, cfg.clearance_mm), 0.0)
        positions = centres + offset[:, None] * dirn + wander[:, :1] * side + wander[:, 1:] * U
        a_lo, a_hi = np.radians(cfg.look_angle_deg[0]), np.radians(cfg.look_angle_deg[1])
        phase = rng.uniform(0, 2 * np.pi)
        ang = a_lo + (a_hi - a_lo) * 0.5 * (1 - np.cos(2 * np.pi * times / cfg.look_period_s + phase))
        forward = np.cos(ang)[:, None] * T + np.sin(ang)[:, None] * dirn
        upv = np.cross(T, dirn)  # perpendicular to both: never parallel to forward
    elif cfg.look == "lumen":
        forward, upv = T, U
    else:
        psi = rng.uniform(0, 2 * np.pi) + np.radians(15.0) * times
        forward = np.cos(psi)[:, None] * U + np.sin(psi)[:, None] * side
        upv = T
    R = look_at_rotation(forward, upv)
    tumble = smooth_noise(times, 3, np.radians(cfg.tumble_deg_s) / np.sqrt(3), rng)
    R = R @ Rotation.from_rotvec(tumble).as_matrix()

    cache: dict[int, np.ndarray] = {}

    def verts(i: int) -> np.ndarray:
        if vertices_at is None:
            return rest
        if i not in cache:
            cache.clear()
            cache[i] = vertices_at(float(times[i]))
        return cache[i]

    def dist(i: int, p: np.ndarray) -> float:
        return float(wall.signed_distance(verts(i), p[None])[0])

    fps = 1.0 / (times[1] - times[0]) if n > 1 else 1.0
    positions = _enforce_clearance(centres, positions, cfg.clearance_mm, dist, fps)
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = positions
    return out


def serpentine_path(size_mm: tuple[float, float], footprint_mm: tuple[float, float], overlap: float,
                    step_mm: float = 0.5) -> np.ndarray:
    """The boustrophedon polyline over a patch centred on the origin (rows along x, U-turns as semicircles).

    Parameters
    ----------
    size_mm : (Lx, Ly), mm.
    footprint_mm : (fx, fy), mm, the camera's footprint on the wall.
    overlap : float in [0, 1), overlap between neighbouring rows (fraction of ``fy``).
    step_mm : float, sampling step.

    Returns
    -------
    (k, 2) float, mm, (x, y) samples.
    """
    Lx, Ly = size_mm
    fx, fy = footprint_mm
    hx = max(Lx / 2 - fx / 2, Lx / 4)
    spacing_target = max(fy * (1 - overlap), 1e-3)
    span_y = max(Ly - fy, 0.0)
    n_rows = max(2, int(np.ceil(span_y / spacing_target)) + 1)
    spacing = span_y / (n_rows - 1) if span_y > 0 else spacing_target
    hx = max(hx - spacing / 2, Lx / 8)  # keep the turns inside the row span
    ys = -spacing * (n_rows - 1) / 2 + spacing * np.arange(n_rows)
    pts = []
    for r, y in enumerate(ys):
        xa, xb = (-hx, hx) if r % 2 == 0 else (hx, -hx)
        m = max(2, int(np.ceil(2 * hx / step_mm)) + 1)
        seg = np.stack([np.linspace(xa, xb, m), np.full(m, y)], 1)
        pts.append(seg if r == 0 else seg[1:])
        if r < n_rows - 1:
            rad = spacing / 2
            m = max(3, int(np.ceil(np.pi * rad / step_mm)) + 1)
            a = np.linspace(-np.pi / 2, np.pi / 2, m)[1:]
            sgn = 1.0 if r % 2 == 0 else -1.0
            arc = np.stack([xb + sgn * rad * np.cos(a), y + rad + rad * np.sin(a)], 1)
            pts.append(arc)
    return np.concatenate(pts)


def camera_footprint(camera: CameraModel, height_mm: float) -> tuple[float, float]:
    """Footprint (mm) in x and y of ``camera`` looking straight at a plane ``height_mm`` away.

    Measured through the lens: the image's edge midpoints are undistorted to normalised rays, so a
    barrel-distorted wide-angle capsule sees (and the serpentine rows are spaced for) its true extent.
    """
    w, h = camera.width, camera.height
    cx, cy = camera.principal_point
    edges = np.array([[0.0, cy], [w - 1.0, cy], [cx, 0.0], [cx, h - 1.0]])
    xy = camera.undistort_pixels(edges)
    return (float(height_mm * (abs(xy[0, 0]) + abs(xy[1, 0]))), float(height_mm * (abs(xy[2, 1]) + abs(xy[3, 1]))))


def open_trajectory(anatomy: Anatomy, cfg: TrajectoryConfig, camera: CameraModel, times: np.ndarray,
                    rng: np.random.Generator) -> np.ndarray:
    """Serpentine poses over the open patch, looking down (-z) from ``working_distance_mm``.

    Parameters
    ----------
    anatomy : Anatomy, ``kind = "open"``.
    cfg : TrajectoryConfig
    camera : CameraModel, for the footprint.
    times : (n,) float, s.
    rng : Generator, the ``"trajectory"`` stream.

    Returns
    -------
    (n, 4, 4) float64 ``T_wc``.
    """
    rng = np.random.default_rng(rng)
    times = np.asarray(times, np.float64)
    n = len(times)
    size = tuple(anatomy.info["patch_size_mm"])
    h = float(cfg.working_distance_mm)
    poly = serpentine_path(size, camera_footprint(camera, h), cfg.overlap)
    u = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
    spline = CubicSpline(u, poly)
    s = path_parameter(times, cfg.start * u[-1], 0.0, float(u[-1]), cfg.speed_mm_s)
    xy = spline(s)
    wander = smooth_offsets(times, 3, cfg.jitter_mm, rng)
    positions = np.concatenate([xy, np.full((n, 1), h)], 1) + wander
    forward = np.tile([0.0, 0.0, -1.0], (n, 1))
    upv = np.tile([0.0, 1.0, 0.0], (n, 1))
    R = look_at_rotation(forward, upv)
    tumble = smooth_noise(times, 3, np.radians(cfg.tumble_deg_s) / np.sqrt(3), rng)
    R = R @ Rotation.from_rotvec(tumble).as_matrix()
    wall = WallQuery(anatomy.mesh.faces, anatomy.mesh.vertices)
    d = wall.signed_distance(anatomy.mesh.vertices, positions) if n else np.zeros(0)
    if n and d.min() < cfg.clearance_mm:
        i = int(np.argmin(d))
        raise ValueError(f"trajectory: frame {i} is {d[i]:.2f} mm above the wall, less than trajectory.clearance_mm"
                        f" = {cfg.clearance_mm}; raise trajectory.working_distance_mm = {h} or lower the clearance")
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = R
    out[:, :3, 3] = positions
    return out
