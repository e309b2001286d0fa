"""The map as a surface: the per-frame depth maps fused into a truncated signed distance field, meshed.

Each frame's depth, seen from its pose, says that the space in front of every pixel's surface point is
empty and the space just behind it is inside: the projective signed distance ``d(pixel) - z(voxel)`` of a
voxel centre, truncated to ``[-trunc, trunc]`` and divided by ``trunc``, averaged over every frame that
sees the voxel (Curless & Levoy, "A volumetric method for building complex models from range images",
SIGGRAPH 1996; KinectFusion's running average). Only the voxels within ``trunc`` of the fused point cloud
(:mod:`recon.fusion`) are kept, so the grid stays a thin band around the surface. The zero level set is
extracted by VTK's flying edges (marching cubes, through pyvista, already a dependency); triangles that
touch a voxel no frame has observed are dropped, so the mesh has holes where the frames saw nothing, not
invented walls at the band's edge. Frames whose depth disagrees average out to the mean surface, which is
what the fused points also give; the mesh adds the connectivity and one surface instead of a shell of points.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy import ndimage

#: Default truncation of the signed distance, mm: a few voxels, and about the depth error between
#: overlapping frames of the closed stomach (a narrower band leaves holes where frames disagree).
DEFAULT_TRUNC_MM = 2.0
#: Voxels are projected into a frame when their slopes x/z, y/z lie within the pixels' range widened by this
#: fraction of it on each side (the lens maps the cone's corners inside the image).
CONE_MARGIN = 0.05
#: Side of the table of the projection over the view cone (:class:`_SlopeToPixel`).
LUT_SIZE = 512
#: Rows of one ``cv2.remap`` call (its maps hold at most 32767 rows).
REMAP_ROWS = 32000
#: The grid may hold at most this many voxels (bounding box of the map at the voxel size).
MAX_VOXELS = 200_000_000


def _grid(points: np.ndarray, voxel_mm: float, trunc_mm: float):
    """Origin (3,) and shape (3,) of a grid covering the points padded by ``trunc_mm`` and one voxel."""
    pad = trunc_mm + 2 * voxel_mm
    lo = points.min(0) - pad
    hi = points.max(0) + pad
    shape = np.ceil((hi - lo) / voxel_mm).astype(np.int64) + 1
    n = int(np.prod(shape))
    if n > MAX_VOXELS:
        raise ValueError(f"mesh: a {shape[0]} x {shape[1]} x {shape[2]} voxel grid ({n:.3g} voxels) exceeds "
                         f"{MAX_VOXELS:.3g}; use a larger voxel (now {voxel_mm:g} mm)")
    return lo, shape


class _SlopeToPixel:
    """The camera's projection as a function of the slopes ``(x/z, y/z)``, tabulated on a regular grid over the
    view cone and interpolated bilinearly (``cv2.remap``): the same pixels as ``project`` to a few hundredths of
    a pixel (the lens map is smooth) for a small fraction of its cost, since every voxel of the band is
    projected into every frame that may see it."""

    def __init__(self, project: Callable[[np.ndarray], np.ndarray], xs: tuple[float, float],
                 ys: tuple[float, float], n: int | None = None):
        n = LUT_SIZE if n is None else int(n)
        self.x0, self.y0 = xs[0], ys[0]
        self.dx, self.dy = (xs[1] - xs[0]) / (n - 1), (ys[1] - ys[0]) / (n - 1)
        gx, gy = np.meshgrid(np.linspace(*xs, n), np.linspace(*ys, n))
        uv = project(np.stack([gx.ravel(), gy.ravel(), np.ones(n * n)], 1))
        self.table = np.where(np.isfinite(uv), uv, -1e9).reshape(n, n, 2).astype(np.float32)

    def __call__(self, sx: np.ndarray, sy: np.ndarray) -> np.ndarray:
        """(m, 2) pixel coordinates of the slopes ``sx, sy`` (m,) inside the tabulated cone."""
        import cv2

        mx = ((np.asarray(sx, np.float32) - self.x0) / self.dx).astype(np.float32).reshape(-1, 1)
        my = ((np.asarray(sy, np.float32) - self.y0) / self.dy).astype(np.float32).reshape(-1, 1)
        if mx.shape[0] == 0:
            return np.zeros((0, 2))
        # cv2.remap's maps are limited to 32767 rows: sample in chunks
        return np.concatenate([cv2.remap(self.table, mx[k:k + REMAP_ROWS], my[k:k + REMAP_ROWS], cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_REPLICATE).reshape(-1, 2)
                               for k in range(0, len(mx), REMAP_ROWS)])


def tsdf_fuse(depths: list[np.ndarray], poses: list[np.ndarray], project: Callable[[np.ndarray], np.ndarray],
              rays: np.ndarray, points: np.ndarray, voxel_mm: float = 0.5, trunc_mm: float = DEFAULT_TRUNC_MM,
              max_depth_mm: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Truncated signed distance of the depth maps on a voxel band around the fused points.

    Parameters
    ----------
    depths : list of (h, w) float, mm, z-depth (0 / nan = none).
    poses : list of (4, 4) float camera-to-world ``T_wc`` (same length).
    project : callable, (n, 3) camera-frame points (mm, z > 0) -> (n, 2) pixel coordinates of the depth maps
        (``CameraModel.project``).
    rays : (h, w, 3) float, the pixels' rays (z = 1): only voxels inside their bounding cone are projected.
    points : (m, 3) float, mm, world frame: the fused cloud, which decides where the band lies.
    voxel_mm : float > 0, voxel edge.
    trunc_mm : float > 0, truncation distance.
    max_depth_mm : float or None, ignore depth beyond this (as the fusion does).

    Returns
    -------
    tsdf : (nx, ny, nz) float32, signed distance / ``trunc_mm`` in [-1, 1] (positive in front of the surface,
        1 where unobserved).
    weight : (nx, ny, nz) float32, frames that observed each voxel.
    origin : (3,) float64, mm, world position of voxel (0, 0, 0)'s centre.
    voxel_mm : float, the voxel edge.
    """
    if not voxel_mm > 0 or not trunc_mm > 0:
        raise ValueError(f"mesh: voxel_mm and trunc_mm must be > 0, got {voxel_mm} and {trunc_mm}")
    P = np.asarray(points, np.float64).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), 1)]
    if len(P) == 0:
        raise ValueError("mesh: the map has no points")
    origin, shape = _grid(P, voxel_mm, trunc_mm)
    occ = np.zeros(shape, bool)
    ijk = np.rint((P - origin) / voxel_mm).astype(np.int64)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    band = ndimage.distance_transform_edt(~occ) <= trunc_mm / voxel_mm + 1.0
    idx = np.flatnonzero(band)
    X = origin + np.stack(np.unravel_index(idx, shape), 1) * voxel_mm
    tsdf_sum = np.zeros(len(idx))
    wsum = np.zeros(len(idx))
    r = np.asarray(rays, np.float64)
    # the view cone (slopes x/z, y/z of the pixels, a little wider) and the depth range a frame can see
    (x0, x1), (y0, y1) = (np.nanmin(r[..., 0]), np.nanmax(r[..., 0])), (np.nanmin(r[..., 1]), np.nanmax(r[..., 1]))
    mx, my = CONE_MARGIN * (x1 - x0), CONE_MARGIN * (y1 - y0)
    lut = _SlopeToPixel(project, (x0 - mx, x1 + mx), (y0 - my, y1 + my))
    X32 = X.astype(np.float32)
    a0, a1, b0, b1 = (np.float32(v) for v in (x0 - mx, x1 + mx, y0 - my, y1 + my))
    for depth, T in zip(depths, poses, strict=True):
        d = np.asarray(depth, np.float32)
        h, w = d.shape
        T = np.asarray(T, np.float64)
        R = T[:3, :3].astype(np.float32)
        Xc = X32 @ R - (T[:3, 3] @ T[:3, :3]).astype(np.float32)  # world -> camera: R^T (X - t)
        x, y, z = Xc[:, 0], Xc[:, 1], Xc[:, 2]
        zmax = (np.nanmax(d) if np.isfinite(d).any() else 0.0) + trunc_mm
        # inside the view cone, in front of the camera and not beyond the frame's deepest surface
        front = np.flatnonzero((z > 1e-3) & (z <= zmax) & (x >= a0 * z) & (x <= a1 * z) & (y >= b0 * z)
                               & (y <= b1 * z))
        if len(front) == 0:
            continue
        zf = z[front]
        uv = lut(x[front] / zf, y[front] / zf)
        u = np.rint(uv[:, 0]).astype(np.int64)
        v = np.rint(uv[:, 1]).astype(np.int64)
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        sel = front[inside]
        dz = d.ravel()[v[inside] * w + u[inside]]
        ok = np.isfinite(dz) & (dz > 0)
        if max_depth_mm is not None:
            ok &= dz <= max_depth_mm
        sdf = dz - zf[inside]
        ok &= sdf >= -trunc_mm  # far behind the surface: occluded, no information
        sel = sel[ok]
        tsdf_sum[sel] += np.minimum(sdf[ok] / trunc_mm, 1.0)
        wsum[sel] += 1.0
    tsdf = np.ones(shape, np.float32)
    weight = np.zeros(shape, np.float32)
    seen = wsum > 0
    tsdf.flat[idx[seen]] = (tsdf_sum[seen] / wsum[seen]).astype(np.float32)
    weight.flat[idx] = wsum.astype(np.float32)
    return tsdf, weight, origin, float(voxel_mm)


def tsdf_mesh(tsdf: np.ndarray, weight: np.ndarray, origin: np.ndarray, voxel_mm: float,
              min_weight: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The zero level set of a signed distance grid as triangles, without those at unobserved voxels.

    Parameters
    ----------
    tsdf : (nx, ny, nz) float, signed distance (any unit; the surface is its zero).
    weight : (nx, ny, nz) float, observations per voxel.
    origin : (3,) float, mm, world position of voxel (0, 0, 0).
    voxel_mm : float, voxel edge.
    min_weight : float, a triangle is kept when every voxel of the cell each of its vertices lies in has at least
        this weight.

    Returns
    -------
    vertices : (n, 3) float64, mm, world frame.
    faces : (m, 3) int64, vertex indices.
    """
    import pyvista as pv

    shape = np.asarray(tsdf.shape)
    g = pv.ImageData(dimensions=tuple(int(s) for s in shape), spacing=(voxel_mm,) * 3,
                     origin=tuple(float(o) for o in origin))
    g.point_data["tsdf"] = np.asarray(tsdf, np.float32).ravel(order="F")
    m = g.contour([0.0], scalars="tsdf", method="flying_edges")
    if m.n_points == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    m = m.triangulate()
    V = np.asarray(m.points, np.float64)
    F = np.asarray(m.faces).reshape(-1, 4)[:, 1:].astype(np.int64)
    # a vertex is good when the 8 voxels of its cell are all observed
    c = np.clip(np.floor((V - origin) / voxel_mm).astype(np.int64), 0, shape - 2)
    good = np.ones(len(V), bool)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                good &= weight[c[:, 0] + dx, c[:, 1] + dy, c[:, 2] + dz] >= min_weight
    F = F[good[F].all(1)]
    used = np.unique(F)
    remap = np.full(len(V), -1, np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F]
