"""``simgi render SCENE.toml -o DIR``: render a scene into a dataset folder (format v1), resumable.

``--workers N`` renders the frames in N local worker processes, ``--scheduler tcp://host:port`` on the
workers of an existing Dask cluster (``dask scheduler`` / ``dask worker``, each worker with the same simgi
and Mitsuba installed). Frames are independent, retried tasks (``--retries``); the files are the same bytes
as a serial render's, manifest included, and ``--resume`` continues an interrupted render with any engine.
"""

from __future__ import annotations

import argparse
import sys

from simgi import parallel
from simgi.commands._common import add_scene_arguments, frame_count, path_arg, positive_seconds
from simgi.config import load_scene
from simgi.dataset.writer import render_dataset

NAME = "render"
HELP = ("render a scene into a dataset folder (format v1); --workers N / --scheduler ADDRESS render frames in "
        "parallel with the same bytes; --resume continues an interrupted render")

#: Replacements for the sequence/renderer factories of :func:`render_dataset` (tests only; ``None`` = real).
SEQUENCE_FACTORY = None
RENDERER_FACTORY = None




def add_arguments(p: argparse.ArgumentParser) -> None:
    add_scene_arguments(p)
    p.add_argument("-o", "--out", type=path_arg, required=True, metavar="DIR", help="output dataset folder")
    p.add_argument("--camera", metavar="NAME", help="camera preset (shorthand for --set camera.preset=NAME)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--frames", type=frame_count, metavar="N", help="number of frames (default: duration * fps)")
    g.add_argument("--duration", type=positive_seconds, metavar="S",
                   help="sequence length in seconds (shorthand for --set trajectory.duration_s=S)")
    p.add_argument("--quality", metavar="Q", help="preview | production (shorthand for --set render.quality=Q)")
    p.add_argument("--spp", metavar="N", help="samples per pixel (shorthand for --set render.spp=N)")
    p.add_argument("--seed", metavar="S",
                   help="seed of everything random: organ shape, trajectory, peristaltic wave, texture, sensor "
                        "noise (shorthand for --set seed=S; a scene that sets anatomy.seed keeps that organ "
                        "shape; table in docs/seeds.md)")
    p.add_argument("--no-albedo", action="store_true", help="do not store albedo/ (linear diffuse albedo)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted render in DIR (same resolved config required); the result is "
                        "byte-identical to an uninterrupted render")
    p.add_argument("--force", action="store_true",
                   help="delete the dataset in DIR first (refused if DIR holds anything that is not part of a "
                        "simgi dataset, so a mistyped -o never deletes other files)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar or summary")
    parallel.add_arguments(p)
    p.epilog = ("Parallel rendering: --workers N starts N local worker processes (each renders whole frames with "
                "cores/N threads; the scene is built once per worker); --scheduler tcp://HOST:PORT uses the "
                "workers of a running Dask cluster instead (same simgi version and Mitsuba variant on every "
                "worker; the files travel back to this process, no shared filesystem needed). A frame whose "
                "task fails or whose worker dies is re-run up to --retries times. Output bytes (manifest "
                "included) equal a serial render's; --resume works whichever engine was interrupted. Mitsuba "
                "already spreads one frame over every core, so workers pay off with many cores or machines; "
                "on a 2-core machine they mostly add the cluster start and one scene set-up per worker.")


def overrides_from_args(args: argparse.Namespace) -> list[str]:
    """``--set`` overrides plus the shorthands (applied after ``--set``, so a shorthand wins)."""
    out = list(args.overrides)
    for flag, key in (("camera", "camera.preset"), ("quality", "render.quality"), ("spp", "render.spp"),
                      ("seed", "seed"), ("duration", "trajectory.duration_s")):
        v = getattr(args, flag)
        if v is not None:
            out.append(f"{key}={v}")
    return out


def run(args: argparse.Namespace) -> int:
    opts = parallel.options_from_args(args)  # bad --workers/--scheduler/--retries fail before any work
    cfg = load_scene(args.scene, overrides_from_args(args))
    if RENDERER_FACTORY is None:
        # choose the Mitsuba variant before building the scene, so a slow scalar_rgb fallback is the first
        # thing printed (with its fix), not news at the end of a long render
        from simgi.mitsuba import choose_variant

        choose_variant(cfg.render.variant)
    try:
        s = render_dataset(cfg, args.out, frames=args.frames, resume=args.resume, force=args.force,
                           quiet=args.quiet, albedo=not args.no_albedo, sequence_factory=SEQUENCE_FACTORY,
                           renderer_factory=RENDERER_FACTORY, **opts)
    except parallel.TasksFailed as e:
        print(f"simgi: error: {args.out}: {e}; the {len(e.results)} frames that finished are kept: run the same "
              "command with --resume to render the rest", file=sys.stderr)
        return 1
    if not args.quiet:
        rate = (f" ({s.rendered / s.render_seconds:.2f} frames/s after {s.seconds - s.render_seconds:.1f} s "
                "of set-up)" if s.rendered and s.render_seconds > 0 else "")
        print(f"wrote {s.out}: {s.n_frames} frames ({s.rendered} rendered, {s.reused} kept from before) in "
              f"{s.seconds:.1f} s{rate}, variant {s.variant}, {s.engine}")
    return 0
