"""Named tolerances used across simgi and its tests, in one place (trimesh style)."""

#: TUM pose files round-trip translation (mm) and quaternion components to this.
POSE_ROUNDTRIP = 1e-9
#: Distance (mm) below which two vertices count as coincident when checking watertightness.
MERGE_MM = 1e-6
#: Relative tolerance of the peristaltic wave speed measured from the mesh over time.
WAVE_SPEED_RTOL = 0.05
#: Back-projected depth pixels must lie on the mesh within this distance (mm).
DEPTH_ON_MESH_MM = 0.02
#: Rendered normals must agree with mesh normals within this angle (degrees).
NORMAL_DEG = 1.0
#: Radiometric known-answer test (flat Lambertian wall, one point light): relative error.
RADIOMETRY_RTOL = 0.02
#: Chessboard corners found in rendered calibration views vs cv2.projectPoints (px RMS).
CALIB_CORNER_PX = 0.3
#: Iterative undistortion criteria (DESIGN.md): OpenCV's default 5 iterations are not enough.
UNDISTORT_CRITERIA = (3, 100, 1e-12)  # cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100 iters, 1e-12
#: Peristalsis: measured peak contraction vs the documented amplitude profile (fraction of the radius).
WAVE_AMPLITUDE_ATOL = 2e-3
#: Capsule speed measured from consecutive poses (no wander) vs trajectory.speed_mm_s, relative.
TRAJECTORY_SPEED_RTOL = 0.02
#: Dataset verify: |time in poses.txt - time in manifest.json| (s); both are written from the same float64.
DATASET_TIME_S = 1e-9
#: Dataset verify: decoded 16-bit normals must be unit length to within this (quantisation gives < 3e-5).
DATASET_NORMAL_NORM = 1e-3
#: Dataset verify: vignetting.png vs camera.json's model, max abs difference (one 16-bit count).
DATASET_VIGNETTING = 1.0 / 65535
#: Interpolated (Phong) shading normal of a subdivision-2 icosphere vs the analytic sphere normal, 99th
#: percentile (degrees); the face normals are off by several degrees there.
SMOOTH_SPHERE_NORMAL_DEG = 1.5
#: Bump-mapped GT normal vs the documented formula with a numpy bilinear lookup of the slope tile (degrees;
#: float32 texture coordinates at a few hundred mm/tile leave about 1e-3 texel of difference).
BUMP_NORMAL_DEG = 0.5
