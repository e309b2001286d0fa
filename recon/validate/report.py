"""The validation report: ``results.json``, ``report.md`` (+ ``report.html``) and the tables in them; the
pictures come from :mod:`recon.validate.plots`.

Pure formatting functions take the summary dicts of :func:`recon.validate.experiments.summarise` and
:func:`recon.validate.stress.run_sweep`; only :func:`write_report` writes files.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
from pathlib import Path

import numpy as np

from recon.validate.plan import Plan
from recon.validate.plots import fig9_png, fig10_png, stress_png


def _f(x, nd: int = 2) -> str:
    if x is None:
        return "-"
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    return "n/a" if not math.isfinite(x) else f"{x:.{nd}f}"


def _pm(mu, sd, nd: int = 2, n: int | None = None) -> str:
    """``mean ± std``; the mean alone where fewer than two values went into it (``n``)."""
    if mu is None or not math.isfinite(float(mu)):
        return "n/a"
    if n is not None and n < 2:
        return _f(mu, nd)
    return f"{_f(mu, nd)} ± {_f(sd, nd)}"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def fig9_rows(summary: dict) -> list[list[str]]:
    """Rows of the Fig. 9 table."""
    rows = []
    for r in sorted(summary["fig9"], key=lambda r: (r["camera"], r["scene"], r["label"], r["group"])):
        paper = r.get("paper_rms_pct")
        rows.append([r["camera"], r["scene"], r["label"], str(r["group"]),
                     _pm(r["map_rms_pct"], r["map_rms_pct_std"], n=r.get("n_map")),
                     _pm(r["map_rms_mm"], r["map_rms_mm_std"], 3, n=r.get("n_map")),
                     r.get("map_alignment") or "-",
                     _pm(r["depth_rms_pct"], r["depth_rms_pct_std"], n=r.get("n_depth")),
                     r.get("depth_alignment") or "-",
                     r.get("registered") or "-", f"{paper:.1f}" if paper is not None else "-",
                     f"{r['n_map']}/{r['repeats']}"])
    return rows


FIG9_HEADER = ["camera", "scene", "method", "frames", "map RMS %", "map RMS mm", "map alignment",
               "depth RMS %", "depth alignment", "stitched", "paper %", "maps/repeats"]


def fig10_rows(summary: dict) -> list[list[str]]:
    """Rows of the Fig. 10 table (ablations)."""
    rows = []
    order = {"full": 0, "-specular": 1, "-vignetting": 2, "-unsharp": 3}
    for r in sorted(summary["fig10"], key=lambda r: (r["camera"], r["method"], order.get(r["ablation"], 9))):
        rows.append([r["camera"], r["method"], r["ablation"], str(r["group"]),
                     _pm(r["depth_rms_pct"], r["depth_rms_pct_std"], n=r.get("n_depth")),
                     r.get("depth_alignment") or "-",
                     _pm(r["map_rms_pct"], r["map_rms_pct_std"], n=r.get("n_map")), r.get("map_alignment") or "-"])
    return rows


FIG10_HEADER = ["camera", "method", "pipeline", "frames", "depth RMS %", "depth alignment", "map RMS %",
                "map alignment"]


def path_rows(summary: dict) -> list[list[str]]:
    """Rows of the camera-path table (estimated path against the true one)."""
    rows = []
    for r in summary.get("paths", []):
        def pm(k, nd=2, r=r):
            return _pm(r[k], r[k + "_std"], nd, n=r["repeats"])

        rows.append([r["camera"], r["scene"], str(r["group"]), pm("registered_pct", 1), pm("ate_sim3_mm", 3),
                     pm("ate_sim3_pct"), pm("ate_se3_mm", 3), f"{pm('rpe_mm', 3)} / {pm('rpe_deg', 3)}",
                     pm("scale_error_pct"), _pm(r["map_ratio"], r["map_ratio_std"], 3, n=r.get("n_ratio")),
                     str(r["repeats"])])
    return rows


PATH_HEADER = ["camera", "scene", "frames", "registered %", "ATE Sim(3) mm", "ATE Sim(3) % of path",
               "ATE SE(3) mm", "RPE mm / deg", "scale error %", "map RMS: estimated / true path", "repeats"]


def stress_rows(sweep: dict) -> list[list[str]]:
    """Rows of the peristalsis table."""
    return [[r["case"], _f(r.get("est_map_rms_mm"), 3), f"{r.get('est_registered')}/{r['n_frames']}",
             _f(r.get("est_ate_sim3_pct")), _f(r.get("est_scale_error_pct")),
             _f(r["map_rms_mm"], 3), _f(r["map_rms_pct"]), _f(r["depth_rms_pct"]),
             _f(r["ts_depth_rms_pct"]), f"{r['stitch_registered']}/{r['n_frames']}",
             f"{r['fusion_used']}/{r['n_frames']}"] for r in sweep["rows"]]


STRESS_HEADER = ["sequence", "map RMS mm (estimated path)", "registered (SfM)", "ATE Sim(3) % of path",
                 "scale error %", "map RMS mm (true path: oracle)", "map RMS % (oracle)", "near-light depth RMS %",
                 "Tsai-Shah depth RMS % (scale-per-frame)", "stitched", "usable in fusion (oracle)"]


def summary_table(summary: dict | None, sweep: dict | None = None, plan_dict: dict | None = None) -> str:
    """Compact plain-text table for stdout (``make demo``).

    Parameters
    ----------
    summary : dict or None
        :func:`recon.validate.experiments.summarise` output.
    sweep : dict or None
        :func:`recon.validate.stress.run_sweep` output.
    plan_dict : dict or None
        The run's plan; with it a small run's ablations are followed by a one-line caveat
        (:func:`small_run_caveat`).
    """
    lines = []
    if summary:
        lines.append(f"{'camera':8} {'scene':6} {'method':22} {'frames':>6} {'map RMS %':>12} {'depth RMS %':>12} "
                     f"{'paper %':>7}")
        for r in sorted(summary["fig9"], key=lambda r: (r["camera"], r["scene"], r["label"], r["group"])):
            p = r.get("paper_rms_pct")
            lines.append(f"{r['camera']:8} {r['scene']:6} {r['label']:22} {r['group']:>6} "
                         f"{_pm(r['map_rms_pct'], r['map_rms_pct_std'], n=r.get('n_map')):>12} "
                         f"{_pm(r['depth_rms_pct'], r['depth_rms_pct_std'], n=r.get('n_depth')):>12} "
                         f"{(f'{p:.1f}' if p else '-'):>7}")
        lines.append("")
        lines.append(f"{'camera':8} {'ablation':30} {'depth RMS %':>12} {'map RMS %':>12}")
        for r in sorted(summary["fig10"], key=lambda r: (r["camera"], r["method"], r["ablation"])):
            lines.append(f"{r['camera']:8} {(r['method'] + ' ' + r['ablation']):30} "
                         f"{_pm(r['depth_rms_pct'], r['depth_rms_pct_std'], n=r.get('n_depth')):>12} "
                         f"{_pm(r['map_rms_pct'], r['map_rms_pct_std'], n=r.get('n_map')):>12}")
        if summary["fig10"] and small_run_caveat(plan_dict, summary) and plan_dict is not None:
            lines.append("note: a small run (few repeats / frames / spp): it shows the pipeline works, not which "
                         "step helps; differences between these rows are not evidence (see report.md)")
    if sweep:
        lines.append("")
        lines.append(f"{'peristalsis':12} {'map RMS mm':>10} {'depth RMS %':>11} {'stitched':>9} {'fusion':>7}")
        for r in sweep["rows"]:
            lines.append(f"{r['case']:12} {_f(r['map_rms_mm'], 3):>10} {_f(r['depth_rms_pct']):>11} "
                         f"{r['stitch_registered']:>4}/{r['n_frames']:<4} {r['fusion_used']:>3}/{r['n_frames']}")
        lines.append(f"amplitude 0 equals static: {sweep.get('amplitude0_equals_static')}")
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------------
# report files
# ---------------------------------------------------------------------------------------------------------
DESIGN_TEXT = """\
## Experiment design

- **Sequences** (rendered by simgi, cached by scene hash): per camera preset and repeat *r* (`seed =
  anatomy.seed = r`: a new wall, trajectory, texture and noise), the **open wall patch**
  (`scenes/open_stomach.toml`: the camera scans an opened stomach wall from 20 mm, like the paper's opened
  simulator) and the **closed stomach** (`scenes/stomach.toml`, peristalsis off: a static organ).
- **Groups**: a group of *g* frames is frames 0 .. g-1 of the sequence (consecutive, as stitched in practice).
- **Routes** (all through `recon.pipeline.reconstruct`, the code path of `recon run`): the paper's **mosaic**
  route (`--sfs tsai-shah --map mosaic`: undistort -> stitch (Algorithm 2) -> Tsai-Shah SfS on the mosaic ->
  height map -> points) on the open patch; **fusion** (near-light metric SfS per frame after the preprocessing
  chain, back-projected along the camera path *estimated from the frames* by structure from motion at the SfS
  depth's metric scale, voxel-merged) on the open patch and on the closed stomach. The same fusion along the
  *true* path is the oracle row *(true poses)*: an ablation, never a headline.
- **RMS error**: the map's RMS point-to-surface distance to the true mesh (exact closest points) after the
  alignment the method needs — `icp-similarity` for the up-to-scale mosaic map, `icp-rigid` for the metric
  fused map, started from the estimated path's SE(3) alignment to the true path — in mm and in % of the mean
  true depth of the evaluated pixels (DESIGN.md). The per-frame depth
  RMS is against each frame's true z-depth, alignment `none` (near-light) or `scale-per-frame` (Tsai-Shah,
  up to scale). Mean ± sample standard deviation over the repeats (the mean alone with one repeat).
- **Ablations** (Fig. 10), on the open patch at the ablation group: the full preprocessing chain
  (`recon.preprocess`: reflection suppression = specular detection + inpainting with detected pixels left
  out of SfS; vignetting correction with the calibrated field; unsharp masking) against the chain with
  one step switched off, for near-light SfS (+ fusion map) and Tsai-Shah (per-frame depth). The mosaic route
  has no such switches in `recon run` and is shown with its own (undistortion only) preprocessing.
- **Paper figures** (Turan et al., stomach simulator, 3D scan as reference): 2.2 % / 2.6 % / 5.1 % mean RMS
  error for 1 / 50 / 100 frames. Our reference is the exact mesh the renderer used.
"""


def _ablation_group(plan_dict: dict) -> int:
    """The Fig. 10 group size of a plan given as a dict (:attr:`recon.validate.plan.Plan.ablation_group`)."""
    names = {f.name for f in dataclasses.fields(Plan)}
    return Plan(**{k: v for k, v in plan_dict.items() if k in names}).ablation_group


#: Below these a validation run shows that the pipeline works end to end, not which preprocessing step helps:
#: the report then says so (:func:`small_run_caveat`). Two repeats are the fewest with a spread; the paper's
#: groups are 50 and 100 frames; 16 spp is the default render.
CAVEAT_MIN_REPEATS = 2
CAVEAT_MIN_GROUP = 50
CAVEAT_MIN_SPP = 16


def small_run_caveat(plan_dict: dict | None, summary: dict | None) -> str | None:
    """What a small run (``recon validate --quick``: 10 frames, 4 spp, 1 repeat) can and cannot show.

    Parameters
    ----------
    plan_dict : dict or None
        The run's plan (``dataclasses.asdict(Plan)``); its ``spp`` and ablation group are read.
    summary : dict or None
        :func:`recon.validate.experiments.summarise` output; the fewest repeats with a finite depth error
        among the Fig. 10 rows (else the Fig. 9 rows) is read.

    Returns
    -------
    str or None
        A markdown paragraph when the run has fewer than :data:`CAVEAT_MIN_REPEATS` repeats, ablations at
        fewer than :data:`CAVEAT_MIN_GROUP` frames or fewer than :data:`CAVEAT_MIN_SPP` spp; ``None`` for a
        run large enough to compare ablations by their spread.
    """
    rows = (summary or {}).get("fig10") or (summary or {}).get("fig9") or []
    counts = [int(r.get("n_depth", r.get("repeats", 0)) or 0) for r in rows]
    repeats = min(counts) if counts else int((plan_dict or {}).get("repeats", 0) or 0)
    group = _ablation_group(plan_dict) if plan_dict else min((int(r["group"]) for r in rows), default=0)
    spp = int((plan_dict or {}).get("spp", CAVEAT_MIN_SPP))
    limits = []
    if repeats < CAVEAT_MIN_REPEATS:
        limits.append(f"**{repeats} repeat{'s' if repeats != 1 else ''}** where rows have the fewest: no spread, so "
                      "a difference between two rows cannot be told apart from the variation between repeats "
                      "(each repeat is a new wall, trajectory, texture and noise)")
    if group < CAVEAT_MIN_GROUP:
        limits.append(f"**ablations at {group} frames**: a few views of one patch of wall, where one frame's "
                      "highlight or dark corner moves the mean")
    if spp < CAVEAT_MIN_SPP:
        limits.append(f"**{spp} spp**: render noise, which the specular detector and the vignetting estimate "
                      "react to, on top of the sensor's")
    if not limits:
        return None
    return ("**What this run can and cannot show.** This is a small run: " + "; ".join(limits) + ". It shows that "
            "every step runs end to end on these cameras and that the errors are in a plausible range. It cannot "
            "show which preprocessing step helps or by how much: differences between the ablation rows of a "
            "percentage point or so, including ones in the unexpected direction (switching a step off lowering "
            "an error), are within what one sample of one wall can give, and no conclusion should be drawn from "
            f"them. To compare the ablations, run at least {CAVEAT_MIN_REPEATS} (better 3) repeats at "
            f"{CAVEAT_MIN_GROUP} frames and {CAVEAT_MIN_SPP} spp or more (`recon validate --repeats 3 "
            f"--ablations-at {CAVEAT_MIN_GROUP}`, or the full run without `--quick`) and read the ± spread.")


def write_report(out: str | Path, plan_dict: dict | None, records: list[dict] | None, summary: dict | None,
                 sweep: dict | None, timings: dict, overlays: list[str] = ()) -> dict:
    """Write ``results.json``, the plots, ``report.md`` and ``report.html`` into ``out``.

    Returns
    -------
    dict of the written file names.
    """
    from simgi.io import atomic_write_text

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {}
    md = ["# recon validate — the seed paper's experiments on synthetic data", ""]
    if plan_dict:
        md += [f"Run: cameras {', '.join(plan_dict['cameras'])}; groups {', '.join(map(str, plan_dict['groups']))} "
               f"frames; {plan_dict['repeats']} repeat(s); render {plan_dict['quality']} at {plan_dict['spp']} spp; "
               f"near-light SfS at most {plan_dict['max_side']} px; ablations (Fig. 10) at "
               f"{_ablation_group(plan_dict)} frames.", ""]
    caveat = small_run_caveat(plan_dict, summary) if summary else None
    if caveat:
        md += [caveat, ""]
    if summary:
        md += [DESIGN_TEXT, ""]
        fig9_png(summary, out / "fig9.png")
        fig10_png(summary, out / "fig10.png")
        files.update(fig9="fig9.png", fig10="fig10.png")
        md += ["## Fig. 9 — RMS error against frames per group", "", "![Fig. 9](fig9.png)", "",
               md_table(FIG9_HEADER, fig9_rows(summary)), "",
               "## Camera path — estimated from the frames against the true path", "",
               "Structure from motion (pycolmap, intrinsics fixed, deterministic) on the preprocessed frames, metric "
               "scale from the near-light SfS depth at the triangulated points. ATE after Sim(3) (and SE(3) for the "
               "metric path) alignment to the true camera centres, RPE between consecutive frames; the last column "
               "is the map RMS with the estimated path over the map RMS with the true path (an oracle input) on the "
               "same frames. Rows labelled *(true poses)* in Fig. 9 are those oracle maps: an ablation, not a "
               "result of the pipeline.", "",
               md_table(PATH_HEADER, path_rows(summary)), "",
               "## Fig. 10 — ablations of the preprocessing", "", *([caveat, ""] if caveat else []),
               "![Fig. 10](fig10.png)", "", md_table(FIG10_HEADER, fig10_rows(summary)), ""]
        errs = sorted({e for r in summary["fig9"] + summary["fig10"] for e in r.get("errors", [])})
        if errs:
            md += ["Runs that produced no map (counted as missing, not as zero error; a 1-frame group cannot be "
                   "stitched: the stitcher registers frames by pairs):", ""]
            md += [f"- {e}" for e in errs] + [""]
    if overlays:
        md += ["## Reconstruction on the true mesh", ""]
        md += [f"![overlay]({o})" for o in overlays] + [""]
    if sweep:
        stress_png(sweep, out / "stress.png")
        files["stress"] = "stress.png"
        md += ["## Peristalsis stress test", "",
               f"Closed stomach, {sweep['camera']}, {sweep['n_frames']} frames, seed {sweep['seed']}: static and "
               "`peristalsis.amplitude` swept (peristalsis on). Map scored against the true mesh at the group's "
               "first frame after a rigid ICP, along the path estimated by structure from motion (which assumes "
               "a rigid scene) and, as an oracle row, along the true path; a frame is *usable in fusion* when the "
               "median distance of its "
               "aligned points to that mesh is at most 5 % of the frame's mean true depth; *stitched* = frames the "
               "stitcher registers (registration only, as `recon stitch` prepares them; registered is not the same as "
               "correctly placed: the stitcher's plane model does not hold for a lumen view). A contraction brings the "
               "wall closer to the camera, so errors in mm shrink with it; compare the % columns.", "",
               "![stress](stress.png)", "", md_table(STRESS_HEADER, stress_rows(sweep)), "",
               f"Amplitude 0 equals the static result: **{sweep['amplitude0_equals_static']}** (largest difference "
               f"over {', '.join(sweep['compared'])}: {sweep['amplitude0_max_abs_diff']}).", ""]
    md += ["## Timings", "", md_table(["step", "seconds"], [[k, _f(v, 1)] for k, v in timings.items()]), ""]
    text = "\n".join(md)
    atomic_write_text(out / "report.md", text)
    atomic_write_text(out / "report.html", markdown_to_html(text))
    res = {"plan": plan_dict, "summary": summary, "records": records, "stress": sweep, "timings": timings,
           "overlays": list(overlays)}
    atomic_write_text(out / "results.json", json.dumps(res, indent=1, default=_json_default))
    files.update(md="report.md", html="report.html", json="results.json")
    return files


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def markdown_to_html(text: str) -> str:
    """The small markdown subset of the report (headings, tables, images, lists, bold) as standalone HTML."""
    import re

    out = ["<!doctype html><html><head><meta charset='utf-8'><title>recon validate</title><style>"
           "body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse}"
           "td,th{border:1px solid #ccc;padding:2px 6px;font-size:13px}img{max-width:100%}</style></head><body>"]
    lines = text.splitlines()
    i = 0

    def inline(s: str) -> str:
        s = html.escape(s)
        s = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", s)
        s = re.sub(r"`(.+?)`", r"<code>\1</code>", s)
        return re.sub(r"\*(.+?)\*", r"<i>\1</i>", s)

    while i < len(lines):
        ln = lines[i]
        if ln.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                if not set(lines[i]) <= set("|-"):
                    rows.append([c.strip() for c in lines[i].strip("|").split("|")])
                i += 1
            out.append("<table>" + "".join(
                "<tr>" + "".join(f"<{'th' if k == 0 else 'td'}>{inline(c)}</{'th' if k == 0 else 'td'}>" for c in r)
                + "</tr>" for k, r in enumerate(rows)) + "</table>")
            continue
        m = re.match(r"!\[(.*?)\]\((.*?)\)", ln)
        if ln.startswith("#"):
            n = len(ln) - len(ln.lstrip("#"))
            out.append(f"<h{n}>{inline(ln[n:].strip())}</h{n}>")
        elif m:
            out.append(f"<p><img alt='{html.escape(m.group(1))}' src='{html.escape(m.group(2))}'></p>")
        elif ln.startswith("- "):
            item = ln[2:]
            while i + 1 < len(lines) and lines[i + 1].startswith("  "):
                i += 1
                item += " " + lines[i].strip()
            out.append(f"<ul><li>{inline(item)}</li></ul>")
        elif ln.strip():
            out.append(f"<p>{inline(ln)}</p>")
        i += 1
    out.append("</body></html>")
    return "\n".join(out)
