"""Camera path estimated from the frames alone (recon.pipeline, poses "estimate"), per camera and scene.

    .venv/bin/python bench/bench_poses.py [--presets naneye,voyager,potensic] [--frames 100] [--scenes open,closed]

For each preset and scene (the validation's sequences: ``scenes/open_stomach.toml`` and the static closed
stomach, seed 0, preview at 16 spp, cached in ``bench/_work/cache``): one ``recon.pipeline.reconstruct`` with the
estimated path (near-light SfS, structure from motion with pycolmap, metric scale from the SfS depth), then the
same depth maps fused along the TRUE path (an oracle row: ``depth_dir`` = the first run's depth, ``poses="gt"``),
both scored by ``recon.evaluate``. Reported: registered frames, ATE after Sim(3) and SE(3) (mm, % of the true
path length), RPE, metric scale error and spread, map RMS with the estimated path over the oracle's, and the
SfM time per frame beside the camera's frame interval. A row finished earlier (``bench/_work/poses/rows.json``,
else the committed ``poses.json``) is reused when its scene's hash is the current one (``--fresh`` reruns the
selected rows); rows of presets and scenes not selected are kept, each with the date it was measured.
Writes ``bench/results/poses.md`` and ``bench/results/poses.json``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from simgi.io import atomic_write_text, json_text  # noqa: E402

WORK = REPO / "bench" / "_work"
#: Targets of the camera path (issue: estimated path by default).
TARGET_REGISTERED_PCT = 95.0
TARGET_ATE_PCT = 0.5
TARGET_SCALE_ERR_PCT = 5.0
TARGET_MAP_RATIO = 1.15


def one_row(preset: str, scene: str, frames: int, features: str, work: Path) -> dict:
    """Render (cached), reconstruct with the estimated path and with the true path, score both."""
    import dataclasses

    import simgi.dataset
    from recon.pipeline import RunConfig
    from recon.sfm import SfmOptions
    from recon.validate.cache import ensure_rendered
    from recon.validate.pipeline import reconstruct_and_score

    cfg = scene_cfg(preset, scene)
    t0 = time.perf_counter()
    ds_path, _ = ensure_rendered(cfg, frames, WORK / "cache", quiet=False)
    t_render = time.perf_counter() - t0
    fps = simgi.dataset.open(ds_path, verify_checksums=False).camera.fps
    run_cfg = RunConfig(poses="estimate", features=features, sfm=SfmOptions())
    out = work / f"{preset}-{scene}-{features}"
    est = reconstruct_and_score(ds_path, list(range(frames)), run_cfg, out / "estimate")
    oracle = reconstruct_and_score(ds_path, list(range(frames)),
                                   dataclasses.replace(run_cfg, poses="gt", depth_dir=str(out / "estimate" / "depth")),
                                   out / "oracle")
    p = est.get("path") or {}
    t = est.get("timings") or {}
    return {"preset": preset, "scene": scene, "features": features, "frames": frames, "fps": fps,
            "config_hash": cfg.hash(), "measured": dt.date.today().isoformat(),
            "frame_interval_ms": 1000.0 / fps, "render_s": t_render, "error": est.get("error"),
            "registered": p.get("registered"), "of": p.get("of"), "registered_pct": p.get("registered_pct"),
            "ate_sim3_mm": p.get("ate_sim3_mm"), "ate_sim3_pct": p.get("ate_sim3_pct"),
            "ate_se3_mm": p.get("ate_se3_mm"), "ate_se3_pct": p.get("ate_se3_pct"),
            "path_length_mm": p.get("path_length_mm"), "rpe_mm": p.get("rpe_mm"), "rpe_deg": p.get("rpe_deg"),
            "scale_error_pct": p.get("scale_error_pct"), "scale_spread": p.get("scale_spread"),
            "map_rms_mm_est": est.get("map_rms_mm"), "map_rms_pct_est": est.get("map_rms_pct"),
            "map_rms_mm_oracle": oracle.get("map_rms_mm"), "map_rms_pct_oracle": oracle.get("map_rms_pct"),
            "map_ratio": (est["map_rms_mm"] / oracle["map_rms_mm"]) if oracle.get("map_rms_mm") else None,
            "depth_rms_pct": est.get("depth_rms_pct"), "sfm_s": t.get("sfm_s"),
            "sfm_ms_per_frame": 1000.0 * t.get("sfm_s", float("nan")) / frames,
            "sfs_ms_per_frame": 1000.0 * t.get("sfs_s", float("nan")) / frames,
            "left_out": est.get("left_out")}


def scene_cfg(preset: str, scene: str):
    """The resolved scene a row of (preset, scene) renders: seed 0, the validation's settings."""
    from recon.validate.plan import Plan, scene_config

    return scene_config(scene, preset, 0, Plan(cameras=(preset,), repeats=1))


def _f(v, fmt=".2f") -> str:
    return "-" if v is None else format(v, fmt)


def table(rows: list[dict], note: str = "") -> str:
    """The markdown report of the rows, with ``note`` (how the machine was loaded, what was left out) at its end."""
    import datetime as dt
    import os

    out = [f"# Camera path from the frames alone ({dt.date.today().isoformat()}, {os.cpu_count()} cores)", "",
           "`.venv/bin/python bench/bench_poses.py`: recon.pipeline with the estimated path (pycolmap SfM, metric "
           "scale from near-light SfS) on the validation's sequences (seed 0, preview, 16 spp); the oracle map fuses "
           "the same depth maps along the true path. ATE % is of the true path length.", "",
           f"Targets: registered >= {TARGET_REGISTERED_PCT:g} %, ATE Sim(3) <= {TARGET_ATE_PCT:g} % of the path, "
           f"|scale error| <= {TARGET_SCALE_ERR_PCT:g} %, map RMS (estimated path) <= {TARGET_MAP_RATIO:g} x the "
           "oracle's.", "",
           "| camera | scene | features | registered | path mm | ATE Sim(3) mm (%) | ATE SE(3) mm (%) | RPE mm / deg "
           "| scale error % (spread) | map RMS mm: estimated / true path (ratio) | SfM ms per frame (interval) "
           "| targets met | measured |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        met = []
        if r.get("registered_pct") is not None:
            met.append(r["registered_pct"] >= TARGET_REGISTERED_PCT)
        if r.get("ate_sim3_pct") is not None:
            met.append(r["ate_sim3_pct"] <= TARGET_ATE_PCT)
        if r.get("scale_error_pct") is not None:
            met.append(abs(r["scale_error_pct"]) <= TARGET_SCALE_ERR_PCT)
        if r.get("map_ratio") is not None:
            met.append(r["map_ratio"] <= TARGET_MAP_RATIO)
        ok = f"{sum(met)}/4" if len(met) == 4 else f"{sum(met)}/4 (error: {r.get('error')})"
        out.append(
            f"| {r['preset']} | {r['scene']} | {r['features']} | {r.get('registered')}/{r.get('of')} "
            f"| {_f(r.get('path_length_mm'), '.1f')} | {_f(r.get('ate_sim3_mm'), '.3f')} ({_f(r.get('ate_sim3_pct'))}) "
            f"| {_f(r.get('ate_se3_mm'), '.3f')} ({_f(r.get('ate_se3_pct'))}) "
            f"| {_f(r.get('rpe_mm'), '.3f')} / {_f(r.get('rpe_deg'), '.3f')} "
            f"| {_f(r.get('scale_error_pct'), '+.2f')} ({_f(r.get('scale_spread'), '.3f')}) "
            f"| {_f(r.get('map_rms_mm_est'), '.3f')} / {_f(r.get('map_rms_mm_oracle'), '.3f')} "
            f"({_f(r.get('map_ratio'), '.3f')}) "
            f"| {_f(r.get('sfm_ms_per_frame'), '.0f')} ({_f(r.get('frame_interval_ms'), '.1f')}) | {ok} "
            f"| {r.get('measured', 'before 2026-12-22')} |")
    out += ["", "Scale spread: median absolute deviation of log(SfS depth / SfM depth) over the triangulated points. "
            "SfM time is wall time on this machine's cores (all threads), rendering excluded."]
    if note:
        out += ["", note]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="naneye,voyager,potensic")
    ap.add_argument("--scenes", default="open,closed")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--features", default="raw", help="raw, undistorted or both (comma-separated)")
    ap.add_argument("--fresh", action="store_true", help="rerun rows finished earlier")
    ap.add_argument("-o", "--out", default=str(REPO / "bench" / "results" / "poses.md"))
    ap.add_argument("--note", default="", help="a line for the report's end (e.g. what else ran on the machine)")
    a = ap.parse_args(argv)
    work = WORK / "poses"
    work.mkdir(parents=True, exist_ok=True)
    saved = work / "rows.json"
    committed = Path(a.out).with_suffix(".json")
    source = next((f for f in (saved, committed) if f.exists()), None)
    rows = json.loads(source.read_text()) if source else []
    feats = ("raw", "undistorted") if a.features == "both" else tuple(a.features.split(","))
    for preset in a.presets.split(","):
        for scene in a.scenes.split(","):
            h = scene_cfg(preset, scene).hash()
            for feat in feats:
                key = (preset, scene, feat, a.frames)
                same = [r for r in rows if (r["preset"], r["scene"], r["features"], r["frames"]) == key]
                if same and not a.fresh and all(r.get("config_hash") == h for r in same):
                    continue
                print(f"[poses] {preset} {scene} {feat} {a.frames} frames ...", flush=True)
                row = one_row(preset, scene, a.frames, feat, work)
                rows = [r for r in rows if r not in same] + [row]
                atomic_write_text(saved, json_text(rows))
                print(f"[poses] {row}", flush=True)
    order = {name: k for k, name in enumerate(("naneye", "voyager", "potensic", "open", "closed"))}
    keep = sorted((r for r in rows if r["frames"] == a.frames),
                  key=lambda r: (order.get(r["preset"], 9), order.get(r["scene"], 9), r["features"]))
    atomic_write_text(Path(a.out), table(keep, a.note))
    atomic_write_text(Path(a.out).with_suffix(".json"), json_text(keep))
    print(table(keep, a.note))
    for line in target_lines(keep):
        print(line)
    return 0


def target_lines(rows: list[dict]) -> list[str]:
    """``<!-- target {...} -->`` lines for make bench's targets table (bench/run.py), one per figure and row."""
    out = []
    for r in rows:
        where = f"{r['preset']} {r['scene']} ({r['features']} features, {r['frames']} frames)"
        for name, key, limit, higher, of in (
                (f"registered >= {TARGET_REGISTERED_PCT:g} %", "registered_pct", TARGET_REGISTERED_PCT, True, float),
                (f"ATE Sim(3) <= {TARGET_ATE_PCT:g} % of the path", "ate_sim3_pct", TARGET_ATE_PCT, False, float),
                (f"|metric scale error| <= {TARGET_SCALE_ERR_PCT:g} %", "scale_error_pct", TARGET_SCALE_ERR_PCT, False,
                 abs),
                (f"map RMS, estimated path <= {TARGET_MAP_RATIO:g} x true path", "map_ratio", TARGET_MAP_RATIO, False,
                 float)):
            v = r.get(key)
            d = {"target": f"camera path {where}: {name}", "measured": "-" if v is None else f"{v:.3g}",
                 "met": None if v is None else bool(of(v) >= limit if higher else of(v) <= limit)}
            if v is not None:
                d.update(value=float(of(v)), limit=float(limit), higher_is_better=higher)
            out.append(f"<!-- target {json.dumps(d)} -->")
        d = {"target": f"SfM time per frame, {where}", "met": None,
             "measured": f"{r.get('sfm_ms_per_frame', float('nan')):.0f} ms (frame interval "
                         f"{r['frame_interval_ms']:.1f} ms)", "note": "reported beside the frame interval"}
        out.append(f"<!-- target {json.dumps(d)} -->")
    return out


if __name__ == "__main__":
    raise SystemExit(main())
