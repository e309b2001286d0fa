"""``simgi mesh``: write the scene's anatomy mesh (rest, or deformed at a time) as PLY/OBJ/STL."""

from __future__ import annotations

import argparse
from pathlib import Path

from simgi.commands._common import add_scene_arguments, path_arg, scene_from_args
from simgi.errors import UserError

NAME = "mesh"
HELP = "write the scene's mesh (mm, world frame) at rest or deformed at --time T (PLY, OBJ or STL)"

_FORMATS = {".ply": "ply", ".obj": "obj", ".stl": "stl"}


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument("-o", "--output", type=path_arg, required=True, help="output mesh file (.ply, .obj or .stl)")
    p.add_argument("--time", type=float, default=None, metavar="T",
                   help="time in seconds at which to deform the mesh by peristalsis (default: rest shape)")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")


def run(args: argparse.Namespace) -> int:
    import math

    import numpy as np
    import trimesh

    from simgi.anatomy import build_anatomy
    from simgi.io import atomic_write_bytes
    from simgi.peristalsis import deform
    from simgi.rng import stream
    from simgi.sequence import build_wave

    out = Path(args.output)
    fmt = _FORMATS.get(out.suffix.lower())
    if fmt is None:
        raise UserError(f"-o {out}: unknown mesh format '{out.suffix}', expected one of .ply, .obj, .stl")
    if args.time is not None and not (math.isfinite(args.time) and args.time >= 0):
        raise UserError(f"--time {args.time}: expected a finite time >= 0 (s)")
    cfg = scene_from_args(args)
    anatomy = build_anatomy(cfg.anatomy, stream(cfg.anatomy.seed, "anatomy"))
    wave = build_wave(cfg, anatomy) if args.time is not None else None
    if args.time is not None and wave is None and not args.quiet:
        print("note: peristalsis is off in this scene; writing the rest shape")
    v = deform(np.asarray(anatomy.mesh.vertices), anatomy.vertex_arclength, anatomy.vertex_axis_point,
               float(args.time or 0.0), wave)
    mesh = trimesh.Trimesh(v, anatomy.mesh.faces, process=False)
    data = mesh.export(file_type=fmt)
    atomic_write_bytes(out, data if isinstance(data, bytes) else data.encode("utf-8"))
    if not args.quiet:
        what = f"at t = {args.time:g} s" if wave is not None else "at rest"
        print(f"wrote {out} ({len(mesh.vertices)} vertices, {len(mesh.faces)} faces, {what})")
    return 0
