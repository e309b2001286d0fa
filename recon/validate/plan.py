"""The plan of a ``recon validate`` run: cameras, group sizes, repeats, render settings, and the scene of
each sequence it renders.

Kept apart from :mod:`recon.validate.experiments` (which runs a plan) and :mod:`recon.validate.report`
(which writes one up) so that both can import it without the report importing the experiments: imports
in the package go one way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from simgi.presets import SCENES_DIR  # the presets shipped with the package (a checkout or an install)

CAMERAS = ("naneye", "potensic", "voyager")
#: The seed paper's mean RMS error (% ) for 1 / 50 / 100 stitched frames (stomach simulator).
PAPER_RMS_PCT = {1: 2.2, 50: 2.6, 100: 5.1}
ABLATIONS = ("full", "-specular", "-vignetting", "-unsharp")


@dataclass(frozen=True)
class Plan:
    """A validation run."""

    cameras: tuple[str, ...] = CAMERAS
    """Camera presets."""
    groups: tuple[int, ...] = (1, 50, 100)
    """Group sizes (frames stitched / fused)."""
    repeats: int = 3
    """Repeats with different seeds (mean and standard deviation over them)."""
    quality: str = "preview"
    """Render quality (``preview``: direct light; ``production``: path-traced interreflections)."""
    spp: int = 16
    """Samples per pixel."""
    max_side: int = 64
    """Near-light SfS resolution cap (px)."""
    extra_overrides: tuple[str, ...] = ()
    """More ``--set`` overrides for every scene."""
    scenes_dir: str = str(SCENES_DIR)
    """Folder holding ``stomach.toml`` and ``open_stomach.toml``."""
    ablations_at: int | None = None
    """Frames per group of the Fig. 10 ablations (default: the second group size, or the only one)."""

    @property
    def n_frames(self) -> int:
        return max(max(self.groups), self.ablations_at or 0)

    @property
    def ablation_group(self) -> int:
        if self.ablations_at is not None:
            return int(self.ablations_at)
        g = sorted(self.groups)
        return g[1] if len(g) > 1 else g[0]


def quick_plan() -> Plan:
    """``--quick``: NanEye only, preview at 4 spp, groups 1 and 10, one repeat (a few minutes on 2 cores)."""
    return Plan(cameras=("naneye",), groups=(1, 10), repeats=1, quality="preview", spp=4, max_side=32)


def check_plan(plan: Plan) -> None:
    """Raise ValueError for an invalid plan (names the option and the value)."""
    for c in plan.cameras:
        if c not in CAMERAS:
            raise ValueError(f"--cameras: '{c}' is not a camera preset; expected some of {', '.join(CAMERAS)}")
    if not plan.cameras:
        raise ValueError("--cameras: expected at least one camera preset")
    if not plan.groups or any(g < 1 for g in plan.groups):
        raise ValueError(f"--groups {','.join(map(str, plan.groups))}: expected positive frame counts")
    if plan.repeats < 1:
        raise ValueError(f"--repeats {plan.repeats}: expected a value >= 1")
    if plan.ablations_at is not None and plan.ablations_at < 1:
        raise ValueError(f"--ablations-at {plan.ablations_at}: expected a positive frame count")


def scene_config(kind: str, camera: str, seed: int, plan: Plan, extra: tuple[str, ...] = ()):
    """The resolved scene of one sequence (``kind``: ``open`` or ``closed``)."""
    from simgi.config import load_scene

    path = Path(plan.scenes_dir) / ("open_stomach.toml" if kind == "open" else "stomach.toml")
    ov = [f"camera.preset={camera}", f"seed={seed}", f"anatomy.seed={seed}", f"render.quality={plan.quality}",
          f"render.spp={plan.spp}"]
    if kind == "closed":
        ov.append("peristalsis.enabled=false")
    return load_scene(path, [*ov, *plan.extra_overrides, *extra])
