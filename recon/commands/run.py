"""``recon run DATASET -o OUT``: per-frame depth by shape from shading, the camera path and the 3D map.

The options are the fields of :class:`recon.run_config.RunConfig`; the run is :func:`recon.pipeline.reconstruct`
(the same code path as ``recon validate`` and the CI gate). Writes ``OUT/depth/NNNNNN.png`` (the dataset's
depth encoding), ``OUT/poses.txt`` (TUM, mm, camera-to-world; the first registered camera is the world
frame), ``OUT/sparse/`` (the COLMAP model, text), ``OUT/map.ply`` (points), ``OUT/mesh.ply`` (``--map
mosaic``: the height-map grid), ``OUT/run.json`` (the resolved config, the dataset's identity, thread count,
seed and timings) and ``OUT/metrics.json`` (what was built, what was left out and why; strict JSON).

By default everything is estimated from the frames and camera.json: ``--poses gt`` and ``--sfs gt`` are
oracle inputs (the true poses, the true depth) and run.json lists them under ``oracle_inputs``.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

NAME = "run"
HELP = "reconstruct a dataset: per-frame SfS depth, the camera path and a 3D map (fusion or mosaic)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from recon.pipeline import TS_MAX_SIDE
    from recon.run_config import CHANNELS, FEATURE_IMAGES, MUCOSA_ALBEDO, SFS_SOLVERS, RunConfig
    from recon.sfm import MATCHING, SfmOptions

    d, s = RunConfig(), SfmOptions()
    p.add_argument("dataset", help="dataset folder (format v1; ground truth not needed)")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--sfs", default=d.sfs, choices=("near-light", "tsai-shah", "gt"),
                   help="depth method (default near-light, metric; gt = the true depth, an oracle input)")
    p.add_argument("--map", default=d.map, choices=("fusion", "mosaic", "none"),
                   help="3D map: fuse per-frame depth along the camera path (default), the paper's mosaic -> SfS "
                        "-> height map, or none")
    p.add_argument("--poses", default=d.poses, metavar="estimate|gt|none|FILE",
                   help="camera path: 'estimate' (default: structure from motion with pycolmap), 'gt' (the "
                        "dataset's true poses: an oracle input), 'none', or a TUM file (mm, camera-to-world)")
    p.add_argument("--frames", default=None, metavar="A:B[:S]", help="frame range (Python slice, end exclusive)")
    p.add_argument("--channel", default=d.channel, choices=tuple(CHANNELS),
                   help="colour channel for SfS (default R: mucosa reflects red most, best signal)")
    p.add_argument("--albedo", type=float, default=None,
                   help="mean albedo of the channel for near-light SfS (default: the mucosa prior "
                        f"{dict(zip('RGB', MUCOSA_ALBEDO, strict=True))})")
    p.add_argument("--max-side", type=int, default=d.max_side,
                   help=f"near-light SfS solves at most at this resolution, then upsamples (default {d.max_side})")
    p.add_argument("--specular", default=d.detector, choices=("turan", "ratio", "arnold", "none"),
                   help="specular detector of the reflection suppression, or none (default turan, the seed "
                        "paper's: the better-F1 'ratio' detector of `recon preprocess` masks so much of an "
                        "open-patch frame that SfS loses ~2 points of depth error)")
    p.add_argument("--no-vignetting", action="store_true", help="switch vignetting correction off")
    p.add_argument("--no-unsharp", action="store_true", help="switch unsharp masking off")
    p.add_argument("--smoothness", type=float, default=None, help="near-light SfS smoothness weight")
    p.add_argument("--sfs-solver", default=d.sfs_solver, choices=SFS_SOLVERS,
                   help=f"near-light SfS linear solver: sparse factorisation or conjugate gradients "
                        f"(default {d.sfs_solver})")
    p.add_argument("--warm-start", type=int, default=d.warm_start, metavar="N",
                   help="near-light SfS as video: each frame starts from the previous frame's depth, every N-th "
                        f"afresh (0: every frame afresh; default {d.warm_start})")
    p.add_argument("--warm-iterations", type=int, default=d.warm_iterations, metavar="K",
                   help=f"near-light SfS iterations of a warm-started frame (default {d.warm_iterations})")
    p.add_argument("--no-noise-model", action="store_true",
                   help="near-light SfS: do not use camera.json's sensor noise model when pooling dark pixels "
                        "(zero codes are then left out and dark means are taken as read)")
    p.add_argument("--film-ior", type=float, default=None, metavar="N",
                   help="near-light SfS: model the mucus as a smooth dielectric film of refractive index N over the "
                        "tissue (grazing walls look darker under it; e.g. 1.47, simgi's film); default: bare "
                        "Lambertian")
    p.add_argument("--depth-bound", type=float, default=None, metavar="F",
                   help="near-light SfS: clip each pixel's depth to F x its photometric upper bound, the depth of a "
                        "patch facing the LEDs that sends that light (1.5 allows for albedo above the mean and "
                        "interreflections; default: no bound)")
    p.add_argument("--anchors", action="store_true",
                   help="correct each frame's metric depth by the estimated path's triangulated points "
                        "(recon.sfs.anchors; with --poses estimate)")
    p.add_argument("--voxel", type=float, default=d.voxel_mm, help=f"fusion voxel edge, mm (default {d.voxel_mm})")
    p.add_argument("--stride", type=int, default=d.stride, help="fusion: use every k-th pixel of each depth map")
    p.add_argument("--max-depth", type=float, default=d.max_depth_mm, help="fusion: ignore depth beyond this, mm")
    p.add_argument("--mesh-trunc", type=float, default=d.mesh_trunc_mm, metavar="MM",
                   help=f"fusion: mesh the map (OUT/mesh.ply) from a signed distance field truncated at MM "
                        f"(default {d.mesh_trunc_mm})")
    p.add_argument("--mesh-min-frames", type=int, default=d.mesh_min_frames, metavar="K",
                   help="fusion mesh: keep the triangles seen by at least K frames (or by every frame of a shorter "
                        f"run; default {d.mesh_min_frames})")
    p.add_argument("--no-mesh", action="store_true", help="fusion: points only (OUT/map.ply), no OUT/mesh.ply")
    p.add_argument("--iterations", type=int, default=d.iterations, help="Tsai-Shah iterations (default 300)")
    p.add_argument("--ts-max-side", type=int, default=TS_MAX_SIDE,
                   help="per-frame Tsai-Shah solves at most at this resolution (px), then upsamples "
                        f"(default {TS_MAX_SIDE})")
    p.add_argument("--interreflections", type=int, default=None, metavar="N",
                   help="near-light SfS: rounds of interreflection correction (Nayar et al. 1991); default 1 "
                        "for production-quality (path-traced) datasets, 0 for preview (direct light only)")
    p.add_argument("--features", default=d.features, choices=FEATURE_IMAGES,
                   help="SfM features on the raw frames with the lens model (default) or on undistorted frames")
    p.add_argument("--matching", default=s.matching, choices=MATCHING,
                   help=f"SfM matching: exhaustive, sequential with loop pairs, or auto (exhaustive up to "
                        f"{s.exhaustive_max_frames} frames; default)")
    p.add_argument("--deterministic", action="store_true",
                   help="one thread and a fixed seed in SfM: the same frames give the same poses bit for bit")
    p.add_argument("--seed", type=int, default=s.seed, help="SfM random seed (default 0)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def config_from_args(args: argparse.Namespace, n_frames: int):
    """The :class:`recon.run_config.RunConfig` of parsed ``recon run`` arguments."""
    from recon.frames import parse_frame_range
    from recon.run_config import RunConfig
    from recon.sfm import SfmOptions

    frames = None if args.frames is None else tuple(parse_frame_range(args.frames, n_frames))
    sfm = dataclasses.replace(SfmOptions(), matching=args.matching, deterministic=args.deterministic,
                              seed=args.seed)
    return RunConfig(sfs=args.sfs, map=args.map, poses=args.poses, frames=frames, channel=args.channel,
                     albedo=args.albedo, specular=args.specular != "none",
                     detector="turan" if args.specular == "none" else args.specular,
                     vignetting=not args.no_vignetting, unsharp=not args.no_unsharp, max_side=args.max_side,
                     smoothness=args.smoothness, sfs_solver=args.sfs_solver, warm_start=args.warm_start,
                     warm_iterations=args.warm_iterations, anchors=args.anchors,
                     depth_bound=args.depth_bound, noise_model=not args.no_noise_model, film_ior=args.film_ior,
                     interreflections=args.interreflections, iterations=args.iterations,
                     ts_max_side=args.ts_max_side, voxel_mm=args.voxel, stride=args.stride,
                     max_depth_mm=args.max_depth, mesh_trunc_mm=None if args.no_mesh else args.mesh_trunc,
                     mesh_min_frames=args.mesh_min_frames,
                     features=args.features, sfm=sfm, quiet=args.quiet)


def run(args: argparse.Namespace) -> int:
    import simgi.dataset
    from recon.pipeline import reconstruct
    from simgi.errors import UserError

    ds = simgi.dataset.open(args.dataset, verify_checksums=False)
    if args.poses not in ("estimate", "gt", "none") and not Path(args.poses).is_file():
        raise UserError(f"--poses {args.poses!r}: expected estimate, gt, none or an existing TUM file")
    from simgi.io import output_lock

    try:
        cfg = config_from_args(args, len(ds))
        with output_lock(args.out, "output"):  # a second writer into the same folder fails before any work
            res = reconstruct(ds, cfg, args.out)
    except ValueError as e:
        raise UserError(str(e)) from None
    if not args.quiet:
        m, path = res.metrics, res.meta.get("path", {})
        line = f"{cfg.label()}: depth for {m['depth_frames']}/{m['frames']} frames"
        if path.get("source") == "estimate":
            sc = path.get("scale")
            line += (f"; path: {path.get('registered', 0)}/{path.get('of', 0)} frames registered, "
                     + (f"metric scale {sc:.4g} mm per model unit" if path.get("metric") else "up to scale"))
        if m.get("left_out"):
            line += f"; {len(m['left_out'])} frame(s) left out (see metrics.json)"
        print(line)
        print(f"wrote {args.out}")
    return 0
