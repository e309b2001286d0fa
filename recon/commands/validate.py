"""``recon validate -o REPORT``: the seed paper's experiments on synthetic sequences, scored against truth.

Renders (or reuses from the cache, keyed by scene hash) the sequences it needs, reconstructs them (the
paper's mosaic route and near-light fusion, with preprocessing ablations), scores them with
:mod:`recon.evaluate`, and writes ``REPORT/report.md``, ``report.html``, ``results.json`` and PNG plots
(Fig. 9: error against frames per group, beside the paper's 2.2 / 2.6 / 5.1 %; Fig. 10: ablations; an
overlay of a reconstruction on the true mesh). ``--stress peristalsis`` adds the amplitude sweep. A
compact summary table is printed at the end. See :mod:`recon.validate.experiments` for the design.
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from simgi.commands._common import path_arg, positive_int

NAME = "validate"
HELP = "reproduce the paper's experiments (Fig. 9, Fig. 10) and the peristalsis stress test on synthetic data"


def _csv(text: str) -> list[str]:
    return [t.strip() for t in text.split(",") if t.strip()]


def _ints(text: str, flag: str) -> tuple[int, ...]:
    from simgi.errors import UserError

    try:
        return tuple(int(t) for t in _csv(text))
    except ValueError:
        raise UserError(f"{flag} '{text}': expected comma-separated integers, e.g. 1,50,100") from None


def _floats(text: str, flag: str) -> tuple[float, ...]:
    from simgi.errors import UserError

    try:
        v = tuple(float(t) for t in _csv(text))
    except ValueError:
        raise UserError(f"{flag} '{text}': expected comma-separated numbers, e.g. 0,0.1,0.2,0.4") from None
    if any(not 0.0 <= a <= 1.0 for a in v):
        raise UserError(f"{flag} '{text}': amplitudes must lie in [0, 1]")
    return v


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("-o", "--out", type=path_arg, required=True, metavar="REPORT", help="report folder")
    p.add_argument("--cameras", default=None, help="camera presets, comma-separated (default naneye,potensic,voyager;"
                   " --quick: naneye)")
    p.add_argument("--groups", default=None, help="frames per group, comma-separated (default 1,50,100; --quick: 1,10)")
    p.add_argument("--repeats", type=positive_int, default=None,
                   help="repeats with different seeds (default 3; --quick: 1)")
    p.add_argument("--quick", action="store_true", help="NanEye, preview at 4 spp, groups 1 and 10, 1 repeat")
    p.add_argument("--spp", type=positive_int, default=None, help="samples per pixel (default 16; --quick: 4)")
    p.add_argument("--quality", choices=("preview", "production"), default=None,
                   help="render quality (default preview)")
    p.add_argument("--max-side", type=positive_int, default=None, help="near-light SfS resolution cap, px (default 64; "
                   "--quick: 32)")
    p.add_argument("--ablations-at", type=positive_int, default=None, metavar="N",
                   help="frames per group of the Fig. 10 "
                   "ablations (default: the second group size)")
    p.add_argument("--stress", choices=("peristalsis",), default=None, help="add a stress sweep")
    p.add_argument("--amplitudes", default="0,0.1,0.2,0.4", help="peristalsis amplitudes of the sweep")
    p.add_argument("--stress-frames", type=positive_int, default=None,
                   help="frames per stress sequence (default 10 with "
                   "--quick, else 44)")
    p.add_argument("--stress-only", action="store_true", help="run only the stress sweep (with --stress)")
    p.add_argument("--workers", type=positive_int, default=None,
                   help="worker processes over (camera, repeat) jobs (default: one per usable core, at most one "
                   "per job; 1: in this process)")
    p.add_argument("--merge", nargs="+", default=None, metavar="REPORT", help="join finished reports (e.g. one "
                   "camera per machine) into -o REPORT: no run, the tables and plots of all their records")
    p.add_argument("--cache", default=None, metavar="DIR", help="cache of rendered sequences (default "
                   "$SIMGI_CACHE or ~/.cache/simgi)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars (the summary is still printed)")


def plan_from_args(args: argparse.Namespace):
    """The :class:`recon.validate.plan.Plan` of the command line."""
    from recon.validate.plan import Plan, check_plan, quick_plan

    base = quick_plan() if args.quick else Plan()
    kw = {}
    if args.cameras is not None:
        kw["cameras"] = tuple(_csv(args.cameras))
    if args.groups is not None:
        kw["groups"] = _ints(args.groups, "--groups")
    for name in ("repeats", "spp", "quality", "max_side", "ablations_at"):
        v = getattr(args, name)
        if v is not None:
            kw[name] = v
    plan = dataclasses.replace(base, **kw)
    check_plan(plan)
    return plan


def run(args: argparse.Namespace) -> int:
    from simgi.io import output_lock

    with output_lock(args.out, "report"):  # a second validation into the same report folder fails at once
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    from recon.validate.cache import default_cache_dir
    from recon.validate.experiments import (
        PARTIAL_NAME,
        default_workers,
        job_count,
        run_plan,
        stage_seconds,
        summarise,
    )
    from recon.validate.report import summary_table, write_report
    from simgi.errors import UserError

    if args.merge:
        return _merge(args)
    plan = plan_from_args(args)
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers {args.workers}: expected a value >= 1")
    workers = args.workers or default_workers(plan)
    if args.stress_only and not args.stress:
        raise UserError("--stress-only needs --stress peristalsis")
    amps = _floats(args.amplitudes, "--amplitudes")
    out = Path(args.out)
    cache = Path(args.cache) if args.cache else default_cache_dir()
    work = out / "runs"
    out.mkdir(parents=True, exist_ok=True)
    timings: dict = {}
    records = summary = None
    overlays: list[str] = []
    t0 = time.perf_counter()
    if not args.stress_only:
        if not args.quiet:
            print(f"[validate] {job_count(plan)} (camera, repeat) job(s) on {workers} worker "
                  f"process(es)", flush=True)
        records = run_plan(plan, cache, work, workers, quiet=args.quiet, overlay_dir=out)
        summary = summarise(records)
        overlays = [r["png"] for r in records if r.get("experiment") == "overlay" and r.get("png")]
        timings[f"experiments (render + reconstruct + score; {workers} worker process(es))"] = time.perf_counter() - t0
        timings["of which rendering"] = sum(r["seconds"] for r in records if r.get("experiment") == "render")
        for k, v in stage_seconds(records).items():
            timings[f"{k}, summed over the jobs"] = v
    sweep = None
    if args.stress == "peristalsis":
        from recon.validate.stress import run_sweep

        t1 = time.perf_counter()
        n = args.stress_frames or (10 if args.quick else 44)
        sweep = run_sweep(amps, plan.cameras[0], n, plan, cache, work, quiet=args.quiet)
        timings["peristalsis sweep"] = time.perf_counter() - t1
    timings["total"] = time.perf_counter() - t0
    write_report(out, dataclasses.asdict(plan), records, summary, sweep, timings, overlays)
    (out / PARTIAL_NAME).unlink(missing_ok=True)  # the report holds every record now; a rerun starts afresh
    print(summary_table(summary, sweep, dataclasses.asdict(plan)))
    print(f"wrote {out / 'report.md'} ({timings['total']:.0f} s; cache {cache})")
    return 0


def _merge(args: argparse.Namespace) -> int:
    """``--merge REPORT ...``: one report from the records of finished ones (overlay images copied)."""
    import json
    import shutil

    from recon.validate.experiments import merge_results, stage_seconds, summarise
    from recon.validate.report import summary_table, write_report
    from simgi.errors import UserError

    results, names = [], []
    for d in args.merge:
        f = Path(d) / "results.json"
        try:
            results.append(json.loads(f.read_text()))
        except OSError:
            raise UserError(f"--merge {d}: no {f.name} there (not a finished validate report)") from None
        except ValueError as e:
            raise UserError(f"--merge {f}: not valid JSON ({e})") from None
        names.append(str(d))
    plan, records = merge_results(results, names)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    overlays = []
    for d in args.merge:
        for png in sorted(Path(d).glob("overlay-*.png")):
            if Path(d).resolve() != out.resolve():
                shutil.copyfile(png, out / png.name)
            overlays.append(png.name)
    summary = summarise(records)
    timings = {f"experiments in {n}": float((r.get("timings") or {}).get("total", float("nan")))
               for r, n in zip(results, names, strict=True)}
    timings.update({f"{k}, summed over the jobs": v for k, v in stage_seconds(records).items()})
    write_report(out, plan, records, summary, None, timings, overlays)
    print(summary_table(summary, None, plan))
    print(f"wrote {out / 'report.md'} (merged {len(names)} reports: {', '.join(names)})")
    return 0
