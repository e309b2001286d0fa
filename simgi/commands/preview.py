"""``simgi preview DIR -o preview.png``: the mesh, the trajectory and camera frustums, rendered off screen."""

from __future__ import annotations

import argparse

from simgi.commands._common import path_arg
from simgi.dataset.preview import write_preview

NAME = "preview"
HELP = "render a 3D overview of a dataset: mesh (semi-transparent), trajectory, camera frustums"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="dataset folder")
    p.add_argument("-o", "--out", type=path_arg, required=True, metavar="PNG", help="output image")
    p.add_argument("--every", type=int, default=10, metavar="K", help="a frustum every K frames (default 10)")
    p.add_argument("--frustum-mm", type=float, default=None, metavar="MM", help="frustum depth (mm)")
    p.add_argument("--size", type=int, nargs=2, default=(1400, 700), metavar=("W", "H"), help="image size")
    p.add_argument("--backend", choices=("auto", "pyvista", "matplotlib"), default="auto",
                   help="renderer (auto: pyvista off screen, matplotlib if VTK cannot render)")


def run(args: argparse.Namespace) -> int:
    out, used = write_preview(args.dir, args.out, every=args.every, frustum_mm=args.frustum_mm,
                              size=tuple(args.size), backend=args.backend)
    print(f"wrote {out} ({used})")
    return 0
