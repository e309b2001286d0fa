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
