"""`make bench`: run every bench/bench_*.py script and collect their markdown into bench/results.md.

Each script runs as its own subprocess (``sys.executable bench/bench_X.py``, repository root as working
directory) and prints markdown (tables, short notes) on stdout; anything on stderr is diagnostics. This
runner writes one results file (atomically) with a header of machine facts (CPU, cores, RAM, GPU,
Python/Mitsuba/Dr.Jit versions, the Mitsuba variant simgi chooses, git commit, date), a summary table and
each script's output. A script that fails or times out is reported in the file, with the end of its
stderr, and the other scripts still run; the exit status is then 1.

Usage::

    python bench/run.py                    # all scripts -> bench/results.md
    python bench/run.py parallel render    # only bench_parallel.py and bench_render.py
    python bench/run.py --list
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import fnmatch
import importlib.metadata
import os
import platform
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
    from simgi.backend import choose_variant
except ImportError:
    choose_variant = None
if choose_variant is not None:
    rep = choose_variant("auto")
    print(f"{rep.variant} (simgi.backend.choose_variant: {rep.reason})")
    raise SystemExit(0)
lib = "/usr/lib/x86_64-linux-gnu/libLLVM-19.so"
if "DRJIT_LIBLLVM_PATH" not in os.environ and os.path.exists(lib):
    os.environ["DRJIT_LIBLLVM_PATH"] = lib
import mitsuba as mi
print(f"unknown (simgi.backend absent; mitsuba offers {', '.join(mi.variants())})")
"""


@dataclass
class Outcome:
    """What one bench script did."""

    name: str
    status: str  # "ok", "FAILED (exit N)", "TIMEOUT"
    wall_s: float
    stdout: str
    stderr: str

    @property
    def ok(self) -> bool:
        return self.status == "ok"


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


def run_script(path: Path, timeout_s: float, cwd: Path) -> Outcome:
    """Run one script with ``sys.executable``; capture stdout/stderr, time it, never raise."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    t0 = time.perf_counter()
    # own process group: a timed-out script is killed together with any workers it started
    proc = subprocess.Popen([sys.executable, str(path)], cwd=cwd, env=env, stdout=subprocess.PIPE,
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
    return Outcome(path.name, status, wall, stdout, stderr)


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


def render_results(info: list[tuple[str, str]], outcomes: list[Outcome]) -> str:
    """The results.md text."""
    out = ["# Benchmark results", "",
           "Written by `make bench` (`bench/run.py`); every `bench/bench_*.py` ran as its own process.",
           "Timings depend on the machine and on its load at the time; compare figures from one file only.",
           "", "## Machine", "", "| fact | value |", "|---|---|"]
    out += [f"| {k} | {v.replace('|', '/')} |" for k, v in info]
    out += ["", "## Summary", "", "| script | status | wall time (s) |", "|---|---|---:|"]
    out += [f"| {o.name} | {o.status} | {o.wall_s:.1f} |" for o in outcomes]
    if not outcomes:
        out.append("| (none found) | | |")
    for o in outcomes:
        out += ["", f"## {o.name}", ""]
        body = o.stdout.strip()
        out.append(body if body else "_(no output on stdout)_")
        if not o.ok:
            tail = "\n".join(o.stderr.rstrip().splitlines()[-STDERR_TAIL_LINES:])
            out += ["", f"**{o.status}** after {o.wall_s:.1f} s. End of stderr:", "", "```text",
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
    ap.add_argument("--no-variant-probe", action="store_true",
                    help="do not start Mitsuba to find the variant simgi would use")
    ap.add_argument("--list", action="store_true", help="list the scripts that would run, and exit")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress lines on stderr")
    args = ap.parse_args(argv)

    if args.timeout <= 0:
        print(f"bench/run.py: error: --timeout: {args.timeout:g}: expected seconds > 0", file=sys.stderr)
        return 2
    scripts = discover(args.bench_dir, args.scripts)
    if args.scripts and not scripts:
        print(f"bench/run.py: error: no bench_*.py in {args.bench_dir} matches {args.scripts}", file=sys.stderr)
        return 2
    if args.list:
        print("\n".join(p.name for p in scripts))
        return 0
    output = args.output or (args.bench_dir / "results.md")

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

    from simgi.io import atomic_write_text

    atomic_write_text(output, render_results(info, outcomes))
    n_bad = sum(not o.ok for o in outcomes)
    say(f"bench: wrote {output} ({len(outcomes) - n_bad} ok, {n_bad} failed)")
    return 1 if n_bad else 0


if __name__ == "__main__":
    sys.exit(main())
