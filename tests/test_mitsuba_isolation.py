"""Only simgi.mitsuba imports mitsuba or drjit, and importing simgi or recon loads neither.

Geometry, motion, appearance, the sensor model, the dataset tools and the reconstruction are numpy; keeping
the renderer behind one package lets them run where Mitsuba is missing or broken, and keeps ``import simgi``
fast (and free of the LLVM set-up, which must happen before drjit is imported).
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RENDERER_LIBRARIES = ("mitsuba", "drjit")

_IMPORT_ALL = r"""
import importlib, json, pkgutil, sys
import simgi, recon
from simgi.mitsuba.variant import PLUGIN_MODULES  # plugin modules need a loaded variant: imported by set_variant

seen = {"plain": ["mitsuba" in sys.modules, "drjit" in sys.modules]}
names = [m.name for pkg in (simgi, recon) for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + ".")
         if m.name not in PLUGIN_MODULES and not m.name.endswith("__main__")]
for name in names:
    importlib.import_module(name)
seen["all"] = [name for name in ("mitsuba", "drjit") if name in sys.modules]
seen["count"] = len(names)
print(json.dumps(seen))
"""


def test_importing_simgi_and_recon_loads_no_renderer():
    cp = subprocess.run([sys.executable, "-c", "import simgi, recon, sys; print('mitsuba' in sys.modules)"],
                        capture_output=True, text=True, cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                        timeout=120)
    assert cp.returncode == 0, cp.stderr
    assert cp.stdout.strip() == "False"


def test_importing_every_module_loads_no_renderer():
    """Every module of simgi and recon (simgi.mitsuba included, its plugin modules aside) imports without
    loading mitsuba or drjit: the renderer is loaded when a scene is built."""
    cp = subprocess.run([sys.executable, "-c", _IMPORT_ALL], capture_output=True, text=True, cwd=REPO,
                        env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=300)
    assert cp.returncode == 0, cp.stderr
    seen = json.loads(cp.stdout.strip().splitlines()[-1])
    assert seen["plain"] == [False, False]
    assert seen["all"] == [] and seen["count"] > 50


def _renderer_imports(path: Path) -> list[str]:
    """``file:line`` of every import of mitsuba/drjit in ``path`` (statements and ``import_module`` calls)."""
    hits = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        elif isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant):
            f = node.func
            fname = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            if fname in ("import_module", "__import__") and isinstance(node.args[0].value, str):
                names = [node.args[0].value]
        if any(n.split(".")[0] in RENDERER_LIBRARIES for n in names):
            hits.append(f"{path.relative_to(REPO)}:{node.lineno}")
    return hits


def test_only_simgi_mitsuba_imports_the_renderer():
    inside = REPO / "simgi" / "mitsuba"
    hits = [h for pkg in ("simgi", "recon") for p in sorted((REPO / pkg).rglob("*.py"))
            if not p.is_relative_to(inside) for h in _renderer_imports(p)]
    assert hits == []
    assert _renderer_imports(inside / "camera.py")  # the scan does see imports
