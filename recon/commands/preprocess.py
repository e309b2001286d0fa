"""``recon preprocess DATASET -o OUT``: the preprocessing chain over a dataset, scored where it has truth.

Writes
  OUT/frames/NNNNNN.png    processed frames, 8-bit RGB PNG, gamma-encoded like the input, undistorted
  OUT/specular/NNNNNN.png  detected specular mask, 0/255, INPUT (distorted) geometry
  OUT/vignetting.png       the vignetting field used, 16-bit, V = value / 65535, input geometry (all 65535
                           when the correction is off)
  OUT/valid.png            0/255: pixels of OUT/frames that see the lens' image (black corners of a full-view
                           undistortion are 0)
  OUT/camera.json          the camera of OUT/frames: K_new, dist = 0, no vignetting if it was corrected,
                           8-bit encoding, the input's response (gamma)
  OUT/metrics.json         every module's score against the dataset's ground truth (specular P/R/F1 of both
                           detectors, vignetting RMS), timings, the resolved parameters

The order of the chain is documented in :mod:`recon.preprocess`. The vignetting field is estimated once per
sequence from ``--vignetting-frames`` evenly spaced frames (radial gradient symmetry, pooled), or from a
flat-field image (``--flat-field``: a folder of ``simgi calib --flat`` or one PNG).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import cv2
import numpy as np

from recon import preprocess as pp
from recon import specular as spec
from recon import vignetting as vig
from simgi.commands._common import nonnegative_float, path_arg, positive_int, unit_interval
from simgi.errors import UserError
from simgi.io import atomic_write_bytes, atomic_write_text, json_text

NAME = "preprocess"
HELP = "undistort, remove specular highlights, correct vignetting and sharpen a dataset's frames"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", metavar="DATASET", help="dataset folder (format v1)")
    p.add_argument("-o", "--output", type=path_arg, required=True, help="output folder")
    p.add_argument("--no-undistort", action="store_true", help="keep the distorted geometry")
    p.add_argument("--no-specular", action="store_true", help="no specular detection / inpainting")
    p.add_argument("--no-vignetting", action="store_true", help="no vignetting correction")
    p.add_argument("--no-unsharp", action="store_true", help="no unsharp masking")
    p.add_argument("--alpha", type=unit_interval, default=1.0,
                   help="undistortion view: 1 = full (default), 0 = cropped")
    p.add_argument("--detector", choices=spec.DETECTORS, default="ratio",
                   help="specular detector (default ratio: Shen & Zheng 2013; turan = the seed paper's)")
    p.add_argument("--inpaint", choices=("telea", "ns"), default="telea", help="inpainting method")
    p.add_argument("--unsharp-sigma", type=nonnegative_float, default=None,
                   help="unsharp-mask blur sigma, px (default 1.5)")
    p.add_argument("--unsharp-amount", type=nonnegative_float, default=None, help="unsharp-mask amount (default 0.6)")
    p.add_argument("--vignetting-frames", type=positive_int, default=8,
                   help="frames pooled for the radial-gradient-symmetry estimate (default 8)")
    p.add_argument("--flat-field", default=None,
                   help="flat-field image or simgi calib --flat folder: estimate V from it instead")
    p.add_argument("--frames", type=positive_int, default=None, help="process only the first N frames")
    p.add_argument("--no-verify", action="store_true", help="skip the dataset's checksum verification")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def _params(args) -> pp.PreprocessParams:
    u = pp.PreprocessParams().unsharp_params
    if args.unsharp_sigma is not None:
        u = dataclasses.replace(u, sigma_px=args.unsharp_sigma)
    if args.unsharp_amount is not None:
        u = dataclasses.replace(u, amount=args.unsharp_amount)
    return pp.PreprocessParams(undistort=not args.no_undistort, specular=not args.no_specular,
                               vignetting=not args.no_vignetting, unsharp=not args.no_unsharp, alpha=args.alpha,
                               detector=args.detector, inpaint_method=args.inpaint, unsharp_params=u,
                               channel_order="rgb")


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise UserError("could not encode a PNG")
    return buf.tobytes()


def _read_flat(spec_path: str, gamma: float, shape: tuple[int, int]) -> np.ndarray:
    """A linear flat-field image (h, w) from a PNG or from the first image of a simgi calib --flat folder."""
    p = Path(spec_path)
    if p.is_dir():
        for d in (p, p.parent):
            if (d / "board.json").is_file() and not (d / "flat.json").is_file():
                raise UserError(f"--flat-field {p}: this is a chessboard calibration set ({d / 'board.json'}), not "
                                "a flat field; render one with `simgi calib --camera NAME --flat -o DIR` (or pass "
                                "images of a uniformly lit white target)")
        imgs = sorted((p / "images").glob("*.png")) if (p / "images").is_dir() else sorted(p.glob("*.png"))
        if not imgs:
            raise UserError(f"--flat-field {p}: no PNG images in it (expected simgi calib --flat output)")
        stack = [_read_flat(str(q), gamma, shape) for q in imgs]
        return np.mean(stack, 0)
    im = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if im is None:
        raise UserError(f"--flat-field {p}: not a readable image")
    if im.shape[:2] != shape:
        raise UserError(f"--flat-field {p}: size {im.shape[1]}x{im.shape[0]}, expected the dataset's "
                        f"{shape[1]}x{shape[0]}")
    top = 65535.0 if im.dtype == np.uint16 else 255.0
    y = im.astype(np.float64) / top
    if y.ndim == 3:
        y = y[..., :3].mean(-1)
    y = y ** gamma
    structure = vig.flat_field_structure(y)
    if not structure <= vig.FLAT_FIELD_STRUCTURE_MAX:
        raise UserError(f"--flat-field {p}: not a flat field: the image has fine structure (relative RMS "
                        f"{structure:.2f} about its smooth part, a flat field stays under "
                        f"{vig.FLAT_FIELD_STRUCTURE_MAX}); a chessboard or a scene would make the vignetting "
                        "estimate worse. Use images of a uniformly lit white target (`simgi calib --flat`)")
    return y


def _out_camera(cam, K_new: np.ndarray, params: pp.PreprocessParams) -> dict:
    c = dataclasses.replace(cam, K=tuple(tuple(float(v) for v in r) for r in K_new),
                            dist=(0.0, 0.0, 0.0, 0.0, 0.0) if params.undistort else cam.dist,
                            vignetting=(0.0, 0.0, 0.0) if params.vignetting else cam.vignetting, bit_depth=8)
    d = c.to_json_dict()
    d["rgb_encoding"] = {"png_dtype": "uint8", "shift": 0, "formula": "y = png / 255 (gamma-encoded)"}
    d["preprocessed"] = {"undistorted": params.undistort, "vignetting_corrected": params.vignetting,
                         "specular_inpainted": params.specular, "unsharp": params.unsharp,
                         "note": "K is the undistorted camera (dist 0) when undistorted; the response (gamma) is "
                                 "the input's"}
    return d


def run(args: argparse.Namespace) -> int:
    from simgi.io import output_lock

    with output_lock(args.output, "output"):  # a second writer into the same folder fails before any work
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    import simgi.dataset as sds

    params = _params(args)
    ds = sds.open(args.dataset, verify_checksums=not args.no_verify)
    cam = ds.camera
    K, dist, gamma = cam.K_array, cam.dist_array, float(cam.gamma)
    n = len(ds) if args.frames is None else max(0, min(int(args.frames), len(ds)))
    if n == 0:
        raise UserError(f"{args.dataset}: no frames to process")
    if args.vignetting_frames < 1:
        raise UserError(f"--vignetting-frames {args.vignetting_frames}: expected at least 1")
    out = Path(args.output)
    shape = (cam.height, cam.width)
    metrics: dict = {"dataset": str(Path(args.dataset).resolve()), "frames": n, "camera": cam.name,
                     "params": pp.params_dict(params), "steps_order": ["specular_detect", "linearise",
                     "specular_inpaint", "vignetting", "undistort", "encode", "unsharp"]}

    # ---- vignetting field (frames are read one at a time: a Frame caches its decoded images) ------------------
    has_gt_spec = "specular" in ds.frame_kinds
    masks: dict[int, np.ndarray] = {}
    det_time: dict[int, float] = {}
    field = np.ones(shape)
    try:
        gt_field = np.asarray(ds.vignetting, np.float64)
    except (UserError, ValueError):
        gt_field = None
    vmet: dict = {"enabled": params.vignetting}
    if params.vignetting:
        # the RGS estimate is always made (and scored), the flat field too when given: side by side
        t0 = time.perf_counter()
        pick = [int(i) for i in np.unique(np.linspace(0, n - 1, min(args.vignetting_frames, n)).round())]
        imgs = [ds[i].image for i in pick]
        if params.specular:
            for i, im in zip(pick, imgs, strict=True):
                t1 = time.perf_counter()
                masks[i] = pp.detect(im, params)
                det_time[i] = time.perf_counter() - t1
        ms = [masks.get(i, np.zeros(shape, bool)) for i in pick]
        est = pp.estimate_vignetting(imgs, K, gamma, ms, params)
        del imgs
        ests = {"rgs": est}
        vmet["rgs"] = {"objective": params.rgs.objective, "frames_used": [ds[i].index for i in pick],
                       "coeffs": list(est.coeffs), "time_s": time.perf_counter() - t0}
        if args.flat_field:
            t0 = time.perf_counter()
            flat = _read_flat(args.flat_field, gamma, shape)
            ests["flat_field"] = vig.estimate_flat_field(flat, center=cam.principal_point)
            vmet["flat_field"] = {"source": str(args.flat_field), "time_s": time.perf_counter() - t0}
        vmet["method"] = "flat_field" if args.flat_field else "rgs"
        field = ests[vmet["method"]].field
        if gt_field is not None:
            for k, e in ests.items():
                vmet[k]["rel_rms"] = vig.relative_rms(e.field, gt_field)
            vmet["rel_rms"] = vmet[vmet["method"]]["rel_rms"]
            vmet["rel_rms_no_correction"] = vig.relative_rms(np.ones(shape), gt_field)
    metrics["vignetting"] = vmet
    atomic_write_bytes(out / "vignetting.png", _png(pp.field_to_uint16(field)))

    # ---- the chain -------------------------------------------------------------------------------------------
    und = pp.make_undistorter(K, dist, (cam.width, cam.height), params.alpha) if params.undistort else None
    K_out = und.K_new if und is not None else K
    if und is not None:
        from recon.undistort import valid_mask

        valid = valid_mask(K, dist, K_out, (cam.width, cam.height))
    else:
        valid = np.ones(shape, bool)
    atomic_write_bytes(out / "valid.png", _png(pp.mask_to_uint8(valid)))
    totals: dict[str, float] = {}
    counts = {d: [0, 0, 0] for d in spec.DETECTORS}
    per_frame = []
    for k in tqdm(range(n), desc="preprocess", disable=args.quiet):
        fr = ds[k]
        image = fr.image
        t0 = time.perf_counter()
        mask = masks.pop(k, None)
        if params.specular and mask is None:
            mask = pp.detect(image, params)
        t_det = det_time.pop(k, time.perf_counter() - t0)
        res = pp.preprocess_frame(image, K, dist, gamma, params, field=field, undistorter=und, mask=mask)
        res.timings_s["specular_detect"] = t_det
        for step, sec in res.timings_s.items():
            totals[step] = totals.get(step, 0.0) + sec
        atomic_write_bytes(out / "frames" / f"{fr.index:06d}.png", _png(pp.to_uint8(res.frame)[..., ::-1]))
        atomic_write_bytes(out / "specular" / f"{fr.index:06d}.png", _png(pp.mask_to_uint8(res.specular_mask)))
        if params.specular and has_gt_spec:
            gt = fr.specular
            row = {"frame": fr.index, "gt_fraction": float(gt.mean())}
            for d in spec.DETECTORS:
                m = res.specular_mask if d == params.detector else pp.detect(
                    image, dataclasses.replace(params, detector=d))
                s = spec.mask_scores(m, gt)
                counts[d] = [counts[d][0] + s["tp"], counts[d][1] + s["fp"], counts[d][2] + s["fn"]]
                row[d] = {key: s[key] for key in ("precision", "recall", "f1")}
            per_frame.append(row)
    if params.specular and has_gt_spec:
        metrics["specular"] = {"detector": params.detector,
                               "aggregate": {d: spec.scores_from_counts(*counts[d]) for d in spec.DETECTORS},
                               "per_frame": per_frame}
    metrics["timing_s_per_frame"] = {step: sec / n for step, sec in totals.items()}
    metrics["frame_interval_s"] = cam.frame_interval_s if cam.fps > 0 else None
    atomic_write_text(out / "camera.json", json.dumps(_out_camera(cam, K_out, params), indent=2))
    atomic_write_text(out / "metrics.json", json_text(metrics, indent=2))
    if not args.quiet:
        print(f"wrote {n} frames to {out}")
        if "specular" in metrics:
            a = metrics["specular"]["aggregate"]
            print("specular F1: " + ", ".join(f"{d} {a[d]['f1']:.3f}" for d in spec.DETECTORS))
        if "rel_rms" in vmet:
            side = ", ".join(f"{k} {vmet[k]['rel_rms']:.4f}" for k in ("rgs", "flat_field") if k in vmet)
            print(f"vignetting rel. RMS: {side} (used: {vmet['method']}; uncorrected "
                  f"{vmet['rel_rms_no_correction']:.4f})")
    return 0
