"""Camera poses: TUM trajectory files and rotation-matrix <-> quaternion helpers.

Conventions (DESIGN.md): poses are camera-to-world ``T_wc`` (4x4, OpenCV camera axes), translation in mm.
A TUM file has one line per frame, ``t tx ty tz qx qy qz qw`` (t in s), the quaternion being the unit
quaternion of the camera-to-world rotation (scalar last). Values are written with ``repr`` (17 significant
digits), so a file round-trips exactly to float64; quaternions are written with ``qw >= 0``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgi.errors import UserError
from simgi.io import atomic_write_text


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices to unit quaternions ``(qx, qy, qz, qw)`` with ``qw >= 0`` (Shepperd's method).

    Parameters
    ----------
    R : (3, 3) or (n, 3, 3) float, rotation matrices.

    Returns
    -------
    (4,) or (n, 4) float64.
    """
    R = np.asarray(R, np.float64)
    single = R.ndim == 2
    R = R.reshape(-1, 3, 3)
    q = np.empty((len(R), 4))
    tr = np.trace(R, axis1=1, axis2=2)
    diag = np.stack([R[:, 0, 0], R[:, 1, 1], R[:, 2, 2], tr], 1)
    best = np.argmax(diag, 1)
    for i, Ri in enumerate(R):
        b = best[i]
        if b == 3:
            w = np.sqrt(1.0 + tr[i]) / 2
            q[i] = [(Ri[2, 1] - Ri[1, 2]) / (4 * w), (Ri[0, 2] - Ri[2, 0]) / (4 * w),
                    (Ri[1, 0] - Ri[0, 1]) / (4 * w), w]
        else:
            j, k = (b + 1) % 3, (b + 2) % 3
            x = np.sqrt(max(1.0 + Ri[b, b] - Ri[j, j] - Ri[k, k], 0.0)) / 2
            v = np.empty(3)
            v[b] = x
            v[j] = (Ri[j, b] + Ri[b, j]) / (4 * x)
            v[k] = (Ri[k, b] + Ri[b, k]) / (4 * x)
            w = (Ri[k, j] - Ri[j, k]) / (4 * x)
            q[i] = [*v, w]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q[0] if single else q


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(qx, qy, qz, qw)`` to rotation matrices (normalised first).

    Parameters
    ----------
    q : (4,) or (n, 4) float

    Returns
    -------
    (3, 3) or (n, 3, 3) float64.
    """
    q = np.asarray(q, np.float64)
    single = q.ndim == 1
    q = q.reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], 1).reshape(-1, 3, 3)
    return R[0] if single else R


def poses_to_tum(times: np.ndarray, poses: np.ndarray) -> str:
    """Format poses as TUM text.

    Parameters
    ----------
    times : (n,) float, s.
    poses : (n, 4, 4) float, ``T_wc``, mm.

    Returns
    -------
    str, one ``t tx ty tz qx qy qz qw`` line per pose (17 significant digits).
    """
    poses = np.asarray(poses, np.float64)
    q = matrix_to_quaternion(poses[:, :3, :3]).reshape(-1, 4)
    lines = []
    for t, T, qi in zip(np.asarray(times, np.float64), poses, q, strict=True):
        vals = [t, *T[:3, 3], *qi]
        lines.append(" ".join(repr(float(v)) for v in vals))
    return "\n".join(lines) + "\n"


def write_tum(path: str | Path, times: np.ndarray, poses: np.ndarray) -> None:
    """Write a TUM trajectory file atomically (see :func:`poses_to_tum`)."""
    atomic_write_text(path, "# t tx ty tz qx qy qz qw  (T_wc, mm, OpenCV camera axes)\n" + poses_to_tum(times, poses))


def parse_tum(text: str, source: str = "<tum>") -> tuple[np.ndarray, np.ndarray]:
    """Parse TUM text into times and ``T_wc`` poses.

    Parameters
    ----------
    text : str
    source : str, name used in error messages.

    Returns
    -------
    times : (n,) float64, s.
    poses : (n, 4, 4) float64.

    Raises
    ------
    UserError
        A line without 8 finite numbers, or a zero quaternion (names file and line).
    """
    times, rows = [], []
    for no, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            vals = []
        if len(vals) != 8 or not np.all(np.isfinite(vals)):
            n_num = sum(1 for v in vals if np.isfinite(v))
            raise UserError(f"{source}:{no}: expected 8 numbers 't tx ty tz qx qy qz qw' (finite), got {len(parts)} "
                            f"fields ({n_num if vals else 'not all'} numbers)")
        if np.linalg.norm(vals[4:]) < 1e-12:
            raise UserError(f"{source}:{no}: quaternion is zero, expected a unit quaternion")
        times.append(vals[0])
        rows.append(vals[1:])
    a = np.array(rows, np.float64).reshape(-1, 7)
    T = np.tile(np.eye(4), (len(a), 1, 1))
    if len(a):
        T[:, :3, :3] = quaternion_to_matrix(a[:, 3:])
        T[:, :3, 3] = a[:, :3]
    return np.array(times, np.float64), T


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file (see :func:`parse_tum`); a missing or unreadable file raises :class:`UserError`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{p}: pose file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: cannot read pose file ({e})") from None
    return parse_tum(text, str(p))


def look_at_rotation(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """Camera-to-world rotations with the optical axis (+z) along ``forward`` and image-up near ``up``.

    OpenCV axes: the camera's y points down, so its -y is the component of ``up`` orthogonal to forward.

    Parameters
    ----------
    forward : (n, 3) float, viewing directions (normalised here).
    up : (n, 3) float, reference up directions (not parallel to forward).

    Returns
    -------
    (n, 3, 3) float64, columns = camera x, y, z axes in world coordinates.
    """
    z = np.asarray(forward, np.float64)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    u = np.asarray(up, np.float64)
    y = -(u - np.sum(u * z, -1, keepdims=True) * z)
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], -1)
