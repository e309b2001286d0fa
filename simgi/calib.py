"""Calibration targets rendered through a capsule camera: a planar chessboard and a flat field.

Chessboard
----------
``cols x rows`` inner corners (default 9 x 6, i.e. 10 x 7 squares) of side ``square_mm`` (default 1.5 mm,
sized for the capsule's 10-30 mm working distance), with a white margin of one square. Board frame: origin
at the first inner corner, x along the columns, y along the rows, z into the board (away from the camera),
so the inner corner ``(i, j)`` is at ``(i * square_mm, j * square_mm, 0)`` - exactly OpenCV's
``board_points`` order (row by row). Squares are black (albedo 0.05) and white (0.9); square edges lie on
texel edges of a nearest-filtered texture, so the rendered edges are exact.

Views are sampled from ``simgi.rng.stream(seed, "calib")`` and cycle through 9 targets (the four image
corners, the four edge midpoints, the centre) in passes of 9 views. In even passes (views 0-8, 18-26, ...)
the corner/edge views are coverage views: the board's outline corner (or edge) is put as close to the image
corner (or edge midpoint) as a pose allows, board edges near the image axes, choosing over random tilts and
depths the pose whose nearest inner corner is closest to the image corner. In odd passes the board centre
aims at the target at the closest depth that fits (large boards) or a random depth, any in-plane rotation.
A view is kept only if the whole board, margin included, lies inside the image (within the lens's
monotonic field) and every square is at least ``MIN_SQUARE_PX`` wide. A strongly distorting lens
(NanEye's) keeps the inner corners well away from the image corners: docs/notes.md#calibration-coverage

Illumination: calibration targets are *self-lit Lambertian emitters* (a light-box target): every surface
point has radiance ``L0 * albedo`` whatever the viewing direction, no LEDs, no shadows. ``L0`` is chosen
so that white at the image centre reaches ``TARGET_WHITE`` of full scale: ``L0 = TARGET_WHITE ** gamma /
(gain * exposure * 0.9)``. The sensor model of the preset is then applied as for every frame
(vignetting, Poisson-Gaussian noise from ``stream(seed, "calib", view)``, gain/gamma, 10-bit).

Flat field (``flat=True``)
--------------------------
A uniform white (albedo 1) self-lit plane perpendicular to the optical axis at 20 mm, filling the view.
Its clean radiance is the constant ``L0`` everywhere, so its image is
``code = round(clip(gain * (exposure * V(x, y) * L0 + noise), 0, 1) ** (1 / gamma) * 1023)``: averaging
the views and inverting the response gives ``V * exposure * L0`` (``V`` = the vignetting field, 1 at the
principal point).

Files (written by :func:`write_calibration`)
--------------------------------------------
``images/NNNNNN.png``: 16-bit PNG, RGB (OpenCV reads BGR), value = ``code << 6`` (10-bit codes, the same
encoding as a dataset's ``rgb/``); ``camera.json``: the true camera (K, dist, vignetting, response, noise);
``board.json`` (chessboard) or ``flat.json`` (flat field): pattern, square size, per-view true pose
``T_cb`` (board to camera, 4x4, mm), ``rvec``/``tvec`` (OpenCV, mm) and the true projected corners.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from simgi import sensor
from simgi.camera import CameraModel
from simgi.io import atomic_write_bytes, atomic_write_text
from simgi.material import Material
from simgi.render import ViewRenderer
from simgi.rng import stream
from simgi.texture import chessboard

#: Smallest allowed square side in the image (px) for a view to be kept.
MIN_SQUARE_PX = 6.0
#: White (albedo 0.9) at the image centre reaches this fraction of full scale.
TARGET_WHITE = 0.8
_BLACK, _WHITE = 0.05, 0.9
_TEXELS_PER_SQUARE = 64


@dataclass(frozen=True)
class Board:
    """A chessboard: ``cols x rows`` inner corners of side ``square_mm`` and a one-square white margin."""

    cols: int = 9
    rows: int = 6
    square_mm: float = 1.5

    def corners(self) -> np.ndarray:
        """(cols * rows, 3) float64 inner corners in the board frame, mm, row by row (OpenCV's order)."""
        j, i = np.mgrid[0:self.rows, 0:self.cols]
        return np.stack([i.ravel() * self.square_mm, j.ravel() * self.square_mm, np.zeros(i.size)], 1)

    def outline(self) -> np.ndarray:
        """(4, 3) outer corners of the printed area (squares + margin), board frame, mm."""
        s = self.square_mm
        x0, x1 = -2 * s, (self.cols + 1) * s
        y0, y1 = -2 * s, (self.rows + 1) * s
        return np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y1, 0]], float)

    def mesh(self):
        """(vertices (4, 3), faces (2, 3), uv (4, 2), Material) of the board, board frame."""
        v = self.outline()
        f = np.array([[0, 1, 2], [0, 2, 3]])
        uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)  # u along x (columns), v along y (rows)
        tex = chessboard(self.cols + 1, self.rows + 1, _TEXELS_PER_SQUARE, 1, _BLACK, _WHITE)
        return v, f, uv, Material(albedo=tex, film=False, nearest=True)

    def to_json_dict(self) -> dict:
        return {"pattern": [self.cols, self.rows], "pattern_meaning": "inner corners, cols x rows",
                "square_mm": self.square_mm, "margin_squares": 1, "black_albedo": _BLACK, "white_albedo": _WHITE,
                "board_frame": "origin at the first inner corner, x along cols, y along rows, z into the board",
                "corner_order": "row by row: (i * square_mm, j * square_mm, 0), i fastest"}


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    a = np.asarray(axis, float)
    a = a / np.linalg.norm(a)
    rv = (a * angle).reshape(3, 1)
    return cv2.Rodrigues(rv)[0]


def _max_field_radius(camera: CameraModel) -> float:
    """Largest undistorted normalised radius over the image border (the lens's usable field)."""
    w, h = camera.width, camera.height
    t = np.linspace(0, 1, 64)
    border = np.concatenate([np.stack([t * (w - 1), 0 * t], 1), np.stack([t * (w - 1), 0 * t + h - 1], 1),
                             np.stack([0 * t, t * (h - 1)], 1), np.stack([0 * t + w - 1, t * (h - 1)], 1)])
    xy = camera.undistort_pixels(border)
    return float(np.hypot(xy[:, 0], xy[:, 1]).max())


def view_fits(camera: CameraModel, board: Board, T_cb: np.ndarray, r_field: float | None = None,
              margin_px: float = 2.0) -> bool:
    """Whether the whole board (margin included) is inside the image and its squares are large enough."""
    r_field = _max_field_radius(camera) if r_field is None else r_field
    # sample the outline densely (edges bow under distortion)
    o = board.outline()
    t = np.linspace(0, 1, 16)[:, None]
    pts = np.concatenate([o[k] + t * (o[(k + 1) % 4] - o[k]) for k in range(4)])
    pc = pts @ T_cb[:3, :3].T + T_cb[:3, 3]
    if (pc[:, 2] <= 1.0).any():
        return False
    xy = pc[:, :2] / pc[:, 2:]
    if np.hypot(xy[:, 0], xy[:, 1]).max() > 0.98 * r_field:
        return False
    uv = camera.project(pc)
    lo = np.array([margin_px, margin_px])
    hi = np.array([camera.width - 1 - margin_px, camera.height - 1 - margin_px])
    if (uv < lo).any() or (uv > hi).any():
        return False
    cp = camera.project(board.corners() @ T_cb[:3, :3].T + T_cb[:3, 3]).reshape(board.rows, board.cols, 2)
    d = min(np.linalg.norm(np.diff(cp, axis=1), axis=2).min(), np.linalg.norm(np.diff(cp, axis=0), axis=2).min())
    return bool(d >= MIN_SQUARE_PX)


def sample_views(camera: CameraModel, board: Board, n_views: int, rng=None, depth_range=(8.0, 25.0),
                 max_tilt_deg: float = 40.0, tries: int = 12) -> list[np.ndarray]:
    """Board poses ``T_cb`` (board to camera, (4, 4) float64, mm) covering the whole field of view.

    Parameters
    ----------
    camera : CameraModel, the camera to calibrate.
    board : Board, the chessboard.
    n_views : int, number of poses.
    rng : Generator / int / None (``stream(seed, "calib")``).
    depth_range : (min, max) mm, depth of the board centre.
    max_tilt_deg : float, degrees, largest tilt of the board normal away from the viewing ray.
    tries : int, random board orientations tried per view.

    Raises
    ------
    ValueError
        When no pose fits for some target (board too large for this camera).
    """
    rng = np.random.default_rng(rng)
    w, h = camera.width, camera.height
    fixed = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0), (0.5, 0.0), (0.5, 1.0), (0.0, 0.5),
             (1.0, 0.5), (0.5, 0.5)]
    r_field = _max_field_radius(camera)
    centre_b = np.array([(board.cols - 1) * board.square_mm / 2, (board.rows - 1) * board.square_mm / 2, 0.0])
    poses = []
    for k in range(n_views):
        fu, fv = fixed[k % len(fixed)]
        coverage = (k // len(fixed)) % 2 == 0 and (fu, fv) != (0.5, 0.5)
        extreme = np.array([fu * (w - 1), fv * (h - 1)])
        best, best_d = None, np.inf
        for _attempt in range(tries):
            # a random board orientation: normal (+z of the board, away from the camera) near the viewing
            # ray, tilted; the target is moved from its extreme position towards the centre until the
            # whole board fits. Coverage views (first pass over the corner/edge targets) keep the board's
            # edges near the image axes, put the board's outline corner/edge on the target (the board
            # extends inwards from it) and keep, over all attempts, the pose whose nearest inner corner
            # is closest to the image corner/edge; the other views take the first pose that fits, at the
            # closest depth (large boards, even views) or a random depth (odd views).
            tilt_axis, tilt = rng.normal(size=3), np.radians(rng.uniform(0, max_tilt_deg))
            spin = rng.uniform(-0.15, 0.15) if coverage else rng.uniform(-np.pi, np.pi)
            anchor = centre_b.copy()
            if coverage:
                o = board.outline()
                anchor[0] = o[0, 0] if fu < 0.3 else (o[1, 0] if fu > 0.7 else centre_b[0])
                anchor[1] = o[0, 1] if fv < 0.3 else (o[2, 1] if fv > 0.7 else centre_b[1])
            zs = np.linspace(*depth_range, 8) if k % 2 == 0 or coverage else [rng.uniform(*depth_range)]
            shrinks = np.linspace(0, 1, 21)
            # coverage views: for every depth the smallest shrink that fits, scored; others: first fit
            order = [(sh, z) for z in zs for sh in shrinks]
            done_z = set()
            for shrink, z in order:
                if z in done_z:
                    continue
                tu = (fu + (0.5 - fu) * shrink) * (w - 1)
                tv = (fv + (0.5 - fv) * shrink) * (h - 1)
                ray = np.append(camera.undistort_pixels(np.array([[tu, tv]]))[0], 1.0)
                dirn = ray / np.linalg.norm(ray)
                R = _rot(tilt_axis, tilt) @ _align(np.array([0, 0, 1.0]), dirn) @ _rot([0, 0, 1], spin)
                if np.dot(R[:, 2], dirn) <= 0.2:
                    continue
                T = np.eye(4)
                T[:3, :3] = R
                T[:3, 3] = ray * z - R @ anchor
                if view_fits(camera, board, T, r_field):
                    uv = camera.project(board.corners() @ R.T + T[:3, 3])
                    axes = [a for a, f_ in ((0, fu), (1, fv)) if f_ != 0.5]
                    d = np.abs(uv[:, axes] - extreme[axes]).max(1).min() if coverage else 0.0
                    if d < best_d:
                        best, best_d = T, d
                    if not coverage:
                        break
                    done_z.add(z)
            if best is not None and not coverage:
                break
        if best is None:
            raise ValueError(f"calib: no board pose fits camera '{camera.name}' for view {k} "
                            f"(board {board.cols}x{board.rows}, square {board.square_mm} mm); use a smaller --square")
        poses.append(best)
    return poses


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation taking unit vector a to unit vector b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(np.dot(a, b))
    if s < 1e-12:
        return np.eye(3) if c > 0 else _rot([1, 0, 0], np.pi)
    return _rot(v, np.arctan2(s, c))


def emit_radiance_for(camera: CameraModel) -> float:
    """``L0`` such that white (albedo 0.9) at the image centre reaches ``TARGET_WHITE`` of full scale."""
    return TARGET_WHITE ** camera.gamma / (camera.gain * camera.exposure * _WHITE)


def render_chessboard_views(camera: CameraModel, board: Board, poses: list[np.ndarray], *, spp: int = 64,
                            seed: int = 0, variant: str = "auto", progress=None):
    """Render the board at each pose: yields ``(codes (H, W, 3) uint16, T_cb)`` per view."""
    v, f, uv, mat = board.mesh()
    r = ViewRenderer([(v, f, uv, mat)], camera, spp=spp, variant=variant, mode="emit",
                     emit_radiance=emit_radiance_for(camera))
    for k, T_cb in enumerate(poses):
        T_wc = np.linalg.inv(T_cb)  # world = board frame
        rad = r.scene.render_radiance(T_wc, seed=int(stream(seed, "calib", k, 1).integers(2**31 - 1)))
        codes = sensor.sensor_image(rad, camera, r.vignetting, rng=stream(seed, "calib", k))
        if progress is not None:
            progress(k)
        yield codes, T_cb


def render_flat_views(camera: CameraModel, n_views: int, *, spp: int = 16, seed: int = 0, variant: str = "auto",
                      distance_mm: float = 20.0):
    """Flat-field views (module docstring): yields ``(codes (H, W, 3) uint16, T_cb)`` per view."""
    s = 1e4
    v = np.array([[-s, -s, 0], [s, -s, 0], [s, s, 0], [-s, s, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    mat = Material(albedo=np.array([1.0, 1.0, 1.0]), film=False)
    r = ViewRenderer([(v, f, None, mat)], camera, spp=spp, variant=variant, mode="emit",
                     emit_radiance=emit_radiance_for(camera) * _WHITE)
    T_cb = np.eye(4)
    T_cb[2, 3] = distance_mm
    T_wc = np.linalg.inv(T_cb)
    rad = r.scene.render_radiance(T_wc, seed=1)
    for k in range(n_views):
        yield sensor.sensor_image(rad, camera, r.vignetting, rng=stream(seed, "calib", k)), T_cb


def _png_bytes(codes: np.ndarray, bit_depth: int) -> bytes:
    png = sensor.codes_to_png(codes, bit_depth)[..., ::-1]  # RGB -> BGR for OpenCV
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(png))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def write_calibration(out_dir: str | Path, camera: CameraModel, *, n_views: int = 20, seed: int = 0,
                      board: Board | None = None, flat: bool = False, spp: int | None = None,
                      variant: str = "auto", quiet: bool = False) -> dict:
    """Render a calibration set into ``out_dir`` (layout in the module docstring); returns the json written."""
    out = Path(out_dir)
    board = board or Board()
    if n_views < 1:
        raise ValueError(f"--views {n_views}: expected at least 1")
    from tqdm import tqdm

    bar = tqdm(total=n_views, disable=quiet, desc="calib", unit="view")
    camera.save(out / "camera.json")
    views = []
    if flat:
        gen = render_flat_views(camera, n_views, spp=spp or 16, seed=seed, variant=variant)
    else:
        poses = sample_views(camera, board, n_views, rng=stream(seed, "calib"))
        gen = render_chessboard_views(camera, board, poses, spp=spp or 64, seed=seed, variant=variant)
    for k, (codes, T_cb) in enumerate(gen):
        name = f"images/{k:06d}.png"
        atomic_write_bytes(out / name, _png_bytes(codes, camera.bit_depth))
        rvec = cv2.Rodrigues(T_cb[:3, :3])[0].ravel()
        entry = {"image": name, "T_cb": T_cb.tolist(), "rvec": rvec.tolist(), "tvec": T_cb[:3, 3].tolist()}
        if not flat:
            pc = board.corners() @ T_cb[:3, :3].T + T_cb[:3, 3]
            entry["corners_px"] = camera.project(pc).tolist()
        views.append(entry)
        bar.update(1)
    bar.close()
    doc = {"kind": "flat_field" if flat else "chessboard", "camera": camera.name, "seed": seed,
           "n_views": n_views, "image_encoding": "16-bit PNG, RGB, value = code << 6 (10-bit codes)",
           "illumination": "self-lit Lambertian target: radiance = L0 * albedo, no LEDs",
           "L0": emit_radiance_for(camera) * (_WHITE if flat else 1.0), "views": views}
    if flat:
        doc["flat"] = {"distance_mm": 20.0, "albedo": 1.0,
                       "image_equals": "code = round(clip(gain * (exposure * V * L0 + noise), 0, 1) ** (1/gamma) "
                                       "* (2**bit_depth - 1)); mean over views, inverted response = "
                                       "exposure * L0 * V"}
        atomic_write_text(out / "flat.json", json.dumps(doc, indent=1))
    else:
        doc["board"] = board.to_json_dict()
        doc["pattern"] = [board.cols, board.rows]
        doc["square_mm"] = board.square_mm
        atomic_write_text(out / "board.json", json.dumps(doc, indent=1))
    return doc
