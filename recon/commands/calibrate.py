"""``recon calibrate IMAGES... --pattern COLSxROWS --square MM -o camera.json``: chessboard calibration.

IMAGES are files, folders (their image files; a folder with an ``images/`` subfolder, as ``simgi calib``
writes, is searched there) or glob patterns. When the images' folder or the folder above it holds
``board.json`` (``pattern``, ``square_mm``; ``simgi calib -o cal`` writes ``cal/board.json`` beside
``cal/images/``), ``--pattern`` and ``--square`` default to it.

The output is the dataset-format camera.json (:meth:`simgi.camera.CameraModel.to_json_dict`) with the
calibrated ``K`` and ``dist``; what a chessboard cannot tell is left NEUTRAL and says so: no vignetting
(coefficients 0, V = 1), linear response (gain 1, gamma 1, exposure 1), noise disabled, one light at the
optical centre (intensity 1, isotropic), ``fps`` and ``pixel_size_um`` 0 unless given, ``bit_depth`` from
the images (8 or 16). A ``calibration`` block records the reprojection errors, the views used and failed,
the pattern and the square size.
"""

from __future__ import annotations

import argparse
import glob
import json
from pathlib import Path

import cv2
import numpy as np

from recon.calibrate import METHODS, calibrate, parse_pattern
from simgi.camera import CameraModel, Lights
from simgi.commands._common import path_arg
from simgi.errors import UserError
from simgi.io import atomic_write_text

NAME = "calibrate"
HELP = "calibrate a camera from chessboard images and write camera.json"

#: Warn when the standard deviation of fx exceeds this fraction of fx.
POORLY_CONSTRAINED_FRAC = 0.02

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("images", nargs="+", metavar="IMAGES", help="image files, folders or glob patterns")
    p.add_argument("--pattern", help="inner corners COLSxROWS, e.g. 9x6 (default: board.json beside the images or "
                                     "one folder up, as simgi calib writes it)")
    p.add_argument("--square", type=float, help="square side in mm (default: board.json beside the images or one "
                                                "folder up)")
    p.add_argument("-o", "--output", type=path_arg, required=True, help="camera.json to write")
    p.add_argument("--method", choices=METHODS, default="auto",
                   help="corner detector: sb (findChessboardCornersSB), classic (findChessboardCorners + "
                        "cornerSubPix), auto = sb then classic (default)")
    p.add_argument("--dist-model", choices=("full", "radial2"), default="full",
                   help="full = k1 k2 p1 p2 k3 (default); radial2 = k1 k2 only (MATLAB's default model)")
    p.add_argument("--name", default="calibrated", help="camera name written to camera.json")
    p.add_argument("--fps", type=float, default=0.0, help="frame rate to record (0 = unknown)")
    p.add_argument("--pixel-size-um", type=float, default=0.0, help="pixel pitch to record (0 = unknown)")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing but errors")


def board_near(folder: Path) -> Path | None:
    """``board.json`` in ``folder`` or one folder up (``simgi calib -o DIR`` writes DIR/board.json beside
    DIR/images/), or None."""
    for d in (folder, folder.parent):
        if (d / "board.json").is_file():
            return d / "board.json"
    return None


def collect_images(specs: list[str]) -> tuple[list[Path], Path | None]:
    """Image paths from files, folders and globs (sorted per spec), and a board.json found beside them (in
    their folder or one folder up: :func:`board_near`)."""
    paths: list[Path] = []
    board = None
    for s in specs:
        p = Path(s)
        if p.is_dir():
            if not any(q.suffix.lower() in IMAGE_SUFFIXES for q in p.iterdir()) and (p / "images").is_dir():
                board = board or (p / "board.json" if (p / "board.json").is_file() else None)
                p = p / "images"
            board = board or board_near(p)
            paths += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
        elif any(ch in s for ch in "*?["):
            found = sorted(Path(q) for q in glob.glob(s) if Path(q).suffix.lower() in IMAGE_SUFFIXES)
            board = board or (board_near(found[0].parent) if found else None)
            paths += found
        elif p.is_file():
            board = board or board_near(p.parent)
            paths.append(p)
        else:
            raise UserError(f"{s}: no such image file or folder")
    if not paths:
        raise UserError(f"no images found in {' '.join(specs)} (expected files with suffix "
                        f"{', '.join(IMAGE_SUFFIXES)}, folders of them, or glob patterns)")
    return paths, board


def _board_defaults(board: Path | None) -> dict:
    if board is None:
        return {}
    try:
        return json.loads(board.read_text())
    except json.JSONDecodeError as e:
        raise UserError(f"{board}: not valid JSON ({e})") from None


def run(args: argparse.Namespace) -> int:
    paths, board = collect_images(args.images)
    bd = _board_defaults(board)
    pattern_text = args.pattern or bd.get("pattern")
    if pattern_text is None:
        raise UserError("--pattern COLSxROWS is required (no board.json beside the images or one folder up)")
    if isinstance(pattern_text, list | tuple):
        pattern_text = "x".join(str(int(v)) for v in pattern_text)
    pattern = parse_pattern(pattern_text)
    square = args.square if args.square is not None else bd.get("square_mm")
    if square is None:
        raise UserError("--square MM is required (no board.json beside the images or one folder up)")
    images = []
    for p in paths:
        im = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if im is None:
            raise UserError(f"{p}: not a readable image")
        images.append(im)
    flags = cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3 if args.dist_model == "radial2" else 0
    r = calibrate(images, pattern, float(square), names=[p.name for p in paths], method=args.method, flags=flags)
    w, h = r.image_size
    bit_depth = 16 if images[0].dtype == np.uint16 else 8
    cam = CameraModel(name=args.name, width=w, height=h, fps=args.fps, pixel_size_um=args.pixel_size_um,
                      K=tuple(tuple(float(c) for c in row) for row in r.K), dist=tuple(float(c) for c in r.dist),
                      vignetting=(0.0, 0.0, 0.0), gain=1.0, gamma=1.0, exposure=1.0, noise=False,
                      full_well_e=1e9, read_noise_e=0.0, bit_depth=bit_depth,
                      lights=Lights(((0.0, 0.0, 0.0),), 1.0, 0.0))
    d = cam.to_json_dict()
    d["calibration"] = {
        "rms_px": r.rms_px, "mean_error_px": r.mean_error_px,
        "per_view_rms_px": dict(zip(r.used, (float(e) for e in r.per_view_rms_px), strict=True)),
        "intrinsics_std_px": {k: float(v) for k, v in zip(("fx", "fy", "cx", "cy"), r.intrinsics_std, strict=True)},
        "dist_std": [float(v) for v in r.dist_std],
        "used": list(r.used), "failed": list(r.failed), "pattern": f"{pattern[0]}x{pattern[1]}",
        "square_mm": float(square), "method": args.method, "dist_model": args.dist_model,
        "neutral": "vignetting, response, noise and lights are not calibrated: neutral placeholder values",
    }
    atomic_write_text(args.output, json.dumps(d, indent=2))
    if not args.quiet:
        print(f"{len(r.used)} of {len(paths)} views used; RMS reprojection {r.rms_px:.3f} px, "
              f"mean {r.mean_error_px:.3f} px")
        print(f"fx {r.K[0, 0]:.2f} fy {r.K[1, 1]:.2f} cx {r.K[0, 2]:.2f} cy {r.K[1, 2]:.2f} "
              f"dist {np.array2string(r.dist, precision=4)}")
        sd = r.intrinsics_std
        print(f"std fx {sd[0]:.2f} fy {sd[1]:.2f} cx {sd[2]:.2f} cy {sd[3]:.2f} px")
        if r.failed:
            print(f"board not found in: {', '.join(r.failed)}")
        if sd[0] > POORLY_CONSTRAINED_FRAC * r.K[0, 0]:
            print(f"warning: the focal length is poorly constrained by these views (std {100 * sd[0] / r.K[0, 0]:.1f} "
                  "% of fx): add views with the board tilted and near the image corners, or try --dist-model "
                  "radial2")
        print(f"wrote {args.output}")
    return 0
