"""`simgi trajectory` and `simgi mesh` through simgi.cli.main; malformed scenes give exit 2, never a traceback."""

from __future__ import annotations

import dataclasses
import typing

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from simgi import config as C
from simgi.cli import main
from simgi.errors import ConfigError
from simgi.peristalsis import deform
from simgi.poses import read_tum
from simgi.sequence import Sequence

COARSE = ["--set", "anatomy.resolution_mm=3.0"]


def run_cli(capsys, *argv):
    rc = main([*argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_trajectory_command(capsys, tmp_path):
    out = tmp_path / "poses.txt"
    rc, so, err = run_cli(capsys, "trajectory", "scenes/stomach.toml", "-o", str(out), "--frames", "5", *COARSE)
    assert rc == 0, err
    assert "wrote 5 poses" in so
    t, T = read_tum(out)
    seq = Sequence.from_config(C.load_scene("scenes/stomach.toml", ["anatomy.resolution_mm=3.0"]), frames=5)
    assert np.abs(T - seq.poses).max() <= 1e-9 and np.allclose(t, seq.times)


def test_mesh_command_rest_and_deformed(capsys, tmp_path):
    cfg = C.load_scene("scenes/stomach.toml", ["anatomy.resolution_mm=3.0"])
    seq = Sequence.from_config(cfg, frames=1)
    a = seq.anatomy
    rest = tmp_path / "rest.ply"
    rc, _, err = run_cli(capsys, "mesh", "scenes/stomach.toml", "-o", str(rest), *COARSE)
    assert rc == 0, err
    m = trimesh.load(rest, process=False)
    assert m.is_watertight and np.allclose(m.vertices, a.mesh.vertices, atol=1e-6)
    assert m.volume < 0  # inward normals survive the file
    moved = tmp_path / "t20.ply"
    rc, so, err = run_cli(capsys, "mesh", "scenes/stomach.toml", "-o", str(moved), "--time", "20", "-q", *COARSE)
    assert rc == 0 and so == "", err
    md = trimesh.load(moved, process=False)
    expected = deform(a.mesh.vertices, a.vertex_arclength, a.vertex_axis_point, 20.0, seq.wave)
    assert np.allclose(md.vertices, expected, atol=1e-6)
    assert not np.allclose(md.vertices, a.mesh.vertices, atol=1e-3)


def test_mesh_command_user_errors(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "mesh", "scenes/stomach.toml", "-o", str(tmp_path / "x.xyz"))
    assert rc == 2 and "error:" in err and ".xyz" in err and "Traceback" not in err
    rc, _, err = run_cli(capsys, "mesh", "scenes/stomach.toml", "-o", str(tmp_path / "x.ply"), "--time", "-1")
    assert rc == 2 and "--time" in err
    rc, _, err = run_cli(capsys, "mesh", "scenes/stomach.toml", "-o", str(tmp_path / "x.ply"),
                         "--set", "anatomy.kind=mesh", "--set", f"anatomy.path={tmp_path / 'none.obj'}")
    assert rc == 2 and "none.obj" in err and "not found" in err and "Traceback" not in err
    rc, _, err = run_cli(capsys, "mesh", "scenes/open_stomach.toml", "-o", str(tmp_path / "x.ply"), "--time", "1",
                         "--set", "peristalsis.enabled=true")
    assert rc == 2 and "peristalsis.enabled" in err
    rc, _, err = run_cli(capsys, "trajectory", str(tmp_path / "missing.toml"), "-o", str(tmp_path / "p.txt"))
    assert rc == 2 and "missing.toml" in err


# ---- malformed scene files (hypothesis) ---------------------------------------------------------------

def _leaf_fields():
    """(section, name, type, metadata) of every scalar key of the scene config."""
    out = []
    hints = typing.get_type_hints(C.SceneConfig)
    for f in dataclasses.fields(C.SceneConfig):
        if f.name == "source":
            continue
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            sub = typing.get_type_hints(tp)
            out += [(f.name, g.name, sub[g.name], g.metadata) for g in dataclasses.fields(tp)]
        else:
            out.append((None, f.name, tp, f.metadata))
    return out


LEAVES = _leaf_fields()
BAD_VALUE = {bool: ['"yes"', "1", "[true]"], int: ['"3"', "1.5", "true", "[1]"],
             float: ['"x"', "true", "[0.5]", "{a=1}"], str: ["1", "true", '["a"]', "2.5"]}


def _toml(section, key, raw):
    return f"{key} = {raw}\n" if section is None else f"[{section}]\n{key} = {raw}\n"


@st.composite
def wrong_type(draw):
    section, key, tp, _ = draw(st.sampled_from([lf for lf in LEAVES if lf[2] in BAD_VALUE]))
    return _toml(section, key, draw(st.sampled_from(BAD_VALUE[tp])))


@st.composite
def out_of_range(draw):
    ranged = [lf for lf in LEAVES if lf[3].get("lo") is not None or lf[3].get("hi") is not None]
    section, key, tp, meta = draw(st.sampled_from(ranged))
    lo, hi = meta.get("lo"), meta.get("hi")
    options = []
    if lo is not None:
        options.append(lo - draw(st.integers(1, 1000)) if tp is int else lo - draw(st.floats(1e-3, 1e6)))
    if hi is not None:
        options.append(hi + draw(st.integers(1, 1000)) if tp is int else hi + draw(st.floats(1e-3, 1e6)))
    v = draw(st.sampled_from(options))
    return _toml(section, key, repr(v))


@st.composite
def unknown_key(draw):
    sections = [None, "anatomy", "peristalsis", "trajectory", "camera", "lights", "material", "render"]
    section = draw(st.sampled_from(sections))
    name = draw(st.from_regex(r"[a-z][a-z_]{0,12}", fullmatch=True))
    known = {lf[1] for lf in LEAVES if lf[0] == section} | ({s for s in sections if s} if section is None else set())
    assume(name not in known)
    return _toml(section, name, "1")


@st.composite
def bad_choice(draw):
    chosen = [lf for lf in LEAVES if lf[3].get("choices")]
    section, key, _, meta = draw(st.sampled_from(chosen))
    v = draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=0, max_size=10))
    assume(v not in meta["choices"])
    return _toml(section, key, f'"{v}"')


tomlish = st.text(alphabet=st.sampled_from(list('abc_=[]{}"\'.,#\n 0123456789-+truefalsnim')), max_size=80)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.filter_too_much])
@given(text=st.one_of(wrong_type(), out_of_range(), unknown_key(), bad_choice(), tomlish))
def test_malformed_scene_exit_2_no_traceback(capsys, tmp_path_factory, text):
    d = tmp_path_factory.mktemp("bad")
    scene = d / "scene.toml"
    scene.write_text(text, encoding="utf-8")
    try:
        C.load_scene(scene)
    except ConfigError:
        pass
    else:
        assume(False)  # a random text that happens to be a valid scene: not what this test is about
    for cmd in ("trajectory", "mesh"):
        out = d / ("p.txt" if cmd == "trajectory" else "m.ply")
        rc, so, err = run_cli(capsys, cmd, str(scene), "-o", str(out))
        assert rc == 2
        assert "error:" in err and "Traceback" not in err and str(scene) in err
        assert not out.exists()


def test_non_utf8_scene(capsys, tmp_path):
    p = tmp_path / "latin.toml"
    p.write_bytes(b"name = \"caf\xe9\"\n")
    rc, _, err = run_cli(capsys, "trajectory", str(p), "-o", str(tmp_path / "p.txt"))
    assert rc == 2 and "UTF-8" in err


@pytest.mark.parametrize("override", ["anatomy.kind=tube", "trajectory.clearance_mm=-1", "camera.preset=42",
                                      "nonsense.key=1", "trajectory.look"])
def test_bad_overrides(capsys, tmp_path, override):
    rc, _, err = run_cli(capsys, "trajectory", "scenes/stomach.toml", "-o", str(tmp_path / "p.txt"), "--set", override)
    assert rc == 2 and "error:" in err and "Traceback" not in err


def test_seed_changes_organ_texture_trajectory_unless_anatomy_seed_is_set(capsys, tmp_path):
    """``--set seed=S`` alone changes everything seeded: the mesh file, the poses, the texture; an explicit
    ``anatomy.seed`` keeps the organ while ``seed`` varies the rest (docs/seeds.md)."""
    from simgi.render import material_from_config

    def mesh_bytes(*sets):
        out = tmp_path / f"m{len(list(tmp_path.iterdir()))}.ply"
        rc, _, err = run_cli(capsys, "mesh", "scenes/stomach.toml", "-o", str(out), "-q", *COARSE,
                             *(a for s in sets for a in ("--set", s)))
        assert rc == 0, err
        return out.read_bytes()

    base, reseeded = mesh_bytes(), mesh_bytes("seed=3")
    assert base != reseeded  # the organ follows the scene seed
    assert mesh_bytes("seed=3", "anatomy.seed=0") == base  # unless anatomy.seed pins it
    assert mesh_bytes("seed=0", "anatomy.seed=3") == reseeded
    cfg0 = C.load_scene("scenes/stomach.toml", ["anatomy.resolution_mm=3.0"])
    cfg3 = C.load_scene("scenes/stomach.toml", ["anatomy.resolution_mm=3.0", "seed=3"])
    assert (cfg0.anatomy.seed, cfg3.anatomy.seed) == (0, 3)  # the resolved config states the organ's seed
    assert not np.allclose(Sequence.from_config(cfg0, frames=3).poses, Sequence.from_config(cfg3, frames=3).poses)
    t0 = material_from_config(cfg0.material, cfg0.seed)
    t3 = material_from_config(cfg3.material, cfg3.seed)
    assert not np.array_equal(np.asarray(t0.albedo), np.asarray(t3.albedo))
