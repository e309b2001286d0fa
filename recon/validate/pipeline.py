"""One reconstruction of a group of frames, scored against ground truth (the unit of every experiment).

Two map routes, as in DESIGN.md and ``recon run``:

- ``mosaic`` (the seed paper's pipeline): ``recon run --sfs tsai-shah --map mosaic`` on the frames, called as
  a function (:func:`recon.commands.run.run`), so the validation measures exactly what the command gives:
  undistortion, the stitcher (Algorithm 2), Tsai-Shah SfS on the mosaic, height map -> points. The map is up
  to scale and is scored after a similarity ICP to the true mesh (``icp-similarity``). Its per-frame depth
  is Tsai-Shah on each frame, scored after one scale per frame (``scale-per-frame``). The preprocessing
  switches below do not apply to it (``recon run`` has none for this route).
- ``fusion``: per-frame depth (near-light metric SfS, or Tsai-Shah) after the paper's preprocessing chain
  (:func:`recon.preprocess.preprocess_frame`: reflection suppression, vignetting correction, unsharp
  masking, each switchable; no undistortion, since the per-pixel rays of the calibrated camera already
  undo the lens), back-projected with the true poses and voxel-merged (:mod:`recon.fusion`); scored with
  a rigid ICP to the true mesh (``icp-rigid``; the near-light depth is metric). Tsai-Shah depth is not
  metric and not fused (each frame has its own unknown scale); for it only the per-frame depth is scored.

Everything is written in the folder layout of ``recon run`` (``depth/``, ``map.ply``, ``run.json``) and
scored by :func:`recon.evaluate.evaluate_run`, the code path of ``recon evaluate``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgi.errors import UserError

SFS_METHODS = ("near-light", "tsai-shah")
ROUTES = ("fusion", "mosaic", "depth")
CHANNELS = {"R": 0, "G": 1, "B": 2}


@dataclass(frozen=True)
class PipelineConfig:
    """What one reconstruction runs."""

    sfs: str = "near-light"
    """Depth method: ``near-light`` (metric) or ``tsai-shah`` (the paper's, up to scale)."""
    route: str = "fusion"
    """``fusion`` (per-frame depth + true poses), ``mosaic`` (the paper's stitch -> SfS -> height map, through
    ``recon run``) or ``depth`` (per-frame depth only, no map)."""
    specular: bool = True
    """Reflection suppression (specular detection + inpainting; detected pixels left out of SfS)."""
    detector: str = "turan"
    """Specular detector of the suppression step: the seed paper's (``turan``), since this reproduces its
    pipeline. ``ratio`` (recon preprocess's default, the better detector by F1) masks ~15 % of an open-patch
    frame at the gate's exposure and the inpainted shading then costs near-light SfS ~2 points of depth error."""
    vignetting: bool = True
    """Vignetting correction with the camera's calibrated field (camera.json / vignetting.png)."""
    unsharp: bool = True
    """Unsharp masking."""
    channel: str = "R"
    """Colour channel used by SfS (mucosa reflects red most)."""
    max_side: int = 64
    """Near-light SfS solves at most at this resolution (px), then upsamples."""
    iterations: int = 300
    """Tsai-Shah iterations."""
    ts_max_side: int = 256
    """Per-frame Tsai-Shah solves at most at this resolution (px), then upsamples (``recon run --ts-max-side``)."""
    voxel_mm: float = 0.5
    """Fusion voxel edge (mm)."""
    stride: int = 2
    """Fusion: every k-th pixel of each depth map."""
    max_depth_mm: float = 60.0
    """Fusion: depth beyond this is ignored (mm)."""

    def label(self) -> str:
        """Short name, e.g. ``near-light/fusion`` or ``near-light/fusion -vignetting``."""
        off = [n for n in ("specular", "vignetting", "unsharp") if not getattr(self, n)]
        return f"{self.sfs}/{self.route}" + "".join(f" -{n}" for n in off)


def check_config(cfg: PipelineConfig) -> None:
    """Raise UserError for an impossible combination."""
    if cfg.sfs not in SFS_METHODS:
        raise UserError(f"SfS method '{cfg.sfs}': expected one of {', '.join(SFS_METHODS)}")
    if cfg.route not in ROUTES:
        raise UserError(f"map route '{cfg.route}': expected one of {', '.join(ROUTES)}")
    if cfg.route == "mosaic" and cfg.sfs != "tsai-shah":
        raise UserError("the mosaic route runs Tsai-Shah SfS (near-light SfS needs each frame's rays and lights)")
    if cfg.route == "fusion" and cfg.sfs != "near-light":
        raise UserError("the fusion route needs metric depth: use sfs near-light (Tsai-Shah: route depth)")


def frame_radiance(codes: np.ndarray, camera, field: np.ndarray, cfg: PipelineConfig, ch: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Preprocess one delivered frame and return the linear radiance of one channel and the SfS mask.

    Parameters
    ----------
    codes : (h, w, 3) uint16 sensor codes in [0, 2^bit_depth - 1] (``Frame.rgb_codes``), RGB.
    camera : simgi.camera.CameraModel (bit depth, response gain/gamma/exposure, K, dist).
    field : (h, w) float in (0, 1], the calibrated vignetting field.
    cfg : PipelineConfig (switches). ch : channel index.

    Returns
    -------
    radiance : (h, w) float64, render units (``y^gamma / gain / exposure``, vignetting divided out when on);
    mask : (h, w) bool, pixels SfS may use (signal, and not detected as specular when suppression is on).
    """
    from recon.preprocess import PreprocessParams, preprocess_frame
    from recon.specular import dilate_mask

    top = 2 ** camera.bit_depth - 1
    y = np.asarray(codes, np.float64) / top
    K = np.asarray(camera.K_array, np.float64)
    params = PreprocessParams(undistort=False, specular=cfg.specular, detector=cfg.detector,
                              vignetting=cfg.vignetting, unsharp=cfg.unsharp, channel_order="rgb")
    res = preprocess_frame(y.astype(np.float32), K, np.asarray(camera.dist_array, np.float64), camera.gamma,
                           params, field=field)
    L = res.frame[..., ch].astype(np.float64) ** camera.gamma / camera.gain / camera.exposure
    mask = y[..., ch] > 0
    if cfg.specular:
        mask &= ~dilate_mask(res.specular_mask, params.inpaint_dilate_px)
    return L, mask


def _run_mosaic(ds_dir: Path, frames: list[int], cfg: PipelineConfig, out: Path, quiet: bool) -> None:
    from recon.commands import run as run_cmd

    # parse with the command's own parser, so its defaults (and options added later) apply as on the CLI
    parser = argparse.ArgumentParser(prog="recon run")
    run_cmd.add_arguments(parser)
    ns = parser.parse_args([str(ds_dir), "-o", str(out), "--sfs", "tsai-shah", "--map", "mosaic",
                            "--frames", f"{frames[0]}:{frames[-1] + 1}", "--channel", cfg.channel,
                            "--iterations", str(cfg.iterations), "--ts-max-side", str(cfg.ts_max_side), "-q"])
    import cv2

    cv2.setRNGSeed(0)  # OpenCV's global RNG is not seeded by the stitcher (see recon.validate.stress.stitch_share)
    run_cmd.run(ns)


def _run_per_frame(ds_dir: Path, frames: list[int], cfg: PipelineConfig, out: Path, quiet: bool) -> None:
    from tqdm import tqdm

    import simgi.dataset
    from recon.commands.run import tsai_shah_depth
    from recon.fusion import VoxelMap, backproject
    from recon.sfs.near_light import DEFAULT_SMOOTHNESS, near_light_sfs
    from simgi.dataset import format as fmt
    from simgi.io import atomic_write_bytes, atomic_write_text

    ds = simgi.dataset.open(ds_dir, verify_checksums=False)
    cam = ds.camera
    ch = CHANNELS[cfg.channel]
    albedo = float(ds.config["material"]["albedo_mean"][ch])
    rays = cam.pixel_rays()
    field = ds.vignetting.astype(np.float64)
    lights = np.asarray(cam.lights.positions_mm, np.float64)
    (out / "depth").mkdir(parents=True, exist_ok=True)
    fused = VoxelMap(cfg.voxel_mm) if cfg.route == "fusion" else None
    t0 = time.perf_counter()
    per_frame: dict[str, dict] = {}
    for i in tqdm(frames, disable=quiet, desc=cfg.label(), leave=False):
        fr = ds[i]
        L, mask = frame_radiance(fr.rgb_codes, cam, field, cfg, ch)
        info: dict = {"masked_px": int((~mask).sum())}
        if cfg.sfs == "near-light":
            z = near_light_sfs(L, rays, lights, cam.lights.intensity, cam.lights.mu, albedo, mask=mask,
                               smoothness=DEFAULT_SMOOTHNESS, max_side=cfg.max_side, robust=True)
        else:
            z, info["illuminant"] = tsai_shah_depth(L, mask, cfg.iterations, cfg.ts_max_side)
        z = np.where(np.isfinite(z) & (z > 0) & (z < fmt.DEPTH_MAX_MM), z, 0.0)
        atomic_write_bytes(out / "depth" / f"{i:06d}.png", fmt.png_bytes(fmt.encode_depth(z)))
        if fused is not None:
            fused.add(backproject(np.where(z <= cfg.max_depth_mm, z, 0.0), rays, fr.pose, cfg.stride))
        per_frame[f"{i:06d}"] = info
    meta = {"dataset": str(ds_dir), "sfs": cfg.sfs, "map": cfg.route if fused is not None else "none",
            "frames": frames, "channel": cfg.channel, "albedo": albedo,
            "depth_alignment": "scale-per-frame" if cfg.sfs == "tsai-shah" else "none",
            "params": dataclasses.asdict(cfg), "per_frame": per_frame, "map_up_to_scale": False,
            "map_init": None, "producer": "recon.validate.pipeline"}
    if fused is not None:
        P, _, _ = fused.points()
        atomic_write_bytes(out / "map.ply", fmt.ply_bytes(P, np.zeros((0, 3), np.int64)))
        meta["map_frame"] = "world, mm"
        meta["map_points"] = int(len(P))
    meta["timings"] = {"total_s": time.perf_counter() - t0}
    atomic_write_text(out / "run.json", json.dumps(meta, indent=1, default=float))


def reconstruct_and_score(ds_dir: str | Path, frames: list[int], cfg: PipelineConfig, out: str | Path,
                          quiet: bool = True, max_points: int = 20000) -> dict:
    """Reconstruct ``frames`` of a dataset with ``cfg`` into ``out`` and score it.

    Parameters
    ----------
    ds_dir : dataset folder (format v1). frames : list of int, consecutive frame numbers (the group).
    cfg : PipelineConfig. out : output folder (``recon run`` layout). quiet : no progress bars.
    max_points : map points scored (random subset, as ``recon evaluate --max-points``).

    Returns
    -------
    dict: ``label``, ``depth_rms_mm`` / ``depth_rms_pct`` (mean over frames, alignment ``depth_alignment``),
    ``map_rms_mm`` / ``map_rms_pct`` (of ``map_ref_depth_mm``, after ``map_alignment``; NaN without a
    map), ``registered`` / ``of`` (mosaic route), ``seconds``, and ``metrics`` (the full
    :func:`recon.evaluate.evaluate_run` output, per-frame lists removed).
    """
    from recon.evaluate import evaluate_run

    check_config(cfg)
    ds_dir, out = Path(ds_dir), Path(out)
    frames = [int(f) for f in frames]
    if not frames:
        raise UserError("reconstruct_and_score: empty group of frames")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    fail = None
    try:
        if cfg.route == "mosaic":
            _run_mosaic(ds_dir, frames, cfg, out, quiet)
        else:
            _run_per_frame(ds_dir, frames, cfg, out, quiet)
    except UserError as e:  # e.g. the frames could not be stitched: a result, not a crash
        fail = str(e)
    t_rec = time.perf_counter() - t0
    nan = float("nan")
    r: dict = {"label": cfg.label(), "config": dataclasses.asdict(cfg), "frames": [frames[0], frames[-1] + 1],
               "n_frames": len(frames), "depth_rms_mm": nan, "depth_rms_pct": nan, "depth_alignment": None,
               "map_rms_mm": nan, "map_rms_pct": nan, "map_ref_depth_mm": nan, "map_alignment": None,
               "map_points": 0, "registered": None, "of": len(frames), "error": fail}
    if fail is None:
        m = evaluate_run(ds_dir, out, max_points=max_points)
        d = m.get("depth")
        if d:
            r.update(depth_rms_mm=d["mean_rms_mm"], depth_rms_pct=d["mean_rms_pct"], depth_alignment=d["alignment"],
                     depth_frames_rms_pct=[f["rms_pct"] for f in d["frames"]])
        mp = m.get("map")
        if mp:
            r.update(map_rms_mm=mp["rms_mm"], map_rms_pct=mp["rms_pct"], map_ref_depth_mm=mp["ref_depth_mm"],
                     map_alignment=mp["alignment"]["method"], map_scale=mp["alignment"]["scale"],
                     map_points=mp["n_points"], map_accuracy_2mm=mp["accuracy"]["2mm"],
                     map_completeness_2mm=mp["completeness"]["2mm"], map_chamfer_mm=mp["chamfer_mm"],
                     map_T=mp["alignment"]["T"])
        run_meta = json.loads((out / "run.json").read_text())
        if "mosaic" in run_meta:
            r["registered"] = int(run_meta["mosaic"]["registered"])
    r["seconds"] = {"reconstruct": t_rec, "total": time.perf_counter() - t0}
    return r
