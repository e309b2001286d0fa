"""Scene configuration: TOML files loaded into frozen dataclasses (nerfstudio style).

Every field has a docstring under it, a type, and where it matters a range or a set of choices in its
metadata. :func:`load_scene` reads a TOML file, applies ``--set key=value`` overrides and validates
everything; any problem raises :class:`simgi.errors.ConfigError` naming the file, the key, the value and
what was expected. Unknown keys are errors too, so a typo never silently falls back to a default.

Units follow DESIGN.md: millimetres, seconds, and degrees where a key's name ends in ``_deg``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from simgi.errors import ConfigError

#: Most frames a sequence may have (``--frames``, ``trajectory.duration_s * fps``): 10 h at 44 fps fit.
MAX_FRAMES = 2_000_000


def _f(default: Any, *, lo: float | None = None, hi: float | None = None, choices: tuple | None = None,
       lo_open: bool = False):
    """A dataclass field with validation metadata (range ``[lo, hi]`` or ``(lo, hi]``, or choices)."""
    return field(default=default, metadata={"lo": lo, "hi": hi, "choices": choices, "lo_open": lo_open})


@dataclass(frozen=True)
class AnatomyConfig:
    kind: str = _f("stomach", choices=("stomach", "open", "mesh"))
    """Which anatomy: a procedural closed ``stomach``, an ``open`` 2.5D wall patch, or a user ``mesh``."""
    seed: int = _f(0, lo=0, hi=2 ** 63 - 1)
    """Seed of the procedural shape. A scene that does not set it gets the top-level ``seed`` here (copied by
    :func:`scene_from_dict`), so ``seed`` alone changes the organ too; set it to keep one organ while ``seed``
    varies the rest."""
    path: str = ""
    """For ``kind = "mesh"``: path to the user's mesh (OBJ/PLY/STL, mm). Relative to the scene file."""
    centreline_path: str = ""
    """For ``kind = "mesh"``: optional polyline file (one ``x y z`` per line, mm); else estimated."""
    size_scale: float = _f(1.0, lo=0.5, hi=2.0)
    """Uniform scale of the procedural stomach (1.0 = the documented adult size)."""
    distension: float = _f(0.7, lo=0.0, hi=1.0)
    """0 = collapsed (tall rugae), 1 = fully distended (rugae almost flat)."""
    rugae_height_mm: float = _f(10.0, lo=0.0, hi=20.0)
    """Height of the gastric rugae at zero distension (mm); the folds protrude by up to ``rugae_height_mm *
    (1 - 0.8 * distension)`` (4.4 mm at the default distension 0.7). Earlier defaults:
    docs/notes.md#stomach-look"""
    rugae_width_mm: float = _f(3.5, lo=0.5, hi=20.0)
    """Standard deviation of a fold's Gaussian cross profile (mm; times a per-fold factor 0.8-1.3): 3.5 mm
    gives folds about 8 mm wide at half height, resolved by the 1.5 mm mesh."""
    relief_mm: float = _f(0.0, lo=0.0, hi=2.0)
    """Amplitude of the fine mucosal relief (areae gastricae) in the mesh geometry (mm). 0 by default: a
    2.5 mm relief aliases on a 1.5 mm mesh, so the default relief is a bump map (``material.bump_mm``).
    Use it with a fine ``resolution_mm`` (<= 0.5) or on the open patch."""
    relief_scale_mm: float = _f(2.5, lo=0.5, hi=10.0)
    """Cell size of the mucosal relief (mm); areae gastricae are about 2-3 mm."""
    resolution_mm: float = _f(1.5, lo=0.2, hi=10.0)
    """Target edge length of the procedural mesh (mm)."""
    patch_size_mm: tuple[float, float] = _f((120.0, 80.0), lo=10.0, hi=1000.0)
    """For ``kind = "open"``: extent of the wall patch in x and y (mm), each in [10, 1000]."""


@dataclass(frozen=True)
class PeristalsisConfig:
    enabled: bool = False
    """Deform the stomach with a travelling contraction wave."""
    amplitude: float = _f(0.25, lo=0.0, hi=1.0)
    """Peak radial contraction as a fraction of the local radius, reached at the antrum (0 to 1)."""
    speed_mm_s: float = _f(3.0, lo=0.0, hi=50.0)
    """Propagation speed of the wave along the centreline towards the pylorus (mm/s)."""
    frequency_hz: float = _f(0.05, lo=0.0, hi=1.0)
    """Wave frequency (Hz); 0.05 Hz = 3 cycles/min."""
    width_mm: float = _f(25.0, lo=1.0, hi=200.0)
    """Axial width (standard deviation, mm) of one contraction ring."""
    onset: float = _f(0.35, lo=0.0, hi=1.0)
    """Fraction of the centreline (from the cardia) where contractions start to grow."""
    jitter: float = _f(0.1, lo=0.0, hi=1.0)
    """Relative random variation of the wave parameters, sampled once from the scene rng."""


@dataclass(frozen=True)
class TrajectoryConfig:
    speed_mm_s: float = _f(5.0, lo=0.0, hi=200.0)
    """Capsule speed along the path (mm/s)."""
    clearance_mm: float = _f(4.0, lo=0.0, hi=50.0)
    """Minimum distance from the camera centre to the wall, at every pose (mm)."""
    duration_s: float = _f(2.0, lo=0.0, hi=36000.0, lo_open=True)
    """Length of the sequence (s), at most 10 h; frames = duration * fps (at most :data:`MAX_FRAMES`)."""
    look: str = _f("lumen", choices=("lumen", "wall", "mixed"))
    """Orientation: ``lumen`` = along the centreline (the look of earlier versions), ``wall`` = sideways at the
    wall, ``mixed`` = a capsule lying near the wall (``wall_distance_mm``) whose optical axis swings
    between down the lumen and at that wall (``look_angle_deg``, period ``look_period_s``), as a passive or
    magnetically steered capsule sees: a bright near wall falling off to the dark lumen."""
    wall_distance_mm: float = _f(10.0, lo=1.0, hi=50.0)
    """For ``look = "mixed"``: distance from the camera centre to the rest wall, measured along the offset
    direction from the centreline (mm); at least ``clearance_mm`` is kept in any case."""
    look_angle_deg: tuple[float, float] = _f((0.0, 75.0), lo=0.0, hi=90.0)
    """For ``look = "mixed"``: range of the angle between the optical axis and the centreline tangent,
    tilted towards the near wall (deg): 0 = down the lumen, 90 = straight at the wall."""
    look_period_s: float = _f(6.0, lo=0.1, hi=600.0)
    """For ``look = "mixed"``: period of the swing through ``look_angle_deg`` (s); the phase is random
    (trajectory stream), so different seeds start at different angles."""
    tumble_deg_s: float = _f(10.0, lo=0.0, hi=720.0)
    """Peak angular rate of the smooth random tumbling (deg/s)."""
    jitter_mm: float = _f(0.5, lo=0.0, hi=20.0)
    """Amplitude of the smooth random lateral wander (mm)."""
    start: float = _f(0.15, lo=0.0, hi=1.0)
    """Where along the centreline the path starts (fraction of its length)."""
    working_distance_mm: float = _f(20.0, lo=10.0, hi=40.0)
    """For the ``open`` patch: camera height above the wall (mm)."""
    overlap: float = _f(0.6, lo=0.0, hi=0.95)
    """For the ``open`` patch: overlap between neighbouring serpentine rows (fraction of footprint)."""


@dataclass(frozen=True)
class CameraConfig:
    preset: str = _f("naneye", choices=("naneye", "potensic", "voyager"))
    """Camera preset: ``naneye`` (250x250, 44 fps), ``potensic`` (1280x720, 15 fps), ``voyager`` (720x480)."""
    fov_deg: float = _f(0.0, lo=0.0, hi=170.0)
    """Horizontal field of view override (deg); 0 keeps the preset's."""
    vignetting_scale: float = _f(1.0, lo=0.0, hi=1.5)
    """Multiplies the preset's vignetting strength (0 = no vignetting)."""
    distortion_scale: float = _f(1.0, lo=0.0, hi=2.0)
    """Multiplies the preset's distortion coefficients (0 = pinhole)."""
    noise: bool = True
    """Apply Poisson-Gaussian sensor noise."""
    exposure: float = _f(1.0, lo=0.0, hi=1000.0, lo_open=True)
    """Exposure multiplier applied to the scene radiance before the sensor model (the base of auto-exposure)."""
    auto_exposure: bool = False
    """Meter every frame and set its exposure so that its mean display luma is ``ae_target``, as a capsule's
    exposure control does (:mod:`simgi.exposure`); each frame's exposure is written to the manifest."""
    ae_target: float = _f(0.4, lo=0.05, hi=0.9)
    """Auto-exposure: the mean display luma (0-1, after the response curve) every frame is exposed to."""
    ae_max_gain: float = _f(16.0, lo=1.0, hi=1000.0)
    """Auto-exposure: the exposure stays within ``[exposure / ae_max_gain, exposure * ae_max_gain]``."""
    ae_clip_pct: float = _f(1.0, lo=0.01, hi=100.0)
    """Auto-exposure: at most this percentage of the pixels saturates in some channel (the exposure is lowered
    below the mean target where more would; 100 = no limit)."""


@dataclass(frozen=True)
class LightsConfig:
    count: int = _f(4, lo=1, hi=16)
    """Number of LEDs in a ring around the lens."""
    ring_radius_mm: float = _f(2.0, lo=0.0, hi=10.0)
    """Radius of the LED ring around the optical centre (mm); 0 = all at the optical centre."""
    intensity: float = _f(250.0, lo=0.0, hi=1e6, lo_open=True)
    """Radiant intensity of each LED on its axis (W/sr in render units)."""
    profile_mu: float = _f(1.0, lo=0.0, hi=50.0)
    """LED angular profile exponent: I(theta) = intensity * cos(theta)^mu."""


@dataclass(frozen=True)
class MaterialConfig:
    film: bool = True
    """Coat the mucosa with a specular oil/mucus film."""
    film_ior: float = _f(1.47, lo=1.0, hi=3.0)
    """Index of refraction of the film (paraffin oil about 1.47)."""
    film_roughness: float = _f(0.08, lo=0.0, hi=1.0)
    """GGX roughness (alpha) of the film; 0 = smooth."""
    albedo_mean: tuple[float, float, float] = _f((0.75, 0.35, 0.30), lo=0.0, hi=1.0)
    """Mean diffuse albedo of the mucosa (linear RGB), each in [0, 1] (rejected outside, never clamped)."""
    albedo_variation: float = _f(0.25, lo=0.0, hi=1.0)
    """Relative variation of the albedo over the wall."""
    vessel_density: float = _f(1.0, lo=0.0, hi=5.0)
    """Density of the vessel network (1 = default)."""
    texture_px_per_mm: float = _f(8.0, lo=1.0, hi=64.0)
    """Resolution of the procedural albedo texture (texels per mm)."""
    shading: str = _f("smooth", choices=("smooth", "flat"))
    """Shading normals: ``smooth`` = area-weighted vertex normals interpolated across each triangle (Phong
    normals; the geometry and depth are unchanged), ``flat`` = the triangles' face normals (every facet
    shaded flat, highlights in bars)."""
    bump_mm: float = _f(0.12, lo=0.0, hi=1.0)
    """Height of the areae-gastricae relief as a bump map (mm; 0 = none): polygonal domes of
    ``bump_cell_mm`` that tilt the shading normal, not the geometry (``simgi.texture.relief_tile``).
    Real areae gastricae are 0.1-0.3 mm high."""
    bump_cell_mm: float = _f(2.5, lo=0.5, hi=10.0)
    """Cell size of the bump-map relief (mm); areae gastricae are 2-3 mm polygons."""


@dataclass(frozen=True)
class RenderConfig:
    quality: str = _f("preview", choices=("preview", "production"))
    """``preview``: direct light only; ``production``: path-traced interreflections."""
    spp: int = _f(16, lo=1, hi=65536)
    """Samples per pixel."""
    max_depth: int = _f(6, lo=2, hi=64)
    """Path length limit for ``production``."""
    variant: str = _f("auto", choices=("auto", "scalar_rgb", "llvm_ad_rgb", "cuda_ad_rgb"))
    """Mitsuba variant; ``auto`` picks cuda, then llvm, then scalar."""
    gt_normal: str = _f("shading", choices=("shading", "geometric"))
    """What ``normal/`` holds: ``shading`` = the normal the renderer shaded with (interpolated vertex normal
    perturbed by the bump map, see ``material.shading`` and ``material.bump_mm``), ``geometric`` = the face
    normal of the triangle hit (the surface of the mesh itself, as depth is)."""


@dataclass(frozen=True)
class SceneConfig:
    seed: int = _f(0, lo=0, hi=2 ** 63 - 1)
    """Seed of everything stochastic in the sequence: the organ's shape (unless ``anatomy.seed`` is set), the
    trajectory, the peristaltic wave, the texture and the sensor noise (table in docs/seeds.md)."""
    name: str = "scene"
    """A label for the scene, recorded in the manifest."""
    anatomy: AnatomyConfig = field(default_factory=AnatomyConfig)
    peristalsis: PeristalsisConfig = field(default_factory=PeristalsisConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    lights: LightsConfig = field(default_factory=LightsConfig)
    material: MaterialConfig = field(default_factory=MaterialConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    source: str = field(default="<defaults>", compare=False)
    """Where the config came from (file path); not part of the scene's identity."""

    def to_dict(self) -> dict:
        """The resolved config as a plain dict (JSON/TOML-ready), without ``source``."""
        d = dataclasses.asdict(self)
        d.pop("source", None)
        return d

    def hash(self) -> str:
        """sha256 of the resolved config (a cache key for rendered sequences)."""
        blob = json.dumps(self.to_dict(), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()


def _type_name(tp: Any) -> str:
    if tp is bool:
        return "a boolean (true/false)"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    origin = typing.get_origin(tp)
    if origin is tuple:
        args = typing.get_args(tp)
        return f"an array of {len(args)} numbers"
    return str(tp)


def _coerce(value: Any, tp: Any, source: str, key: str) -> Any:
    """Check ``value`` against the annotated type ``tp``; ints are accepted for floats."""
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            v = float(value)
            if v != v or v in (float("inf"), float("-inf")):
                raise ConfigError(source, key, value, "a finite number")
            return v
    elif tp is str:
        if isinstance(value, str):
            return value
    elif typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if isinstance(value, (list, tuple)) and len(value) == len(args):
            return tuple(_coerce(v, a, source, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    raise ConfigError(source, key, value, _type_name(tp))


def _check_range(value: Any, meta: typing.Mapping, source: str, key: str) -> None:
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(source, key, value, "one of " + ", ".join(repr(c) for c in choices))
    lo, hi, lo_open = meta.get("lo"), meta.get("hi"), meta.get("lo_open")
    vals = value if isinstance(value, tuple) else (value,)
    for v in vals:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if lo is not None and (v < lo or (lo_open and v <= lo)):
                bound = f"> {lo}" if lo_open else f">= {lo}"
                raise ConfigError(source, key, value, f"a value {bound}" + (f" and <= {hi}" if hi is not None
                                                                             else ""))
            if hi is not None and v > hi:
                low = "" if lo is None else (f" and > {lo}" if lo_open else f" and >= {lo}")
                raise ConfigError(source, key, value, f"a value <= {hi}{low}")


def _build(cls: type, data: Any, source: str, prefix: str) -> Any:
    """Build dataclass ``cls`` from a dict, validating every key recursively."""
    if not isinstance(data, dict):
        raise ConfigError(source, prefix.rstrip(".") or "<root>", data, "a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        k = unknown[0]
        raise ConfigError(source, prefix + k, data[k], "a known key; valid keys here are: "
                          + ", ".join(sorted(fields)))
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            continue
        tp = hints[name]
        key = prefix + name
        if dataclasses.is_dataclass(tp):
            kwargs[name] = _build(tp, data[name], source, key + ".")
        else:
            v = _coerce(data[name], tp, source, key)
            _check_range(v, f.metadata, source, key)
            kwargs[name] = v
    return cls(**kwargs)


def parse_override(text: str) -> tuple[list[str], Any]:
    """Parse one ``--set key.sub=value`` override; the value is read as a TOML value.

    Bare words that are not valid TOML (``--set camera.preset=voyager``) are taken as strings.
    """
    if "=" not in text:
        raise ConfigError("--set", text, text, "key=value, for example anatomy.seed=3")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError("--set", key, raw, "a dotted key such as anatomy.seed")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(data: dict, overrides: typing.Iterable[str]) -> dict:
    """Return a copy of the raw TOML dict with ``key=value`` overrides applied."""
    out = json.loads(json.dumps(data))
    for text in overrides:
        parts, value = parse_override(text)
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError("--set", ".".join(parts), value, f"'{p}' to be a table")
            node = nxt
        node[parts[-1]] = value
    return out


def _with_anatomy_seed(data: dict) -> dict:
    """``data`` with ``anatomy.seed`` defaulting to the top-level ``seed`` (an explicit one is kept)."""
    anatomy = data.get("anatomy", {})
    seed = data.get("seed", 0)
    if not isinstance(anatomy, dict) or "seed" in anatomy or not isinstance(seed, int) or isinstance(seed, bool):
        return data  # nothing to copy, or a mistake that _build reports under its own key
    return {**data, "anatomy": {**anatomy, "seed": seed}}


def scene_from_dict(data: dict, source: str = "<dict>") -> SceneConfig:
    """Validate a raw dict (as read from TOML) into a :class:`SceneConfig`.

    Where ``data`` has no ``anatomy.seed``, the top-level ``seed`` is used for it (see
    :attr:`AnatomyConfig.seed`): the resolved config always states both.

    Parameters
    ----------
    data : dict
        The scene as read from TOML, overrides applied.
    source : str
        Where it came from, for error messages and :attr:`SceneConfig.source`.
    """
    cfg = _build(SceneConfig, _with_anatomy_seed(data) if isinstance(data, dict) else data, source, "")
    return dataclasses.replace(cfg, source=source)


def load_scene(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> SceneConfig:
    """Load and validate a scene file, then apply ``--set`` overrides.

    Parameters
    ----------
    path : str or Path or None
        TOML scene file; ``None`` starts from the defaults.
    overrides : iterable of str
        ``key.sub=value`` strings, applied after the file.

    Raises
    ------
    ConfigError
        Missing file, TOML syntax error, unknown key, wrong type or out-of-range value; the message
        names the file, the key, the value and what was expected.
    """
    data: dict = {}
    source = "<defaults>"
    if path is not None:
        p = Path(path)
        source = str(p)
        if not p.is_file():
            raise ConfigError(source, "<file>", str(p), "an existing TOML scene file")
        try:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
        except UnicodeDecodeError as e:
            raise ConfigError(source, "<file>", str(p), f"UTF-8 text ({e.reason})") from None
        except tomllib.TOMLDecodeError as e:
            raise ConfigError(source, "<syntax>", str(e), "valid TOML") from None
    if overrides:
        data = apply_overrides(data, overrides)
        if path is not None:
            source = f"{source} (with --set)"
        else:
            source = "--set"
    cfg = scene_from_dict(data, source)
    if cfg.anatomy.kind == "mesh" and path is not None and cfg.anatomy.path:
        mp = Path(cfg.anatomy.path)
        if not mp.is_absolute():
            mp = (Path(path).parent / mp).resolve()
        cfg = dataclasses.replace(cfg, anatomy=dataclasses.replace(cfg.anatomy, path=str(mp)))
    if cfg.anatomy.kind == "mesh" and not cfg.anatomy.path:
        raise ConfigError(source, "anatomy.path", "", "a mesh file path when anatomy.kind = 'mesh'")
    return cfg

