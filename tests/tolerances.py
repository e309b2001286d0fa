"""Test tolerances and targets, in one place: what a known answer or a benchmark check must meet.

Thresholds the library needs at run time stay in the package (:mod:`simgi.tolerances`).
"""

# ---- geometry, rendering, dataset (simgi) ----------------------------------------------------------------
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
#: Peristalsis: measured peak contraction vs the documented amplitude profile (fraction of the radius).
WAVE_AMPLITUDE_ATOL = 2e-3
#: Capsule speed measured from consecutive poses (no wander) vs trajectory.speed_mm_s, relative.
TRAJECTORY_SPEED_RTOL = 0.02

# ---- preprocessing (recon.specular, recon.vignetting, recon.calibrate) ---------------------------------
#: Target F1 of the default specular detector against ground-truth masks.
SPECULAR_F1_MIN = 0.7
#: On a frame without highlights a detector may flag at most this fraction of the pixels.
SPECULAR_FP_FRAC_MAX = 0.01
#: Inpainted highlights: RMS error against the diffuse signal under them, relative to its mean.
INPAINT_REL_RMS_MAX = 0.1
#: Vignetting: RMS of V_est / V_true - 1 after one global scale.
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

# ---- feature matching and stitching (recon.features, recon.stitch, recon.correspondence ) -----------
#: True correspondences from depth + poses vs the closed-form homography of a plane (px).
CORR_PLANE_PX = 1e-6
#: Our stitcher on synthetic planar sequences (textured plane, known poses): RMS true error of all
#: overlapping frame pairs through the mosaic (px), pinhole frames / distorted frames undistorted first.
STITCH_SYNTH_RMS_PX = 0.3
STITCH_SYNTH_DISTORTED_RMS_PX = 0.5
#: Cropped against whole-frame feeds of the multi-band blender: grey levels (uint8) of the mosaic, 99.9th
#: percentile and mean of the absolute difference (only the coarsest band differs, near the crop's edge).
BLEND_CROP_P999_GREY = 2
BLEND_CROP_MEAN_GREY = 0.05
#: The default candidate vote (300 of 1000 descriptors per frame) finds this fraction of the truly overlapping
#: pairs the full vote finds (65 of 72 on the serpentine fixture).
VOTE_SUBSET_RECALL = 0.85
#: OpenCV Stitcher homographies recovered from its cameras vs registering frames to its panorama, on a
#: similarity-only sequence where its affine model is exact (px, median over frames).
PEER_RECOVERY_PX = 1.0
#: Best feature method on a synthetic pair: RMS true error of its RANSAC inliers (px).
FEATURES_BEST_TRUE_PX = 0.5
#: Keypoints detected on a frame shrunk for speed, scaled back: median offset error of a known shift (px).
SHRUNK_FEATURE_SHIFT_PX = 0.2

# ---- shape-from-shading, map, evaluation ----------------------------------------------------------
#: Anchored SfS on a synthetic map with a 15 % smooth shape error: the depth error left, as a fraction of before.
ANCHOR_REMAINING_FRACTION = 0.25
#: ... and the RMS difference of the fitted log-correction from the true smooth error, as a fraction of that error.
ANCHOR_FIELD_FRACTION = 0.25
#: Near-light SfS on an exactly rendered sphere / tilted plane (co-located or ring LEDs, known photometry):
#: RMS depth error over the surface pixels as a fraction of the mean true depth, no fit.
SFS_NEAR_LIGHT_REL = 0.02
#: Near-light SfS with conjugate gradients vs the sparse factorisation: RMS depth difference / mean depth.
SFS_SOLVER_AGREEMENT_REL = 0.005
#: TSDF mesh of exact depth maps of a sphere (0.5 mm voxels): RMS and largest distance of its vertices from
#: the sphere, mm (marching cubes on a linear interpolation of the distance: a small fraction of a voxel).
MESH_SPHERE_RMS_MM = 0.05
MESH_SPHERE_MAX_MM = 0.25
#: ... and of the analytic plane dataset's exact depth: completeness at 1 mm of its mesh.
MESH_EXACT_COMPLETENESS = 0.95
#: Multi-view near-light SfS: depth RMS (relative) of a plane solved with a 30 % wrong albedo and three
#: neighbours along the optical axis; the single-view solve is about 14 % off.
SFS_MULTIVIEW_REL = 0.01
#: Multi-view residuals at the exact depth, exact poses and noise-free images (bilinear sampling only).
SFS_MULTIVIEW_RESIDUAL_ATOL = 1e-3
#: Depth RMS (percentage points of the mean depth) that the video warm start may add over solving afresh.
SFS_WARM_START_EXTRA_PCT = 0.5
#: Tsai-Shah target on a Lambertian sphere under a distant light: RMS height error after a scale-and-offset
#: fit, as a fraction of the radius, over r < 0.9 R and lit pixels (which scheme meets it:
#: docs/notes.md#tsai-shah-schemes).
SFS_TSAI_SHAH_SPHERE_REL = 0.03
#: Tsai-Shah height is in pixels: on that sphere the fitted scale must be within this of 1.
SFS_TSAI_SHAH_SPHERE_SCALE = 0.05
#: Tsai-Shah on a shallow bump (slopes <= 0.15) under an oblique distant light: RMS height error, no fit,
#: as a fraction of the bump's amplitude.
SFS_TSAI_SHAH_BUMP_REL = 0.10
#: Zheng-Chellappa tilt estimate on a sphere (radians).
ILLUMINANT_TILT_RAD = 0.02
#: Zheng-Chellappa albedo estimate on a sphere (relative).
ILLUMINANT_ALBEDO_REL = 0.10
#: Zheng-Chellappa slant estimate on a sphere at slants >= 0.8 rad (radians); its moment model is biased
#: at small slants (0.22 rad too high at slant 0.3).
ILLUMINANT_SLANT_RAD = 0.10
#: Fusing exact depth with exact poses: RMS distance of the map to the true surface (mm).
FUSION_EXACT_RMS_MM = 0.05
#: ICP must recover a known rigid offset of a sampled surface to this RMS residual (mm).
ICP_RMS_MM = 0.05
#: Intensity-ratio specular detector: share of the faint synthetic highlights' pixels (amplitude <= 0.12
#: linear, tests/test_specular.py dichromatic_frame) it must find.
SPECULAR_RATIO_FAINT_RECALL_MIN = 0.7
#: Intensity-ratio detector on a rendered NanEye preview frame (film on): F1 floor against the renderer's mask.
SPECULAR_RATIO_RENDER_F1_MIN = 0.6
#: Intensity-ratio detector on a rendered frame with the film OFF: largest detected fraction of the field
#: (pale albedo patches look like faint neutral sheen).
SPECULAR_RATIO_FILM_OFF_FRAC_MAX = 0.01
#: Interpolated (Phong) shading normal of a subdivision-2 icosphere vs the analytic sphere normal, 99th
#: percentile (degrees); the face normals are off by several degrees there.
SMOOTH_SPHERE_NORMAL_DEG = 1.5
#: Bump-mapped GT normal vs the documented formula with a numpy bilinear lookup of the slope tile (degrees;
#: float32 texture coordinates at a few hundred mm/tile leave about 1e-3 texel of difference).
BUMP_NORMAL_DEG = 0.5

#: Facet-shaped highlights: the share of neighbouring pixel pairs inside the GT specular mask whose shading
#: normals are identical (within FACET_SAME_NORMAL_DEG). Flat shading builds a mask of whole facets (0.61 of
#: the pairs on the specular test frame; the default smooth normals + bump map 0.0004).
FACET_SAME_NORMAL_DEG = 0.01
FACET_PAIR_SHARE_MAX = 0.05
FACET_PAIR_SHARE_FLAT_MIN = 0.25

#: :func:`recon.sfs.near_light_model.unclipped_mean` on 200k simulated pixels: electrons absolute (the sampling
#: error of the mean near zero signal) plus relative.
UNCLIPPED_MEAN_ATOL_E = 0.05
UNCLIPPED_MEAN_RTOL = 0.01
#: Near-light SfS of a plane at 6 electrons per pixel with the sensor noise model: |median depth ratio - 1|.
SFS_DARK_SIGNAL_BIAS = 0.05
#: Internal diffuse reflectance of a dielectric film, against the closed form 1 - (1 - F_dr,ext) / n^2 with the
#: external one from its own quadrature (absolute).
FILM_DIFFUSE_REFLECTANCE_ATOL = 1e-4
#: recon.evaluate.surface_distance (VTK's cell locator) against trimesh's exact closest points, mm (their rounding
#: differs by about 1e-8 mm on a 10 mm sphere).
SURFACE_DISTANCE_MM = 1e-6
