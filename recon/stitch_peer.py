"""The peer: OpenCV's ``cv2.Stitcher`` in SCANS mode, with per-frame homographies recovered.

``cv2.Stitcher`` does not expose frame-to-panorama maps. In SCANS mode it estimates an affine transform
per frame (``AffineBasedEstimator`` + ``BundleAdjusterAffinePartial``, a similarity) and composes with
the ``affine`` warper. After ``stitch()`` the cameras (``stitcher.cameras()``, rescaled by the compositor
to the compositing resolution) hold that transform in ``R`` (panorama plane -> work-resolution pixels)
and the work-to-input scaling in ``K()``. The map of input pixels to panorama pixels is therefore

    ``H_i = T(-o) diag(s, s, 1) R_i^-1 K_i^-1``,

with ``s`` the stitcher's warped-image scale (the median camera focal) and ``o`` the panorama's origin.
Measured here: this ``R^-1`` form matches where each frame's content lies in the returned panorama (the
transposed form that ``PyRotationWarper("affine").warpPoint`` computes does not, when the transform is
not a pure translation: it assumes an orthonormal ``R``). The origin ``o`` cannot be read back reliably
(the compositor's ROI uses the transposed form), so it is estimated by registering up to
:data:`ORIGIN_FRAMES` frames to the panorama (SIFT + RANSAC) and taking the median offset. The origin
cancels in every pairwise map ``H_b^-1 H_a``, so the scores do not depend on it; only the absolute
placement in transforms.json does. Checked in ``tests/test_stitch.py`` on a similarity sequence (where
the affine model is exact): recovered maps agree with registration to the panorama within 1 px.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

#: Frames registered to the panorama to find its origin.
ORIGIN_FRAMES = 5

_STATUS = {0: "OK", 1: "ERR_NEED_MORE_IMGS", 2: "ERR_HOMOGRAPHY_EST_FAIL", 3: "ERR_CAMERA_PARAMS_ADJUST_FAIL"}


@dataclass
class PeerResult:
    """Result of :func:`opencv_stitch`.

    ok : the stitcher returned a panorama; status : its status name (or the OpenCV error text).
    homographies : {frame index: (3, 3)} input pixels -> panorama pixels (frames it kept).
    panorama : (H, W, 3) uint8 or None; time_s : wall time of ``stitch()``.
    """

    ok: bool
    status: str
    homographies: dict[int, np.ndarray] = field(default_factory=dict)
    panorama: np.ndarray | None = None
    time_s: float = 0.0
    notes: list[str] = field(default_factory=list)


def opencv_stitch(images: list, mode: int = cv2.Stitcher_SCANS, confidence: float | None = None) -> PeerResult:
    """Run ``cv2.Stitcher`` and recover per-frame homographies (see the module docstring).

    Parameters
    ----------
    images : list of (h, w, 3) uint8 frames (the same undistorted frames our stitcher gets).
    mode : ``cv2.Stitcher_SCANS`` (default) or ``cv2.Stitcher_PANORAMA``.
    confidence : optional ``panoConfidenceThresh`` (OpenCV's default 1.0 when None).

    Returns
    -------
    :class:`PeerResult`; failures (status != OK, OpenCV exceptions) are reported, not raised.
    """
    st = cv2.Stitcher_create(mode)
    if confidence is not None:
        st.setPanoConfidenceThresh(confidence)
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
    focals = sorted(float(c.focal) for c in cams)
    k = len(focals)
    scale = focals[k // 2] if k % 2 else 0.5 * (focals[k // 2 - 1] + focals[k // 2])
    S = np.diag([scale, scale, 1.0])
    for c, idx in zip(cams, comp, strict=True):
        H = S @ np.linalg.inv(np.asarray(c.R, np.float64)) @ np.linalg.inv(np.asarray(c.K(), np.float64))
        res.homographies[idx] = H / H[2, 2]
    o = _panorama_origin(pano, images, res.homographies)
    if o is None:
        res.notes.append("panorama origin not found by registration; transforms are up to a translation")
    else:
        T = np.array([[1, 0, -o[0]], [0, 1, -o[1]], [0, 0, 1]], np.float64)
        res.homographies = {i: T @ H for i, H in res.homographies.items()}
    dropped = sorted(set(range(len(images))) - set(comp))
    if dropped:
        res.notes.append(f"stitcher left out frames {dropped}")
    return res


def _panorama_origin(pano: np.ndarray, images: list, homographies: dict[int, np.ndarray]) -> np.ndarray | None:
    """Median offset (2,) between frame centres registered to the panorama and mapped by ``homographies``."""
    from recon.features import detect_and_describe, match_descriptors, ransac_homography

    pp, dp = detect_and_describe(pano, "SIFT")
    if dp is None:
        return None
    idx = sorted(homographies)
    pick = [idx[int(round(k))] for k in np.linspace(0, len(idx) - 1, min(ORIGIN_FRAMES, len(idx)))]
    offs = []
    for i in pick:
        pi, di = detect_and_describe(images[i], "SIFT")
        m = match_descriptors(di, dp, cv2.NORM_L2, 0.7)
        if len(m) < 10:
            continue
        H, inl = ransac_homography(pi[m[:, 0]], pp[m[:, 1]], 2.0)
        if H is None or inl.sum() < 10:
            continue
        h, w = images[i].shape[:2]
        g = np.array([[w / 2, h / 2, 1.0], [w / 4, h / 4, 1.0], [3 * w / 4, 3 * h / 4, 1.0]])
        a = g @ H.T
        b = g @ homographies[i].T
        offs.extend(b[:, :2] / b[:, 2:3] - a[:, :2] / a[:, 2:3])
    return np.median(np.array(offs), axis=0) if offs else None
