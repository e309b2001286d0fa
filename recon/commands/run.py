"""``recon run DATASET -o OUT``: per-frame depth by shape from shading, and the 3D map.

Writes ``OUT/depth/NNNNNN.png`` (dataset depth encoding: 16-bit, ``round(z_mm * 100)``, 0 = none),
``OUT/map.ply`` (points, mm, world frame, when poses are known: ``--map fusion``; plane units, reference
camera frame, for ``--map mosaic``), ``OUT/mesh.ply`` when a surface is made (``--map mosaic``: the
height-map grid) and ``OUT/run.json`` (what was run, with every parameter, the alignment the depth needs
and timings). ``recon evaluate`` scores the folder.

Depth methods (``--sfs``):

- ``near-light``: metric near-light SfS (:mod:`recon.sfs.near_light`) with the photometry of camera.json
  (LED positions, intensity, mu, response, vignetting) and a known mean albedo (``--albedo``, default the
  dataset's ``material.albedo_mean`` of the channel used); no fit needed (alignment ``none``).
- ``tsai-shah``: the seed paper's SfS with Zheng-Chellappa illuminant estimation per frame; height in
  pixel units turned into depth as ``z = w - (Z - mean Z)`` (``w`` = image width in pixels, a nominal
  distance), scored after one scale per frame (alignment ``scale-per-frame``).
- ``gt``: the dataset's ground-truth depth (to test fusion and evaluation alone).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

NAME = "run"
HELP = "reconstruct a dataset: per-frame SfS depth and a 3D map (mosaic or fusion)"
CHANNELS = {"R": 0, "G": 1, "B": 2}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", help="dataset folder (format v1)")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--sfs", default="near-light", choices=("near-light", "tsai-shah", "gt"),
                   help="depth method (default near-light)")
    p.add_argument("--map", default="fusion", choices=("fusion", "mosaic", "none"),
                   help="3D map: fuse per-frame depth with poses (default), the paper's mosaic -> SfS -> height "
                        "map, or none")
    p.add_argument("--frames", default=None, metavar="A:B[:S]", help="frame range (Python slice, end exclusive)")
    p.add_argument("--channel", default="R", choices=tuple(CHANNELS), help="colour channel for SfS (default R: "
                   "mucosa reflects red most, best signal)")
    p.add_argument("--albedo", type=float, default=None,
                   help="mean albedo of the channel for near-light SfS (default: the dataset's material.albedo_mean)")
    p.add_argument("--max-side", type=int, default=64,
                   help="near-light SfS solves at most at this resolution, then upsamples (default 64: as accurate "
                        "as 128 on NanEye frames, 10x faster)")
    p.add_argument("--specular", default="turan", choices=("turan", "ratio", "arnold", "saturation", "none"),
                   help="specular-highlight detector whose pixels SfS ignores (default turan, the seed paper's)")
    p.add_argument("--smoothness", type=float, default=None, help="near-light SfS smoothness weight")
    p.add_argument("--voxel", type=float, default=0.5, help="fusion voxel edge, mm (default 0.5)")
    p.add_argument("--stride", type=int, default=2, help="fusion: use every k-th pixel of each depth map")
    p.add_argument("--max-depth", type=float, default=60.0, help="fusion: ignore depth beyond this, mm")
    p.add_argument("--poses", default="gt", help="poses for fusion: 'gt' (the dataset's) or a TUM file")
    p.add_argument("--iterations", type=int, default=300, help="Tsai-Shah iterations (default 300)")
    p.add_argument("--ts-max-side", type=int, default=TS_MAX_SIDE,
                   help="per-frame Tsai-Shah solves at most at this resolution (px), then upsamples "
                        f"(default {TS_MAX_SIDE})")
    p.add_argument("--interreflections", type=int, default=None, metavar="N",
                   help="near-light SfS: rounds of interreflection correction (Nayar et al. 1991); default 1 "
                        "for production-quality (path-traced) datasets, 0 for preview (direct light only)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def _frames(spec: str | None, n: int) -> list[int]:
    from simgi.errors import UserError

    if spec is None:
        return list(range(n))
    try:
        parts = [int(x) if x else None for x in spec.split(":")]
        if len(parts) == 1:
            return [parts[0]]
        sl = slice(*parts)
    except (ValueError, TypeError):
        raise UserError(f"--frames '{spec}': expected A:B or A:B:S (integers)") from None
    idx = list(range(n))[sl]
    if not idx:
        raise UserError(f"--frames '{spec}': selects no frame of {n}")
    return idx


def _specular_mask(codes: np.ndarray, bit_depth: int, detector: str = "saturation") -> np.ndarray:
    """Specular highlights: :func:`recon.specular.detect_specular` (``turan`` / ``arnold``) or saturated
    pixels (any channel >= 98 % of full scale), dilated by 2 px; ``none``: empty."""
    top = 2 ** bit_depth - 1
    if detector == "none":
        return np.zeros(codes.shape[:2], bool)
    if detector == "saturation":
        m = (codes >= 0.98 * top).any(axis=2)
    else:
        from recon.specular import detect_specular

        m = detect_specular(codes[..., ::-1].astype(np.float32) / np.float32(top), detector)
    return cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0


#: Default resolution cap of per-frame Tsai-Shah (px, longest side): the NanEye's native size. Information
#: travels one pixel per sweep, so at 300 sweeps a larger frame is not solved across anyway, and a Potensic
#: frame (1280 px) would cost ~25x more per frame.
TS_MAX_SIDE = 256


def tsai_shah_depth(radiance: np.ndarray, mask: np.ndarray, iterations: int, max_side: int = TS_MAX_SIDE
                    ) -> tuple[np.ndarray, dict]:
    """Tsai-Shah depth-like map of one frame (module docstring) and the illuminant estimate used.

    Parameters
    ----------
    radiance : (h, w) float, linear radiance of the SfS channel. mask : (h, w) bool, pixels to use.
    iterations : int, Tsai-Shah sweeps. max_side : int, the frame is solved at most at this size (longest
        side, px; area-averaged down, heights scaled back to full-resolution pixels and bilinearly upsampled).

    Returns
    -------
    (h, w) float64 depth-like map (``w - (Z - mean Z)``, full-resolution pixel units, 0 outside the mask),
    and the illuminant ``{"slant", "tilt", "albedo"}`` (radians; albedo in radiance units).
    """
    from recon.sfs.illuminant import estimate_illuminant
    from recon.sfs.tsai_shah import tsai_shah

    h, w = radiance.shape
    f = min(1.0, float(max_side) / max(h, w))
    E = np.where(mask, radiance, 0.0)
    m = mask
    if f < 1.0:
        size = (max(1, round(w * f)), max(1, round(h * f)))
        E = cv2.resize(E, size, interpolation=cv2.INTER_AREA)
        m = cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.999
        E = np.where(m, E, 0.0)
    il = estimate_illuminant(E, m)
    Z = tsai_shah(E, il.slant, il.tilt, albedo=max(il.albedo, float(np.percentile(E[m], 99))), mask=m,
                  iterations=iterations)
    Z = (Z - Z[m].mean()) if m.any() else Z
    solved_at = [int(Z.shape[0]), int(Z.shape[1])]
    if f < 1.0:
        Z = cv2.resize(Z * (w / Z.shape[1]), (w, h), interpolation=cv2.INTER_LINEAR)
    z = w - Z
    z = np.where(mask & (z > 0), z, 0.0)
    return z, {"slant": il.slant, "tilt": il.tilt, "albedo": il.albedo, "solved_at": solved_at}


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    import simgi.dataset
    from recon.fusion import VoxelMap, backproject
    from recon.sfs.near_light import DEFAULT_SMOOTHNESS, near_light_sfs, radiance_from_codes
    from simgi.dataset import format as fmt
    from simgi.errors import UserError
    from simgi.io import atomic_write_bytes, atomic_write_text
    from simgi.poses import read_tum

    out = Path(args.out)
    ds = simgi.dataset.open(args.dataset, verify_checksums=False)
    cam = ds.camera
    frames = _frames(args.frames, len(ds))
    ch = CHANNELS[args.channel]
    if args.sfs == "near-light" and args.map == "mosaic":
        raise UserError("--sfs near-light needs each frame's own rays and lights; the mosaic has neither: "
                        "use --map fusion, or --sfs tsai-shah with --map mosaic (the paper's pipeline)")
    albedo = args.albedo
    if albedo is None:
        try:
            albedo = float(ds.config["material"]["albedo_mean"][ch])
        except (KeyError, TypeError, IndexError):
            raise UserError(f"{args.dataset}: manifest has no material.albedo_mean; pass --albedo") from None
    if not albedo > 0:
        raise UserError(f"--albedo {albedo}: expected a value > 0")
    inter = args.interreflections
    if inter is None:
        inter = 1 if ds.config.get("render", {}).get("quality") == "production" else 0
    if inter < 0:
        raise UserError(f"--interreflections {inter}: expected 0 or more rounds")
    if args.ts_max_side < 16:
        raise UserError(f"--ts-max-side {args.ts_max_side}: expected at least 16 px")
    poses = None
    if args.map == "fusion":
        if args.poses == "gt":
            poses = {i: ds[i].pose for i in frames}
        else:
            _, P = read_tum(args.poses)
            if len(P) < max(frames) + 1:
                raise UserError(f"{args.poses}: {len(P)} poses, need {max(frames) + 1} for the frames selected")
            poses = {i: P[i] for i in frames}
    rays = cam.pixel_rays()
    V = ds.vignetting.astype(np.float64)
    lights = np.asarray(cam.lights.positions_mm, np.float64)
    smooth = DEFAULT_SMOOTHNESS if args.smoothness is None else args.smoothness
    (out / "depth").mkdir(parents=True, exist_ok=True)
    fused = VoxelMap(args.voxel) if args.map == "fusion" else None
    per_frame: dict[str, dict] = {}
    t0 = time.perf_counter()
    t_sfs = 0.0
    for i in tqdm(frames, disable=args.quiet, desc=f"{args.sfs} depth"):
        fr = ds[i]
        t1 = time.perf_counter()
        info: dict = {}
        if args.sfs == "gt":
            z = fr.depth.astype(np.float64)
        else:
            codes = fr.rgb_codes
            L = radiance_from_codes(codes[..., ch] << (16 - cam.bit_depth), cam.bit_depth, cam.gain, cam.gamma,
                                    cam.exposure, V)
            mask = (codes[..., ch] > 0) & ~_specular_mask(codes, cam.bit_depth, args.specular)
            info["masked_px"] = int((~mask).sum())
            if args.sfs == "near-light":
                z = near_light_sfs(L, rays, lights, cam.lights.intensity, cam.lights.mu, albedo, mask=mask,
                                   smoothness=smooth, max_side=args.max_side, robust=True,
                                   interreflections=inter)
            else:
                z, info["illuminant"] = tsai_shah_depth(L, mask, args.iterations, args.ts_max_side)
        t_sfs += time.perf_counter() - t1
        z = np.where(np.isfinite(z) & (z > 0) & (z < fmt.DEPTH_MAX_MM), z, 0.0)
        atomic_write_bytes(out / "depth" / f"{i:06d}.png", fmt.png_bytes(fmt.encode_depth(z)))
        if fused is not None:
            # the depth limit is in mm: it does not apply to up-to-scale (Tsai-Shah, pixel-unit) depth
            zf = z if args.sfs == "tsai-shah" else np.where(z <= args.max_depth, z, 0.0)
            fused.add(backproject(zf, rays, poses[i], args.stride))
        per_frame[f"{i:06d}"] = info
    meta = {"dataset": str(args.dataset), "sfs": args.sfs, "map": args.map, "frames": frames,
            "channel": args.channel, "albedo": albedo,
            "depth_alignment": "scale-per-frame" if args.sfs == "tsai-shah" else "none",
            "params": {"max_side": args.max_side, "specular": args.specular, "smoothness": smooth,
                       "interreflections": inter,
                       "voxel_mm": args.voxel,
                       "stride": args.stride, "max_depth_mm": args.max_depth, "poses": args.poses,
                       "tsai_shah_iterations": args.iterations, "tsai_shah_max_side": args.ts_max_side},
            "per_frame": per_frame, "map_up_to_scale": args.sfs == "tsai-shah", "map_init": None}
    if fused is not None:
        P, _, _ = fused.points()
        atomic_write_bytes(out / "map.ply", fmt.ply_bytes(P, np.zeros((0, 3), np.int64)))
        meta["map_frame"] = "world, mm"
        meta["map_points"] = int(len(P))
    elif args.map == "mosaic":
        meta.update(_mosaic_map(ds, frames, out, args))
    meta["timings"] = {"total_s": time.perf_counter() - t0, "sfs_s": t_sfs,
                       "sfs_s_per_frame": t_sfs / max(len(frames), 1)}
    atomic_write_text(out / "run.json", json.dumps(meta, indent=1, default=float))
    if not args.quiet:
        print(f"{args.sfs}: {len(frames)} frames in {t_sfs:.1f} s; map {args.map}; wrote {out}")
    return 0


def _mosaic_map(ds, frames: list[int], out: Path, args) -> dict:
    """The paper's map: stitch, Tsai-Shah on the mosaic, height map -> points and grid mesh."""
    from recon.commands.stitch import prepare_frames
    from recon.mapping import grid_mesh, height_map_points, mosaic_to_plane, to_frame
    from recon.sfs.illuminant import estimate_illuminant
    from recon.sfs.tsai_shah import tsai_shah
    from recon.stitch import StitchParams, stitch
    from simgi.dataset import format as fmt
    from simgi.errors import UserError
    from simgi.io import atomic_write_bytes

    cam = ds.camera
    top = 2 ** cam.bit_depth - 1
    raw = [np.clip(np.rint(ds[i].rgb_codes[..., ::-1].astype(np.float64) * 255 / top), 0, 255).astype(np.uint8)
           for i in frames]
    imgs, masks, K_new = prepare_frames(raw, cam.K_array, cam.dist_array, 0.5, "undistort", cam.gamma)
    res = stitch(imgs, K_new, StitchParams(), masks, rng=0, progress=not args.quiet)
    if res.mosaic is None or not res.registered or not res.plane_poses:
        raise UserError(f"{args.dataset}: the frames could not be stitched into a mosaic "
                        f"({len(res.registered)} registered); try --map fusion")
    ok, buf = cv2.imencode(".png", res.mosaic)
    atomic_write_bytes(out / "mosaic.png", buf.tobytes())
    ref = int(res.metrics.get("reference_frame", res.registered[0]))
    if ref not in res.plane_poses:
        ref = next(iter(res.plane_poses))
    T_cp = res.plane_poses[ref]
    A = mosaic_to_plane(res.homographies[ref], T_cp, K_new)
    mosaic = res.mosaic.astype(np.float64) / 255.0
    E = mosaic[..., 2 - CHANNELS[args.channel]] ** cam.gamma  # BGR mosaic, gamma-encoded
    m = (res.mosaic_mask > 0) & (E > 0)
    il = estimate_illuminant(E, m)
    Z = tsai_shah(E, il.slant, il.tilt, albedo=max(il.albedo, float(np.percentile(E[m], 99))), mask=m,
                  iterations=args.iterations)
    cam_c = -T_cp[:3, :3].T @ T_cp[:3, 3]
    up = 1.0 if cam_c[2] > 0 else -1.0
    stride = max(1, int(np.ceil(np.sqrt(m.sum() / 200000))))
    P_plane, index = height_map_points(Z, m, A, up, stride)
    P_cam = to_frame(P_plane, T_cp)  # reference camera frame, plane units (reference height = 1)
    faces = grid_mesh(index, Z.shape, stride)
    atomic_write_bytes(out / "map.ply", fmt.ply_bytes(P_cam, np.zeros((0, 3), np.int64)))
    atomic_write_bytes(out / "mesh.ply", fmt.ply_bytes(P_cam, faces))
    ref_id = int(frames[ref])
    return {"map_frame": f"camera of frame {ref_id}, plane units (that camera's height above the wall = 1)",
            "map_reference_frame": ref_id, "map_points": int(len(P_cam)), "map_up_to_scale": True,
            "mosaic": {"registered": len(res.registered), "of": len(frames), "size": list(res.mosaic.shape[:2]),
                       "illuminant": {"slant": il.slant, "tilt": il.tilt, "albedo": il.albedo}}}
