"""The README's Python example runs as written, on a short rendered sequence of the open patch."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: Frames of the sequence the example runs on (the README renders 40; fewer keep the test short).
FRAMES = 12


def readme_example() -> str:
    """The README's first ``python`` code block."""
    m = re.search(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    assert m, "README.md has no python example"
    return m.group(1)


def test_readme_example_runs(tmp_path, monkeypatch, capsys):
    from simgi.config import load_scene
    from simgi.dataset import render_dataset

    code = readme_example()
    assert 'simgi.dataset.open("ds")' in code and 'reconstruct(ds, RunConfig(), "run")' in code
    render_dataset(load_scene(REPO / "scenes" / "open_stomach.toml", ["render.spp=4"]), tmp_path / "ds",
                   frames=FRAMES, quiet=True)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out.split()
    assert out[0] == str(FRAMES) and out[1:3] == ["frames", "registered"]
    ate_mm, map_mm = float(out[-2]), float(out[-1])
    assert 0 <= ate_mm < 1.0 and 0 < map_mm < 5.0  # sane scores, not a figure: the gate checks figures
