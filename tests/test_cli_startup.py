"""The command lines start fast: building their parsers imports no heavy library that only some commands use."""

from __future__ import annotations

import subprocess
import sys

import pytest

#: Modules that cost the command line seconds to import and that no parser needs.
HEAVY = ("scipy.optimize", "scipy.spatial", "mitsuba", "pycolmap", "pyvista", "matplotlib")


@pytest.mark.parametrize("cli", ["simgi.cli", "recon.cli"])
def test_help_imports_no_heavy_library(cli):
    code = (f"import sys\nfrom {cli} import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            f"print('HEAVY:' + ','.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    heavy = out.strip().splitlines()[-1]
    assert heavy == "HEAVY:", f"{cli} --help imported {heavy[len('HEAVY:'):]}"
