"""bench/run.py: the targets table (stated by scripts, derived from two scripts' tables) and the load averages."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _target(**d) -> str:
    return "<!-- target " + json.dumps(d) + " -->"


def _script(lines: list[str]) -> str:
    return "".join(f"print({line!r})\n" for line in lines)


def _run(bench: Path, out: Path, *patterns: str) -> tuple[subprocess.CompletedProcess, str]:
    p = subprocess.run([sys.executable, str(REPO / "bench" / "run.py"), *patterns, "--bench-dir", str(bench), "-o",
                        str(out), "--no-variant-probe", "-q"], capture_output=True, text=True, timeout=60)
    return p, out.read_text() if out.exists() else ""


def _row(text: str, start: str) -> list[str]:
    lines = [ln for ln in text.splitlines() if ln.startswith(f"| {start}")]
    assert len(lines) == 1, (start, lines)
    return [c.strip() for c in lines[0].strip().strip("|").split("|")]


def test_targets_table_from_stated_and_derived_figures(tmp_path):
    bench = tmp_path / "bench"
    bench.mkdir()
    chain = {"key": "preprocess_chain", "interval_ms": 22.727, "cpu_ms": 10.0, "wall_ms": 12.0}
    (bench / "bench_preprocess.py").write_text(_script([
        "| module | naneye |", "|---|---|", "| chain | 10.0 |",
        _target(target="preprocessing within the frame interval (naneye)", measured="10.0 ms cpu", met=True,
                data={**chain, "preset": "naneye", "width": 250, "height": 250}),
        _target(target="preprocessing within the frame interval (potensic)", measured="20.0 ms cpu", met=True,
                data={**chain, "preset": "potensic", "interval_ms": 66.667, "cpu_ms": 20.0, "width": 1280,
                      "height": 720}),
        _target(target="preprocessing within the frame interval (voyager)", measured="60.0 ms cpu", met=True,
                data={**chain, "preset": "voyager", "interval_ms": 66.667, "cpu_ms": 60.0, "width": 720,
                      "height": 480})]))
    (bench / "bench_sfs.py").write_text(_script([
        "| method | image | setting | time (s) | s per megapixel | error on sphere |", "|---|---|---|---|---|---|",
        "| near-light | 128x128 | full | 0.50 | 30.5 | 1 % |",
        "| near-light | 250x250 | solve <= 64 | 0.008 | 0.1 | 2 % |",
        "| near-light | 250x250 | full | 2.00 | 32.0 | 1 % |",
        "| tsai-shah | 128x128 | 300 iterations | 1.0 | 61 | 3 % |"]))
    (bench / "bench_render.py").write_text(_script([
        "## Rendering", _target(target="overhead over bare mi.render <= 10 % (naneye preview)", measured="+50 % cpu",
                                met=False, note="backend 60 ms", value=1.5, limit=1.1),
        _target(target="naneye preview faster than the camera", measured="11 fps", met=False, value=11.0, limit=44.0,
                higher_is_better=True)]))
    p, text = _run(bench, tmp_path / "results.md")
    assert p.returncode == 0, p.stderr
    # stated targets, with the comment lines removed from the script's section
    # a missed target says by how much: value / limit, or limit / value for a minimum
    assert _row(text, "overhead over bare mi.render <= 10 % (naneye preview)")[1:4] == ["+50 % cpu", "**NO**",
                                                                                       "1.36x the limit"]
    assert _row(text, "naneye preview faster than the camera")[2:4] == ["**NO**", "4.00x short"]
    # the target lines stay in their sections as whole HTML comments (invisible; --merge reads them back)
    assert all(ln.startswith("<!-- target {") for ln in text.splitlines() if "<!-- target" in ln)
    assert "| chain | 10.0 |" in text
    # preprocessing + SfS: SfS measured at the preset's size -> verdict; elsewhere a lower bound: only 'missed'
    nan = _row(text, "preprocessing + SfS within the frame interval (naneye")
    assert nan[1].startswith("18 ms = preprocessing 10.0 ms cpu + SfS 8 ms (250x250 solve <= 64)") and nan[2] == "yes"
    pot = _row(text, "preprocessing + SfS within the frame interval (potensic")
    assert pot[2] == "n/a" and pot[3] == "" and "lower bound at 1280x720" in pot[4]
    voy = _row(text, "preprocessing + SfS within the frame interval (voyager")
    assert voy[2:4] == ["**NO**", "1.02x the limit"]  # 60 + 8 > 66.7 even at the lower bound
    # what did not run says so
    assert _row(text, "stitching faster than OpenCV's Stitcher")[1:5] == ["not measured", "n/a", "",
                                                                        "bench_stitch.py did not run"]
    # load average at start / end of each script, in the machine table and the scripts table
    row = _row(text, "load average (1 min) at start / end of bench_sfs.py")
    start, end = (float(x) for x in row[1].split(" / "))
    assert start >= 0 and end >= 0
    assert _row(text, "bench_sfs.py")[1] == "ok"
    # met: 3 stated preprocessing rows + naneye derived; missed: 2 render, voyager derived; n/a: potensic, stitch
    assert "4 met, 3 missed, 2 without a verdict" in text


def test_stitch_table_and_missing_sfs(tmp_path):
    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "bench_stitch.py").write_text(_script([
        "# Stitching", "", "| preset | frames | ours: registered | ours: RMS px | ours: RMS mm | ours: time s | "
        "peer: status | peer: registered | peer: RMS px | peer: RMS mm | peer (as composed): RMS px | peer: time s | "
        "ours <= peer |", "|---" * 13 + "|",
        "| naneye | 100 | 100 | 1.123 | 0.2354 | 28.4 | OK | 100 | 2.729 | 0.5742 | 3.832 | 41.3 | yes |",
        "| potensic | 100 | 100 | 9.02 | 0.9 | 80.0 | OK | 26 | 8.60 | 0.8 | 9.0 | 60.0 | NO |"]))
    (bench / "bench_preprocess.py").write_text(_script([_target(
        target="preprocessing within the frame interval (naneye)", measured="10 ms", met=True,
        data={"key": "preprocess_chain", "preset": "naneye", "interval_ms": 22.7, "cpu_ms": 10.0, "wall_ms": 11.0,
              "width": 250, "height": 250})]))
    p, text = _run(bench, tmp_path / "results.md")
    assert p.returncode == 0, p.stderr
    n = _row(text, "stitching faster than OpenCV's Stitcher (naneye, 100 frames)")
    assert n[1].startswith("28.4 s vs 41.3 s; RMS 1.123 px vs 2.729 px") and n[2] == "yes"
    assert _row(text, "stitching faster than OpenCV's Stitcher (potensic, 100 frames)")[2:4] == ["**NO**",
                                                                                                "1.33x the limit"]
    s = _row(text, "preprocessing + SfS within the frame interval (naneye")
    assert s[2] == "n/a" and "bench_sfs.py did not run" in s[4]
    assert "bench_render.py did not run" in text


def test_merge_takes_scripts_not_run_from_their_saved_runs(tmp_path):
    """Every run keeps each script's outcome; --merge fills results.md with the saved ones not rerun (dated)."""
    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "bench_a.py").write_text(_script(["| a | 1 |"]))
    (bench / "bench_b.py").write_text(_script(["| b | 2 |"]))
    out = tmp_path / "results.md"
    p, _ = _run(bench, out)
    assert p.returncode == 0 and (bench / "_work" / "outcomes" / "bench_a.py.json").exists()
    (bench / "bench_b.py").write_text(_script(["| b | 3 |"]))
    p, text = _run(bench, out, "b")
    assert p.returncode == 0 and "bench_a.py" not in text and "| b | 3 |" in text
    p, text = _run(bench, out, "b", "--merge")
    assert p.returncode == 0 and "| a | 1 |" in text and "| b | 3 |" in text
    assert "| bench_a.py | ok (saved run of " in text and "| bench_b.py | ok |" in text
    assert text.index("## bench_a.py") < text.index("## bench_b.py")
    (bench / "bench_b.py").write_text("raise SystemExit('must not run')\n")
    p, text = _run(bench, out, "--saved-only")
    assert p.returncode == 0 and "| a | 1 |" in text and "| b | 3 |" in text and "must not run" not in text


def test_merge_without_saved_runs_keeps_the_results_file_as_it_was(tmp_path):
    """On a fresh checkout (no bench/_work) --merge takes each script not rerun from results.md itself: its
    section, its Scripts row and its targets, with the verdict and the factor it missed by."""
    import shutil

    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "bench_a.py").write_text(_script([
        "## A table", "", "| a | 1 |",
        _target(target="a fast", measured="3 s", met=False, note="n", value=3.0, limit=2.0),
        _target(target="a rate", measured="5 fps", met=False, value=5.0, limit=20.0, higher_is_better=True),
        _target(target="a ok", measured="1", met=True)]))
    (bench / "bench_b.py").write_text(_script(["| b | 2 |"]))
    out = tmp_path / "results.md"
    p, first = _run(bench, out)
    assert p.returncode == 0
    shutil.rmtree(bench / "_work")
    (bench / "bench_b.py").write_text(_script(["| b | 3 |"]))
    p, text = _run(bench, out, "b", "--merge")
    assert p.returncode == 0, p.stderr
    assert "## A table" in text and "| a | 1 |" in text and "| b | 3 |" in text and "| b | 2 |" not in text
    assert _row(text, "a fast")[2:4] == ["**NO**", "1.50x the limit"]
    assert _row(text, "a rate")[2:4] == ["**NO**", "4.00x short"]
    assert _row(text, "a ok")[2] == "yes"
    assert _row(text, "bench_a.py")[1].startswith("ok (saved run of ")
    assert "1 met, 2 missed" in text
    p, again = _run(bench, out, "b", "--merge")  # and again: nothing lost or doubled
    assert again.count("| a fast |") == 1 and again.count("## bench_a.py") == 1


def test_stitch_target_from_committed_results_when_not_run(tmp_path):
    """Without a bench_stitch.py run, the stitching target is read from bench/results/stitch_*.md, named."""
    bench = tmp_path / "bench"
    (bench / "results").mkdir(parents=True)
    (bench / "bench_a.py").write_text(_script(["| a | 1 |"]))
    (bench / "results" / "stitch_x.md").write_text(
        "| preset | frames | ours (all frames): RMS px | ours: time s | peer: status | peer: RMS px | peer: time s "
        "| ours <= peer |\n|---|---|---|---|---|---|---|---|\n| x | 100 | 1.5 | 20.0 | OK | 2.5 | 30.0 | yes |\n")
    p, text = _run(bench, tmp_path / "results.md")
    row = _row(text, "stitching faster than OpenCV's Stitcher (x, 100 frames)")
    assert p.returncode == 0 and row[1] == "20.0 s vs 30.0 s; RMS 1.5 px vs 2.5 px" and row[2] == "yes"
    assert row[5] == "bench/results/stitch_x.md (committed run)"


def test_stitch_target_prefers_the_committed_speed_comparison(tmp_path):
    """bench/results/stitch_speed.md (compare_stitch_speed.py) gives the presets it has; the others still come
    from their per-preset results."""
    bench = tmp_path / "bench"
    (bench / "results").mkdir(parents=True)
    (bench / "bench_a.py").write_text(_script(["| a | 1 |"]))
    (bench / "results" / "stitch_x.md").write_text(
        "| preset | frames | ours (all frames): RMS px | ours: time s | peer: status | peer: RMS px | peer: time s "
        "| ours <= peer |\n|---|---|---|---|---|---|---|---|\n| x | 100 | 1.5 | 20.0 | OK | 2.5 | 30.0 | yes |\n"
        "| y | 100 | 1.5 | 50.0 | OK | 2.5 | 30.0 | yes |\n")
    (bench / "results" / "stitch_speed.md").write_text(
        "| preset | frames | new s | old s | peer s | new RMS px | peer RMS px | registered new / old / peer |\n"
        "|---|---|---|---|---|---|---|---|\n| y | 100 | 40.0 | 50.0 | 20.0 | 1.4 | n/a | 100 / 100 / 3 |\n")
    p, text = _run(bench, tmp_path / "results.md")
    x = _row(text, "stitching faster than OpenCV's Stitcher (x, 100 frames)")
    y = _row(text, "stitching faster than OpenCV's Stitcher (y, 100 frames)")
    assert p.returncode == 0 and x[2] == "yes" and x[5] == "bench/results/stitch_x.md (committed run)"
    assert y[1] == "40.0 s vs 20.0 s; RMS 1.4 px vs n/a px" and y[2:4] == ["**NO**", "2.00x the limit"]
    assert "peer 3" in y[4] and y[5] == "bench/results/stitch_speed.md (committed run)"


def test_peak_memory_of_each_script(tmp_path):
    """The scripts table gives each script's peak resident memory: a script holding ~200 MiB shows at least that."""
    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "bench_big.py").write_text("import numpy as np\nx = np.ones(200 * 2**20 // 8)\nprint('| big | 1 |')\n")
    (bench / "bench_small.py").write_text("import sys\nprint('| small | 1 |')\nsys.exit(0)\n")
    p, text = _run(bench, tmp_path / "results.md")
    assert p.returncode == 0, p.stderr
    big, small = _row(text, "bench_big.py"), _row(text, "bench_small.py")
    assert float(big[3]) >= 200 and float(small[3]) < float(big[3])
    assert "BENCH_PEAK" not in text and "| big | 1 |" in text
