"""The endoscopic frame stitcher (the seed paper's Algorithm 2) for a wall seen from above.

Input: undistorted (pinhole) frames of one camera with intrinsics ``K``. Output: for every registered
frame the homography from its undistorted pixels to mosaic pixels, and the blended mosaic.

Steps (Brown & Lowe's automatic stitching, which the paper follows, with a plane instead of a rotating
camera, since a capsule moving over the wall translates):

1. features per frame (SIFT by default, any method of :mod:`recon.features`); frames with too few
   features (no texture, blur) are reported and left out;
2. candidate frames with the most matches: every descriptor votes for the frames holding its nearest
   neighbours (FLANN over all frames), each frame keeps the ``candidates`` frames with most votes (plus
   its successor in the sequence);
3. RANSAC homography per candidate pair; a pair is accepted when its inliers exceed
   ``alpha + beta * matches`` (Brown & Lowe's probabilistic check) and ``min_inliers``;
4. connected components of the accepted-pair graph: the largest is kept, the rest reported;
5. camera parameters from ``K`` and the matches: homographies chained along the maximum spanning tree
   from a reference frame, decomposed with ``K`` into the pose of each camera relative to the wall plane
   (``G_i = K [r1 r2 t]`` maps plane coordinates to pixels; the reference camera's optical axis hits the
   plane origin at unit distance, its tilt to the plane is a free parameter);
6. bundle adjustment of all poses over all inlier matches (symmetric transfer error under a Huber loss,
   Levenberg-Marquardt on the normal equations with a sparse forward-difference Jacobian), then removal
   of matches whose residual exceeds ``outlier_px`` and a final plain least-squares refinement;
6b. loop pairs (``loop_rounds``): every pair of registered frames that the adjusted mosaic says overlaps
   by at least ``loop_min_overlap`` and was never matched is matched by guided matching (each feature only
   against the features near where the mosaic puts it, a loose RANSAC against wrong matches), the accepted
   pairs of step 3 are re-matched the same way, and step 6 runs again. Why: the candidates of step 2 are
   mostly sequence neighbours, so far-apart frames that see the same wall were tied together only through
   chains, and the 3-px RANSAC inliers of a wide-baseline pair are the matches of one depth layer of a
   wall with relief; the error over all overlapping pairs (what the ground truth scores) counts both;
7. multi-band blending (``cv2.detail_MultiBandBlender``) with seams where each mosaic pixel goes to the
   frame whose border is farthest (Brown & Lowe's maximum-weight assignment).

``model="homography"`` replaces the 6-parameter pose by a free 8-parameter homography per frame (no use of
K), for comparison.

Modules, in the order the steps run: :mod:`~recon.stitch.prepare` (undistortion), :mod:`~recon.stitch.match`
(steps 1-3 and the loop pairs of 6b), :mod:`~recon.stitch.models` (the camera models of step 5),
:mod:`~recon.stitch.adjust` (steps 5-6), :mod:`~recon.stitch.blend` (step 7) and
:mod:`~recon.stitch.stitcher` (:func:`stitch`, which runs them). :mod:`~recon.stitch.peer` wraps OpenCV's
Stitcher (SCANS) as the peer, and :mod:`~recon.stitch.evaluate` scores both against ground truth.
"""

from recon.stitch.blend import blend_mosaic
from recon.stitch.evaluate import compare_on_group
from recon.stitch.match import FrameMatches, Pair, match_frames, valid_mask
from recon.stitch.models import MODELS
from recon.stitch.params import StitchParams
from recon.stitch.peer import PeerResult, opencv_stitch
from recon.stitch.prepare import prepare_frames
from recon.stitch.stitcher import StitchResult, stitch

__all__ = ["MODELS", "FrameMatches", "Pair", "PeerResult", "StitchParams", "StitchResult", "blend_mosaic",
           "compare_on_group", "match_frames", "opencv_stitch", "prepare_frames", "stitch", "valid_mask"]
