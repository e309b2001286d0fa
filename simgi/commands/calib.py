"""``simgi calib``: render calibration images (chessboard or flat field) through a camera preset."""

from __future__ import annotations

import argparse

from simgi.calib import Board, write_calibration
from simgi.camera import preset
from simgi.commands._common import path_arg
from simgi.errors import UserError

NAME = "calib"
HELP = "render chessboard (or --flat flat-field) calibration images through a camera preset"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--camera", required=True, help="camera preset: naneye, potensic or voyager")
    p.add_argument("-o", "--output", type=path_arg, required=True,
                   help="output folder (images/, camera.json, board.json)")
    p.add_argument("--views", type=int, default=20, help="number of views (default 20)")
    p.add_argument("--seed", type=int, default=0, help="seed of the poses and the sensor noise (default 0)")
    p.add_argument("--flat", action="store_true", help="flat-field target (uniform self-lit white plane)")
    p.add_argument("--pattern", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    p.add_argument("--square", type=float, default=1.5, help="square side in mm (default 1.5)")
    p.add_argument("--spp", type=int, default=None, help="samples per pixel (default 64, flat 16)")
    p.add_argument("--variant", default="auto", help="Mitsuba variant (default auto)")
    p.add_argument("--no-noise", action="store_true", help="render without sensor noise")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def _pattern(text: str) -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        cols, rows = (int(t) for t in parts)
    except ValueError:
        cols = rows = 0
    if len(parts) != 2 or cols < 2 or rows < 2:
        raise UserError(f"--pattern '{text}': expected COLSxROWS inner corners, two integers >= 2, e.g. 9x6")
    return cols, rows


def run(args: argparse.Namespace) -> int:
    import dataclasses

    cam = preset(args.camera)
    if args.no_noise:
        cam = dataclasses.replace(cam, noise=False)
    cols, rows = _pattern(args.pattern)
    if not args.square > 0:
        raise UserError(f"--square {args.square}: expected a positive square side in mm")
    if args.spp is not None and args.spp < 1:
        raise UserError(f"--spp {args.spp}: expected a positive integer")
    doc = write_calibration(args.output, cam, n_views=args.views, seed=args.seed, board=Board(cols, rows, args.square),
                            flat=args.flat, spp=args.spp, variant=args.variant, quiet=args.quiet)
    what = "flat-field" if args.flat else f"chessboard {cols}x{rows}, {args.square} mm"
    print(f"wrote {doc['n_views']} {what} views of camera '{cam.name}' to {args.output}")
    return 0
