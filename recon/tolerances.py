"""Named tolerances and targets of the reconstruction modules, in one place."""

# ---- preprocessing (recon.specular, recon.vignetting, recon.calibrate) ---------------------------------
#: Target F1 of the default specular detector against ground-truth masks (issue 5).
SPECULAR_F1_MIN = 0.7
#: On a frame without highlights a detector may flag at most this fraction of the pixels.
SPECULAR_FP_FRAC_MAX = 0.01
#: Inpainted highlights: RMS error against the diffuse signal under them, relative to its mean.
INPAINT_REL_RMS_MAX = 0.1
#: Vignetting: RMS of V_est / V_true - 1 after one global scale (issue 5).
VIGNETTING_REL_RMS_MAX = 0.05
#: OpenCV's own calibration regression tolerances (modules/python/test/test_calibration.py):
#: |rms - ref| < 0.01 px, L1 norm of K - K_ref < 10, L1 norm of dist - dist_ref < 0.05.
OPENCV_CALIB_RMS_ATOL = 0.01
OPENCV_CALIB_K_L1 = 10.0
OPENCV_CALIB_DIST_L1 = 0.05
#: Published PillCam Cam1 mean reprojection error (EndoSLAM, MATLAB calibrator), px: ours must not exceed it.
PILLCAM_MEAN_REPROJ_PX = 0.4442
#: Rendered-chessboard calibration (simgi calib): fx, fy, cx, cy relative error, distortion field (px, at
#: every pixel inside the corners' convex hull), reprojection RMS (px).
CALIB_INTRINSICS_RTOL = 0.005
CALIB_DISTORTION_FIELD_PX = 0.5
CALIB_RMS_PX = 0.3

# ---- feature matching and stitching (recon.features, recon.stitch, recon.correspondence; issue 6) -----
#: True correspondences from depth + poses vs the closed-form homography of a plane (px).
CORR_PLANE_PX = 1e-6
#: Our stitcher on synthetic planar sequences (textured plane, known poses): RMS true error of all
#: overlapping frame pairs through the mosaic (px), pinhole frames / distorted frames undistorted first.
STITCH_SYNTH_RMS_PX = 0.3
STITCH_SYNTH_DISTORTED_RMS_PX = 0.5
#: OpenCV Stitcher homographies recovered from its cameras vs registering frames to its panorama, on a
#: similarity-only sequence where its affine model is exact (px, median over frames).
PEER_RECOVERY_PX = 1.0
#: Best feature method on a synthetic pair: RMS true error of its RANSAC inliers (px).
FEATURES_BEST_TRUE_PX = 0.5
