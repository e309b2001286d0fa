"""TUM pose files and rotation helpers (checked against scipy's Rotation as the independent reference)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from simgi.poses import look_at_rotation, matrix_to_quaternion, parse_tum, quaternion_to_matrix, read_tum, write_tum
from tests.tolerances import POSE_ROUNDTRIP


def random_poses(n, rng):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    T[:, :3, 3] = rng.normal(0, 100, (n, 3))
    return T


def test_quaternions_match_scipy():
    rng = np.random.default_rng(0)
    R = Rotation.random(500, random_state=rng).as_matrix()
    # include the hard cases: identity and half-turns about each axis
    R = np.concatenate([R, np.eye(3)[None], np.diag([1, -1, -1])[None], np.diag([-1, 1, -1])[None],
                        np.diag([-1, -1, 1])[None]])
    q = matrix_to_quaternion(R)
    ref = Rotation.from_matrix(R).as_quat()
    ref[ref[:, 3] < 0] *= -1
    # equal up to the sign ambiguity at qw = 0
    assert np.allclose(np.abs(np.einsum("ij,ij->i", q, ref)), 1.0, atol=1e-12)
    assert np.all(q[:, 3] >= 0)
    assert np.allclose(quaternion_to_matrix(q), R, atol=1e-12)
    assert np.allclose(quaternion_to_matrix(q[0]), R[0], atol=1e-12)


def test_tum_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    T = random_poses(200, rng)
    t = np.arange(200) / 44.0
    p = tmp_path / "poses.txt"
    write_tum(p, t, T)
    t2, T2 = read_tum(p)
    assert np.abs(t2 - t).max() <= POSE_ROUNDTRIP
    assert np.abs(T2 - T).max() <= POSE_ROUNDTRIP
    # translations and times are written with repr: exact
    assert np.array_equal(t2, t) and np.array_equal(T2[:, :3, 3], T[:, :3, 3])
    lines = [ln for ln in p.read_text().splitlines() if not ln.startswith("#")]
    assert len(lines) == 200 and all(len(ln.split()) == 8 for ln in lines)


def test_tum_errors(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        read_tum(tmp_path / "none.txt")
    with pytest.raises(ValueError, match=r"x.txt:2: expected 8 numbers .*, got 3 fields \(3 numbers\)$"):
        parse_tum("0 0 0 0 0 0 0 1\n0 1 2\n", "x.txt")
    with pytest.raises(ValueError, match=r":1: quaternion is zero"):
        parse_tum("0 0 0 0 0 0 0 0\n", "y.txt")
    with pytest.raises(ValueError, match=r":1:"):
        parse_tum("0 0 0 nan 0 0 0 1\n", "z.txt")


@settings(max_examples=60, deadline=None)
@given(st.text(max_size=200))
def test_tum_parser_never_crashes(text):
    try:
        t, T = parse_tum(text, "fuzz.txt")
    except ValueError as e:
        assert "fuzz.txt:" in str(e)
    else:
        assert T.shape == (len(t), 4, 4)


def test_look_at_rotation_opencv_axes():
    fwd = np.array([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    up = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    R = look_at_rotation(fwd, up)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, :, 2], fwd)  # optical axis
    assert np.allclose(R[:, :, 1], -up)  # image y points down, away from 'up'
