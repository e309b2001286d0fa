"""Tolerances and criteria the library applies at run time (``simgi verify``), in one place (trimesh ``constants.py``
style). Test thresholds live with the tests (``tests/tolerances.py``).
"""

#: Iterative undistortion criteria (docs/design.md): OpenCV's default 5 iterations are not enough.
UNDISTORT_CRITERIA = (3, 100, 1e-12)  # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100 iters, 1e-12
#: Dataset verify: |time in poses.txt - time in manifest.json| (s); both are written from the same float64.
DATASET_TIME_S = 1e-9
#: Dataset verify: decoded 16-bit normals must be unit length to within this (quantisation gives < 3e-5).
DATASET_NORMAL_NORM = 1e-3
#: Dataset verify: vignetting.png vs camera.json's model, max abs difference (one 16-bit count).
DATASET_VIGNETTING = 1.0 / 65535
