"""The ``simgi_camera`` sensor plugin: exact Brown-Conrady lens rays for any film position.

Mitsuba's own sensors are pinhole cameras; resampling a pinhole image through the lens distortion would
blur it and shift the ground truth, so this sensor generates the distorted camera's rays itself:

* Mitsuba's film coordinate ``x`` (pixel ``i`` covers ``[i, i+1)``) maps to the OpenCV pixel coordinate
  ``u = x - 0.5``.
* The ray of a film sample is the exact undistorted direction: the float64 pixel-centre ray
  (:meth:`simgi.camera.CameraModel.pixel_rays`, looked up per pixel) refined by 3 Newton steps to the
  sample's sub-pixel position. ``center_only`` skips the refinement (one ray through each exact pixel
  centre, for the ground-truth pass).
* Camera frame = OpenCV (x right, y down, z forward); the pose ``T_wc`` maps it to the world directly (no axis
  flip is needed because the sensor builds its own rays). The pose is held as opaque JIT variables
  (``dr.opaque``), so a new pose per frame reuses the compiled kernels.

Imported by :func:`simgi.mitsuba.variant.register_plugins` once a variant is loaded (the class derives from
that variant's ``mi.Sensor``).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np


class SimgiCamera(mi.Sensor):
    """Brown-Conrady lens sensor: exact rays through any film position.

    Parameters
    ----------
    props : mitsuba.Properties
        ``width_px``, ``height_px`` (int): image size, px (the film's); ``center_only`` (bool, default
        False): trace the exact pixel-centre ray whatever the film sample; plus Mitsuba's sensor properties
        (``film``, ``sampler``).
    """

    def __init__(self, props):
        super().__init__(props)
        self.scalar = mi.variant().startswith("scalar")
        self.w = int(props.get("width_px"))
        self.h = int(props.get("height_px"))
        self.center_only = bool(props.get("center_only", False))
        self.fx = self.fy = self.cx = self.cy = 0.0
        self.dist = (0.0,) * 5
        self.table = None
        self.set_pose(np.eye(4))

    def set_lens(self, K: np.ndarray, dist: np.ndarray, rays: np.ndarray) -> None:
        """Set the lens model.

        Parameters
        ----------
        K : numpy.ndarray
            (3, 3) float intrinsics, px.
        dist : numpy.ndarray
            (5,) float Brown-Conrady coefficients ``[k1, k2, p1, p2, k3]``.
        rays : numpy.ndarray
            (height, width, 3) float exact pixel-centre rays ``(x, y, 1)`` in the camera frame
            (:meth:`simgi.camera.CameraModel.pixel_rays`); the Newton refinement starts from them.
        """
        self.fx, self.fy, self.cx, self.cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
        self.skew = float(K[0, 1])
        self.dist = tuple(float(c) for c in dist)
        xy = np.ascontiguousarray(rays[..., :2].reshape(-1, 2))
        if self.scalar:
            self.table = xy.astype(np.float64)
        else:
            self.table = (mi.Float(xy[:, 0].astype(np.float32)), mi.Float(xy[:, 1].astype(np.float32)))

    def set_pose(self, T_wc: np.ndarray) -> None:
        """Move the camera.

        Parameters
        ----------
        T_wc : numpy.ndarray
            (4, 4) float camera-to-world pose (OpenCV camera frame), mm.
        """
        T = np.asarray(T_wc, np.float64)
        if self.scalar:
            self.R = [[float(T[r, c]) for c in range(3)] for r in range(3)]
            self.o = [float(T[r, 3]) for r in range(3)]
        else:
            self.R = [[dr.opaque(mi.Float, float(T[r, c])) for c in range(3)] for r in range(3)]
            self.o = [dr.opaque(mi.Float, float(T[r, 3])) for r in range(3)]

    def _lookup(self, idx):
        if self.scalar:
            x, y = self.table[int(idx)]
            return float(x), float(y)
        return dr.gather(mi.Float, self.table[0], idx), dr.gather(mi.Float, self.table[1], idx)

    def _ray_cam(self, pos):
        """Undistorted normalised coordinates ``(x, y)`` (camera frame, z = 1) of film position ``pos``."""
        xf = pos.x * self.w
        yf = pos.y * self.h
        px = dr.clip(mi.Int32(dr.floor(xf)), 0, self.w - 1)
        py = dr.clip(mi.Int32(dr.floor(yf)), 0, self.h - 1)
        idx = mi.UInt32(py * self.w + px)
        x, y = self._lookup(idx)
        if self.center_only:
            return x, y
        # target distorted normalised coordinates of this sub-pixel film position (OpenCV u = x_film - 0.5)
        yt = (yf - 0.5 - self.cy) / self.fy
        xt = (xf - 0.5 - self.cx - self.skew * yt) / self.fx
        k1, k2, p1, p2, k3 = self.dist
        for _ in range(3):  # Newton from the exact pixel-centre solution (<= 0.5 px away)
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)
            fx_ = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xt
            fy_ = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yt
            j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
            j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
            j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
            inv_det = 1 / (j11 * j22 - j12 * j12)
            x = x - (j22 * fx_ - j12 * fy_) * inv_det
            y = y - (-j12 * fx_ + j11 * fy_) * inv_det
        return x, y

    def sample_ray(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
        """The world ray through film position ``position_sample`` (in [0, 1]^2) and weight 1 (Mitsuba API)."""
        x, y = self._ray_cam(position_sample)
        inv = dr.rsqrt(x * x + y * y + 1)
        dc = (x * inv, y * inv, inv)
        R, o = self.R, self.o
        d = mi.Vector3f(R[0][0] * dc[0] + R[0][1] * dc[1] + R[0][2] * dc[2],
                        R[1][0] * dc[0] + R[1][1] * dc[1] + R[1][2] * dc[2],
                        R[2][0] * dc[0] + R[2][1] * dc[1] + R[2][2] * dc[2])
        ray = mi.Ray3f(mi.Point3f(o[0], o[1], o[2]), d, time, [])
        return ray, mi.Color3f(1.0)

    def sample_ray_differential(self, time, wavelength_sample, position_sample, aperture_sample,
                                active=True):
        """:meth:`sample_ray` as a ray differential without differentials (Mitsuba API)."""
        ray, w = self.sample_ray(time, wavelength_sample, position_sample, aperture_sample, active)
        return mi.RayDifferential3f(ray), w

    def bbox(self):
        return mi.ScalarBoundingBox3f()

    def to_string(self):
        return f"SimgiCamera[{self.w}x{self.h}, center_only={self.center_only}]"


def register() -> None:
    """Register :class:`SimgiCamera` as ``simgi_camera`` with the loaded variant."""
    cls = SimgiCamera  # bound now: reloading this module for another variant rebinds the global name
    mi.register_sensor("simgi_camera", lambda props: cls(props))
