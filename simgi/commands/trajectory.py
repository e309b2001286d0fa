"""``simgi trajectory``: write the capsule poses of a scene as a TUM file."""

from __future__ import annotations

import argparse

from simgi.commands._common import add_scene_arguments, frame_count, path_arg, scene_from_args

NAME = "trajectory"
HELP = "write the scene's capsule poses (T_wc, mm) as a TUM file 't tx ty tz qx qy qz qw'"


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument("-o", "--output", type=path_arg, required=True, help="output TUM file, e.g. poses.txt")
    p.add_argument("--frames", type=frame_count, default=None,
                   help="number of frames (default round(trajectory.duration_s * fps))")
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")


def run(args: argparse.Namespace) -> int:
    from simgi.poses import write_tum
    from simgi.sequence import Sequence

    cfg = scene_from_args(args)
    seq = Sequence.from_config(cfg, frames=args.frames)
    write_tum(args.output, seq.times, seq.poses)
    if not args.quiet:
        print(f"wrote {seq.n_frames} poses ({seq.n_frames / seq.fps:.3f} s at {seq.fps:g} fps) to {args.output}")
    return 0
