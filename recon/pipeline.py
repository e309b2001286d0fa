"""One reconstruction: ``reconstruct(dataset, RunConfig, out) -> RunResult``, the code path of ``recon run``,
``recon validate``, the CI gate and the benchmarks.

From the frames and camera.json alone (ground truth is read only where the config names an oracle input:
``poses="gt"`` or ``sfs="gt"``):

1. **Preprocessing** of each frame (:func:`recon.preprocess.preprocess_frame`, no undistortion: the
   per-pixel rays of the calibrated camera undo the lens): reflection suppression, vignetting correction
   with the calibrated field, unsharp masking, each switchable. Frames without signal (black, saturated,
   flat) are left out with the reason.
2. **Depth per frame**: near-light SfS (metric, :mod:`recon.sfs.near_light`) or Tsai-Shah (the seed paper's,
   up to scale), written to ``OUT/depth/``.
3. **Camera path** (``poses="estimate"``): structure from motion on the preprocessed frames with pycolmap
   (:mod:`recon.sfm`, specular highlights masked out of the features, intrinsics fixed); its unit from the
   metric SfS depth at the triangulated points (:func:`recon.sfm.metric_scale`); the camera of the first
   registered frame is the world frame. Written to ``OUT/poses.txt`` (TUM, mm) and ``OUT/sparse/``
   (COLMAP text, model units).
4. **Map**: ``fusion`` back-projects each registered frame's depth with its pose into a voxel-merged cloud
   (:mod:`recon.fusion`, ``OUT/map.ply``) and fuses the same depth into a truncated signed distance field,
   meshed (:mod:`recon.mesh`, ``OUT/mesh.ply``); ``mosaic`` is the seed paper's route (stitch -> Tsai-Shah
   on the mosaic -> height map, up to scale).

The options are :class:`recon.run_config.RunConfig` (importable from here too); step 3 is
:func:`recon.camera_path.camera_path`.

``OUT/run.json`` holds the resolved config, the dataset's identity, the thread count and seed, timings and
per-frame notes; ``OUT/metrics.json`` (strict JSON) what was built and what was left out, and why.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from recon.camera_path import camera_path
from recon.run_config import CHANNELS, MUCOSA_ALBEDO, RunConfig, check_config

#: A frame is black when this fraction of its pixels is below ``DARK_LEVEL`` of full scale.
BLACK_FRACTION = 0.99
DARK_LEVEL = 0.01
#: A frame is saturated when this fraction of its pixels is at full scale in the SfS channel.
SATURATED_FRACTION = 0.5
#: A frame is flat when the standard deviation of its lit pixels is below this fraction of full scale.
FLAT_STD = 0.002
RUN_FORMAT = 1
class ReconstructionError(ValueError):
    """Nothing could be built from the input; ``OUT/metrics.json`` says why."""


@dataclass
class RunResult:
    """What :func:`reconstruct` built (the files are in ``out``)."""

    out: Path
    """The output folder."""
    frames: list[int]
    """The frames given."""
    depth_frames: list[int]
    """Frames with a depth map written."""
    poses: dict[int, np.ndarray] | None
    """Frame -> (4, 4) ``T_wc`` used for the map (mm, or model units when not metric), None without a path."""
    left_out: dict[int, str]
    """Frame -> why it is not in the map (no signal, not registered)."""
    meta: dict
    """The contents of ``run.json``."""
    metrics: dict
    """The contents of ``metrics.json``."""


# ---------------------------------------------------------------------------------------------------------
# per frame
# ---------------------------------------------------------------------------------------------------------
def signal_problem(codes: np.ndarray, bit_depth: int, channel: int) -> str | None:
    """Why a frame holds no usable signal (black, saturated or flat), or None.

    Parameters
    ----------
    codes : (h, w, 3) int sensor codes.
    bit_depth : int, code range ``2**bit_depth - 1``.
    channel : int, the SfS channel.

    Returns
    -------
    A short reason, or None for a usable frame.
    """
    top = float(2 ** bit_depth - 1)
    y = np.asarray(codes, np.float64) / top
    dark = float(np.mean(y.max(axis=2) < DARK_LEVEL))
    if dark >= BLACK_FRACTION:
        return f"black frame ({100 * dark:.1f} % of pixels below {100 * DARK_LEVEL:g} % of full scale)"
    sat = float(np.mean(y[..., channel] >= 1.0))
    if sat >= SATURATED_FRACTION:
        return f"saturated frame ({100 * sat:.1f} % of pixels at full scale)"
    lit = y[..., channel][y.max(axis=2) >= DARK_LEVEL]
    if lit.size and float(lit.std()) < FLAT_STD:
        return f"flat frame (standard deviation {lit.std():.2g} of full scale: no shading)"
    return None


def preprocess(codes: np.ndarray, camera, field: np.ndarray, cfg: RunConfig, exposure: float | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Preprocess one delivered frame: the SfS radiance, its mask and the 8-bit image for the features.

    Parameters
    ----------
    codes : (h, w, 3) uint16 sensor codes in [0, 2^bit_depth - 1] (``Frame.rgb_codes``), RGB.
    camera : simgi.camera.CameraModel, its bit depth, response (gain, gamma, exposure), K and dist.
    field : (h, w) float in (0, 1], the calibrated vignetting field.
    cfg : RunConfig, the switches and the channel.
    exposure : float or None, the frame's exposure (``Frame.exposure``: auto-exposure renders record it per
        frame); None = ``camera.exposure``.

    Returns
    -------
    radiance : (h, w) float64, render units (``y^gamma / gain / exposure``, vignetting divided out when on);
        the same for every exposure the frame could have been taken with (up to noise and clipping);
    mask : (h, w) bool, pixels SfS and the features may use (signal, and not specular when suppression is on);
    image : (h, w, 3) uint8, the preprocessed frame, gamma-encoded, RGB.
    """
    from recon.preprocess import PreprocessParams, preprocess_frame
    from recon.specular import dilate_mask

    ch = CHANNELS[cfg.channel]
    top = 2 ** camera.bit_depth - 1
    y = np.asarray(codes, np.float64) / top
    params = PreprocessParams(undistort=False, specular=cfg.specular, detector=cfg.detector,
                              vignetting=cfg.vignetting, unsharp=cfg.unsharp, channel_order="rgb")
    res = preprocess_frame(y.astype(np.float32), np.asarray(camera.K_array, np.float64),
                           np.asarray(camera.dist_array, np.float64), camera.gamma, params, field=field)
    e = float(camera.exposure if exposure is None else exposure)
    L = res.frame[..., ch].astype(np.float64) ** camera.gamma / camera.gain / e
    mask = y[..., ch] > 0
    if cfg.specular:
        mask &= ~dilate_mask(res.specular_mask, params.inpaint_dilate_px)
    image = np.clip(np.rint(np.clip(res.frame, 0, 1) * 255.0), 0, 255).astype(np.uint8)
    return L, mask, image


def sfs_noise(codes: np.ndarray, mask: np.ndarray, camera, field: np.ndarray, cfg: RunConfig, exposure: float
              ) -> tuple[np.ndarray, tuple | None]:
    """The sensor noise model near-light SfS pools one frame with, and its mask.

    Parameters
    ----------
    codes : (h, w, 3) uint16 sensor codes (``Frame.rgb_codes``).
    mask : (h, w) bool, the frame's SfS mask (:func:`preprocess`).
    camera : simgi.camera.CameraModel, its full well, read noise and noise model.
    field : (h, w) float, the calibrated vignetting field.
    cfg : RunConfig, ``noise_model``, ``vignetting`` and the channel.
    exposure : float, the frame's exposure.

    Returns
    -------
    mask : (h, w) bool, with the zero codes added where the model is used (dark signal plus noise, pooled too).
    noise : ``(e_per_L, read_noise_e)`` for :func:`recon.sfs.near_light.near_light_sfs` (electrons per radiance
        unit, ``L = e / (full well * exposure * V)``, as :func:`preprocess` divides them out), or None where the
        config or camera.json has no enabled noise model.
    """
    if not (cfg.noise_model and camera.noise):
        return mask, None
    e_per_L = camera.full_well_e * exposure * (field if cfg.vignetting else 1.0)
    return mask | (codes[..., CHANNELS[cfg.channel]] == 0), (e_per_L, camera.read_noise_e)


#: Default resolution cap of per-frame Tsai-Shah (px, longest side): the NanEye's native size. Information
#: travels one pixel per sweep, so at 300 sweeps a larger frame is not solved across anyway.
TS_MAX_SIDE = 256


def tsai_shah_depth(radiance: np.ndarray, mask: np.ndarray, iterations: int, max_side: int = TS_MAX_SIDE
                    ) -> tuple[np.ndarray, dict]:
    """Tsai-Shah depth-like map of one frame, and the illuminant estimate used.

    Height in pixel units becomes depth as ``z = w - (Z - mean Z)`` (``w`` = image width in pixels, a nominal
    distance); it is scored after one scale per frame.

    Parameters
    ----------
    radiance : (h, w) float, linear radiance of the SfS channel.
    mask : (h, w) bool, pixels to use.
    iterations : int, Tsai-Shah sweeps.
    max_side : int, the frame is solved at most at this size (longest side, px; area-averaged down, heights
        scaled back to full-resolution pixels and bilinearly upsampled).

    Returns
    -------
    (h, w) float64 depth-like map (full-resolution pixel units, 0 outside the mask), and the illuminant
    ``{"slant", "tilt", "albedo", "solved_at"}`` (radians; albedo in radiance units).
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


# ---------------------------------------------------------------------------------------------------------
# the run
# ---------------------------------------------------------------------------------------------------------
def resolve_frames(cfg: RunConfig, available: list[int]) -> list[int]:
    """The frames of a run: ``cfg.frames`` (all must be in the dataset) or every frame."""
    if cfg.frames is None:
        return list(available)
    have = set(available)
    bad = [f for f in cfg.frames if f not in have]
    if bad:
        raise ValueError(f"frames {bad[:5]}: not in the dataset (it has frames {available[0]}..{available[-1]})")
    if not cfg.frames:
        raise ValueError("frames: the selection is empty")
    return [int(f) for f in cfg.frames]


def _albedo(cfg: RunConfig) -> tuple[float, str]:
    if cfg.albedo is not None:
        return float(cfg.albedo), "given"
    return float(MUCOSA_ALBEDO[CHANNELS[cfg.channel]]), "prior (recon.pipeline.MUCOSA_ALBEDO)"


def dataset_identity(ds) -> dict:
    """What identifies the dataset a run came from: its config hash and frame count (``recon evaluate`` checks
    that a run folder is scored against the dataset that made it)."""
    return {"config_hash": ds.manifest.get("config_hash"), "n_frames": int(ds.manifest.get("n_frames", len(ds))),
            "name": ds.manifest.get("name")}


def reconstruct(dataset, config: RunConfig, out: str | Path) -> RunResult:
    """Reconstruct a dataset (module docstring) into the folder ``out``.

    Parameters
    ----------
    dataset : str, Path or simgi.dataset.Dataset, a dataset of format v1 (ground truth not needed unless the
        config names an oracle input).
    config : RunConfig.
    out : str or Path, output folder (created; only files of the run are written there).

    Returns
    -------
    RunResult. Raises ValueError for a bad config, :class:`ReconstructionError` (after writing
    ``metrics.json``) when nothing could be built.
    """
    import simgi.dataset
    from simgi.dataset import format as fmt
    from simgi.io import atomic_write_bytes

    cfg = config
    check_config(cfg)
    ds = dataset if hasattr(dataset, "manifest") else simgi.dataset.open(dataset, verify_checksums=False)
    out = Path(out)
    frames = resolve_frames(cfg, list(ds.indices))
    cam = ds.camera
    ch = CHANNELS[cfg.channel]
    albedo, albedo_source = _albedo(cfg)
    inter = cfg.interreflections
    if inter is None:
        inter = 1 if ds.config.get("render", {}).get("quality") == "production" else 0
    (out / "depth").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timings: dict[str, float] = {"preprocess_s": 0.0, "sfs_s": 0.0, "sfm_s": 0.0, "fusion_s": 0.0}
    left_out: dict[int, str] = {}
    per_frame: dict[str, dict] = {}
    depths: dict[int, np.ndarray] = {}
    feat_images, feat_masks, feat_ids = [], [], []
    field_v = ds.vignetting.astype(np.float64)
    rays = cam.pixel_rays()
    lights = np.asarray(cam.lights.positions_mm, np.float64)
    need_features = cfg.poses == "estimate" and cfg.map != "mosaic" and len(frames) > 1
    prev_z, since_restart = None, 0  # near-light SfS warm start (cfg.warm_start): the last solved depth
    for i in _progress(frames, cfg.quiet, cfg.label()):
        fr = ds.frame(i)
        codes = fr.rgb_codes
        why = signal_problem(codes, cam.bit_depth, ch)
        if why is not None:
            left_out[i] = why
            per_frame[f"{i:06d}"] = {"left_out": why}
            prev_z = None  # the next frame starts afresh
            continue
        t1 = time.perf_counter()
        L, mask, image = preprocess(codes, cam, field_v, cfg, fr.exposure)
        timings["preprocess_s"] += time.perf_counter() - t1
        if need_features:
            feat_images.append(image)
            feat_masks.append(mask)
            feat_ids.append(i)
        if int(mask.sum()) < 4:
            left_out[i] = f"no usable pixel for SfS ({int(mask.sum())} after masking)"
            per_frame[f"{i:06d}"] = {"left_out": left_out[i]}
            prev_z = None
            continue
        info: dict = {"masked_px": int((~mask).sum())}
        t1 = time.perf_counter()
        if cfg.depth_dir is not None:
            from recon.evaluate import read_depth_png

            p = Path(cfg.depth_dir) / f"{i:06d}.png"
            if not p.exists():
                left_out[i] = f"no depth map in {cfg.depth_dir}"
                per_frame[f"{i:06d}"] = {"left_out": left_out[i]}
                continue
            z = read_depth_png(p)
            if z.shape != L.shape:
                raise ValueError(f"{p}: {z.shape[1]}x{z.shape[0]} px, expected {L.shape[1]}x{L.shape[0]}")
        elif cfg.sfs == "gt":
            z = fr.depth.astype(np.float64)
        elif cfg.sfs == "near-light":
            from recon.sfs.near_light import DEFAULT_SMOOTHNESS, near_light_sfs

            warm = cfg.warm_start > 0 and prev_z is not None and since_restart < cfg.warm_start
            mask, noise = sfs_noise(codes, mask, cam, field_v, cfg, fr.exposure)
            z = near_light_sfs(L, rays, lights, cam.lights.intensity, cam.lights.mu, albedo, mask=mask,
                               sensor_noise=noise, film_ior=cfg.film_ior,
                               smoothness=DEFAULT_SMOOTHNESS if cfg.smoothness is None else cfg.smoothness,
                               max_side=cfg.max_side, robust=True, interreflections=inter,
                               z_init=prev_z if warm else None, solver=cfg.sfs_solver, depth_bound=cfg.depth_bound,
                               **({"refine_iter": cfg.warm_iterations} if warm else {}))
            since_restart = since_restart + 1 if warm else 1
            info["warm_start"] = bool(warm)
            prev_z = z if np.isfinite(z).any() else None
        else:
            z, info["illuminant"] = tsai_shah_depth(L, mask, cfg.iterations, cfg.ts_max_side)
        timings["sfs_s"] += time.perf_counter() - t1
        depths[i] = _write_depth(out / "depth", i, z)
        per_frame[f"{i:06d}"] = info
    metric = cfg.sfs in ("near-light", "gt") or cfg.depth_dir is not None
    meta: dict = {"format": "recon-run", "format_version": RUN_FORMAT, "dataset": str(ds.root),
                  "dataset_id": dataset_identity(ds), "config": _config_dict(cfg), "label": cfg.label(),
                  "sfs": cfg.sfs, "map": cfg.map, "frames": frames, "channel": cfg.channel, "albedo": albedo,
                  "albedo_source": albedo_source, "interreflections": inter,
                  "depth_alignment": "none" if metric else "scale-per-frame",
                  "oracle_inputs": _oracles(cfg), "per_frame": per_frame, "map_up_to_scale": not metric,
                  "map_init": None}
    metrics: dict = {"frames": len(frames), "depth_frames": len(depths), "left_out": {}}
    poses, path_meta = None, {"source": cfg.poses}
    if cfg.map != "mosaic" and cfg.poses != "none":
        t1 = time.perf_counter()
        poses, path_meta, points = camera_path(ds, cfg, frames, depths, feat_images, feat_masks, feat_ids, out,
                                               metric, left_out)
        timings["sfm_s"] = time.perf_counter() - t1
        if cfg.anchors and metric and cfg.sfs != "gt" and points:
            t1 = time.perf_counter()
            meta["anchors"] = _anchor_depths(depths, points, out, per_frame)
            timings["anchors_s"] = time.perf_counter() - t1
    meta["path"] = path_meta
    if cfg.map == "fusion":
        from recon.fusion import VoxelMap, backproject

        t1 = time.perf_counter()
        fused = VoxelMap(cfg.voxel_mm)
        used = [i for i in frames if i in depths and poses is not None and i in poses]
        for i in frames:
            if i in depths and (poses is None or i not in poses) and i not in left_out:
                left_out[i] = "no pose"
        for i in used:
            z = depths[i].astype(np.float64)
            fused.add(backproject(np.where(z <= cfg.max_depth_mm, z, 0.0), rays, poses[i], cfg.stride))
        timings["fusion_s"] = time.perf_counter() - t1
        if used:
            P, _, _ = fused.points()
            atomic_write_bytes(out / "map.ply", fmt.ply_bytes(P, np.zeros((0, 3), np.int64)))
            if cfg.mesh_trunc_mm is not None:
                meta.update(_mesh(depths, poses, used, cam.project, rays, P, cfg, out, timings))
            meta["map_frame"] = "world, mm" if cfg.poses != "estimate" else \
                f"camera of frame {path_meta.get('origin_frame')}, mm (the estimated path's frame)"
            meta["map_points"] = int(len(P))
        meta["map_frames"] = used
        metrics["map_frames"] = len(used)
    elif cfg.map == "mosaic":
        meta.update(_mosaic_map(ds, frames, out, cfg))
    metrics["left_out"] = {f"{k:06d}": v for k, v in sorted(left_out.items())}
    metrics["path"] = {k: v for k, v in path_meta.items() if k not in ("frame_scales",)}
    meta["timings"] = {**timings, "total_s": time.perf_counter() - t0,
                       "sfs_s_per_frame": timings["sfs_s"] / max(len(depths), 1),
                       "sfm_s_per_frame": timings["sfm_s"] / max(len(frames), 1)}
    nothing = not depths or (cfg.map == "fusion" and not meta.get("map_frames"))
    if nothing:
        metrics["error"] = ("no frame gave depth" if not depths else
                            "no frame has both depth and a pose: no map") + _why(left_out)
    _write_json(out / "run.json", meta)
    _write_json(out / "metrics.json", metrics)
    if nothing:
        raise ReconstructionError(f"{ds.root}: {metrics['error']}; see {out / 'metrics.json'}")
    return RunResult(out=out, frames=frames, depth_frames=sorted(depths), poses=poses, left_out=left_out,
                     meta=meta, metrics=metrics)


def _mesh(depths: dict, poses: dict, used: list[int], project, rays: np.ndarray, P: np.ndarray, cfg: RunConfig,
          out: Path, timings: dict) -> dict:
    """``OUT/mesh.ply``: the used frames' depth fused into a truncated signed distance field around the fused
    points ``P`` and meshed (:mod:`recon.mesh`; no file when no triangle is left); returns run.json's entries
    and adds ``mesh_s`` to ``timings``."""
    from recon.mesh import tsdf_fuse, tsdf_mesh
    from simgi.dataset import format as fmt
    from simgi.io import atomic_write_bytes

    t1 = time.perf_counter()
    grid = tsdf_fuse([depths[i] for i in used], [poses[i] for i in used], project, rays, P, cfg.voxel_mm,
                     cfg.mesh_trunc_mm, cfg.max_depth_mm)
    k = min(cfg.mesh_min_frames, len(used))
    V, F = tsdf_mesh(*grid, min_weight=k)
    info = {"mesh_vertices": int(len(V)), "mesh_faces": int(len(F)), "mesh_min_frames": k}
    if len(F):
        atomic_write_bytes(out / "mesh.ply", fmt.ply_bytes(V, F))
    else:
        info["mesh_note"] = f"no surface seen by {k} frames: no mesh.ply"
    timings["mesh_s"] = time.perf_counter() - t1
    return info


def _write_depth(folder: Path, i: int, z: np.ndarray) -> np.ndarray:
    """Frame ``i``'s depth as ``folder/NNNNNN.png`` (dataset encoding; non-finite, non-positive and
    unencodable values become 0, no surface); returns the written map as float32."""
    from simgi.dataset import format as fmt
    from simgi.io import atomic_write_bytes

    z = np.where(np.isfinite(z) & (z > 0) & (z < fmt.DEPTH_MAX_MM), z, 0.0)
    atomic_write_bytes(folder / f"{i:06d}.png", fmt.png_bytes(fmt.encode_depth(z)))
    return z.astype(np.float32)


def _anchor_depths(depths: dict, points: dict, out: Path, per_frame: dict) -> dict:
    """Each frame's metric depth corrected by its triangulated points (:func:`recon.sfs.anchors.anchored_depth`).

    ``depths`` is updated in place and ``OUT/depth/`` rewritten; every uncorrected map goes to
    ``OUT/depth_sfs/`` (what another run of the same frames may reuse as ``depth_dir``). Returns run.json's
    ``anchors`` entry.
    """
    from recon.sfs.anchors import AnchorOptions, anchored_depth, run_smoothness, smoothness_scores

    opts = AnchorOptions()
    (out / "depth_sfs").mkdir(exist_ok=True)
    for i in sorted(depths):
        _write_depth(out / "depth_sfs", i, depths[i])
    todo = [i for i in sorted(depths) if i in points]
    if opts.smoothness is None:  # one smoothness for the whole run, cross-validated on every 5th of its frames
        lam = run_smoothness([smoothness_scores(depths[i], *points[i], opts) for i in todo[::5]], opts)
        opts = dataclasses.replace(opts, smoothness=lam)
    applied = 0
    for i in todo:
        z, info = anchored_depth(depths[i], *points[i], opts)
        per_frame.setdefault(f"{i:06d}", {})["anchors"] = info
        if not info["applied"]:
            continue
        depths[i] = _write_depth(out / "depth", i, z)
        applied += 1
    return {"frames": applied, "options": dataclasses.asdict(opts), "uncorrected": "depth_sfs/"}


def _why(left_out: dict[int, str]) -> str:
    if not left_out:
        return ""
    reasons: dict[str, int] = {}
    for v in left_out.values():
        key = v.split(" (")[0]
        reasons[key] = reasons.get(key, 0) + 1
    return " (" + "; ".join(f"{n} x {k}" for k, n in sorted(reasons.items(), key=lambda kv: -kv[1])) + ")"


def _oracles(cfg: RunConfig) -> list[str]:
    o = []
    if cfg.poses == "gt":
        o.append("true poses")
    if cfg.sfs == "gt":
        o.append("true depth")
    return o


def _config_dict(cfg: RunConfig) -> dict:
    d = dataclasses.asdict(cfg)
    d["frames"] = None if cfg.frames is None else list(cfg.frames)
    return d


def _progress(items, quiet: bool, desc: str):
    from tqdm import tqdm

    return tqdm(items, disable=quiet, desc=desc, leave=False)


def _write_json(path: Path, obj: dict) -> None:
    from simgi.io import atomic_write_text, json_text

    atomic_write_text(path, json_text(obj))


def _mosaic_map(ds, frames: list[int], out: Path, cfg: RunConfig) -> dict:
    """The paper's map: stitch, Tsai-Shah on the mosaic, height map -> points and grid mesh."""
    from recon.mapping import grid_mesh, height_map_points, mosaic_to_plane, to_frame
    from recon.sfs.illuminant import estimate_illuminant
    from recon.sfs.tsai_shah import tsai_shah
    from recon.stitch import StitchParams, prepare_frames, stitch
    from simgi.dataset import format as fmt
    from simgi.io import atomic_write_bytes

    cam = ds.camera
    top = 2 ** cam.bit_depth - 1
    raw = [np.clip(np.rint(ds.frame(i).rgb_codes[..., ::-1].astype(np.float64) * 255 / top), 0, 255
                   ).astype(np.uint8) for i in frames]
    imgs, masks, K_new = prepare_frames(raw, cam.K_array, cam.dist_array, 0.5, "undistort", cam.gamma)
    res = stitch(imgs, K_new, StitchParams(), masks, rng=0, progress=not cfg.quiet)
    if res.mosaic is None or not res.registered or not res.plane_poses:
        raise ReconstructionError(f"{ds.root}: the frames could not be stitched into a mosaic "
                                  f"({len(res.registered)} registered); try map fusion")
    ok, buf = cv2.imencode(".png", res.mosaic)
    atomic_write_bytes(out / "mosaic.png", buf.tobytes())
    ref = int(res.metrics.get("reference_frame", res.registered[0]))
    if ref not in res.plane_poses:
        ref = next(iter(res.plane_poses))
    T_cp = res.plane_poses[ref]
    A = mosaic_to_plane(res.homographies[ref], T_cp, K_new)
    mosaic = res.mosaic.astype(np.float64) / 255.0
    E = mosaic[..., 2 - CHANNELS[cfg.channel]] ** cam.gamma  # BGR mosaic, gamma-encoded
    m = (res.mosaic_mask > 0) & (E > 0)
    il = estimate_illuminant(E, m)
    Z = tsai_shah(E, il.slant, il.tilt, albedo=max(il.albedo, float(np.percentile(E[m], 99))), mask=m,
                  iterations=cfg.iterations)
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
