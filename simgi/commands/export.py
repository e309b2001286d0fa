"""``simgi export DIR --to tum|colmap|nerfstudio [-o OUT]``: write a dataset's poses and camera for other tools."""

from __future__ import annotations

import argparse

from simgi.commands._common import path_arg
from simgi.dataset.export import FORMATS, export

NAME = "export"
HELP = "export a dataset to TUM RGB-D, COLMAP (text model) or nerfstudio (transforms.json) conventions"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="dataset folder")
    p.add_argument("--to", required=True, choices=FORMATS, help="target convention")
    p.add_argument("-o", "--out", type=path_arg, metavar="OUT", help="export folder (default: DIR_<format> beside DIR)")
    p.add_argument("--no-checksums", action="store_true", help="do not verify the dataset's checksums first")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing")


def run(args: argparse.Namespace) -> int:
    files = export(args.dir, args.to, args.out, verify_checksums=not args.no_checksums)
    if not args.quiet:
        print(f"exported {args.dir} to {args.to}: " + ", ".join(str(f) for f in files))
    return 0
