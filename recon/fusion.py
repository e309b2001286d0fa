"""The 3D map by fusion: per-frame depth maps back-projected with camera poses into one voxel-merged cloud.

Each frame's depth (ground truth, near-light SfS, or any metric depth) is back-projected through the
per-pixel rays of the calibrated camera, moved to the world frame by its pose ``T_wc`` (ground truth or
estimated), and merged on a regular voxel grid: every occupied voxel keeps the mean of the points that fell
in it (and, optionally, of their normals) and how many there were. This is a voxel-grid point merge in
numpy; open3d's TSDF integration was considered and not used (a 400 MB wheel pulling a web stack, for what
a few array operations do here).

The surface (``OUT/mesh.ply``) is built from the same depth maps by :mod:`recon.mesh` (signed distance
fusion around this cloud); :mod:`recon.mapping` meshes the paper's height maps.
"""

from __future__ import annotations

import numpy as np

#: Offset that keeps voxel indices non-negative in the 21-bit fields of the voxel key.
_OFF = 1 << 20


def backproject(depth: np.ndarray, rays: np.ndarray, pose: np.ndarray | None = None,
                stride: int = 1) -> np.ndarray:
    """World points of one depth map.

    Parameters
    ----------
    depth : (h, w) float, mm, z-depth; 0 or nan = no surface.
    rays : (h, w, 3) float, per-pixel rays with z = 1 (``CameraModel.pixel_rays()``).
    pose : (4, 4) float camera-to-world ``T_wc`` or None (camera frame).
    stride : int, use every ``stride``-th pixel along both axes.

    Returns
    -------
    (n, 3) float64 points, mm.
    """
    d = np.asarray(depth, np.float64)[::stride, ::stride]
    r = np.asarray(rays, np.float64)[::stride, ::stride]
    ok = np.isfinite(d) & (d > 0)
    P = r[ok] * d[ok][:, None]
    if pose is not None:
        T = np.asarray(pose, np.float64)
        P = P @ T[:3, :3].T + T[:3, 3]
    return P


def _keys(points: np.ndarray, voxel_mm: float) -> np.ndarray:
    idx = np.floor(points / voxel_mm).astype(np.int64) + _OFF
    if idx.min(initial=0) < 0 or idx.max(initial=0) >= (1 << 21):
        raise ValueError("voxel grid overflow: points farther than 2^20 voxels from the origin")
    return (idx[:, 0] << 42) | (idx[:, 1] << 21) | idx[:, 2]


class VoxelMap:
    """A voxel-merged point cloud, built incrementally (:meth:`add`) and read with :meth:`points`.

    Parameters
    ----------
    voxel_mm : float, voxel edge (mm).
    """

    def __init__(self, voxel_mm: float = 0.5):
        if not voxel_mm > 0:
            raise ValueError(f"voxel_mm must be > 0, got {voxel_mm}")
        self.voxel_mm = float(voxel_mm)
        self._keys = np.zeros(0, np.int64)
        self._sum = np.zeros((0, 3))
        self._nsum = np.zeros((0, 3))
        self._count = np.zeros(0, np.int64)
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending_n = 0

    def add(self, points: np.ndarray, normals: np.ndarray | None = None) -> None:
        """Add world points (and their unit normals).

        Parameters
        ----------
        points : (n, 3) float, mm, world frame.
        normals : (n, 3) float or None, unit normals of the points.
        """
        P = np.asarray(points, np.float64).reshape(-1, 3)
        N = np.zeros_like(P) if normals is None else np.asarray(normals, np.float64).reshape(-1, 3)
        ok = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(N), axis=1)
        P, N = P[ok], N[ok]
        if P.size == 0:
            return
        self._pending.append((_keys(P, self.voxel_mm), P, N))
        self._pending_n += len(P)
        if self._pending_n > 2_000_000:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        k = np.concatenate([self._keys] + [p[0] for p in self._pending])
        s = np.concatenate([self._sum] + [p[1] for p in self._pending])
        ns = np.concatenate([self._nsum] + [p[2] for p in self._pending])
        c = np.concatenate([self._count] + [np.ones(len(p[0]), np.int64) for p in self._pending])
        uk, inv = np.unique(k, return_inverse=True)
        self._keys = uk
        self._sum = np.zeros((len(uk), 3))
        self._nsum = np.zeros((len(uk), 3))
        np.add.at(self._sum, inv, s)
        np.add.at(self._nsum, inv, ns)
        self._count = np.bincount(inv, weights=c, minlength=len(uk)).astype(np.int64)
        self._pending, self._pending_n = [], 0

    def __len__(self) -> int:
        self._flush()
        return len(self._keys)

    def points(self, min_count: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The merged cloud.

        Parameters
        ----------
        min_count : int, keep voxels hit by at least this many points (outlier rejection).

        Returns
        -------
        points : (m, 3) float64
            Mean point per voxel, mm.
        normals : (m, 3) float64
            Mean unit normal per voxel (0 when none were given).
        counts : (m,) int64
            Points merged per voxel.
        """
        self._flush()
        keep = self._count >= int(min_count)
        c = self._count[keep].astype(np.float64)[:, None]
        P = self._sum[keep] / c
        N = self._nsum[keep]
        nn = np.linalg.norm(N, axis=1, keepdims=True)
        N = np.where(nn > 0, N / np.where(nn > 0, nn, 1), 0.0)
        return P, N, self._count[keep]


def fuse_depth_maps(depths, poses, rays: np.ndarray, voxel_mm: float = 0.5, stride: int = 1,
                    min_count: int = 1, max_depth_mm: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Fuse depth maps with their poses into one voxel-merged world cloud.

    Parameters
    ----------
    depths : iterable of (h, w) float, mm, z-depth (0 / nan = none).
    poses : iterable of (4, 4) float ``T_wc`` (same length).
    rays : (h, w, 3) float, per-pixel rays with z = 1.
    voxel_mm : float, voxel edge (mm).
    stride : int, pixel subsampling of each depth map.
    min_count : int, drop voxels with fewer points.
    max_depth_mm : float or None, ignore pixels deeper than this (far, dim, least reliable).

    Returns
    -------
    points : (m, 3) float64
        Mean point per voxel, mm, world frame.
    counts : (m,) int64
        Points merged per voxel.
    """
    vm = VoxelMap(voxel_mm)
    for d, T in zip(depths, poses, strict=True):
        d = np.asarray(d, np.float64)
        if max_depth_mm is not None:
            d = np.where(d <= max_depth_mm, d, 0.0)
        vm.add(backproject(d, rays, T, stride))
    P, _, c = vm.points(min_count)
    return P, c
