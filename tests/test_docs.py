"""The README and docs/ link only inside the repository, to files that exist; the README's figure is made by
a script in assets/."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_link_points_inside_the_repository(doc):
    for target in LINK.findall(doc.read_text()):
        assert "://" not in target and not target.startswith("/"), f"{doc.name}: link {target} leaves the repository"
        path = (doc.parent / target.split("#")[0]).resolve()
        assert path.is_relative_to(REPO) and path.exists(), f"{doc.name}: link {target} points at nothing"


def test_the_readme_figure_is_made_by_a_script():
    figs = re.findall(r"!\[[^\]]*\]\((assets/[^)]+)\)", (REPO / "README.md").read_text())
    assert figs
    scripts = " ".join(p.read_text() for d in ("assets", "bench") for p in (REPO / d).glob("*.py"))
    for f in figs:
        assert Path(f).name in scripts, f"{f}: no script in assets/ or bench/ writes it"
