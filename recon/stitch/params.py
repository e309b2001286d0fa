"""Parameters of the stitcher (:func:`recon.stitch.stitch`), with their defaults and what each one does."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StitchParams:
    """Parameters of :func:`stitch` (defaults tuned on synthetic planar sequences, see tests)."""

    method: str = "SIFT-lowc"
    """Feature method (see :func:`recon.features.available_methods`); SIFT with a low contrast threshold
    by default: capsule frames are dark and vignetted (the best method of ``recon features`` on rendered
    open-scene NanEye frames)."""
    max_features: int = 1000
    """Keep at most this many features per frame (strongest first, spread by ``feature_cells``); pair
    matching costs the square of it. Measurements: bench/results/stitch_speed.md"""
    feature_cells: int = 0
    """The feature cap keeps the strongest of every cell of a ``feature_cells`` square grid first
    (:func:`recon.features.strongest_spread`); 0: the globally strongest."""
    feature_max_side: int = 400
    """Features are detected on frames shrunk to this longer side (px; positions scaled back, every later
    step works at full size); 0: at full size. OpenCV's SIFT doubles its input, so on the 720 and 1280 px
    presets this mostly drops the costliest, finest octaves (NanEye's 250 px frames are not shrunk).
    Measurements: bench/results/stitch_speed.md"""
    min_features: int = 30
    """Frames with fewer features are left out ("no texture")."""
    candidates: int = 6
    """Candidate frames per frame (most nearest-neighbour votes)."""
    vote_features: int = 300
    """Descriptors per frame that take part in the candidate vote (evenly strided through the frame's;
    0: all of them): the vote only ranks frames, and its index grows with the total count."""
    pair_matcher: str = "exact"
    """Descriptor matching of a candidate pair: ``exact`` nearest neighbours (one matrix product of the two
    frames' descriptors for SIFT's integer-valued ones, else ``cv2.BFMatcher``) or ``flann`` (approximate
    k-d trees built per pair, about 2x slower per pair, and serial: they draw from OpenCV's RNG).
    Measurements: bench/results/stitch_speed.md"""
    threads: int = 0
    """Threads of the steps that draw no random numbers (features, the candidate votes, exact and guided
    matching), which give the same results on any count; 0: as many as OpenCV uses
    (``cv2.getNumThreads()``), 1: none."""
    ransac_px: float = 3.0
    """RANSAC inlier threshold (px)."""
    min_inliers: int = 20
    """A pair needs at least this many RANSAC inliers."""
    alpha: float = 8.0
    """Brown-Lowe pair check: inliers > alpha + beta * matches."""
    beta: float = 0.3
    """See ``alpha``."""
    max_matches_per_pair: int = 60
    """Inlier matches per pair kept for bundle adjustment (subset spread over the frame, ``match_cells``)."""
    match_cells: int = 0
    """Kept matches are spread over a ``match_cells x match_cells`` grid (round robin over the cells) so
    that textured regions do not dominate the adjustment; 0: a uniformly random subset."""
    model: str = "plane"
    """``plane``: 6-dof camera pose over the wall plane with known K; ``homography``: free 8-dof;
    ``affine``: 6-dof affine; ``similarity``: 4-dof (OpenCV SCANS' model), both in K-normalised coords."""
    reference: str = "inliers"
    """Gauge frame: ``inliers`` (most inliers over its pairs) or ``middle`` (middle of the registered)."""
    pair_weight: str = "matches"
    """``matches``: every kept match weighs 1; ``overlap``: each pair weighs by its predicted overlap
    fraction (spread over its matches), as the error over all overlapping pairs counts it."""
    loop_rounds: int = 1
    """Rounds of loop-pair search after the adjustment: every untested pair of registered frames whose
    adjusted maps overlap by at least ``loop_min_overlap`` is matched, checked and added; re-adjust."""
    loop_min_overlap: float = 0.7
    """Predicted overlap fraction (of frame a's area inside frame b) for a loop pair to be tried, (0, 1]
    (0.5 tries 5-20 times as many pairs for a mosaic within 1 % of this one's error: stitch_speed.md)."""
    loop_holdout: bool = False
    """Keep the loop pairs only when a mosaic adjusted with half of them predicts the other half better
    (by ``loop_holdout_gain``) than the mosaic without them (held-out transfer error); otherwise the
    mosaic of step 6 stays. Off by default: the gain threshold is not validated beyond three sequences.
    Measurements: docs/notes.md#loop-hold-out"""
    loop_holdout_gain: float = 0.02
    """Relative held-out improvement the loop pairs must bring (``loop_holdout``), [0, 1)."""
    loop_rematch: bool = True
    """In a loop round, also re-match the already accepted pairs by guided matching (replacing their
    RANSAC inliers)."""
    loop_guided: bool = True
    """Loop pairs by guided matching around the mosaic's prediction (no RANSAC, fast); False: full
    descriptor matching + RANSAC + the pair check, kept when its inliers agree with the mosaic."""
    loop_ransac_px: float = 4.0
    """Guided loop matches: inliers of a RANSAC homography at this loose threshold (px) are kept, which
    removes wrong matches but keeps the parallax of a long baseline; 0: no RANSAC."""
    loop_matches_per_pair: int = 30
    """Guided loop matches kept per pair for the adjustment (random subset)."""
    loop_radius_px: float = 15.0
    """Guided matching radius (px) around the mosaic's prediction (False: the median agreement needed)."""
    huber_px: float = 3.0
    """Huber threshold (px) of the robust bundle adjustment."""
    outlier_px: float = 10.0
    """Matches with a residual above this after robust BA are dropped before the final refinement."""
    lm_iterations: int = 40
    """Iteration cap of each adjustment stage (function evaluations for the ``least_squares`` adjusters)."""
    adjuster: str = "lm"
    """Solver of the bundle adjustment: ``lm``, the Levenberg-Marquardt of :mod:`recon.stitch.adjust` on the
    normal equations (the fastest at the same error, docs/notes.md#bundle-adjustment-solver);
    ``least_squares`` or ``least_squares-jac``: :func:`scipy.optimize.least_squares` (see
    :func:`recon.stitch.adjust.solve`)."""
    blend: bool = True
    """Build the mosaic (False: registration only)."""
    bands: int = 5
    """Bands of the multi-band blender."""
    mosaic_max_px: int = 4000
    """Longest side of the mosaic; the scale is reduced to fit."""
    mosaic_scale: float = 1.0
    """Mosaic pixels per reference-frame pixel (at the reference's centre)."""
