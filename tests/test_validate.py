"""Tests of recon.validate: cache by scene hash, the aggregation, the report files, the CLI's user errors,
and the peristalsis sweep's invariant (amplitude 0 gives exactly the static figures)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from recon.pipeline import RunConfig, check_config
from recon.validate import experiments as ex
from recon.validate import plan as vp
from recon.validate import plots as pl
from recon.validate import report as rp


def test_mean_std_known_values():
    mu, sd, n = ex.mean_std([1.0, 2.0, 3.0, float("nan"), None])
    assert (mu, n) == (2.0, 3)
    assert sd == pytest.approx(1.0)  # sample std of 1, 2, 3
    assert ex.mean_std([5.0]) == (5.0, 0.0, 1)
    mu, sd, n = ex.mean_std([float("nan")])
    assert math.isnan(mu) and n == 0


def _rec(**kw):
    base = {"experiment": "fig9", "camera": "naneye", "scene": "open", "label": "near-light/fusion", "group": 1,
            "map_rms_pct": 1.0, "map_rms_mm": 0.2, "depth_rms_pct": 3.0, "depth_rms_mm": 0.6,
            "depth_alignment": "none", "map_alignment": "icp-rigid", "registered": None, "of": 1, "error": None}
    base.update(kw)
    return base


def test_stage_seconds_adds_up_each_route():
    """The report's time split: SfS and SfM from each run's timings, the mosaic route as a whole, scoring as
    the rest of each record's time; renders (no ``seconds`` dict) are not reconstructions."""
    recs = [_rec(seconds={"reconstruct": 10.0, "total": 14.0}, timings={"sfs_s": 6.0, "sfm_s": 3.0}),
            _rec(label="tsai-shah/mosaic", seconds={"reconstruct": 20.0, "total": 21.0}, timings={"sfs_s": 15.0}),
            _rec(experiment="fig10", method="tsai-shah/depth", seconds={"reconstruct": 2.0, "total": 2.5},
                 timings={"sfs_s": 1.5}),
            {"experiment": "render", "seconds": 99.0}]
    assert ex.stage_seconds(recs) == {"near-light SfS": 6.0, "structure from motion": 3.0,
                                      "mosaic route (stitch + Tsai-Shah)": 20.0, "Tsai-Shah per frame": 1.5,
                                      "scoring": 5.5}


def test_summarise_groups_repeats_and_pairs_paper_figures():
    recs = [_rec(map_rms_pct=1.0), _rec(map_rms_pct=3.0), _rec(group=50, map_rms_pct=4.0),
            _rec(group=50, map_rms_pct=float("nan"), error="could not be stitched"),
            _rec(experiment="fig10", method="near-light/fusion", ablation="-vignetting", group=50,
                 depth_rms_pct=9.0)]
    s = ex.summarise(recs)
    rows = {r["group"]: r for r in s["fig9"]}
    assert rows[1]["map_rms_pct"] == 2.0 and rows[1]["map_rms_pct_std"] == pytest.approx(math.sqrt(2))
    assert rows[1]["paper_rms_pct"] == 2.2 and rows[50]["paper_rms_pct"] == 2.6
    assert rows[50]["n_map"] == 1 and rows[50]["n_depth"] == 2 and rows[50]["repeats"] == 2
    assert rows[50]["errors"] == ["could not be stitched"]
    assert s["fig10"][0]["depth_rms_pct"] == 9.0 and s["fig10"][0]["ablation"] == "-vignetting"


def test_tables_show_a_spread_only_over_two_or_more_repeats():
    one = ex.summarise([_rec(map_rms_pct=1.5)])
    two = ex.summarise([_rec(map_rms_pct=1.0), _rec(map_rms_pct=3.0)])
    assert rp.fig9_rows(one)[0][4] == "1.50" and rp.fig9_rows(two)[0][4] == "2.00 ± 1.41"


def test_run_config_rejects_impossible_routes():
    check_config(RunConfig())
    check_config(RunConfig(sfs="tsai-shah", map="mosaic"))
    for bad in (RunConfig(sfs="near-light", map="mosaic"), RunConfig(sfs="tsai-shah", map="fusion"),
                RunConfig(sfs="nope"), RunConfig(map="fusion", poses="none"), RunConfig(max_side=0),
                RunConfig(voxel_mm=0.0), RunConfig(albedo=float("nan"))):
        with pytest.raises(ValueError):
            check_config(bad)
    assert RunConfig(vignetting=False, unsharp=False).label() == "near-light/fusion -vignetting -unsharp"
    assert RunConfig(poses="gt").label() == "near-light/fusion (true poses)"
    assert RunConfig(sfs="tsai-shah", map="none").label() == "tsai-shah/depth"


def test_plan_checks_and_scene_overrides():
    with pytest.raises(ValueError, match="olympus"):
        vp.check_plan(vp.Plan(cameras=("olympus",)))
    with pytest.raises(ValueError, match="--groups"):
        vp.check_plan(vp.Plan(groups=(0, 5)))
    q = vp.quick_plan()
    assert q.cameras == ("naneye",) and q.ablation_group == 10 and q.n_frames == 10
    cfg = vp.scene_config("closed", "voyager", 2, q)
    assert cfg.camera.preset == "voyager" and cfg.seed == 2 and cfg.anatomy.seed == 2
    assert not cfg.peristalsis.enabled and cfg.render.spp == 4
    assert vp.scene_config("open", "naneye", 0, q).anatomy.kind == "open"


def test_interrupted_run_resumes_finished_jobs(tmp_path, monkeypatch):
    """Jobs whose records are in records.partial.json (same plan) are not run again; another plan's are."""
    calls = []

    def fake_job(job):
        calls.append((job.camera, job.repeat))
        return [_rec(camera=job.camera, repeat=job.repeat, map_rms_pct=float(job.repeat))]

    monkeypatch.setattr(ex, "run_job", fake_job)
    plan = vp.Plan(cameras=("naneye", "voyager"), groups=(1,), repeats=2)
    first = ex.run_plan(dataclasses.replace(plan, cameras=("naneye",)), tmp_path, tmp_path / "w", overlay_dir=tmp_path)
    assert calls == [("naneye", 0), ("naneye", 1)]
    calls.clear()
    recs = ex.run_plan(plan, tmp_path, tmp_path / "w", overlay_dir=tmp_path)
    assert calls == [("voyager", 0), ("voyager", 1)]
    assert recs[:2] == first and len(recs) == 4
    calls.clear()
    ex.run_plan(dataclasses.replace(plan, spp=8), tmp_path, tmp_path / "w", overlay_dir=tmp_path)
    assert len(calls) == 4                                     # another plan: nothing reused
    (tmp_path / ex.PARTIAL_NAME).write_text("{not json")
    calls.clear()
    ex.run_plan(plan, tmp_path, tmp_path / "w", overlay_dir=tmp_path)
    assert len(calls) == 4                                     # unreadable file: ignored


def test_merge_joins_reports_and_refuses_a_job_twice(tmp_path, capsys):
    """recon validate --merge: one report from finished ones (one camera per machine); a job twice is an error."""
    from recon.cli import main

    plan = dataclasses.asdict(vp.Plan(repeats=1, groups=(1,)))
    for name, cam, reps in (("a", "voyager", (0,)), ("b", "naneye", (0, 1))):
        d = tmp_path / name
        d.mkdir()
        recs = [_rec(camera=cam, repeat=r, map_rms_pct=1.0 + r) for r in reps]
        (d / "results.json").write_text(json.dumps({"plan": plan, "records": recs}))
        (d / f"overlay-{cam}.png").write_bytes(b"png")
    assert main(["validate", "--merge", str(tmp_path / "a"), str(tmp_path / "b"), "-o", str(tmp_path / "m")]) == 0
    res = json.loads((tmp_path / "m" / "results.json").read_text())
    assert res["plan"]["cameras"] == ["naneye", "voyager"] and res["plan"]["repeats"] == 2
    rows = {r["camera"]: r for r in res["summary"]["fig9"]}
    assert rows["naneye"]["map_rms_pct"] == 1.5 and rows["naneye"]["n_map"] == 2 and rows["voyager"]["n_map"] == 1
    assert (tmp_path / "m" / "overlay-naneye.png").exists() and "overlay-voyager.png" in res["overlays"]
    assert main(["validate", "--merge", str(tmp_path / "b"), str(tmp_path / "b"), "-o", str(tmp_path / "m2")]) == 2
    assert main(["validate", "--merge", str(tmp_path / "nope"), "-o", str(tmp_path / "m3")]) == 2
    err = capsys.readouterr().err
    assert "also in" in err and "nope" in err and "Traceback" not in err


def test_cli_user_errors_exit_2(tmp_path, capsys):
    from recon.cli import main

    assert main(["validate", "-o", str(tmp_path), "--cameras", "olympus"]) == 2
    assert main(["validate", "-o", str(tmp_path), "--groups", "1,x"]) == 2
    assert main(["validate", "-o", str(tmp_path), "--stress", "peristalsis", "--amplitudes", "0,2"]) == 2
    err = capsys.readouterr().err
    assert "olympus" in err and "Traceback" not in err


def test_markdown_to_html_tables_images():
    text = "# T\n\n| a | b |\n|---|---|\n| 1 | **2** |\n\n![x](fig9.png)\n- item `c`\n  more\n"
    h = rp.markdown_to_html(text)
    assert "<h1>T</h1>" in h and "<th>a</th>" in h and "<td><b>2</b></td>" in h
    assert "<img alt='x' src='fig9.png'>" in h and "<li>item <code>c</code> more</li>" in h


def test_write_report_files_and_summary(tmp_path):
    recs = [_rec(), _rec(group=10, map_rms_pct=2.0),
            _rec(experiment="fig10", method="near-light/fusion", ablation="full", group=10),
            _rec(experiment="fig10", method="near-light/fusion", ablation="-vignetting", group=10, depth_rms_pct=6.0)]
    s = ex.summarise(recs)
    sweep = {"camera": "naneye", "n_frames": 3, "seed": 0, "amplitude0_equals_static": True,
             "amplitude0_max_abs_diff": 0.0, "compared": ["map_rms_mm"],
             "rows": [{"case": c, "amplitude": a, "map_rms_mm": 1.0 + k, "map_rms_pct": 2.0 + k, "depth_rms_pct": 3.0,
                       "ts_depth_rms_pct": 9.0, "stitch_registered": 3 - k, "stitch_share": (3 - k) / 3,
                       "fusion_used": 3, "fusion_share": 1.0, "n_frames": 3}
                      for k, (c, a) in enumerate([("static", None), ("a=0", 0.0), ("a=0.4", 0.4)])]}
    files = rp.write_report(tmp_path, dataclasses_plan(), recs, s, sweep, {"total": 1.0})
    for f in files.values():
        assert (tmp_path / f).stat().st_size > 0
    md = (tmp_path / "report.md").read_text()
    assert "2.2" in md and "-vignetting" in md and "icp-rigid" in md and "Amplitude 0 equals the static" in md
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["summary"]["fig9"][0]["paper_rms_pct"] in (2.2, None)
    table = rp.summary_table(s, sweep)
    assert "near-light/fusion" in table and "amplitude 0 equals static: True" in table


def dataclasses_plan():
    import dataclasses

    return dataclasses.asdict(vp.quick_plan())


TINY = vp.Plan(cameras=("naneye",), groups=(2,), repeats=1, quality="preview", spp=1, max_side=16)


@pytest.fixture(scope="module")
def static_and_zero(tmp_path_factory):
    """The closed stomach (2 frames, 1 spp) static and with peristalsis on at amplitude 0, in one cache."""
    from recon.validate.cache import ensure_rendered

    d = tmp_path_factory.mktemp("amp0")
    cfgs = [vp.scene_config("closed", "naneye", 0, TINY, extra) for extra in
            (("peristalsis.enabled=false",), ("peristalsis.enabled=true", "peristalsis.amplitude=0"))]
    return [ensure_rendered(c, 2, d / "cache") for c in cfgs], cfgs, d


def test_amplitude_zero_equals_static_data_and_depth(static_and_zero):
    from recon.validate.pipeline import reconstruct_and_score

    (static, r1), (zero, r2) = static_and_zero[0]
    assert r1 and r2 and static != zero  # two cache entries (different scene hashes)
    for kind in ("rgb", "depth", "normal"):
        for i in range(2):
            assert (static / kind / f"{i:06d}.png").read_bytes() == (zero / kind / f"{i:06d}.png").read_bytes()
    d = static_and_zero[2]
    cfg = RunConfig(sfs="near-light", map="none", poses="none", max_side=16)
    a = reconstruct_and_score(static, [0, 1], cfg, d / "s")
    b = reconstruct_and_score(zero, [0, 1], cfg, d / "z")
    assert np.isfinite(a["depth_rms_mm"]) and a["depth_rms_mm"] == b["depth_rms_mm"]
    assert a["depth_frames_rms_pct"] == b["depth_frames_rms_pct"]


def test_cache_reuses_by_scene_hash(static_and_zero):
    from recon.validate.cache import cache_path, ensure_rendered, is_complete

    (p, _), _ = static_and_zero[0]
    cfg = static_and_zero[1][0]
    d = static_and_zero[2]
    assert p == cache_path(cfg, 2, d / "cache") and is_complete(p, cfg)
    path, rendered = ensure_rendered(cfg, 2, d / "cache")
    assert path == p and rendered is False
    other = vp.scene_config("closed", "naneye", 1, TINY, ("peristalsis.enabled=false",))
    assert not is_complete(cache_path(other, 2, d / "cache"), other)
    assert not is_complete(p, other)


@pytest.mark.slow
def test_stress_sweep_amplitude_zero_equals_static(tmp_path):
    """The whole sweep (map, Tsai-Shah, stitcher, fusion usability) on 3 frames: amplitude 0 = static."""
    from recon.validate.stress import run_sweep

    sweep = run_sweep((0.0, 0.4), "naneye", 3, TINY, tmp_path / "cache", tmp_path / "work")
    static, zero, strong = sweep["rows"]
    assert static["case"] == "static" and zero["amplitude"] == 0.0
    for k in ("map_rms_mm", "depth_rms_mm", "ts_depth_rms_pct", "stitch_registered", "fusion_used"):
        assert zero[k] == static[k], k
    assert sweep["amplitude0_equals_static"] is True
    assert np.isfinite(strong["map_rms_mm"])


def _ablation_recs(repeats: int, group: int = 10) -> list[dict]:
    return [_rec(experiment="fig10", method="near-light/fusion", ablation=a, group=group,
                 depth_rms_pct=5.0 + k + 0.3 * r) for r in range(repeats)
            for k, a in enumerate(("full", "-specular", "-vignetting", "-unsharp"))] + \
        [_rec(group=group, map_rms_pct=2.0 + 0.1 * r) for r in range(repeats)]


def test_small_run_report_says_what_it_cannot_show(tmp_path, capsys):
    """A --quick run (1 repeat, ablations at 10 frames, 4 spp): the report, under Fig. 10 and at the top, and the
    printed table say the ablation differences are not evidence; a run with repeats and 50 frames does not."""
    quick = dataclasses_plan()
    recs = _ablation_recs(1)
    s = ex.summarise(recs)
    rp.write_report(tmp_path / "q", quick, recs, s, None, {"total": 1.0})
    md = (tmp_path / "q" / "report.md").read_text()
    fig10 = md[md.index("## Fig. 10"):]
    for text in ("What this run can and cannot show", "1 repeat", "no spread", "ablations at 10 frames",
                 "4 spp", "cannot show which preprocessing step helps", "--repeats 3"):
        assert text in fig10, text
    assert md.index("What this run can and cannot show") < md.index("## Experiment design")
    assert "not evidence" in rp.summary_table(s, None, quick)
    big = dataclasses.asdict(vp.Plan(cameras=("naneye",), groups=(1, 50), repeats=3, spp=16))
    recs3 = _ablation_recs(3, group=50)
    s3 = ex.summarise(recs3)
    assert rp.small_run_caveat(big, s3) is None
    rp.write_report(tmp_path / "b", big, recs3, s3, None, {"total": 1.0})
    assert "What this run can and cannot show" not in (tmp_path / "b" / "report.md").read_text()
    assert "not evidence" not in rp.summary_table(s3, None, big)
    # each limit is named on its own: 3 repeats at 10 frames still gets the caveat, for the group size only
    only_group = rp.small_run_caveat(dataclasses.asdict(vp.Plan(groups=(1, 10), repeats=3, spp=16)),
                                     ex.summarise(_ablation_recs(3)))
    assert "ablations at 10 frames" in only_group and "repeat" not in only_group.split("This is a small run:")[1][:40]


def test_fig10_and_fig9_draw_no_error_bars_from_one_repeat():
    from matplotlib.container import BarContainer

    def bars(ax):
        return [c for c in ax.containers if isinstance(c, BarContainer)]

    one, three = ex.summarise(_ablation_recs(1)), ex.summarise(_ablation_recs(3))
    fig = pl.fig10_figure(one)
    ax = fig.axes[0]
    assert len(bars(ax)) == 4 and all(c.errorbar is None for c in bars(ax)) and "1 repeat" in ax.get_title()
    fig = pl.fig10_figure(three)
    ax = fig.axes[0]
    assert all(c.errorbar is not None for c in bars(ax)) and "1 repeat" not in ax.get_title()
    assert not [c for c in pl.fig9_figure(one).axes[0].containers if c.has_yerr]
    assert [c for c in pl.fig9_figure(three).axes[0].containers if c.has_yerr]
    import matplotlib.pyplot as plt

    plt.close("all")


def test_path_table_pairs_each_estimated_map_with_its_oracle():
    def rec(poses, rep, mm, path=None):
        return {"experiment": "fig9", "camera": "naneye", "scene": "open", "group": 50, "repeat": rep,
                "label": "near-light/fusion" + (" (true poses)" if poses == "gt" else ""), "poses": poses,
                "map_rms_mm": mm, "path": path}

    recs = [rec("estimate", 0, 1.2, {"registered_pct": 100.0, "ate_sim3_pct": 0.4, "scale_error_pct": 2.0}),
            rec("gt", 0, 1.0),
            rec("estimate", 1, 1.1, {"registered_pct": 90.0, "ate_sim3_pct": 0.6, "scale_error_pct": -2.0}),
            rec("gt", 1, 1.0)]
    rows = ex.summarise(recs)["paths"]
    assert len(rows) == 1 and rows[0]["repeats"] == 2
    r = rows[0]
    assert r["registered_pct"] == 95.0 and r["ate_sim3_pct"] == pytest.approx(0.5)
    assert r["map_ratio"] == pytest.approx(1.15) and r["n_ratio"] == 2
    assert rp.path_rows({"paths": rows})[0][3] == "95.0 ± 7.1"


def test_near_light_depth_of_a_frame_does_not_depend_on_its_group(tmp_path):
    """The validation reads a smaller group's (and the true-pose run's) SfS depth from the largest group's run:
    valid because near-light SfS solves each frame from the run's earlier frames only, so a group of the first
    frames computes the same depth. Shown on the analytic 3-frame sequence, and the reused run scores as the
    recomputed one (to the depth encoding's 0.01 mm); a group that is not a prefix is solved afresh, and
    without the warm start any group's frames are the same."""
    from tests.conftest import analytic_moving_dataset

    ds = analytic_moving_dataset(tmp_path / "ds", seed=3)
    oracle = RunConfig(sfs="near-light", map="fusion", poses="gt", max_side=32)
    big = ex.reconstruct_and_score(ds, [0, 1, 2], oracle, tmp_path / "g3")
    small = ex.reconstruct_and_score(ds, [0, 1], oracle, tmp_path / "g2")
    for i in (0, 1):
        assert (tmp_path / "g3" / "depth" / f"{i:06d}.png").read_bytes() == \
            (tmp_path / "g2" / "depth" / f"{i:06d}.png").read_bytes()
    reused = ex._run_near_light_reusing_depth(ds, [0, 1], oracle, tmp_path / "g2r", (tmp_path / "g3" / "depth", 3),
                                              quiet=True)
    assert reused["label"] == small["label"] == "near-light/fusion (true poses)"
    assert reused["depth_from"] == "g3" and big["error"] is None and small["error"] is None
    assert math.isclose(reused["map_rms_mm"], small["map_rms_mm"], rel_tol=1e-3, abs_tol=0.01)
    assert math.isclose(reused["depth_rms_mm"], small["depth_rms_mm"], abs_tol=0.01)
    # not a prefix of the earlier run: frame 2 would start from frame 1's depth there, afresh here
    later = ex._run_near_light_reusing_depth(ds, [1, 2], oracle, tmp_path / "g12", (tmp_path / "g3" / "depth", 3),
                                             quiet=True)
    assert "depth_from" not in later
    cold = dataclasses.replace(oracle, warm_start=0)
    ex.reconstruct_and_score(ds, [0, 1, 2], cold, tmp_path / "c3")
    ex.reconstruct_and_score(ds, [1, 2], cold, tmp_path / "c2")
    for i in (1, 2):
        assert (tmp_path / "c3" / "depth" / f"{i:06d}.png").read_bytes() == \
            (tmp_path / "c2" / "depth" / f"{i:06d}.png").read_bytes()
    # a folder without the group's frames is not used
    fresh = ex._run_near_light_reusing_depth(ds, [0, 1], oracle, tmp_path / "g2f", (tmp_path / "g12" / "depth", 3),
                                             quiet=True)
    assert "depth_from" not in fresh


def test_default_workers_one_per_core_at_most_one_per_job(monkeypatch):
    """recon validate's default worker count: the usable cores, capped at the (camera, repeat) jobs."""
    import os

    from recon.validate.experiments import default_workers
    from recon.validate.plan import Plan

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    assert default_workers(Plan(cameras=("naneye",), repeats=1)) == 1
    assert default_workers(Plan(cameras=("naneye", "voyager"), repeats=3)) == 2
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(16)), raising=False)
    assert default_workers(Plan(cameras=("naneye", "voyager", "potensic"), repeats=3)) == 9
