"""The capsule camera model: intrinsics, Brown-Conrady distortion, vignetting, response, noise, LEDs.

Everything here is plain numpy/OpenCV and knows nothing of Mitsuba. Conventions (DESIGN.md): OpenCV camera
frame (x right, y down, z forward), pixel (0, 0) is the centre of the top-left pixel, ``K`` and
``dist = [k1, k2, p1, p2, k3]`` such that ``cv2.projectPoints(X_cam, 0, 0, K, dist)`` lands where the
renderer put the point.

Presets (values chosen here; the seed paper gives only resolution, frame rate, pixel pitch, bit depth):

========  =========  ====  ======  ===========================  =========================  ============
preset    size       fps   fx px   dist k1, k2, p1, p2, k3      vignetting a1, a2 (V(1))   FOV h / diag
========  =========  ====  ======  ===========================  =========================  ============
naneye    250x250    44    120     -0.30, 0.08, 4e-4, -3e-4, 0  -0.55, 0.15 (0.60)          ~110 / ~120
potensic  1280x720   15    700     -0.18, 0.03, 2e-4, -1e-4, 0  -0.35, 0.08 (0.73)          ~100 / ~108
voyager   720x480    15    420     -0.22, 0.05, 3e-4, -2e-4, 0  -0.45, 0.12 (0.67)          ~96 / ~107
========  =========  ====  ======  ===========================  =========================  ============

Capsule optics are wide-angle, strongly barrel-distorted and strongly vignetted; NanEye (a 1 mm chip-on-tip
camera with a 3 um pixel) is the worst on every count: most distortion, most vignetting, most noise.
Each distortion is monotonic (radially invertible) over the whole image, so undistortion is exact.

Vignetting model (``radial_poly``): ``V(r) = 1 + a1 r^2 + a2 r^4 + a3 r^6`` with ``r`` the pixel distance
from the principal point divided by ``norm_radius_px`` (the distance to the farthest image corner), so V is
1 at the principal point and ``V(1)`` at the farthest corner.

Sensor model (applied by :mod:`simgi.sensor`): ``s = exposure * V * L`` with ``L`` the rendered radiance;
Poisson-Gaussian noise in electrons (``full_well_e`` at s = 1, ``read_noise_e``); response
``y = clip(gain * s, 0, 1) ** (1 / gamma)``; quantised to ``bit_depth`` bits. PNGs store the code
left-shifted to 16 bits (``value = code << (16 - bit_depth)``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply Brown-Conrady distortion to normalised pinhole coordinates (OpenCV's model).

    Parameters
    ----------
    xy : (n, 2) float, normalised coordinates x/z, y/z.
    dist : (5,) float, ``[k1, k2, p1, p2, k3]``.

    Returns
    -------
    (n, 2) float64 distorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = (float(c) for c in dist)
    x, y = xy[:, 0], xy[:, 1]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([xd, yd], 1)


def undistort_normalized(xy_d: np.ndarray, dist: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method (converges to ~1e-15 on our presets).

    OpenCV's ``undistortPoints`` uses a fixed-point iteration that stalls near the corners of a
    strongly distorted capsule lens; Newton with the analytic Jacobian does not.

    Parameters
    ----------
    xy_d : (n, 2) float, distorted normalised coordinates.
    dist : (5,) float, ``[k1, k2, p1, p2, k3]``.
    iterations : int, most Newton steps.

    Returns
    -------
    (n, 2) float64 undistorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = (float(c) for c in dist)
    xy_d = np.asarray(xy_d, np.float64)
    xy = xy_d.copy()
    for _ in range(iterations):
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
        fx = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xy_d[:, 0]
        fy = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - xy_d[:, 1]
        j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j21 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j21
        dx = (j22 * fx - j12 * fy) / det
        dy = (-j21 * fx + j11 * fy) / det
        xy = xy - np.stack([dx, dy], 1)
        if max(np.abs(dx).max(initial=0), np.abs(dy).max(initial=0)) < 1e-15:
            break
    return xy


PRESETS: dict[str, dict] = {
    "naneye": dict(width=250, height=250, fps=44.0, pixel_size_um=3.0, fx=120.0, fy=120.0,
                   dist=(-0.30, 0.08, 4e-4, -3e-4, 0.0), vignetting=(-0.55, 0.15, 0.0),
                   gain=1.0, gamma=2.2, full_well_e=2000.0, read_noise_e=5.0),
    "potensic": dict(width=1280, height=720, fps=15.0, pixel_size_um=10.0, fx=700.0, fy=700.0,
                     dist=(-0.18, 0.03, 2e-4, -1e-4, 0.0), vignetting=(-0.35, 0.08, 0.0),
                     gain=1.0, gamma=2.2, full_well_e=10000.0, read_noise_e=4.0),
    "voyager": dict(width=720, height=480, fps=15.0, pixel_size_um=10.0, fx=420.0, fy=420.0,
                    dist=(-0.22, 0.05, 3e-4, -2e-4, 0.0), vignetting=(-0.45, 0.12, 0.0),
                    gain=1.0, gamma=2.2, full_well_e=10000.0, read_noise_e=4.0),
}

#: Bit depth of every preset's sensor (DESIGN.md).
BIT_DEPTH = 10


#: Largest image side camera.json may declare (px); PNG allows more, no capsule camera comes close.
MAX_IMAGE_SIDE_PX = 16384
#: Smallest |det K| / (fx fy) accepted: K must be invertible with a sane skew.
K_MIN_RELATIVE_DET = 1e-6


def _num(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _finite(v: object) -> bool:
    try:
        return _num(v) and math.isfinite(float(v))
    except OverflowError:  # an integer beyond float range
        return False


def camera_problems(d: object, source: str = "camera.json") -> list[str]:
    """Every problem of a camera.json dict, in schema and in meaning (empty list = a usable camera).

    The one validation of camera.json shared by simgi (reader, ``simgi verify``, ``simgi export``) and recon:
    ``width``/``height`` integers in [1, :data:`MAX_IMAGE_SIDE_PX`]; ``K`` 3x3 finite with last row
    ``[0, 0, 1]``, ``fx, fy > 0`` and invertible; ``dist`` 5 finite numbers; ``bit_depth`` an integer in
    [1, 16]; ``fps``, ``pixel_size_um`` finite >= 0; vignetting coefficients, response (gain, gamma,
    exposure > 0), noise (full well > 0, read noise >= 0) and lights (finite positions, intensity and
    exponent >= 0) finite where present.

    Parameters
    ----------
    d : object
        The parsed JSON.
    source : str
        Name used in the messages.

    Returns
    -------
    list of str
        One message per problem, each starting with ``source``.
    """
    if not isinstance(d, dict):
        return [f"{source}: expected a JSON object, got {type(d).__name__}"]
    out = []

    def bad(key: str, value: object, expected: str) -> None:
        shown = repr(value)
        out.append(f"{source}: {key} = {shown if len(shown) <= 60 else shown[:57] + '...'}: expected {expected}")

    for key in ("width", "height"):
        v = d.get(key)
        if not (isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_IMAGE_SIDE_PX):
            bad(key, v, f"an integer in [1, {MAX_IMAGE_SIDE_PX}] (px)")
    K = d.get("K")
    if not (isinstance(K, list) and len(K) == 3 and all(isinstance(r, list) and len(r) == 3 for r in K)
            and all(_finite(c) for r in K for c in r)):
        bad("K", K, "a 3x3 matrix of finite numbers")
    else:
        Ka = np.array(K, np.float64)
        if not np.array_equal(Ka[2], [0.0, 0.0, 1.0]):
            bad("K[2]", K[2], "[0, 0, 1]")
        elif not (Ka[0, 0] > 0 and Ka[1, 1] > 0):
            bad("K", K, "focal lengths fx = K[0][0] and fy = K[1][1] > 0")
        elif abs(np.linalg.det(Ka)) < K_MIN_RELATIVE_DET * Ka[0, 0] * Ka[1, 1]:
            bad("K", K, "an invertible matrix")
    dist = d.get("dist")
    if not (isinstance(dist, list) and len(dist) == 5 and all(_finite(c) for c in dist)):
        bad("dist", dist, "5 finite numbers [k1, k2, p1, p2, k3]")
    bd = d.get("bit_depth", BIT_DEPTH)
    if not (isinstance(bd, int) and not isinstance(bd, bool) and 1 <= bd <= 16):
        bad("bit_depth", bd, "an integer in [1, 16]")
    for key in ("fps", "pixel_size_um"):
        v = d.get(key, 0.0)
        if not (_finite(v) and v >= 0):
            bad(key, v, "a finite number >= 0")
    if "name" in d and not isinstance(d["name"], str):
        bad("name", d["name"], "a string")
    sections = {"vignetting": {"coeffs": "3 finite numbers"},
                "response": {"gain": "> 0", "gamma": "> 0", "exposure": "> 0"},
                "noise": {"full_well_e": "> 0", "read_noise_e": ">= 0"},
                "lights": {"intensity": ">= 0", "mu": ">= 0", "positions_mm": "a list of finite [x, y, z] (mm)"}}
    for sec, keys in sections.items():
        if sec not in d or d[sec] is None:
            continue
        if not isinstance(d[sec], dict):
            bad(sec, d[sec], "a JSON object")
            continue
        for key, rule in keys.items():
            if key not in d[sec]:
                if key == "coeffs":
                    bad(f"{sec}.{key}", None, rule)
                continue
            v = d[sec][key]
            if key == "coeffs":
                ok = isinstance(v, list) and len(v) == 3 and all(_finite(c) for c in v)
            elif key == "positions_mm":
                ok = isinstance(v, list) and len(v) >= 1 and all(
                    isinstance(p, list) and len(p) == 3 and all(_finite(c) for c in p) for p in v)
            else:
                ok = _finite(v) and (v > 0 if rule == "> 0" else v >= 0)
                rule = f"a finite number {rule}"
            if not ok:
                bad(f"{sec}.{key}", v, rule)
    if "noise" in d and isinstance(d["noise"], dict) and not isinstance(d["noise"].get("enabled", False), bool):
        bad("noise.enabled", d["noise"]["enabled"], "true or false")
    return out


@dataclass(frozen=True)
class Lights:
    """The capsule's LEDs: point lights in the camera frame, all facing +z.

    positions_mm : (n, 3) float, mm, camera frame.
    intensity : radiant intensity of each LED on its axis (W/sr, render units).
    mu : angular profile exponent, ``I(theta) = intensity * cos(theta) ** mu`` (theta from +z).
    """

    positions_mm: tuple[tuple[float, float, float], ...]
    intensity: float
    mu: float

    @staticmethod
    def ring(count: int, radius_mm: float, intensity: float, mu: float) -> Lights:
        """``count`` LEDs evenly on a circle of ``radius_mm`` around the lens (z = 0), first at 45 deg."""
        ang = np.pi / 4 + 2 * np.pi * np.arange(count) / count
        pos = tuple((float(radius_mm * np.cos(a)), float(radius_mm * np.sin(a)), 0.0) for a in ang)
        return Lights(pos, float(intensity), float(mu))


@dataclass(frozen=True)
class CameraModel:
    """A capsule camera: geometry, optics and sensor (see the module docstring for the models)."""

    name: str
    width: int
    height: int
    fps: float
    pixel_size_um: float
    K: tuple[tuple[float, float, float], ...]
    dist: tuple[float, float, float, float, float]
    vignetting: tuple[float, float, float]
    """Coefficients a1, a2, a3 of the radial_poly vignetting model."""
    gain: float = 1.0
    gamma: float = 2.2
    exposure: float = 1.0
    full_well_e: float = 2000.0
    read_noise_e: float = 5.0
    noise: bool = True
    bit_depth: int = BIT_DEPTH
    lights: Lights = field(default_factory=lambda: Lights.ring(4, 2.0, 250.0, 1.0))

    # ---- derived quantities -------------------------------------------------------------------
    @property
    def K_array(self) -> np.ndarray:
        """(3, 3) float64 intrinsic matrix."""
        return np.array(self.K, dtype=np.float64)

    @property
    def dist_array(self) -> np.ndarray:
        """(5,) float64 Brown-Conrady coefficients ``[k1, k2, p1, p2, k3]``."""
        return np.array(self.dist, dtype=np.float64)

    @property
    def principal_point(self) -> tuple[float, float]:
        return float(self.K[0][2]), float(self.K[1][2])

    @property
    def norm_radius_px(self) -> float:
        """Distance (px) from the principal point to the farthest image corner."""
        cx, cy = self.principal_point
        corners = np.array([[0, 0], [self.width - 1, 0], [0, self.height - 1],
                            [self.width - 1, self.height - 1]], float)
        return float(np.max(np.hypot(corners[:, 0] - cx, corners[:, 1] - cy)))

    @property
    def frame_interval_s(self) -> float:
        return 1.0 / self.fps

    def resized(self, width: int) -> CameraModel:
        """The same camera (field of view, distortion, vignetting, photometry) at ``width`` px.

        The focal lengths scale with the width, the principal point moves to the new image centre and the
        height follows the aspect ratio; for small, fast test and benchmark renders.
        """
        s = width / self.width
        K = self.K_array.copy()
        K[:2] *= s
        h = int(round(self.height * s))
        K[0, 2], K[1, 2] = (width - 1) / 2, (h - 1) / 2
        return dataclasses.replace(self, width=int(width), height=h, K=tuple(map(tuple, K.tolist())))

    # ---- geometry -----------------------------------------------------------------------------
    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project camera-frame points to distorted pixels.

        Parameters
        ----------
        points_cam : (n, 3) float, mm, camera frame, z > 0.

        Returns
        -------
        (n, 2) float64 pixel coordinates (u, v).
        """
        pts = np.asarray(points_cam, np.float64).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K_array, self.dist_array)
        return uv.reshape(-1, 2)

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Distorted pixels to normalised pinhole coordinates (x/z, y/z), iterated to 1e-12.

        Parameters
        ----------
        uv : (n, 2) float pixel coordinates.

        Returns
        -------
        (n, 2) float64 normalised coordinates.
        """
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        K = self.K_array
        yn = (uv[:, 1] - K[1, 2]) / K[1, 1]
        xn = (uv[:, 0] - K[0, 2] - K[0, 1] * yn) / K[0, 0]
        return undistort_normalized(np.stack([xn, yn], 1), self.dist_array)

    def pixel_rays(self) -> np.ndarray:
        """Normalised ray directions ``(x, y, 1)`` of every pixel centre, camera frame.

        Returns
        -------
        (height, width, 3) float64; z component is 1 (so depth * ray = camera-frame point).
        """
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        xy = self.undistort_pixels(np.stack([u.ravel(), v.ravel()], 1))
        rays = np.concatenate([xy, np.ones((xy.shape[0], 1))], 1)
        return rays.reshape(self.height, self.width, 3)

    def backproject(self, depth_mm: np.ndarray) -> np.ndarray:
        """Camera-frame points of a z-depth image.

        Parameters
        ----------
        depth_mm : (height, width) float, mm; 0 or nan = no surface.

        Returns
        -------
        (height, width, 3) float64, mm, camera frame (nan where there is no surface).
        """
        d = np.asarray(depth_mm, np.float64)
        pts = self.pixel_rays() * d[..., None]
        pts[~(d > 0)] = np.nan
        return pts

    # ---- photometry ---------------------------------------------------------------------------
    def vignetting_field(self) -> np.ndarray:
        """The multiplicative vignetting field V, (height, width) float64 in (0, 1]."""
        cx, cy = self.principal_point
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        r2 = ((u - cx) ** 2 + (v - cy) ** 2) / self.norm_radius_px ** 2
        a1, a2, a3 = self.vignetting
        return 1.0 + a1 * r2 + a2 * r2 ** 2 + a3 * r2 ** 3

    # ---- serialisation ------------------------------------------------------------------------
    def to_json_dict(self) -> dict:
        """The ``camera.json`` schema (dataset format v1)."""
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "fps": self.fps,
            "pixel_size_um": self.pixel_size_um,
            "bit_depth": self.bit_depth,
            "K": [list(r) for r in self.K],
            "dist": list(self.dist),
            "dist_model": "opencv_brown_conrady_k1k2p1p2k3",
            "vignetting": {"model": "radial_poly", "coeffs": list(self.vignetting),
                           "center_px": list(self.principal_point), "norm_radius_px": self.norm_radius_px,
                           "formula": "V = 1 + a1 r^2 + a2 r^4 + a3 r^6, r = |p - center| / norm_radius"},
            "response": {"model": "gain_gamma", "gain": self.gain, "gamma": self.gamma,
                         "exposure": self.exposure,
                         "formula": "y = clip(gain * exposure * V * L, 0, 1) ** (1 / gamma)"},
            "noise": {"model": "poisson_gaussian", "enabled": self.noise, "full_well_e": self.full_well_e,
                      "read_noise_e": self.read_noise_e},
            "rgb_encoding": {"png_dtype": "uint16", "shift": 16 - self.bit_depth,
                             "formula": "code = png >> shift; y = code / (2**bit_depth - 1)"},
            "lights": {"positions_mm": [list(p) for p in self.lights.positions_mm], "frame": "camera",
                       "axis": [0.0, 0.0, 1.0], "intensity": self.lights.intensity,
                       "profile": "cos_power", "mu": self.lights.mu, "falloff": "inverse_square"},
        }

    @staticmethod
    def from_json_dict(d: dict, source: str = "camera.json") -> CameraModel:
        """Inverse of :meth:`to_json_dict`; a missing, malformed or meaningless value raises :class:`ValueError`.

        Parameters
        ----------
        d : dict
            The parsed camera.json (validated by :func:`camera_problems` first).
        source : str
            Name used in the messages.
        """
        problems = camera_problems(d, source)
        if problems:
            more = f" (and {len(problems) - 6} more)" if len(problems) > 6 else ""
            raise ValueError("; ".join(problems[:6]) + more)
        try:
            lights = d.get("lights") or {}
            lt = Lights(tuple(tuple(float(c) for c in p) for p in lights.get("positions_mm", [[0, 0, 0]])),
                        float(lights.get("intensity", 1.0)), float(lights.get("mu", 0.0)))
            vig = d.get("vignetting") or {"coeffs": [0.0, 0.0, 0.0]}
            resp = d.get("response") or {}
            noise = d.get("noise") or {}
            K = tuple(tuple(float(c) for c in row) for row in d["K"])
            dist = tuple(float(c) for c in d["dist"])
            if len(K) != 3 or any(len(r) != 3 for r in K) or len(dist) != 5:
                raise ValueError("K must be 3x3 and dist have 5 coefficients")
            return CameraModel(
                name=str(d.get("name", "camera")), width=int(d["width"]), height=int(d["height"]),
                fps=float(d.get("fps", 0.0)), pixel_size_um=float(d.get("pixel_size_um", 0.0)), K=K, dist=dist,
                vignetting=tuple(float(c) for c in vig["coeffs"]), gain=float(resp.get("gain", 1.0)),
                gamma=float(resp.get("gamma", 1.0)), exposure=float(resp.get("exposure", 1.0)),
                full_well_e=float(noise.get("full_well_e", 1e9)), read_noise_e=float(noise.get("read_noise_e", 0)),
                noise=bool(noise.get("enabled", False)), bit_depth=int(d.get("bit_depth", BIT_DEPTH)), lights=lt)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{source}: malformed camera description ({type(e).__name__}: {e}); "
                            "expected the camera.json schema of dataset format v1") from None

    def save(self, path: str | Path) -> None:
        """Write ``camera.json`` (atomically)."""
        from simgi.io import atomic_write_text

        atomic_write_text(path, json.dumps(self.to_json_dict(), indent=2))

    @staticmethod
    def load(path: str | Path) -> CameraModel:
        """Read and validate a camera.json file (:func:`camera_problems`).

        Parameters
        ----------
        path : str or Path
            The file.
        """
        p = Path(path)
        try:
            d = json.loads(p.read_text(encoding="utf-8"), parse_constant=_reject_constant)
        except FileNotFoundError:
            raise ValueError(f"{p}: camera file not found") from None
        except (json.JSONDecodeError, UnicodeDecodeError, ValueError) as e:
            raise ValueError(f"{p}: not valid JSON ({e})") from None
        return CameraModel.from_json_dict(d, str(p))


def _reject_constant(name: str):
    """``json.loads`` hook: ``NaN`` / ``Infinity`` are not JSON (a camera.json holding them is refused)."""
    raise ValueError(f"{name} is not a JSON number")


def preset(name: str) -> CameraModel:
    """The camera preset ``name`` with default lights; unknown names raise :class:`ValueError`."""
    if name not in PRESETS:
        raise ValueError(f"unknown camera '{name}': expected one of {', '.join(PRESETS)}")
    p = PRESETS[name]
    K = ((p["fx"], 0.0, (p["width"] - 1) / 2), (0.0, p["fy"], (p["height"] - 1) / 2), (0.0, 0.0, 1.0))
    return CameraModel(name=name, width=p["width"], height=p["height"], fps=p["fps"],
                       pixel_size_um=p["pixel_size_um"], K=K, dist=tuple(p["dist"]),
                       vignetting=tuple(p["vignetting"]), gain=p["gain"], gamma=p["gamma"],
                       full_well_e=p["full_well_e"], read_noise_e=p["read_noise_e"])


def camera_from_config(cfg) -> CameraModel:
    """The camera of a :class:`simgi.config.SceneConfig`: preset, then the config's overrides."""
    cam = preset(cfg.camera.preset)
    c = cfg.camera
    K = cam.K
    if c.fov_deg > 0:
        f = (cam.width / 2) / np.tan(np.radians(c.fov_deg) / 2)
        K = ((f, 0.0, K[0][2]), (0.0, f * cam.K[1][1] / cam.K[0][0], K[1][2]), (0.0, 0.0, 1.0))
    lights = Lights.ring(cfg.lights.count, cfg.lights.ring_radius_mm, cfg.lights.intensity, cfg.lights.profile_mu)
    return dataclasses.replace(
        cam, K=K, dist=tuple(float(x) * c.distortion_scale for x in cam.dist),
        vignetting=tuple(float(a) * c.vignetting_scale for a in cam.vignetting),
        noise=c.noise, exposure=c.exposure, lights=lights)
