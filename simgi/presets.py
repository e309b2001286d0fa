"""Scene presets: the TOML files of ``scenes/``, shipped inside the package as ``simgi/scenes/``.

A preset is named by its file stem (``stomach`` for ``scenes/stomach.toml``), so that ``simgi render stomach``
works from any folder, also after ``pip install .`` outside the checkout.
"""

from __future__ import annotations

from pathlib import Path

SCENES_DIR = Path(__file__).resolve().parent / "scenes"
#: ``--set`` keys that give ``stomach.toml`` the look it had until 2026-12-22 (the camera down the lumen, the
#: rougher film's grey highlights, the former albedo and vessel density, a fixed exposure), so that results of
#: that look stay reproducible (docs/realism.md; the scene file's header lists them too).
STOMACH_FORMER_LOOK = ("trajectory.look=lumen", "material.film_roughness=0.08", "lights.intensity=600",
                       "material.vessel_density=1.0", "material.albedo_mean=[0.75, 0.35, 0.30]",
                       "camera.auto_exposure=false")


def scene_names() -> list[str]:
    """Names of the shipped scene presets, sorted (e.g. ``["open_stomach", "stomach"]``)."""
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def scene_path(spec: str | Path) -> Path:
    """The scene file named by ``spec``: an existing path as given, else the preset of that name.

    Parameters
    ----------
    spec : str or Path
        A TOML file path, or a preset name (``stomach``, ``stomach.toml``).

    Returns
    -------
    Path
        ``spec`` itself when it exists or names no preset (the scene loader then reports the missing file),
        otherwise the preset's file inside the package.
    """
    p = Path(spec)
    if p.exists() or p.parent != Path("."):
        return p
    preset = SCENES_DIR / (p.name if p.suffix == ".toml" else f"{p.name}.toml")
    return preset if preset.is_file() else p
