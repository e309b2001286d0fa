"""Camera poses: TUM trajectory files and rotation-matrix <-> quaternion conversions.

Conventions (DESIGN.md): poses are camera-to-world ``T_wc`` (4x4, OpenCV camera axes), translation in mm.
A TUM file has one line per frame, ``t tx ty tz qx qy qz qw`` (t in s), the quaternion being the unit
quaternion of the camera-to-world rotation (scalar last). Values are written with ``repr`` (17 significant
digits), so a file round-trips exactly to float64; quaternions are written with ``qw >= 0``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgi.io import atomic_write_text


def matrix_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Rotation matrices to unit quaternions ``(qx, qy, qz, qw)`` with ``qw >= 0``.

    SciPy's canonical form (``qw >= 0``; at ``qw = 0`` the first non-zero component positive) picks one
    of the two quaternions of each rotation, so that a TUM file is reproducible.

    Parameters
    ----------
    R : np.ndarray
        (3, 3) or (n, 3, 3) float, rotation matrices.

    Returns
    -------
    np.ndarray
        (4,) or (n, 4) float64, scalar last.
    """
    from scipy.spatial.transform import Rotation  # here: importing scipy.spatial costs the CLI's start seconds

    return Rotation.from_matrix(np.asarray(R, np.float64)).as_quat(canonical=True)


def quaternion_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(qx, qy, qz, qw)`` to rotation matrices (normalised first).

    Parameters
    ----------
    q : np.ndarray
        (4,) or (n, 4) float, scalar last, any non-zero norm.

    Returns
    -------
    np.ndarray
        (3, 3) or (n, 3, 3) float64.
    """
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(q, np.float64)).as_matrix()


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
    ValueError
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
            raise ValueError(f"{source}:{no}: expected 8 numbers 't tx ty tz qx qy qz qw' (finite), got {len(parts)} "
                            f"fields ({n_num if vals else 'not all'} numbers)")
        if np.linalg.norm(vals[4:]) < 1e-12:
            raise ValueError(f"{source}:{no}: quaternion is zero, expected a unit quaternion")
        times.append(vals[0])
        rows.append(vals[1:])
    a = np.array(rows, np.float64).reshape(-1, 7)
    T = np.tile(np.eye(4), (len(a), 1, 1))
    if len(a):
        T[:, :3, :3] = quaternion_to_matrix(a[:, 3:])
        T[:, :3, 3] = a[:, :3]
    return np.array(times, np.float64), T


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file (see :func:`parse_tum`); a missing or unreadable file raises :class:`ValueError`."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"{p}: pose file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{p}: cannot read pose file ({e})") from None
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
