"""Centrelines: polylines resampled by arc length, reference frames along them, projection of points.

A centreline is a ``(k, 3)`` polyline in mm with its cumulative arc length ``(k,)`` from the cardia (or the
first point). Everything here is a pure array function.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def arclength(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length of a polyline.

    Parameters
    ----------
    points : (k, 3) float, mm

    Returns
    -------
    (k,) float, mm, starting at 0.
    """
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample(points: np.ndarray, spacing_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a polyline uniformly by arc length (linear interpolation).

    Parameters
    ----------
    points : (k, 3) float, mm
    spacing_mm : float, target spacing (mm); the end points are kept.

    Returns
    -------
    pts : (m, 3) float, mm
    s : (m,) float, mm, arc length of each point.
    """
    s = arclength(points)
    n = max(2, int(np.ceil(s[-1] / spacing_mm)) + 1)
    s_new = np.linspace(0.0, s[-1], n)
    pts = np.stack([np.interp(s_new, s, points[:, d]) for d in range(3)], 1)
    return pts, s_new


def tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents of a polyline by central differences, ``(k, 3)``."""
    t = np.gradient(points, axis=0)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def rotation_minimising_normals(points: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """A smooth normal field along a polyline (double-reflection rotation-minimising frame).

    Parameters
    ----------
    points : (k, 3) float, mm
    up : (3,) float, optional initial direction (projected orthogonal to the first tangent);
        default: the axis least aligned with the first tangent.

    Returns
    -------
    (k, 3) float unit normals, each orthogonal to the local tangent.
    """
    T = tangents(points)
    if up is None:
        up = np.eye(3)[np.argmin(np.abs(T[0]))]
    n0 = up - np.dot(up, T[0]) * T[0]
    n0 /= np.linalg.norm(n0)
    N = np.empty_like(points)
    N[0] = n0
    for i in range(len(points) - 1):
        v1 = points[i + 1] - points[i]
        c1 = v1 @ v1
        if c1 < 1e-20:
            N[i + 1] = N[i]
            continue
        rL = N[i] - (2 / c1) * (v1 @ N[i]) * v1
        tL = T[i] - (2 / c1) * (v1 @ T[i]) * v1
        v2 = T[i + 1] - tL
        c2 = v2 @ v2
        n = rL - (2 / c2) * (v2 @ rL) * v2 if c2 > 1e-20 else rL
        n -= (n @ T[i + 1]) * T[i + 1]
        N[i + 1] = n / np.linalg.norm(n)
    return N


def project_to_polyline(points: np.ndarray, line: np.ndarray, line_s: np.ndarray,
                        spacing_mm: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point on a polyline for every query point (via a dense resampling and a k-d tree).

    Parameters
    ----------
    points : (n, 3) float, mm
    line : (k, 3) float, mm, the polyline.
    line_s : (k,) float, mm, its arc length.
    spacing_mm : float, resampling step; the answer is exact to about this (mm).

    Returns
    -------
    foot : (n, 3) float, mm, the nearest polyline point.
    s : (n,) float, mm, its arc length.
    """
    n = max(2, int(np.ceil(line_s[-1] / spacing_mm)) + 1)
    s_d = np.linspace(line_s[0], line_s[-1], n)
    dense = np.stack([np.interp(s_d, line_s, line[:, d]) for d in range(3)], 1)
    _, idx = cKDTree(dense).query(points)
    return dense[idx], s_d[idx]


def _describe(parts: list[str]) -> str:
    """What a malformed line holds, without its text (an error must never print a file's contents)."""
    numbers = 0
    for p in parts:
        try:
            numbers += bool(np.isfinite(float(p)))
        except ValueError:
            pass
    return f"{len(parts)} fields ({numbers} finite numbers)"


def read_polyline(path: str) -> np.ndarray:
    """Read a centreline file: one ``x y z`` (mm) per line; ``#`` comments and blank lines allowed.

    Raises
    ------
    ValueError
        Missing or unreadable file, a malformed line (named by number), or fewer than 2 points.
    """
    try:
        text = open(path, encoding="utf-8").read()
    except FileNotFoundError:
        raise ValueError(f"{path}: centreline file not found (anatomy.centreline_path)") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: cannot read centreline file ({e})") from None
    pts = []
    for no, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").split()
        try:
            xyz = [float(p) for p in parts]
        except ValueError:
            xyz = []
        if len(xyz) != 3 or not np.all(np.isfinite(xyz)):
            raise ValueError(f"{path}:{no}: expected 'x y z' (three finite numbers, mm), got {_describe(parts)} "
                            "(anatomy.centreline_path)")
        pts.append(xyz)
    if len(pts) < 2:
        raise ValueError(f"{path}: a centreline needs at least 2 points, found {len(pts)}")
    return np.array(pts, float)
