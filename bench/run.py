"""`make bench`: run every bench/bench_*.py script and collect their markdown into bench/results.md.

Each script runs as its own subprocess (``sys.executable bench/bench_X.py``, repository root as working
directory) and prints markdown (tables, short notes) on stdout; anything on stderr is diagnostics. This
runner writes one results file (atomically) with a header of machine facts (CPU, cores, RAM, GPU,
Python/Mitsuba/Dr.Jit versions, the Mitsuba variant simgi chooses, git commit, date, and the 1-minute load
average at the start and end of each script: the machine may be shared), a table of the issue's performance
targets (target, measured, met?), a table of the scripts and each script's output. A script that fails or
times out is reported in the file, with the end of its stderr, and the other scripts still run; the exit
status is then 1.

Targets: a script states one by printing a line ``<!-- target {"target": ..., "measured": ..., "met":
true/false/null, "note": ..., "data": {...}, "value": x, "limit": y} -->`` (an HTML comment, kept in its
section, where it is invisible, so that ``--merge`` can read it back; ``value`` and ``limit``, optional,
give the "missed by" column: ``value / limit``, or ``limit / value`` with ``"higher_is_better": true``).
Targets that need two scripts or scripts that print no such line are derived here from their markdown:
preprocessing + SfS per frame against the frame interval (bench_preprocess.py's chain + bench_sfs.py's
near-light row at the ``recon run`` default ``max_side``), stitching time and error against OpenCV's Stitcher
(bench_stitch.py's main table). A target whose script did not run says so.

Usage::

    python bench/run.py                    # all scripts -> bench/results.md
    python bench/run.py parallel render    # only bench_parallel.py and bench_render.py
    python bench/run.py --merge stitch     # rerun bench_stitch.py; the others from their last saved runs
                                           # (or, without one, from the results file as it is)
    python bench/run.py --saved-only       # rewrite results.md from the saved runs of every script
    python bench/run.py --list
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime as _dt
import fnmatch
import importlib.metadata
import json
import os
import platform
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BENCH_DIR = REPO / "bench"
#: Default per-script limit (seconds).
DEFAULT_TIMEOUT_S = 1800.0
#: Lines of a failed script's stderr kept in results.md.
STDERR_TAIL_LINES = 40
#: Limit (seconds) for the subprocess that asks simgi which Mitsuba variant it would use.
VARIANT_PROBE_TIMEOUT_S = 120.0

_VARIANT_PROBE = r"""
import os
try:
    from simgi.mitsuba import choose_variant
except ImportError:
    choose_variant = None
if choose_variant is not None:
    rep = choose_variant("auto")
    print(f"{rep.variant} (simgi.mitsuba.choose_variant: {rep.reason})")
    raise SystemExit(0)
lib = "/usr/lib/x86_64-linux-gnu/libLLVM-19.so"
if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(lib):
    os.environ["DRJIT_LIBLLVM_PATH"] = lib
import mitsuba as mi
print(f"unknown (simgi.mitsuba absent; mitsuba offers {', '.join(mi.variants())})")
"""


@dataclass
class Outcome:
    """What one bench script did."""

    name: str
    status: str  # "ok", "FAILED (exit N)", "TIMEOUT"
    wall_s: float
    stdout: str
    stderr: str
    load_start: float | None = None
    """1-minute load average when the script started (None where the OS does not say)."""
    load_end: float | None = None
    """... and when it ended."""

    peak_rss_mib: float | None = None
    """Peak resident memory of the script (the larger of its own and its largest waited-for child's), MiB."""
    saved: str | None = None
    """When the run was made, for an outcome reused from its saved run by ``--merge`` (None: ran now)."""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def label(self) -> str:
        """The status as shown, with the date of a reused saved run."""
        return self.status if self.saved is None else f"{self.status} (saved run of {self.saved})"


#: Where each script's last outcome is kept, under the bench folder (``--merge`` fills results.md with those
#: not run this time).
SAVED_SUBDIR = Path("_work") / "outcomes"


def save_outcome(o: Outcome, saved_dir: Path, when: str) -> None:
    """Keep ``o`` as ``saved_dir/<script>.json`` (atomic), with the date it ran."""
    from simgi.io import atomic_write_text

    saved_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(saved_dir / f"{o.name}.json", json.dumps({**dataclasses.asdict(o), "when": when}))


def load_outcome(name: str, saved_dir: Path) -> Outcome | None:
    """The saved outcome of script ``name`` (``saved``: when it ran), or None when absent or unreadable."""
    names = {f.name for f in dataclasses.fields(Outcome)}
    try:
        d = json.loads((saved_dir / f"{name}.json").read_text())
        when = d.pop("when", "?")
        o = Outcome(**{k: v for k, v in d.items() if k in names and k != "saved"})
    except (OSError, ValueError, TypeError):
        return None
    o.saved = when
    return o


_SHORT_RE = re.compile(r"^([0-9.]+)x (the limit|short)$")


def outcome_from_results(name: str, text: str) -> Outcome | None:
    """Script ``name``'s outcome as an earlier results.md ``text`` shows it, or None when it is not there.

    For ``--merge`` where the script's saved run is missing (a fresh checkout has no ``bench/_work``): its
    section (which keeps the script's target lines, HTML comments, so the targets are exact) and its row of the
    Scripts table are taken as they were, so a partial rerun never drops finished results. A file written
    before sections kept their target lines gives them from its Targets table instead (verdict and "missed
    by" kept; the data of derived targets, such as the preprocessing chain's, is lost).
    """
    row = next((r for r in _md_rows(text, "script") if r.get("script") == name), None)
    head = f"## {name}"
    lines = text.splitlines()
    if row is None or head not in lines:
        return None
    start = lines.index(head) + 1
    end = next((k for k in range(start, len(lines)) if re.match(r"^## bench_\S+\.py$", lines[k])), len(lines))
    body = [ln for ln in lines[start:end] if ln.strip() != "_(no output on stdout)_"]
    stated = any(TARGET_RE.match(ln) for ln in body)  # the section keeps its target lines (invisible comments)
    for t in [] if stated else _md_rows(text, "target"):  # an older file: from the Targets table
        if t.get("source") != name:
            continue
        met = {"yes": True, "**NO**": False}.get(t.get("met?", ""))
        d = {"target": t.get("target", ""), "measured": t.get("measured", ""), "met": met, "note": t.get("note", "")}
        m = _SHORT_RE.match(t.get("missed by", ""))
        if m and m.group(2) == "the limit":
            d.update(value=float(m.group(1)), limit=1.0)
        elif m:
            d.update(value=1.0, limit=float(m.group(1)), higher_is_better=True)
        body.append(f"<!-- target {json.dumps(d)} -->")
    status = row.get("status", "?")
    m = re.match(r"^(.*) \(saved run of (.*)\)$", status)
    o = Outcome(name=name, status=m.group(1) if m else status, wall_s=_float(row.get("wall time (s)", "")) or 0.0,
                stdout="\n".join(body).strip() + "\n", stderr="", peak_rss_mib=_float(row.get("peak memory (MiB)", "")))
    loads = row.get("load (1 min) start / end", "").split(" / ")
    if len(loads) == 2:
        o.load_start, o.load_end = _float(loads[0]), _float(loads[1])
    o.saved = m.group(2) if m else "the earlier results.md"
    return o


def discover(bench_dir: Path, patterns: list[str]) -> list[Path]:
    """bench_*.py files in ``bench_dir`` (sorted), filtered by name patterns ("parallel", "bench_s*")."""
    scripts = sorted(p for p in bench_dir.glob("bench_*.py") if p.is_file())
    if not patterns:
        return scripts
    out = []
    for p in scripts:
        short = p.stem.removeprefix("bench_")
        if any(fnmatch.fnmatch(p.name, pat) or fnmatch.fnmatch(p.stem, pat) or fnmatch.fnmatch(short, pat)
               for pat in patterns):
            out.append(p)
    return out


def load1() -> float | None:
    """The 1-minute load average, or None."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def run_script(path: Path, timeout_s: float, cwd: Path) -> Outcome:
    """Run one script with ``sys.executable``; capture stdout/stderr, time it, never raise."""
    start = load1()
    o = _run_script(path, timeout_s, cwd)
    o.load_start, o.load_end = start, load1()
    return o


#: Runs a script as ``python script.py`` would (``__main__``, its folder first on ``sys.path``) and reports
#: its peak resident memory on stderr at exit (Linux ``ru_maxrss`` in KiB: itself and its largest child).
_PEAK_TAG = "BENCH_PEAK_RSS_KIB"
_WRAPPER = f"""
import atexit, os, resource, runpy, sys
path = sys.argv[1]
sys.argv = [path] + sys.argv[2:]
sys.path.insert(0, os.path.dirname(os.path.abspath(path)))
def _peak():
    me = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    sys.stderr.write("\\n{_PEAK_TAG} %d\\n" % max(me, kids))
atexit.register(_peak)
runpy.run_path(path, run_name="__main__")
"""


def _split_peak(stderr: str) -> tuple[str, float | None]:
    """Remove the wrapper's peak-memory line from ``stderr``; return the rest and the peak in MiB."""
    peak, kept = None, []
    for line in stderr.splitlines():
        if line.startswith(_PEAK_TAG + " "):
            with contextlib.suppress(ValueError):
                peak = int(line.split()[1]) / 1024.0
        else:
            kept.append(line)
    return "\n".join(kept).rstrip("\n") + ("\n" if kept else ""), peak


def _run_script(path: Path, timeout_s: float, cwd: Path) -> Outcome:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    t0 = time.perf_counter()
    # own process group: a timed-out script is killed together with any workers it started
    proc = subprocess.Popen([sys.executable, "-c", _WRAPPER, str(path)], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate()
        return Outcome(path.name, "TIMEOUT", time.perf_counter() - t0, _text(stdout), _text(stderr))
    wall = time.perf_counter() - t0
    status = "ok" if proc.returncode == 0 else f"FAILED (exit {proc.returncode})"
    stderr, peak = _split_peak(_text(stderr))
    return Outcome(path.name, status, wall, stdout, stderr, peak_rss_mib=peak)


def _text(data) -> str:
    if data is None:
        return ""
    return data.decode("utf-8", "replace") if isinstance(data, bytes) else data


def _cmd(args: list[str], timeout: float = 10.0) -> str | None:
    try:
        p = subprocess.run(args, capture_output=True, text=True, timeout=timeout, cwd=REPO)
    except (OSError, subprocess.SubprocessError):
        return None
    return p.stdout.strip() if p.returncode == 0 else None


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def machine_info(probe_variant: bool = True) -> list[tuple[str, str]]:
    """(fact, value) rows describing this machine and software stack."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    logical = os.cpu_count() or 0
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else logical
    ram = "unknown"
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                ram = f"{int(line.split()[1]) / 1024**2:.1f} GiB"
                break
    except OSError:
        pass
    gpu = "none found"
    if shutil.which("nvidia-smi"):
        gpu = _cmd(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"]) or gpu
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "unknown"
    commit = _cmd(["git", "rev-parse", "--short", "HEAD"]) or "unknown"
    if commit != "unknown" and _cmd(["git", "status", "--porcelain", "--untracked-files=no"]):
        commit += " (uncommitted changes)"
    variant = "not probed"
    if probe_variant:
        try:
            p = subprocess.run([sys.executable, "-c", _VARIANT_PROBE], capture_output=True, text=True,
                               timeout=VARIANT_PROBE_TIMEOUT_S, cwd=REPO)
            lines = p.stdout.strip().splitlines()
            variant = lines[-1] if p.returncode == 0 and lines else f"probe failed (exit {p.returncode})"
        except subprocess.TimeoutExpired:
            variant = f"probe timed out after {VARIANT_PROBE_TIMEOUT_S:g} s"
    return [
        ("date (UTC)", _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M")),
        ("CPU", model),
        ("CPU cores", f"{logical} logical, {usable} usable by this process"),
        ("load average (1, 5, 15 min)", load),
        ("RAM", ram),
        ("GPU", gpu),
        ("OS", f"{platform.system()} {platform.release()}"),
        ("Python", f"{platform.python_version()} ({sys.executable})"),
        ("mitsuba", _version("mitsuba")),
        ("drjit", _version("drjit")),
        ("numpy", _version("numpy")),
        ("dask / distributed", f"{_version('dask')} / {_version('distributed')}"),
        ("Mitsuba variant", variant),
        ("git commit", commit),
    ]


TARGET_RE = re.compile(r"^\s*<!--\s*target\s+(\{.*\})\s*-->\s*$")
#: near-light SfS solve cap of ``recon run`` (its --max-side default): the setting the real-time target uses.
SFS_MAX_SIDE = 64


@dataclass
class Target:
    """One row of the targets table."""

    target: str
    measured: str
    met: bool | None
    note: str = ""
    source: str = ""
    data: dict | None = None
    value: float | None = None
    """The measured figure the verdict compares (None: the verdict is not a single comparison)."""
    limit: float | None = None
    """The figure the target allows."""
    higher_is_better: bool = False
    """The target is a minimum (a frame rate), not a maximum (a time, an error)."""

    def shortfall(self) -> str:
        """By how much a missed target is missed: ``value / limit`` (or ``limit / value`` for a minimum)."""
        if self.met is not False or self.value is None or not self.limit:
            return ""
        if self.higher_is_better:
            return f"{self.limit / self.value:.2f}x short" if self.value > 0 else "nothing measured"
        return f"{self.value / self.limit:.2f}x the limit"


def parse_targets(o: Outcome) -> tuple[list[Target], str]:
    """The ``<!-- target {...} -->`` lines of a script's stdout, and the stdout without them."""
    found, kept = [], []
    for line in o.stdout.splitlines():
        m = TARGET_RE.match(line)
        if not m:
            kept.append(line)
            continue
        try:
            d = json.loads(m.group(1))
            found.append(Target(str(d["target"]), str(d.get("measured", "")), d.get("met"), str(d.get("note", "")),
                                o.name, d.get("data"), _number(d.get("value")), _number(d.get("limit")),
                                bool(d.get("higher_is_better", False))))
        except (ValueError, KeyError, TypeError):
            kept.append(line)  # not ours after all: leave it in the section
    return found, "\n".join(kept)


def _md_rows(text: str, first_header_cell: str) -> list[dict[str, str]]:
    """Rows of the first markdown table in ``text`` whose header starts with ``| first_header_cell |``."""
    lines = text.splitlines()
    for k, line in enumerate(lines):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if line.lstrip().startswith("|") and cells and cells[0] == first_header_cell:
            rows = []
            for row in lines[k + 2:]:
                if not row.lstrip().startswith("|"):
                    break
                vals = [c.strip() for c in row.strip().strip("|").split("|")]
                rows.append(dict(zip(cells, vals, strict=False)))
            return rows
    return []


def _number(x) -> float | None:
    """A JSON number as float (None when absent or not a number)."""
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) else None


def _float(s: str) -> float | None:
    try:
        return float(s.split()[0])
    except (ValueError, IndexError, AttributeError):
        return None


def derived_targets(by_name: dict[str, Outcome], stated: list[Target], results_dir: Path | None = None
                    ) -> list[Target]:
    """Targets that combine scripts (preprocess + SfS) or come from a script's table (stitching; when
    bench_stitch.py did not run, from the committed results in ``results_dir``, named as such: the speed
    comparison ``stitch_speed.md`` for the presets it has, the per-preset ``stitch_<preset>.md`` for the rest)."""
    out: list[Target] = []
    pre = by_name.get("bench_preprocess.py")
    sfs = by_name.get("bench_sfs.py")
    sfs_s, sfs_what = None, ""
    if sfs is not None and sfs.ok:
        rows = [r for r in _md_rows(sfs.stdout, "method") if r.get("method") == "near-light"]
        pick = [r for r in rows if r.get("setting") == f"solve <= {SFS_MAX_SIDE}"] or \
            [r for r in rows if r.get("setting") == "full"]
        if pick:
            r = max(pick, key=lambda r: _float(r.get("image", "0x0").split("x")[0]) or 0)
            sfs_s, sfs_what = _float(r.get("time (s)", "")), f"{r.get('image')} {r.get('setting')}"
    chains = [t for t in stated if (t.data or {}).get("key") == "preprocess_chain"]
    for t in chains:
        d = t.data
        name = f"preprocessing + SfS within the frame interval ({d['preset']}, {d['interval_ms']:.1f} ms)"
        if sfs_s is None:
            why = "bench_sfs.py did not run" if sfs is None else f"bench_sfs.py {sfs.status}, no near-light row"
            out.append(Target(name, f"preprocessing {d['cpu_ms']:.1f} ms cpu; SfS not measured", None, why,
                              "bench_preprocess.py"))
            continue
        total = d["cpu_ms"] + 1000 * sfs_s
        same = sfs_what.startswith(f"{d['width']}x{d['height']}")
        if same:
            met, how = total <= d["interval_ms"], ""
        else:  # SfS measured on a smaller image: its time is a lower bound at this size
            met = False if total > d["interval_ms"] else None
            how = f"; SfS measured at {sfs_what.split()[0]} only, a lower bound at {d['width']}x{d['height']}"
        out.append(Target(name, f"{total:.0f} ms = preprocessing {d['cpu_ms']:.1f} ms cpu + SfS {1000 * sfs_s:.0f} ms "
                          f"({sfs_what})", met, f"SfS: near-light, recon run's default max_side {SFS_MAX_SIDE}{how}",
                          "bench_preprocess.py + bench_sfs.py", value=total, limit=d["interval_ms"]))
    if pre is None:
        out.append(Target("preprocessing + SfS within the frame interval", "not measured", None,
                          "bench_preprocess.py did not run", ""))
    st = by_name.get("bench_stitch.py")
    speed_presets: set = set()
    sources: list[tuple[str, str]] = []  # (text holding bench_stitch's main table, where it comes from)
    if st is not None and st.ok:
        sources.append((st.stdout, "bench_stitch.py"))
    else:
        # bench_stitch.py (about an hour on 2 cores) not run this time: its committed per-preset results, named;
        # where the speed comparison (compare_stitch_speed.py, a later run) has a preset, its row instead
        res = Path(results_dir or BENCH_DIR / "results")
        speed = res / "stitch_speed.md"
        for r in _md_rows(speed.read_text(), "preset") if speed.exists() else []:
            ours, peer = _float(r.get("new s", "")), _float(r.get("peer s", ""))
            if ours is None or r.get("preset") in speed_presets:
                continue
            speed_presets.add(r.get("preset"))
            reg = r.get("registered new / old / peer", "?").split(" / ")
            out.append(Target(
                f"stitching faster than OpenCV's Stitcher ({r.get('preset')}, {r.get('frames')} frames)",
                f"{ours:.1f} s vs {peer if peer is not None else '?'} s; RMS {r.get('new RMS px', '?')} px vs "
                f"{r.get('peer RMS px', '?')} px", None if peer is None else ours <= peer,
                f"registered: ours {reg[0]}, peer {reg[-1]}", f"bench/results/{speed.name} (committed run)",
                value=ours, limit=peer))
        for f in sorted(res.glob("stitch_*.md")):
            if f.name != speed.name:
                sources.append((f.read_text(), f"bench/results/{f.name} (committed run)"))
    rows = [(r, src) for text, src in sources for r in _md_rows(text, "preset")
            if r.get("preset") not in speed_presets]
    for r, src in rows:
        ours, peer = _float(r.get("ours: time s", "")), _float(r.get("peer: time s", ""))
        if ours is None:
            continue
        status = r.get("peer: status", "")
        rms = r.get("ours (all frames): RMS px", r.get("ours: RMS px", "?"))
        err = f"; RMS {rms} px vs {r.get('peer: RMS px', '?')} px"
        met = None if peer is None else ours < peer
        out.append(Target(f"stitching faster than OpenCV's Stitcher ({r.get('preset')}, {r.get('frames')} frames)",
                          f"{ours:.1f} s vs {peer if peer is not None else '?'} s{err}", met,
                          f"peer {status}; error at most the peer's: {r.get('ours <= peer', '?')}", src,
                          value=ours, limit=peer))
    if not rows and not speed_presets:
        why = "bench_stitch.py did not run" if st is None else f"bench_stitch.py {st.status}"
        out.append(Target("stitching faster than OpenCV's Stitcher on the same frames", "not measured", None,
                          why, "bench_stitch.py"))
    if "bench_render.py" not in by_name:
        out.append(Target("rendering targets (44 fps NanEye preview, overhead <= 10 %, variant effect)",
                          "not measured", None, "bench_render.py did not run", ""))
    return out


def _met(m: bool | None) -> str:
    return "yes" if m is True else ("**NO**" if m is False else "n/a")


def _mib(x: float | None) -> str:
    return "?" if x is None else f"{x:.0f}"


def _load(x: float | None) -> str:
    return "?" if x is None else f"{x:.2f}"


def render_results(info: list[tuple[str, str]], outcomes: list[Outcome], results_dir: Path | None = None) -> str:
    """The results.md text."""
    parsed = {o.name: parse_targets(o) for o in outcomes}
    stated = [t for o in outcomes for t in parsed[o.name][0]]
    targets = stated + derived_targets({o.name: o for o in outcomes}, stated, results_dir)
    loads = [(f"load average (1 min) at start / end of {o.name}", f"{_load(o.load_start)} / {_load(o.load_end)}")
             for o in outcomes]
    out = ["# Benchmark results", "",
           "Written by `make bench` (`bench/run.py`); every `bench/bench_*.py` ran as its own process.",
           "Timings depend on the machine and on its load at the time; compare figures from one file only.",
           "", "## Machine", "", "| fact | value |", "|---|---|"]
    out += [f"| {k} | {v.replace('|', '/')} |" for k, v in info + loads]
    n_met = sum(t.met is True for t in targets)
    n_missed = sum(t.met is False for t in targets)
    out += ["", "## Targets", "", f"{n_met} met, {n_missed} missed, {len(targets) - n_met - n_missed} without a "
            "verdict (informative or not measured).", "",
            "| target | measured | met? | missed by | note | source |", "|---|---|---|---|---|---|"]
    out += [f"| {t.target} | {t.measured} | {_met(t.met)} | {t.shortfall()} | {t.note} | {t.source} |"
            .replace("\n", " ") for t in targets]
    if not targets:
        out.append("| (no targets reported) | | | | | |")
    out += ["", "## Scripts", "", "| script | status | wall time (s) | peak memory (MiB) | load (1 min) start / end |",
            "|---|---|---:|---:|---|"]
    out += [f"| {o.name} | {o.label} | {o.wall_s:.1f} | {_mib(o.peak_rss_mib)} | "
            f"{_load(o.load_start)} / {_load(o.load_end)} |" for o in outcomes]
    if not outcomes:
        out.append("| (none found) | | | |")
    for o in outcomes:
        out += ["", f"## {o.name}", ""]
        # the target lines stay in the section (invisible HTML comments): a later --merge without the saved
        # run reads them back exactly (outcome_from_results)
        body = o.stdout.strip() if parsed[o.name][1].strip() else ""
        out.append(body if body else "_(no output on stdout)_")
        if not o.ok:
            tail = "\n".join(o.stderr.rstrip().splitlines()[-STDERR_TAIL_LINES:])
            out += ["", f"**{o.label}** after {o.wall_s:.1f} s. End of stderr:", "", "```text",
                    tail or "(empty)", "```"]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench/run.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("scripts", nargs="*", help="name patterns of the scripts to run (default: all)")
    ap.add_argument("-o", "--output", type=Path, default=None,
                    help="results file (default: results.md in the bench folder)")
    ap.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                    help=f"per-script limit in seconds (default {DEFAULT_TIMEOUT_S:g})")
    ap.add_argument("--bench-dir", type=Path, default=BENCH_DIR, help=argparse.SUPPRESS)
    ap.add_argument("--saved-dir", type=Path, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--no-variant-probe", action="store_true",
                    help="do not start Mitsuba to find the variant simgi would use")
    ap.add_argument("--merge", action="store_true",
                    help="scripts not run this time enter results.md from their last saved run (bench/_work/outcomes; "
                         "without one, as the results file shows them)")
    ap.add_argument("--saved-only", action="store_true",
                    help="run nothing: write results.md from every script's last saved run (implies --merge)")
    ap.add_argument("--list", action="store_true", help="list the scripts that would run, and exit")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)

    if args.timeout <= 0:
        print(f"bench/run.py: error: --timeout: {args.timeout:g}: expected seconds > 0", file=sys.stderr)
        return 2
    scripts = [] if args.saved_only else discover(args.bench_dir, args.scripts)
    args.merge = args.merge or args.saved_only
    if args.scripts and not scripts:
        print(f"bench/run.py: error: no bench_*.py in {args.bench_dir} matches {args.scripts}", file=sys.stderr)
        return 2
    if args.list:
        print("\n".join(p.name for p in scripts))
        return 0
    output = args.output or (args.bench_dir / "results.md")
    args.saved_dir = args.saved_dir or (args.bench_dir / SAVED_SUBDIR)

    def say(msg: str) -> None:
        if not args.quiet:
            print(msg, file=sys.stderr, flush=True)

    info = machine_info(probe_variant=not args.no_variant_probe)
    outcomes = []
    for path in scripts:
        say(f"bench: {path.name} ...")
        o = run_script(path, args.timeout, cwd=REPO)
        say(f"bench: {path.name}: {o.status} ({o.wall_s:.1f} s)")
        outcomes.append(o)
        save_outcome(o, args.saved_dir, _dt.datetime.now().strftime("%Y-%m-%d %H:%M"))
    if args.merge:
        ran = {o.name for o in outcomes}
        earlier = output.read_text() if output.exists() else ""
        for path in discover(args.bench_dir, []):
            if path.name in ran:
                continue
            old = load_outcome(path.name, args.saved_dir) or outcome_from_results(path.name, earlier)
            if old is not None:
                say(f"bench: {path.name}: from its saved run ({old.label})")
                outcomes.append(old)
        outcomes.sort(key=lambda o: o.name)

    from simgi.io import atomic_write_text

    atomic_write_text(output, render_results(info, outcomes, args.bench_dir / "results"))
    n_bad = sum(not o.ok for o in outcomes)
    say(f"bench: wrote {output} ({len(outcomes) - n_bad} ok, {n_bad} failed)")
    return 1 if n_bad else 0


if __name__ == "__main__":
    sys.exit(main())
