"""Arguments shared by several commands."""

from __future__ import annotations

import argparse
import math

from simgi.config import SceneConfig, load_scene


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene TOML file (see scenes/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene key, e.g. --set seed=3 (repeatable; seed changes the organ, trajectory, "
                        "texture and noise, anatomy.seed the organ alone: docs/seeds.md)")


def scene_from_args(args: argparse.Namespace) -> SceneConfig:
    return load_scene(args.scene, args.overrides)


def path_arg(text: str) -> str:
    """argparse ``type`` of a path argument: an empty string is refused (``-o ""`` is not the current folder).

    Parameters
    ----------
    text : str
        The argument as given.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a path, got an empty string")
    return text


def positive_int(text: str) -> int:
    """argparse ``type``: an integer >= 1 (``--frames 0``, ``--max-side -5`` are usage errors, exit 2).

    Parameters
    ----------
    text : str
        The argument as given.
    """
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def unit_interval(text: str) -> float:
    """argparse ``type``: a number in [0, 1].

    Parameters
    ----------
    text : str
        The argument as given.
    """
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {text!r}") from None
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number in [0, 1], got {v}")
    return v


def nonnegative_float(text: str) -> float:
    """argparse ``type``: a finite number >= 0.

    Parameters
    ----------
    text : str
        The argument as given.
    """
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}") from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {v}")
    return v


def frame_range(text: str) -> str:
    """argparse ``type`` of ``--frames A:B[:S]`` (a Python slice of frame positions, end exclusive).

    Parameters
    ----------
    text : str
        ``A:B``, ``A:B:S`` or ``N``; either side of ``A:B`` may be empty; the step ``S`` must be >= 1 (a step of
        0 used to crash, a negative one selects backwards, which no command expects).
    """
    parts = text.split(":")
    try:
        if len(parts) > 3 or any(p.strip() and int(p) != int(p) for p in parts):
            raise ValueError
        nums = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected A:B or A:B:STEP (integers, end exclusive), got {text!r}") \
            from None
    if len(nums) == 3 and nums[2] is not None and nums[2] < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: the step must be a positive integer")
    if len(nums) == 1 and nums[0] is None:
        raise argparse.ArgumentTypeError("expected A:B or a frame number, got an empty string")
    return text
