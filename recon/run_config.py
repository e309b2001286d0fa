"""The options of one reconstruction: :class:`RunConfig` (``recon run``'s options, one field each), the
values each option takes, and :func:`check_config`.

Apart from :mod:`recon.pipeline` so that the command line, the validation plan and the benchmarks can build
and check a configuration without importing the reconstruction itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from recon.sfm import SfmOptions

SFS_METHODS = ("near-light", "tsai-shah", "gt")
MAPS = ("fusion", "mosaic", "none")
POSE_SOURCES = ("estimate", "gt", "none")
FEATURE_IMAGES = ("raw", "undistorted")
#: Linear solvers of near-light SfS (those of :data:`recon.sfs.near_light.SOLVERS`, named here so that a
#: configuration is checked without importing the solver).
SFS_SOLVERS = ("superlu", "cg")
DETECTORS = ("turan", "ratio", "arnold")
CHANNELS = {"R": 0, "G": 1, "B": 2}
#: Mean linear diffuse albedo (R, G, B) of gastric mucosa assumed by near-light SfS when none is given: the
#: default scene's (``scenes/stomach.toml``, the colour of real frames). The open patch and simgi's built-in
#: defaults render the former (0.75, 0.35, 0.30): the same red, the channel SfS uses by default. It is a prior
#: of the method, not read from the dataset.
MUCOSA_ALBEDO = (0.75, 0.43, 0.48)


@dataclass(frozen=True)
class RunConfig:
    """Every option of a reconstruction (``recon run``'s options, one field each)."""

    sfs: str = "near-light"
    """Depth per frame: ``near-light`` (metric), ``tsai-shah`` (the seed paper's, up to scale) or ``gt`` (the
    dataset's true depth: an oracle input, to test the path and the map alone)."""
    map: str = "fusion"
    """3D map: ``fusion`` (per-frame depth and poses, voxel-merged), ``mosaic`` (the seed paper's route) or
    ``none``."""
    poses: str = "estimate"
    """Camera path: ``estimate`` (structure from motion), ``gt`` (the true poses: an oracle input), ``none``
    (no path; depth only) or the path of a TUM file (mm, camera-to-world, one line per frame)."""
    frames: tuple[int, ...] | None = None
    """Frame numbers to use (None: all)."""
    channel: str = "R"
    """Colour channel of SfS (mucosa reflects red most: the best signal)."""
    albedo: float | None = None
    """Mean albedo of that channel for near-light SfS (None: the prior :data:`MUCOSA_ALBEDO`)."""
    specular: bool = True
    """Reflection suppression: detect and inpaint highlights, leave them out of SfS and of the features."""
    detector: str = "turan"
    """Specular detector: the seed paper's ``turan`` (the default, since this reproduces its pipeline; the
    better-F1 ``ratio`` masks so much of an open-patch frame that near-light SfS loses accuracy: see
    docs/notes.md#specular-detector-of-recon-run), ``ratio`` or ``arnold``."""
    vignetting: bool = True
    """Vignetting correction with the calibrated field (camera.json / vignetting.png)."""
    unsharp: bool = True
    """Unsharp masking."""
    max_side: int = 64
    """Near-light SfS solves at most at this resolution (px, longest side), then upsamples."""
    smoothness: float | None = None
    """Near-light SfS smoothness weight (None: the solver's default)."""
    sfs_solver: str = "cg"
    """Near-light SfS linear solver: ``superlu`` (sparse factorisation) or ``cg`` (conjugate gradients)."""
    warm_start: int = 10
    """Near-light SfS as video: each frame starts from the previous frame's depth at the finest solve level
    instead of the coarse-to-fine pyramid, and every ``warm_start``-th frame starts afresh (0: every frame
    afresh). Consecutive capsule frames overlap by 90 % or more, so the previous depth is a close start."""
    warm_iterations: int = 2
    """Levenberg-Marquardt iterations of a warm-started frame (and as many of its robust refinement)."""
    noise_model: bool = True
    """Near-light SfS pools the image with the sensor's noise model from camera.json (``noise``: full well,
    read noise): zero codes are kept as noise around a dark signal and each pooled mean is corrected for the
    clipping at zero (:func:`recon.sfs.near_light_model.unclipped_mean`). Ignored where camera.json has no
    enabled noise model."""
    film_ior: float | None = None
    """Near-light SfS models the mucus as a smooth dielectric film of this refractive index over Lambertian
    tissue (:func:`recon.sfs.near_light_model.film_factor`: grazing walls darker); None: bare Lambertian."""
    depth_bound: float | None = None
    """Near-light SfS depth clipped to this multiple of each pixel's photometric upper bound (its
    fronto-parallel closed form: :data:`recon.sfs.near_light.DEPTH_BOUND_FACTOR`); None: no bound."""
    anchors: bool = False
    """Metric per-frame depth (near-light SfS or ``depth_dir``) multiplied by a smooth field fitted to the
    estimated camera path's triangulated points in and near each frame (:mod:`recon.sfs.anchors`); only where
    the path is estimated and metric. The uncorrected depth goes to ``OUT/depth_sfs/``. Off by default: it
    lowers the per-frame depth error on the closed stomach, but the fused NanEye map got worse
    (docs/results.md)."""
    interreflections: int | None = None
    """Near-light SfS rounds of interreflection correction (None: 1 for production-quality datasets, 0 for
    preview, whose frames hold direct light only)."""
    iterations: int = 300
    """Tsai-Shah sweeps."""
    ts_max_side: int = 256
    """Per-frame Tsai-Shah solves at most at this resolution (px), then upsamples."""
    voxel_mm: float = 0.5
    """Fusion voxel edge (mm)."""
    stride: int = 2
    """Fusion: every k-th pixel of each depth map."""
    max_depth_mm: float = 60.0
    """Fusion: metric depth beyond this is ignored (mm)."""
    mesh_trunc_mm: float | None = 2.0
    """Fusion: also mesh the map (``OUT/mesh.ply``): the depth maps fused into a signed distance field
    truncated at this distance (mm) on the voxel grid, its zero level set (:mod:`recon.mesh`); None: no mesh."""
    mesh_min_frames: int = 5
    """Fusion mesh: a triangle is kept where every voxel around it was seen by at least this many frames (or by
    every frame of a shorter run): surfaces one or two frames alone put somewhere are left out."""
    features: str = "raw"
    """Images the SfM features are found on: ``raw`` (the preprocessed frames, with the lens model in
    COLMAP's camera) or ``undistorted`` (remapped to a pinhole camera first)."""
    depth_dir: str | None = None
    """Read each frame's depth from this folder (``NNNNNN.png`` in the dataset's depth encoding, e.g. the
    ``depth/`` of an earlier run or of another method) instead of running SfS; taken as metric."""
    sfm: SfmOptions = field(default_factory=SfmOptions)
    """Structure-from-motion options (:class:`recon.sfm.SfmOptions`)."""
    quiet: bool = True
    """No progress bars."""

    def label(self) -> str:
        """Short name for tables, e.g. ``near-light/fusion``, ``near-light/fusion -vignetting`` or
        ``near-light/fusion (true poses)``; ``depth`` stands for map ``none``."""
        off = [n for n in ("specular", "vignetting", "unsharp") if not getattr(self, n)]
        on = " +anchors" if self.anchors and self.poses == "estimate" and (self.sfs == "near-light" or
                                                                          self.depth_dir) else ""
        route = "depth" if self.map == "none" else self.map
        tag = " (true poses)" if self.poses == "gt" and self.map == "fusion" else ""
        sfs = "given-depth" if self.depth_dir is not None else self.sfs
        return f"{sfs}/{route}" + on + "".join(f" -{n}" for n in off) + tag


def check_config(cfg: RunConfig) -> None:
    """Raise ValueError for an option out of range or an impossible combination (names option and value)."""
    if cfg.sfs not in SFS_METHODS:
        raise ValueError(f"sfs '{cfg.sfs}': expected one of {', '.join(SFS_METHODS)}")
    if cfg.map not in MAPS:
        raise ValueError(f"map '{cfg.map}': expected one of {', '.join(MAPS)}")
    if cfg.channel not in CHANNELS:
        raise ValueError(f"channel '{cfg.channel}': expected one of {', '.join(CHANNELS)}")
    if cfg.detector not in DETECTORS:
        raise ValueError(f"detector '{cfg.detector}': expected one of {', '.join(DETECTORS)}")
    if cfg.features not in FEATURE_IMAGES:
        raise ValueError(f"features '{cfg.features}': expected one of {', '.join(FEATURE_IMAGES)}")
    if cfg.map == "mosaic" and cfg.sfs != "tsai-shah":
        raise ValueError("map mosaic runs Tsai-Shah SfS on the mosaic (near-light SfS needs each frame's own rays "
                         "and lights): use sfs tsai-shah with map mosaic (the paper's pipeline), or map fusion")
    if cfg.map == "fusion" and cfg.sfs == "tsai-shah":
        raise ValueError("map fusion needs metric depth; Tsai-Shah depth has an unknown scale per frame: use sfs "
                         "near-light, or map none (depth only) / mosaic with tsai-shah")
    if cfg.map == "fusion" and cfg.poses == "none":
        raise ValueError("map fusion needs a camera path: poses estimate, gt or a TUM file")
    for name, v, lo in (("max_side", cfg.max_side, 8), ("ts_max_side", cfg.ts_max_side, 16),
                        ("iterations", cfg.iterations, 1), ("stride", cfg.stride, 1),
                        ("mesh_min_frames", cfg.mesh_min_frames, 1)):
        if not int(v) >= lo:
            raise ValueError(f"{name} {v}: expected at least {lo}")
    for name, v in (("voxel_mm", cfg.voxel_mm), ("max_depth_mm", cfg.max_depth_mm),
                    *((("mesh_trunc_mm", cfg.mesh_trunc_mm),) if cfg.mesh_trunc_mm is not None else ())):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"{name} {v}: expected a positive number")
    if cfg.albedo is not None and not (np.isfinite(cfg.albedo) and 0 < cfg.albedo <= 1):
        raise ValueError(f"albedo {cfg.albedo}: expected a value in (0, 1]")
    if cfg.interreflections is not None and not 0 <= int(cfg.interreflections) <= 10:
        raise ValueError(f"interreflections {cfg.interreflections}: expected 0 to 10 rounds")
    if cfg.sfs_solver not in SFS_SOLVERS:
        raise ValueError(f"sfs_solver {cfg.sfs_solver!r}: expected one of {', '.join(SFS_SOLVERS)}")
    if not (isinstance(cfg.warm_start, int) and cfg.warm_start >= 0):
        raise ValueError(f"warm_start {cfg.warm_start!r}: expected an integer >= 0 (0: no warm start)")
    if cfg.film_ior is not None and not (isinstance(cfg.film_ior, (int, float)) and 1.0 < cfg.film_ior <= 3.0):
        raise ValueError(f"film_ior {cfg.film_ior!r}: expected None or a refractive index in (1, 3]")
    if cfg.depth_bound is not None and not (isinstance(cfg.depth_bound, (int, float)) and cfg.depth_bound >= 1):
        raise ValueError(f"depth_bound {cfg.depth_bound!r}: expected None or a number >= 1")
    if not (isinstance(cfg.warm_iterations, int) and cfg.warm_iterations >= 1):
        raise ValueError(f"warm_iterations {cfg.warm_iterations!r}: expected an integer >= 1")
    if cfg.smoothness is not None and not (np.isfinite(cfg.smoothness) and cfg.smoothness >= 0):
        raise ValueError(f"smoothness {cfg.smoothness}: expected a number >= 0")
