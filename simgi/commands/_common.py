"""Arguments shared by several commands."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from simgi.config import MAX_FRAMES, SceneConfig, load_scene
from simgi.presets import scene_names, scene_path


def scene_arg(text: str) -> str:
    """argparse ``type`` of the SCENE argument: a TOML file, or the name of a shipped preset (``stomach``).

    Parameters
    ----------
    text : str
        The argument as given; returned unchanged unless it names a preset and no such file exists.
    """
    p = scene_path(text)
    return text if p == Path(text) else str(p)


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", type=scene_arg,
                   help=f"scene TOML file, or a preset name ({', '.join(scene_names())}; scenes/)")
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


def _number(text: str, cast, ok, expected: str):
    """``cast(text)`` when ``ok`` of it holds, else an argparse usage error saying what was expected."""
    try:
        v = cast(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
    if not ok(v):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {v}")
    return v


def positive_int(text: str) -> int:
    """argparse ``type``: an integer >= 1 (``--frames 0``, ``--max-side -5`` are usage errors, exit 2).

    Parameters
    ----------
    text : str
        The argument as given.
    """
    return _number(text, int, lambda v: v >= 1, "a positive integer")


def frame_count(text: str) -> int:
    """argparse ``type`` of a dataset's ``--frames``: an integer from 1 to :data:`simgi.config.MAX_FRAMES`.

    Parameters
    ----------
    text : str
        The argument as given.
    """
    return _number(text, int, lambda v: 1 <= v <= MAX_FRAMES, f"a frame count from 1 to {MAX_FRAMES}")


def unit_interval(text: str) -> float:
    """argparse ``type``: a number in [0, 1].

    Parameters
    ----------
    text : str
        The argument as given.
    """
    return _number(text, float, lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")


def nonnegative_float(text: str) -> float:
    """argparse ``type``: a finite number >= 0.

    Parameters
    ----------
    text : str
        The argument as given.
    """
    return _number(text, float, lambda v: math.isfinite(v) and v >= 0, "a finite number >= 0")


def positive_seconds(text: str) -> float:
    """argparse ``type``: a positive number of seconds.

    Parameters
    ----------
    text : str
        The argument as given.
    """
    return _number(text, float, lambda v: v > 0, "a positive number of seconds")
