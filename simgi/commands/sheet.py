"""``simgi sheet DIR -o sheet.png``: contact sheet of a few frames (rgb, depth, normals, specular mask)."""

from __future__ import annotations

import argparse

from simgi.commands._common import path_arg
from simgi.dataset.sheet import write_sheet

NAME = "sheet"
HELP = "write a contact sheet of a dataset: a few frames, each as rgb, depth, normals and specular mask"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="dataset folder")
    p.add_argument("-o", "--out", type=path_arg, required=True, metavar="PNG", help="output image")
    p.add_argument("--frames", type=int, default=4, metavar="K", help="number of frames shown (default 4)")
    p.add_argument("--min-tile", type=int, default=240, metavar="PX", help="upscale tiles to at least PX wide")


def run(args: argparse.Namespace) -> int:
    out = write_sheet(args.dir, args.out, count=args.frames, min_tile=args.min_tile)
    print(f"wrote {out}")
    return 0
