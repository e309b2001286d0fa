"""What ``recon validate`` runs: the seed paper's Fig. 9 (error against group size, per camera) and Fig. 10
(preprocessing ablations), on synthetic sequences rendered by simgi.

Design (also written into the report):

- **Sequences.** Per camera preset and repeat ``r`` (``seed = anatomy.seed = r``: a new wall shape,
  trajectory, texture and noise), two scenes: the open wall patch (``scenes/open_stomach.toml``, the camera
  scans the opened stomach wall from 20 mm, as on the paper's opened simulator) and the closed stomach
  (``scenes/stomach.toml`` with peristalsis off: a static organ, as the paper's simulator). Each is rendered
  with ``max(groups)`` frames at the chosen quality and spp, cached by scene hash.
- **Groups.** A group of ``g`` frames is frames ``0 .. g-1`` of the sequence (consecutive frames, as stitched
  or fused in practice).
- **Fig. 9** per camera and group: the paper's route (mosaic: stitch -> Tsai-Shah -> height map) on the open
  patch; near-light SfS + fusion on the open patch and on the closed stomach.
- **Fig. 10** per camera, at the ablation group (the second group size, e.g. 50; the only one if one is
  given): full preprocessing against no reflection suppression, no vignetting correction, no unsharp
  masking, for both SfS methods on the open patch (near-light: fusion map and depth; Tsai-Shah: per-frame
  depth after one scale per frame).
- **RMS error** (DESIGN.md): the map's RMS point-to-surface distance to the true mesh after the alignment the
  method needs (``icp-similarity`` for the up-to-scale mosaic map, ``icp-rigid`` for the metric fused map),
  in mm and in % of the mean true depth of the evaluated pixels; per-frame depth RMS with its alignment
  (``none`` for near-light, ``scale-per-frame`` for Tsai-Shah).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from recon.pipeline import RunConfig
from recon.sfm import SfmOptions
from recon.validate.pipeline import reconstruct_and_score
from recon.validate.plan import ABLATIONS, CAMERAS, PAPER_RMS_PCT, Plan, check_plan, scene_config
from recon.validate.plots import overlay_png


def _ablation_config(base: RunConfig, name: str) -> RunConfig:
    if name == "full":
        return base
    return dataclasses.replace(base, **{name.lstrip("-"): False})


def _tag(group: int, scene: str, cfg: RunConfig) -> str:
    """Work-folder name of one run, e.g. ``g50-open-near-light_fusion-vignetting_true-poses``."""
    lab = cfg.label().replace("/", "_").replace(" (true poses)", "_true-poses").replace(" ", "")
    return f"g{group}-{scene}-{lab}"


@dataclass
class Job:
    """All runs of one camera and repeat (one worker's task)."""

    camera: str
    repeat: int
    plan: Plan
    cache_dir: str
    work_dir: str
    quiet: bool = True
    overlay_dir: str | None = None
    records: list = field(default_factory=list)


def _record(r: dict, **keys) -> dict:
    r = dict(r)
    r.pop("map_T", None)
    r.update(keys)
    return r


def _run_near_light_reusing_depth(ds_dir: Path, frames: list[int], cfg: RunConfig, out: Path,
                                  depth: tuple[Path, int] | None, quiet: bool) -> dict:
    """One near-light run; its per-frame SfS depth read from an earlier run of the same sequence where one has it.

    Near-light SfS solves each frame from the frames before it in the run (``RunConfig.warm_start``; the
    camera path does not enter it), so the depth maps of the largest group's run (frames ``0 .. n - 1``) are
    the ones a group of its first frames or the true-pose run would compute again; reading them
    (``RunConfig.depth_dir``) halves the validation's cost. Any other group (or frames not in that run) is
    solved afresh. The record keeps the route's own label and says where the depth came from (``depth_from``).

    Parameters
    ----------
    ds_dir : Path
        Dataset folder.
    frames : list of int
        The group's frames.
    cfg : RunConfig
        The route (near-light SfS).
    out : Path
        Run folder.
    depth : (Path, int) or None
        Depth folder of an earlier run of this sequence and its frame count, or None to run SfS.
    quiet : bool
        No progress bars.

    Returns
    -------
    dict
        :func:`recon.validate.pipeline.reconstruct_and_score`'s record.
    """
    prefix = list(frames) == list(range(len(frames)))
    if depth is None or len(frames) > depth[1] or (cfg.warm_start > 0 and not prefix) or \
            not all((depth[0] / f"{i:06d}.png").exists() for i in frames):
        return reconstruct_and_score(ds_dir, frames, cfg, out, quiet=quiet)
    r = reconstruct_and_score(ds_dir, frames, dataclasses.replace(cfg, depth_dir=str(depth[0])), out, quiet=quiet)
    r["label"] = cfg.label()
    r["depth_from"] = depth[0].parent.name
    return r


def run_job(job: Job) -> list[dict]:
    """Render (or reuse) the camera's two sequences for one repeat and run Fig. 9 and Fig. 10 on them."""
    from recon.validate.cache import ensure_rendered

    plan = job.plan
    n = plan.n_frames
    seed = job.repeat
    out: list[dict] = []
    ds = {}
    for kind in ("open", "closed"):
        cfg = scene_config(kind, job.camera, seed, plan)
        t0 = time.perf_counter()
        path, rendered = ensure_rendered(cfg, n, job.cache_dir, quiet=job.quiet)
        ds[kind] = path
        out.append({"experiment": "render", "camera": job.camera, "repeat": job.repeat, "scene": kind,
                    "dataset": str(path), "rendered": rendered, "seconds": time.perf_counter() - t0,
                    "config_hash": cfg.hash()})
    work = Path(job.work_dir) / f"{job.camera}-r{job.repeat}"
    sfm = SfmOptions(deterministic=True)  # one thread, fixed seed: a report is reproducible
    base_nl = RunConfig(sfs="near-light", map="fusion", poses="estimate", max_side=plan.max_side, sfm=sfm)
    oracle_nl = dataclasses.replace(base_nl, poses="gt")
    mosaic = RunConfig(sfs="tsai-shah", map="mosaic", poses="none", max_side=plan.max_side)
    ts_depth = RunConfig(sfs="tsai-shah", map="none", poses="none", max_side=plan.max_side)
    keep: dict = {}
    depth_of: dict = {}  # scene -> (depth folder, frame count) of its largest near-light run
    fig9 = []
    for g in sorted(set(plan.groups), reverse=True):  # largest first: its SfS depth serves the smaller groups
        frames = list(range(g))
        for scene, pc in (("open", mosaic), ("open", base_nl), ("closed", base_nl), ("open", oracle_nl),
                          ("closed", oracle_nl)):
            tag = _tag(g, scene, pc)
            r = _run_near_light_reusing_depth(ds[scene], frames, pc, work / tag, depth_of.get(scene), job.quiet) \
                if pc.sfs == "near-light" else reconstruct_and_score(ds[scene], frames, pc, work / tag, quiet=job.quiet)
            if pc is base_nl and scene not in depth_of and r.get("error") is None:
                raw = work / tag / "depth_sfs"  # SfS before the anchors of this run's own path
                depth_of[scene] = (raw if raw.is_dir() else work / tag / "depth", g)
            keep[(scene, pc.label(), g)] = (r, work / tag, ds[scene])
            fig9.append(_record(r, experiment="fig9", camera=job.camera, repeat=job.repeat, scene=scene, group=g))
    out += sorted(fig9, key=lambda rec: rec["group"])
    ga = plan.ablation_group
    for pc0 in (base_nl, ts_depth):
        for name in ABLATIONS:
            pc = _ablation_config(pc0, name)
            if (("open", pc.label(), ga)) in keep:
                r = keep[("open", pc.label(), ga)][0]
            else:
                tag = _tag(ga, "open", pc)
                r = reconstruct_and_score(ds["open"], list(range(ga)), pc, work / tag, quiet=job.quiet)
            out.append(_record(r, experiment="fig10", camera=job.camera, repeat=job.repeat, scene="open",
                               group=ga, ablation=name, method=pc0.label()))
    if job.overlay_dir is not None:
        gmax = max(plan.groups)
        for scene, label in (("closed", base_nl.label()), ("open", mosaic.label())):
            item = keep.get((scene, label, gmax))
            if item is None or item[0].get("map_T") is None:
                continue
            r, run_dir, dpath = item
            png = Path(job.overlay_dir) / f"overlay-{job.camera}-{scene}-{label.replace('/', '_')}-g{gmax}.png"
            try:
                how = overlay_png(dpath, run_dir, np.asarray(r["map_T"]), png,
                                  title=f"{job.camera}, {scene}: {label}, {gmax} frames (after {r['map_alignment']})")
                out.append({"experiment": "overlay", "camera": job.camera, "repeat": job.repeat, "scene": scene,
                            "method": label, "png": png.name, "renderer": how})
            except Exception as e:  # a plot must not lose the numbers
                out.append({"experiment": "overlay", "camera": job.camera, "scene": scene, "method": label,
                            "error": f"{type(e).__name__}: {e}"})
    return out


#: Finished jobs' records, kept in the report folder while a run is under way (resume after an interruption).
PARTIAL_NAME = "records.partial.json"


def plan_fingerprint(plan: Plan) -> dict:
    """What must match for a finished job's records to be reused: the plan without ``repeats`` and
    ``cameras`` (a resumed run may add repeats or cameras), as JSON-able values."""
    d = dataclasses.asdict(plan)
    d.pop("repeats")
    d.pop("cameras")
    return json.loads(json.dumps(d, default=str))


def load_finished(path: Path, fingerprint: dict) -> list[dict]:
    """Records of finished jobs from an earlier, interrupted run with the same plan (else ``[]``).

    A file from another plan, an older format or an unreadable file is ignored (those jobs run again).
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return []
    if not isinstance(data, dict) or data.get("plan") != fingerprint:
        return []
    return list(data.get("records", []))


def default_workers(plan: Plan) -> int:
    """Worker processes of a validation by default: one per usable core, at most one per (camera, repeat) job.

    A job is mostly single-threaded (deterministic SfM runs on one thread, SfS and scoring are NumPy), so
    jobs side by side use the cores a lone job leaves idle; the records are the same as from one process.
    Measured: bench/results/validate_workers.md.

    Parameters
    ----------
    plan : Plan
        The run's plan (its cameras and repeats make the jobs).

    Returns
    -------
    int
        At least 1.
    """
    from simgi.parallel import usable_cores

    return max(1, min(usable_cores(), job_count(plan)))


def job_count(plan: Plan) -> int:
    """The (camera, repeat) jobs of a plan, one per camera and repeat."""
    return len(plan.cameras) * plan.repeats


def run_plan(plan: Plan, cache_dir: str | Path, work_dir: str | Path, workers: int = 1, quiet: bool = True,
             overlay_dir: str | Path | None = None) -> list[dict]:
    """Run every (camera, repeat) job, in ``workers`` processes; returns all records (see :func:`run_job`)."""
    check_plan(plan)
    jobs = [Job(c, r, plan, str(cache_dir), str(work_dir), quiet,
                str(overlay_dir) if (overlay_dir is not None and r == 0) else None)
            for r in range(plan.repeats) for c in plan.cameras]  # repeat-major: every camera gets its first
    partial = None if overlay_dir is None else Path(overlay_dir) / PARTIAL_NAME
    fingerprint = plan_fingerprint(plan)
    recs: list[dict] = load_finished(partial, fingerprint) if partial is not None else []
    done = {(r.get("camera"), r.get("repeat")) for r in recs}
    if recs and not quiet:
        print(f"[validate] resuming: {len(done)} finished (camera, repeat) job(s) reused from {partial}", flush=True)
    jobs = [j for j in jobs if (j.camera, j.repeat) not in done]

    def keep(part: list[dict]) -> None:  # finished jobs survive an interrupted run
        recs.extend(part)
        if partial is not None:
            from simgi.io import atomic_write_text

            atomic_write_text(partial, json.dumps({"plan": fingerprint, "records": recs}, indent=1, default=str))

    if not jobs:
        return recs
    if workers <= 1 or len(jobs) == 1:
        for j in jobs:
            if not quiet:
                print(f"[validate] {j.camera}, repeat {j.repeat} ...", flush=True)
            keep(run_job(j))
        return recs
    with ProcessPoolExecutor(max_workers=workers) as pool:
        for fut in as_completed([pool.submit(run_job, j) for j in jobs]):
            keep(fut.result())
    return recs


def merge_results(results: list[dict], names: list[str]) -> tuple[dict, list[dict]]:
    """Join the ``results.json`` contents of several finished reports (e.g. one camera per machine).

    Parameters
    ----------
    results : list of dict, each a report's ``results.json`` (``plan``, ``records``).
    names : list of str, where each came from (for messages).

    Returns
    -------
    (plan dict: the first report's, with the cameras of all and the largest repeat count; records of all).
    Raises ValueError when a report has no records, or two reports hold the same (camera, repeat) job.
    """
    plan, records, seen = None, [], {}
    for res, name in zip(results, names, strict=True):
        recs = list(res.get("records") or [])
        if not recs or not res.get("plan"):
            raise ValueError(f"{name}: no experiment records (a --stress-only report, or not a validate report)")
        jobs = {(r.get("camera"), r.get("repeat")) for r in recs if r.get("camera") is not None}
        for j in sorted(jobs, key=str):
            if j in seen:
                raise ValueError(f"{name}: camera {j[0]}, repeat {j[1]} is also in {seen[j]}; merge each job once")
            seen[j] = name
        records += recs
        if plan is None:
            plan = dict(res["plan"])
    cams = [c for c in CAMERAS if any(j[0] == c for j in seen)]
    plan["cameras"] = cams + sorted({j[0] for j in seen} - set(cams))
    plan["repeats"] = max(sum(1 for j in seen if j[0] == c) for c in plan["cameras"])
    return plan, records


def stage_seconds(records: list[dict]) -> dict[str, float]:
    """Where a validation's time went, summed over its reconstructions (over all workers: with several
    workers the sum exceeds the wall time).

    Parameters
    ----------
    records : list of dict, :func:`run_plan`'s records (those with a ``seconds`` dict are reconstructions).

    Returns
    -------
    dict: seconds of near-light SfS, structure from motion, the mosaic route (stitching + Tsai-Shah on the
    mosaic), per-frame Tsai-Shah and scoring against the ground truth.
    """
    out = {"near-light SfS": 0.0, "structure from motion": 0.0, "mosaic route (stitch + Tsai-Shah)": 0.0,
           "Tsai-Shah per frame": 0.0, "scoring": 0.0}
    for r in records:
        sec, tim = r.get("seconds"), r.get("timings") or {}
        if not isinstance(sec, dict):
            continue
        label = str(r.get("method") or r.get("label") or "")
        out["scoring"] += float(sec.get("total", 0.0)) - float(sec.get("reconstruct", 0.0))
        out["structure from motion"] += float(tim.get("sfm_s", 0.0))
        if label.startswith("tsai-shah/mosaic"):
            out["mosaic route (stitch + Tsai-Shah)"] += float(sec.get("reconstruct", 0.0))
        elif label.startswith("tsai-shah"):
            out["Tsai-Shah per frame"] += float(tim.get("sfs_s", 0.0))
        else:
            out["near-light SfS"] += float(tim.get("sfs_s", 0.0))
    return out


def mean_std(values) -> tuple[float, float, int]:
    """Mean, sample standard deviation (0 for one value) and count of the finite values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    if len(v) == 0:
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0, int(len(v))


def summarise(records: list[dict]) -> dict:
    """Fig. 9 and Fig. 10 tables: mean and std over repeats of every figure, keyed by row.

    Returns
    -------
    dict with ``fig9``: list of rows {camera, scene, label, group, map_rms_pct, map_rms_pct_std, map_rms_mm,
    map_rms_mm_std, depth_rms_pct, depth_rms_pct_std, n_map, n_depth (finite values), repeats, paper_rms_pct,
    registered, errors}; ``fig10``: list of rows
    {camera, method, ablation, group, map/depth mean and std, n}.
    """
    def agg(rows, keys):
        groups: dict = {}
        for r in rows:
            groups.setdefault(tuple(r[k] for k in keys), []).append(r)
        out = []
        for k, rs in groups.items():
            row = dict(zip(keys, k, strict=True))
            for m in ("map_rms_pct", "map_rms_mm", "depth_rms_pct", "depth_rms_mm"):
                mu, sd, n = mean_std([r.get(m) for r in rs])
                row[m], row[m + "_std"] = mu, sd
                if m in ("map_rms_pct", "depth_rms_pct"):
                    row["n_" + m.split("_")[0]] = n
            row["repeats"] = len(rs)
            row["depth_alignment"] = next((r["depth_alignment"] for r in rs if r.get("depth_alignment")), None)
            row["map_alignment"] = next((r["map_alignment"] for r in rs if r.get("map_alignment")), None)
            reg = [r["registered"] for r in rs if r.get("registered") is not None]
            row["registered"] = f"{sum(reg)}/{sum(r['of'] for r in rs if r.get('registered') is not None)}" \
                if reg else None
            row["errors"] = [r["error"] for r in rs if r.get("error")]
            out.append(row)
        return out

    f9 = agg([r for r in records if r.get("experiment") == "fig9"], ("camera", "scene", "label", "group"))
    for row in f9:
        row["paper_rms_pct"] = PAPER_RMS_PCT.get(row["group"])
    f10 = agg([r for r in records if r.get("experiment") == "fig10"], ("camera", "method", "ablation", "group"))
    return {"fig9": f9, "fig10": f10, "paths": summarise_paths(records)}


#: Camera-path figures of a record (``record["path"]``) that the path table aggregates.
PATH_FIGURES = ("registered_pct", "ate_sim3_mm", "ate_sim3_pct", "ate_se3_mm", "rpe_mm", "rpe_deg",
                "scale_error_pct")


def summarise_paths(records: list[dict]) -> list[dict]:
    """The camera-path table: per camera, scene and group, mean and std over repeats of the estimated path's
    figures (fig9 records with an estimated path), and the map RMS with the estimated path over the map RMS
    with the true path on the same frames (``map_ratio``)."""
    fig9 = [r for r in records if r.get("experiment") == "fig9"]
    oracle = {(r["camera"], r["scene"], r["group"], r["repeat"]): r for r in fig9
              if r.get("poses") == "gt" and r.get("label", "").startswith("near-light/fusion")}
    groups: dict = {}
    for r in fig9:
        if r.get("poses") != "estimate" or not r.get("label", "").startswith("near-light/fusion"):
            continue
        groups.setdefault((r["camera"], r["scene"], r["group"]), []).append(r)
    rows = []
    for (cam, scene, g), rs in sorted(groups.items()):
        row = {"camera": cam, "scene": scene, "group": g, "repeats": len(rs)}
        for k in PATH_FIGURES:
            row[k], row[k + "_std"], _ = mean_std([(r.get("path") or {}).get(k) for r in rs])
        ratios = []
        for r in rs:
            o = oracle.get((cam, scene, g, r["repeat"]))
            if o and o.get("map_rms_mm") and math.isfinite(o["map_rms_mm"]) and math.isfinite(r["map_rms_mm"]):
                ratios.append(r["map_rms_mm"] / o["map_rms_mm"])
        row["map_ratio"], row["map_ratio_std"], row["n_ratio"] = mean_std(ratios)
        row["errors"] = [r["error"] for r in rs if r.get("error")]
        rows.append(row)
    return rows
