"""Arguments shared by several commands."""

from __future__ import annotations

import argparse

from simgi.config import SceneConfig, load_scene


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene TOML file (see scenes/)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene key, e.g. --set seed=3 (repeatable; seed changes the organ, trajectory, "
                        "texture and noise, anatomy.seed the organ alone: docs/seeds.md)")


def scene_from_args(args: argparse.Namespace) -> SceneConfig:
    return load_scene(args.scene, args.overrides)
