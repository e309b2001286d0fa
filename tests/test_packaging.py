"""What an installed copy needs beyond the checkout: scene presets inside the package, ``--version``, and a
3D preview without an X display that prints no VTK warnings."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from simgi.cli import main as simgi_main
from simgi.presets import SCENES_DIR, scene_names, scene_path

REPO = Path(__file__).resolve().parents[1]
COARSE = ["--set", "anatomy.resolution_mm=3.0"]


def test_presets_are_the_shipped_scene_files():
    names = scene_names()
    assert {"stomach", "open_stomach"} <= set(names)
    for n in names:  # the package copy is the checkout's scenes/ file
        assert (SCENES_DIR / f"{n}.toml").read_bytes() == (REPO / "scenes" / f"{n}.toml").read_bytes()
    assert scene_path("stomach") == SCENES_DIR / "stomach.toml" == scene_path("stomach.toml")
    assert scene_path("no_such_scene") == Path("no_such_scene")  # left to the loader's missing-file error


def test_pyproject_ships_the_presets_as_package_data():
    import tomllib

    data = tomllib.loads((REPO / "pyproject.toml").read_text())
    assert "scenes/*.toml" in data["tool"]["setuptools"]["package-data"]["simgi"]


def test_commands_accept_a_preset_name_from_any_folder(tmp_path, monkeypatch, capsys):
    by_path = tmp_path / "a.txt"
    assert simgi_main(["trajectory", str(REPO / "scenes" / "stomach.toml"), "-o", str(by_path), "--frames", "3",
                       *COARSE]) == 0
    monkeypatch.chdir(tmp_path)  # no scenes/ here
    assert simgi_main(["trajectory", "stomach", "-o", "b.txt", "--frames", "3", *COARSE]) == 0
    assert (tmp_path / "b.txt").read_text() == by_path.read_text()
    capsys.readouterr()
    assert simgi_main(["trajectory", "stomack", "-o", "c.txt"]) == 2
    assert "stomack" in capsys.readouterr().err


@pytest.mark.parametrize("prog", ["simgi", "recon"])
def test_version(prog, capsys):
    import importlib

    main = importlib.import_module(f"{prog}.cli").main
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"{prog} {importlib.import_module(prog).__version__}"


def test_offscreen_preview_prints_no_vtk_warning():
    code = ("import numpy as np, trimesh\n"
            "from simgi.dataset.preview import _render_pyvista\n"
            "img = _render_pyvista(trimesh.creation.icosphere(2), np.array([[0, 0, 0], [0.5, 0, 0.]]), [], (120, 60))\n"
            "print(img.shape)\n")
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    env["PYTHONPATH"] = str(REPO)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "(60, 120, 3)" in r.stdout
    assert "bad X server" not in r.stderr and "WARN" not in r.stderr, r.stderr
