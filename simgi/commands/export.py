"""``simgi export DIR --to tum|colmap|nerfstudio [-o OUT] [--tum-benchmark]``: write a dataset's poses and camera
for other tools (TUM: millimetres and the dataset's PNGs by default; ``--tum-benchmark`` for metres, depth
factor 5000 and 8-bit RGB)."""

from __future__ import annotations

import argparse

from simgi.commands._common import path_arg
from simgi.dataset.export import FORMATS, export

NAME = "export"
HELP = "export a dataset to TUM RGB-D, COLMAP (text model) or nerfstudio (transforms.json) conventions"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="dataset folder")
    p.add_argument("--to", required=True, choices=FORMATS, help="target convention")
    p.add_argument("-o", "--out", type=path_arg, metavar="OUT",
                   help="export folder (default: DIR_<format> beside DIR)")
    p.add_argument("--tum-benchmark", action="store_true",
                   help="with --to tum: the TUM RGB-D benchmark's own units and encodings, for its tools: "
                        "groundtruth.txt in metres, depth PNGs with 5000 counts per metre, 8-bit RGB PNGs (written "
                        "into OUT/rgb and OUT/depth). Default: the dataset's units, millimetres, with rgb.txt and "
                        "depth.txt pointing at its own 16-bit PNGs (depth 1 count = 0.01 mm, i.e. a depth factor "
                        "of 100000 per metre)")
    p.add_argument("--no-checksums", action="store_true", help="do not verify the dataset's checksums first")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing")


def run(args: argparse.Namespace) -> int:
    files = export(args.dir, args.to, args.out, verify_checksums=not args.no_checksums,
                   tum_benchmark=args.tum_benchmark)
    if not args.quiet:
        listed = [f for f in files if f.suffix != ".png"]
        images = f" and {len(files) - len(listed)} PNGs" if len(listed) < len(files) else ""
        units = ""
        if args.to == "tum":
            units = (" (TUM benchmark units: metres, depth 5000 counts per metre, 8-bit RGB)" if args.tum_benchmark
                     else " (millimetres, the dataset's own PNGs; --tum-benchmark for metres and 8-bit)")
        print(f"exported {args.dir} to {args.to}{units}: " + ", ".join(str(f) for f in listed) + images)
    return 0
