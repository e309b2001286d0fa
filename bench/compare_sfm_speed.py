"""Structure from motion: former options and option variants against the defaults, stage by stage, same frames.

    .venv/bin/python bench/compare_sfm_speed.py [--presets naneye,voyager,potensic] [--frames 50[,100]]
        [--scene closed] [--no-former] [--variant NAME=key:value[,key:value...]]... [-o FILE]

For each frame count and preset: the first ``--frames`` frames of the validation's sequence (seed 0, preview,
16 spp, cached in ``bench/_work/cache``), preprocessed as ``recon run`` does (``recon.pipeline.preprocess``),
then ``recon.sfm.estimate_path`` once with the former options (SIFT from the upsampled first octave at full
resolution, initial pair from 4 deg and 100 inliers; left out with ``--no-former``), once with the defaults
and once per ``--variant`` (the defaults with the named ``SfmOptions`` fields replaced, e.g.
``--variant mf4096=max_features:4096`` or ``--variant small=max_features:4096,exhaustive_max_frames:30``;
values read as int, float, bool, ``none`` or else text), all deterministic (one thread, as ``recon validate``
runs it), in one process, in that order. A variant whose options resolve to those of an earlier row at that
frame count (e.g. ``exhaustive_max_frames`` below 60 with 100 frames, sequential either way) is not run
again: deterministic runs give the same poses bit for bit, its row says which it equals. Reported: seconds of
feature extraction, matching and mapping (timed around the pycolmap calls) and CPU seconds of the whole call,
registered frames, triangulated points, the ATE after Sim(3) against the true camera centres and the RPE
rotation between consecutive frames (``recon.pose_error.path_error``), time against the former options and
against the defaults. The report is rewritten (atomically) after every row, so an interrupted run leaves the
rows it finished. A comparison, not part of ``make bench`` (its name does not start with ``bench_``).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402  (before pycolmap: the other order crashes pycolmap 4.2 here)

from simgi.io import atomic_write_text  # noqa: E402

#: The options before this comparison (same fields, former values).
FORMER = {"init_min_tri_angle_deg": 4.0, "init_min_inliers": 100, "max_image_size": 0, "first_octave": -1}
#: The pycolmap calls timed as stages.
STAGES = {"extract_features": "extraction", "match_exhaustive": "matching", "match_image_pairs": "matching",
          "incremental_mapping": "mapping"}


def frames_of(preset: str, scene: str, n: int):
    """The preprocessed frames, masks, calibration and true poses of the first ``n`` frames."""
    import simgi.dataset
    from recon.pipeline import RunConfig, preprocess
    from recon.validate.cache import ensure_rendered
    from recon.validate.plan import Plan, scene_config

    plan = Plan(cameras=(preset,), groups=(100,), repeats=1)
    cfg = scene_config(scene, preset, 0, plan)
    cache = REPO / "bench" / "_work" / "cache"
    path, _ = ensure_rendered(cfg, 100, cache, quiet=False)
    ds = simgi.dataset.open(path, verify_checksums=False)
    cfg = RunConfig()
    field = ds.vignetting.astype(np.float64)
    imgs, masks = [], []
    for i in range(n):
        _, m, im = preprocess(ds.frame(i).rgb_codes, ds.camera, field, cfg)
        imgs.append(im)
        masks.append(m)
    return imgs, masks, ds.camera.K_array, ds.camera.dist_array, {i: ds.frame(i).pose for i in range(n)}


def parse_value(text: str):
    """``--variant`` value: int, float, bool (true/false), None (none) or else the text itself."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low == "none":
        return None
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text.strip()


def parse_variant(spec: str) -> tuple[str, dict]:
    """``NAME=key:value,key:value`` -> ``(NAME, {key: value})``, keys checked against ``SfmOptions``."""
    import recon.sfm as sfm

    name, sep, body = spec.partition("=")
    if not sep or not name.strip() or not body.strip():
        raise argparse.ArgumentTypeError(f"variant '{spec}': expected NAME=key:value[,key:value...]")
    fields = {f.name for f in dataclasses.fields(sfm.SfmOptions)}
    over = {}
    for item in body.split(","):
        key, sep, val = item.partition(":")
        key = key.strip()
        if not sep:
            raise argparse.ArgumentTypeError(f"variant '{spec}': '{item}' is not key:value")
        if key not in fields:
            raise argparse.ArgumentTypeError(f"variant '{spec}': '{key}' is no SfmOptions field "
                                             f"({', '.join(sorted(fields))})")
        if key == "deterministic":
            raise argparse.ArgumentTypeError(f"variant '{spec}': every run is deterministic")
        over[key] = parse_value(val)
    if name.strip() in ("former", "default"):
        raise argparse.ArgumentTypeError(f"variant '{spec}': the names former and default are taken")
    return name.strip(), over


def resolved(opts, n: int) -> tuple:
    """What ``estimate_path`` does with ``opts`` on ``n`` frames (``matching`` resolved, the exhaustive
    threshold and, for exhaustive matching, the sequential settings dropped): equal tuples, equal runs."""
    d = dataclasses.asdict(opts)
    if d["matching"] == "auto":
        d["matching"] = "exhaustive" if n <= d["exhaustive_max_frames"] else "sequential"
    d.pop("exhaustive_max_frames")
    if d["matching"] == "exhaustive":
        for k in ("overlap", "loop_pairs", "quadratic"):
            d.pop(k)
    return tuple(sorted(d.items()))


def _fmt_over(over: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in over.items()) or "-"


def report(a, rows, variants, frames) -> str:
    """The markdown report of the rows so far."""
    import datetime as dt
    import os

    cmd = (f"`.venv/bin/python bench/compare_sfm_speed.py --presets {a.presets} --scene {a.scene} "
           f"--frames {a.frames}" + (" --no-former" if a.no_former else "")
           + "".join(f" --variant {n}=" + ",".join(f"{k}:{v}" for k, v in o.items()) for n, o in variants)
           + (f" -o {a.out_shown}" if a.out_shown else "") + "`")
    what = "former options vs defaults" if not variants else (
        "option variants vs defaults" if a.no_former else "former options and option variants vs defaults")
    frames_txt = " and ".join(str(n) for n in frames)
    lines = [f"# Structure from motion: {what} ({dt.date.today().isoformat()}, {os.cpu_count()} cores)", "",
             f"{cmd}: `recon.sfm.estimate_path` on the first {frames_txt} preprocessed frames of the "
             f"validation's {'closed stomach' if a.scene == 'closed' else 'open patch'} (seed 0, preview, 16 spp), "
             "deterministic (one thread), "
             + ("" if a.no_former else "former options (SIFT from the upsampled octave -1 at full resolution, "
                "initial pair from 4 deg / 100 inliers, relaxed by COLMAP when none passes), ")
             + "the defaults (features at most 720 px, octave 0 above 500 px, initial pair from 2 deg / 50 inliers, "
             "at most 8192 features, exhaustive matching up to 60 frames, sequential beyond: 10 successors, "
             "3 loop pairs, quadratic gaps)"
             + (", and variants of the defaults" if variants else "")
             + ", one process, the same frames for every row of a preset. ATE after Sim(3), % of the true path "
             "length; RPE rotation between consecutive frames (RMSE, deg). Seconds are wall-clock (total and per "
             "stage) and the process's CPU time (total): where other jobs share the cores, the CPU time is the "
             "fairer comparison.", ""]
    if variants:
        lines += ["Variants (the defaults with these fields replaced):", ""]
        lines += [f"- `{n}`: {_fmt_over(o)}" for n, o in variants]
        lines += [""]
    head = ["preset", "frames", "options", "total s", "CPU s", "extraction s", "matching s", "mapping s", "registered",
            "points", "ATE Sim(3) %", "RPE rot deg"]
    if not a.no_former:
        head.append("time vs former")
    head += ["time vs default", "CPU vs default"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r.get("same_as"):
            cells = [r["preset"], str(r["frames"]), r["label"], f"= {r['same_as']} (same options, not run)"]
            cells += [""] * (len(head) - len(cells))
            lines.append("| " + " | ".join(cells) + " |")
            continue
        cells = [r["preset"], str(r["frames"]), r["label"], f"{r['total']:.1f}", f"{r['cpu']:.1f}",
                 f"{r['extraction']:.1f}",
                 f"{r['matching']:.1f}", f"{r['mapping']:.1f}", f"{r['registered']}/{r['frames']}",
                 str(r["points"]), f"{r['ate']:.4f}", f"{r['rpe_rot']:.4f}"]
        for base in ([] if a.no_former else ["former"]) + ["default"]:
            b = next((q for q in rows if q["preset"] == r["preset"] and q["frames"] == r["frames"]
                      and q["label"] == base and not q.get("same_as")), None)
            cells.append(f"{r['total'] / b['total']:.2f}x" if b else "-")
        b = next((q for q in rows if q["preset"] == r["preset"] and q["frames"] == r["frames"]
                  and q["label"] == "default"), None)
        cells.append(f"{r['cpu'] / b['cpu']:.2f}x" if b else "-")
        lines.append("| " + " | ".join(cells) + " |")
    if a.note:
        lines += ["", a.note]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="naneye,voyager,potensic")
    ap.add_argument("--scene", default="closed", choices=("closed", "open"))
    ap.add_argument("--frames", default="50", help="frame count, or several separated by commas (50,100)")
    ap.add_argument("--no-former", action="store_true", help="skip the (slow) former options")
    ap.add_argument("--variant", action="append", default=[], type=parse_variant, metavar="NAME=key:value,...",
                    help="the defaults with these SfmOptions fields replaced (repeatable)")
    ap.add_argument("--note", default="", help="a line for the report's end (e.g. what else ran on the machine)")
    ap.add_argument("-o", "--out", default=str(REPO / "bench" / "results" / "sfm_speed.md"))
    a = ap.parse_args(argv)
    frames = [int(x) for x in str(a.frames).split(",") if x.strip()]
    if not frames or min(frames) < 3:
        ap.error(f"--frames {a.frames}: expected frame counts of at least 3")
    if len({n for n, _ in a.variant}) != len(a.variant):
        ap.error("--variant: each name once")
    out = Path(a.out)
    try:
        a.out_shown = str(out.resolve().relative_to(REPO))
    except ValueError:
        a.out_shown = str(out)
    import pycolmap

    import recon.sfm as sfm
    from recon.pose_error import path_error

    stage: dict[str, float] = {}
    for name in STAGES:
        f = getattr(pycolmap, name)

        def timed(*args, _f=f, _n=name, **kw):
            t = time.perf_counter()
            try:
                return _f(*args, **kw)
            finally:
                stage[STAGES[_n]] = stage.get(STAGES[_n], 0.0) + time.perf_counter() - t
        setattr(pycolmap, name, timed)
    runs = ([] if a.no_former else [("former", FORMER)]) + [("default", {})] + list(a.variant)
    rows: list[dict] = []
    for n in frames:
        for preset in a.presets.split(","):
            imgs, masks, K, dist, gt = frames_of(preset, a.scene, n)
            ids = list(range(n))
            seen: dict[tuple, str] = {}
            for label, over in runs:
                opts = dataclasses.replace(sfm.SfmOptions(deterministic=True), **over)
                key = resolved(opts, n)
                if key in seen:
                    rows.append({"preset": preset, "frames": n, "label": label, "same_as": seen[key]})
                    print(f"[sfm_speed] {preset} {n} {label}: same options as {seen[key]}, not run", flush=True)
                    atomic_write_text(out, report(a, rows, a.variant, frames))
                    continue
                seen[key] = label
                stage.clear()
                t0, c0 = time.perf_counter(), time.process_time()
                res = sfm.estimate_path(imgs, masks, K, dist, ids, REPO / "bench" / "_work" / "sfm_speed", opts)
                total, cpu = time.perf_counter() - t0, time.process_time() - c0
                pe = path_error(res.poses, gt, ids, False) if len(res.poses) >= 3 else {}
                ate = (pe.get("ate_sim3") or {}).get("rmse_pct", float("nan"))
                rot = (pe.get("rpe") or {}).get("rot_rmse_deg", float("nan"))
                rows.append({"preset": preset, "frames": n, "label": label, "total": total, "cpu": cpu,
                             "extraction": stage.get("extraction", 0.0), "matching": stage.get("matching", 0.0),
                             "mapping": stage.get("mapping", 0.0), "registered": len(res.poses),
                             "points": len(res.points), "ate": ate, "rpe_rot": rot})
                print(f"[sfm_speed] {preset} {n} {label}: {total:.1f} s ({cpu:.1f} s CPU; extraction "
                      f"{stage.get('extraction', 0.0):.1f}, matching {stage.get('matching', 0.0):.1f}, mapping "
                      f"{stage.get('mapping', 0.0):.1f}), {len(res.poses)}/{n} registered, {len(res.points)} "
                      f"points, ATE {ate:.3f} %, RPE rot {rot:.3f} deg", flush=True)
                atomic_write_text(out, report(a, rows, a.variant, frames))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
