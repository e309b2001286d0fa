"""Scene config: defaults, overrides and clear errors."""

from __future__ import annotations

import pytest

from simgi.config import SceneConfig, load_scene, scene_from_dict
from simgi.errors import ConfigError


def test_defaults_are_valid():
    cfg = scene_from_dict({})
    assert cfg == SceneConfig()
    assert cfg.camera.preset == "naneye"


def test_override_types_and_nesting(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("seed = 1\n[anatomy]\nseed = 2\n")
    cfg = load_scene(p, ["anatomy.seed=3", "camera.preset=voyager", "peristalsis.enabled=true"])
    assert (cfg.seed, cfg.anatomy.seed, cfg.camera.preset, cfg.peristalsis.enabled) == (1, 3, "voyager", True)


@pytest.mark.parametrize("text,key", [
    ("[anatomy]\nsede = 1\n", "anatomy.sede"),
    ("[anatomy]\nseed = 'x'\n", "anatomy.seed"),
    ("[peristalsis]\namplitude = 1.5\n", "peristalsis.amplitude"),
    ("[camera]\npreset = 'gopro'\n", "camera.preset"),
    ("[trajectory]\nduration_s = 0\n", "trajectory.duration_s"),
    ("anatomy = 3\n", "anatomy"),
])
def test_errors_name_file_key_value(tmp_path, text, key):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_scene(p)
    assert e.value.key == key
    assert str(p) in str(e.value) and "expected" in str(e.value)


def test_hash_changes_with_content():
    assert SceneConfig().hash() != scene_from_dict({"seed": 1}).hash()
    assert SceneConfig().hash() == scene_from_dict({}).hash()


def test_config_error_is_a_value_error_that_survives_pickling():
    """Workers of simgi.parallel send a task's ConfigError back to the caller pickled: its fields must survive."""
    import pickle

    e = pickle.loads(pickle.dumps(ConfigError("scene.toml", "camera.preset", "nope", "naneye")))
    assert isinstance(e, ValueError)
    assert (e.source, e.key, e.value, e.expected) == ("scene.toml", "camera.preset", "nope", "naneye")
    assert str(e) == "scene.toml: key 'camera.preset' = 'nope': expected naneye"


def test_the_former_stomach_look_is_the_one_the_scene_header_gives():
    """simgi.presets.STOMACH_FORMER_LOOK (used by the benches and the tests pinned to the former look) is the
    ``--set`` line of scenes/stomach.toml's header, and it loads as the lumen view at a fixed exposure."""
    import shlex
    from pathlib import Path

    from simgi.config import load_scene
    from simgi.presets import STOMACH_FORMER_LOOK

    lines = [ln.lstrip("#").strip() for ln in Path("scenes/stomach.toml").read_text().splitlines()
             if ln.startswith("#   --set")]
    words = shlex.split(" ".join(lines))
    header = [w for w in words if w != "--set"]
    assert sorted(header) == sorted(STOMACH_FORMER_LOOK)
    cfg = load_scene("scenes/stomach.toml", list(STOMACH_FORMER_LOOK))
    assert cfg.trajectory.look == "lumen" and not cfg.camera.auto_exposure
    assert tuple(cfg.material.albedo_mean) == (0.75, 0.35, 0.30)
