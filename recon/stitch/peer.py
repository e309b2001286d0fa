"""The peer: OpenCV's ``cv2.Stitcher`` in SCANS mode, with per-frame homographies recovered.

``cv2.Stitcher`` does not expose frame-to-panorama maps. In SCANS mode it estimates an affine transform
per frame (``AffineBasedEstimator`` + ``BundleAdjusterAffinePartial``, a similarity) and composes with
the ``affine`` warper. After ``stitch()`` the cameras (``stitcher.cameras()``, rescaled by the compositor
at the registration resolution: ``workScale()`` = ``ws`` times the input's; measured here, OpenCV 5.1)
hold that transform in ``R = [[A, t], [0, 1]]`` (panorama plane -> work pixels) and ``K()`` (focal 1 in
SCANS mode). The compositor rescales the cameras to the input resolution: ``K_c`` = ``K`` with focal and
principal point divided by ``ws``, warped-image scale ``s = median focal / ws``.

Two maps per frame are recovered, both as 3x3 homographies from input pixels to panorama pixels:

- ``homographies`` (the stitcher's registration, what we score): ``H = T(-o) diag(s, s, 1) R^-1 K_c^-1``;
- ``composed`` (where the compositor actually puts the frame's pixels): OpenCV's ``AffineWarper`` turns
  ``R`` into a rotation ``A^T`` and a translation ``-A^T t`` for the plane warper, whose backward map
  uses the transpose as the inverse, so the pixels land at ``u = s (A^-1 p' - A^T t)``
  (``p' = K_c^-1 p``): the registration plus a per-frame shift ``(A^-1 - A^T) t`` that vanishes only
  when ``A`` is a rotation. Measured here by warping single frames with
  ``cv2.PyRotationWarper("affine", s).warp`` (the compositor's own call): agreement < 0.5 px (see
  ``tests/test_stitch.py``).

The panorama origin ``o`` is the top-left of the union of the frames' ``warpRoi`` (the blender's ROI).
It cancels in every pairwise map ``H_b^-1 H_a``, so scores do not depend on it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

_STATUS = {0: "OK", 1: "ERR_NEED_MORE_IMGS", 2: "ERR_HOMOGRAPHY_EST_FAIL", 3: "ERR_CAMERA_PARAMS_ADJUST_FAIL"}


@dataclass
class PeerResult:
    """Result of :func:`opencv_stitch`."""

    ok: bool
    """The stitcher returned a panorama."""
    status: str
    """Its status name, or the OpenCV error text."""
    homographies: dict[int, np.ndarray] = field(default_factory=dict)
    """{frame index: (3, 3)} input pixels -> panorama pixels: the stitcher's registration."""
    composed: dict[int, np.ndarray] = field(default_factory=dict)
    """{frame index: (3, 3)} where the compositor actually put the frame's pixels."""
    panorama: np.ndarray | None = None
    """(H, W, 3) uint8, or None."""
    time_s: float = 0.0
    """Wall time of ``stitch()`` (s)."""
    notes: list[str] = field(default_factory=list)
    """What could not be recovered (frames left out, a mode without homographies)."""


def opencv_stitch(images: list, mode: int = cv2.Stitcher_SCANS, confidence: float | None = None,
                  seed: int = 0) -> PeerResult:
    """Run ``cv2.Stitcher`` and recover per-frame homographies (see the module docstring).

    Parameters
    ----------
    images : list of (h, w, 3) uint8
        Frames (the same undistorted frames our stitcher gets).
    mode : int
        ``cv2.Stitcher_SCANS`` (default) or ``cv2.Stitcher_PANORAMA``.
    confidence : float or None
        ``panoConfidenceThresh`` (OpenCV's default 1.0 when None).
    seed : int
        OpenCV's global RNG is seeded with it before the stitcher runs (its RANSAC draws from that RNG:
        unseeded, the same frames give different registrations from one call to the next).

    Returns
    -------
    PeerResult
        Failures (status != OK, OpenCV exceptions) are reported in it, not raised.
    """
    st = cv2.Stitcher_create(mode)
    if confidence is not None:
        st.setPanoConfidenceThresh(confidence)
    cv2.setRNGSeed(int(seed))
    t0 = time.perf_counter()
    try:
        status, pano = st.stitch(list(images))
    except cv2.error as e:
        return PeerResult(False, f"cv2.error: {str(e).strip().splitlines()[-1]}", time_s=time.perf_counter() - t0)
    dt = time.perf_counter() - t0
    if status != cv2.Stitcher_OK or pano is None:
        return PeerResult(False, _STATUS.get(int(status), str(status)), time_s=dt)
    res = PeerResult(True, "OK", panorama=pano, time_s=dt)
    cams = st.cameras()
    comp = [int(c) for c in np.asarray(st.component()).ravel()]
    if mode != cv2.Stitcher_SCANS:
        res.notes.append("homographies are recovered only for SCANS mode")
        return res
    ws = float(st.workScale())  # registration resolution / input resolution
    focals = sorted(float(c.focal) for c in cams)
    k = len(focals)
    scale = focals[k // 2] if k % 2 else 0.5 * (focals[k // 2 - 1] + focals[k // 2])
    # cameras() are at the registration (work) scale (measured, OpenCV 5.1: focal stays 1 in SCANS mode
    # while images are registered at workScale()); the compositor rescales them to the input resolution:
    s_c = scale / ws
    S = np.diag([s_c, s_c, 1.0])
    warper = cv2.PyRotationWarper("affine", s_c)
    tls = []
    for c, idx in zip(cams, comp, strict=True):
        h, w = images[idx].shape[:2]
        K_c = np.asarray(c.K(), np.float64).copy()
        K_c[0, 0] /= ws
        K_c[1, 1] /= ws
        K_c[0, 2] /= ws
        K_c[1, 2] /= ws
        R = np.asarray(c.R, np.float64)
        tls.append(warper.warpRoi((w, h), K_c.astype(np.float32), R.astype(np.float32))[:2])
        Kinv = np.linalg.inv(K_c)
        H = S @ np.linalg.inv(R) @ Kinv
        res.homographies[idx] = H / H[2, 2]
        A, t = R[:2, :2], R[:2, 2]
        N = np.eye(3)
        N[:2, :2] = np.linalg.inv(A)
        N[:2, 2] = -A.T @ t
        Hc = S @ N @ Kinv
        res.composed[idx] = Hc / Hc[2, 2]
    o = np.min(np.array(tls, np.float64), axis=0)
    T = np.array([[1, 0, -o[0]], [0, 1, -o[1]], [0, 0, 1]], np.float64)
    res.homographies = {i: T @ H for i, H in res.homographies.items()}
    res.composed = {i: T @ H for i, H in res.composed.items()}
    dropped = sorted(set(range(len(images))) - set(comp))
    if dropped:
        res.notes.append(f"stitcher left out frames {dropped}")
    return res

