"""Speed of the stitcher: this tree's against another git revision's and against OpenCV's Stitcher, in one
process, on the same undistorted frames.

    .venv/bin/python bench/compare_stitch_speed.py --data DIR [--presets naneye,voyager] [--frames 100]
        [--old-rev main] [--no-peer] [--no-blend] [--set NAME=VALUE] [--repeats 1] [--out FILE]

``DIR/open_<preset>`` are simgi datasets (``bench/bench_stitch.py`` renders them). The stitcher of
``--old-rev`` (its ``recon/stitch/`` and ``recon/features.py``, loaded from git as a separate package)
with that revision's default parameters and this tree's (with the ``--set`` parameters) run on the first
``--frames`` frames (alpha 0.5 undistortion, as ``recon stitch``), then ``cv2.Stitcher`` (SCANS,
:func:`recon.stitch.opencv_stitch`).
With ``--repeats`` the three run in turn that many times and the smallest times are kept. Reported per
preset: wall time and CPU time (all threads, ``time.process_time``) of each (s), the ratios new/old and
new/peer, the RMS error over all truly overlapping pairs of each
(``recon.correspondence.score_homographies``, px) and the largest distance (px) between where the old and
the new mosaic put a frame corner, relative to each pair's maps (``H_b^-1 H_a``, so the mosaic's origin
and scale do not count). Prints markdown (and writes it to ``--out``).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402

from recon.correspondence import score_homographies  # noqa: E402
from recon.frames import read_frames  # noqa: E402
from recon.stitch import StitchParams, opencv_stitch, prepare_frames, stitch  # noqa: E402
from recon.stitch.models import frame_corners  # noqa: E402


def old_stitch(rev: str):
    """``stitch`` of git revision ``rev``: its ``recon/stitch/`` and ``recon/features.py`` as package
    ``stitch_old`` (imports of the two rewritten to it; the rest of ``recon`` is this tree's).

    Parameters
    ----------
    rev : str
        A git revision of this repository.

    Returns
    -------
    stitch : callable
        That revision's :func:`recon.stitch.stitch`.
    params : type
        That revision's ``StitchParams`` (its defaults are the old stitcher's parameters).
    """
    root = Path(tempfile.mkdtemp()) / "stitch_old"
    root.mkdir()
    names = subprocess.run(["git", "-C", str(REPO), "ls-tree", "--name-only", f"{rev}:recon/stitch"], check=True,
                           capture_output=True, text=True).stdout.split()
    files = {f"stitch/{n}": n for n in names if n.endswith(".py")} | {"features.py": "_features.py"}
    for src, dst in files.items():
        text = subprocess.run(["git", "-C", str(REPO), "show", f"{rev}:recon/{src}"], check=True,
                              capture_output=True, text=True).stdout
        text = re.sub(r"\brecon\.stitch\b", "stitch_old", text)
        text = re.sub(r"\brecon\.features\b", "stitch_old._features", text)
        (root / dst).write_text(text)
    sys.path.insert(0, str(root.parent))
    mod = importlib.import_module("stitch_old")
    return mod.stitch, mod.StitchParams


def corner_diff_px(H1: dict, H2: dict, size: tuple[int, int]) -> float:
    """Largest distance (px) between the corners of frame a mapped into frame b by ``H1`` and by ``H2``,
    over the pairs of consecutive frames both registered and each frame with the first common one.

    Parameters
    ----------
    H1 : dict of int to (3, 3) float
        One mosaic's frame-to-mosaic maps.
    H2 : dict of int to (3, 3) float
        The other's.
    size : (int, int)
        (width, height) of the frames (px).

    Returns
    -------
    float
        px; NaN with fewer than two common frames.
    """
    common = sorted(set(H1) & set(H2))
    if len(common) < 2:
        return float("nan")
    c = np.column_stack([frame_corners(*size), np.ones(4)])
    worst = 0.0
    pairs = list(zip(common[:-1], common[1:], strict=True)) + [(common[0], f) for f in common[2:]]
    for a, b in pairs:
        q = []
        for H in (H1, H2):
            m = (np.linalg.inv(H[b]) @ H[a] @ c.T).T
            q.append(m[:, :2] / m[:, 2:3])
        worst = max(worst, float(np.abs(q[0] - q[1]).max()))
    return worst


def _value(text: str, kind: str):
    """A ``--set`` value as the field's type.

    Parameters
    ----------
    text : str
        The value as given.
    kind : str
        The field's annotation (text: ``int``, ``float``, ``bool``, else a string).

    Returns
    -------
    int, float, bool or str
    """
    return {"int": int, "float": float, "bool": lambda t: t.lower() in ("1", "true", "yes")}.get(kind, str)(text)


def run(preset: str, data: Path, frames: int, old, params: StitchParams, new_params: StitchParams,
        peer: bool, repeats: int = 1) -> dict:
    """Old, new and peer on the first ``frames`` frames of ``DIR/open_<preset>``: times, errors, differences.

    Parameters
    ----------
    preset : str
        Camera preset (dataset ``open_<preset>``).
    data : Path
        Folder of the datasets.
    frames : int
        Frames stitched (the first ones).
    old : callable or None
        The old revision's ``stitch`` (None: not run).
    params : StitchParams
        Parameters of the old stitcher (the old revision's class).
    new_params : StitchParams
        Parameters of the new one.
    peer : bool
        Also run OpenCV's Stitcher.
    repeats : int
        Rounds of the three in turn; the smallest times are kept.

    Returns
    -------
    dict
        ``<name>_s``, ``<name>_cpu_s``, ``<name>_px``, ``<name>_registered``, ``<name>_timings`` for ``old``
        and ``new``, the peer's, and ``corner_diff_px``.
    """
    seq = read_frames(data / f"open_{preset}", f"0:{frames}")
    fr, ms, K_new = prepare_frames(seq.images, seq.K, seq.dist, 0.5)
    size = (fr[0].shape[1], fr[0].shape[0])

    def score(H):
        return score_homographies(H, seq.depths, seq.poses, seq.K, seq.dist, size, K_new)["rms_px"]

    def keep_min(key, v):
        out[key] = min(out.get(key, np.inf), v)

    out = {"preset": preset, "frames": len(fr)}
    results = {}
    for _ in range(repeats):  # old, new and peer in turn, so that a change of the machine's load hits all
        for name, fn, prm in (("old", old, params), ("new", stitch, new_params)):
            if fn is None:
                continue
            cv2.setRNGSeed(0)  # an old revision may not reset OpenCV's RNG itself
            t0, c0 = time.perf_counter(), time.process_time()
            r = fn(fr, K_new, prm, ms, rng=0)
            keep_min(f"{name}_s", time.perf_counter() - t0)
            keep_min(f"{name}_cpu_s", time.process_time() - c0)
            if name not in results:
                results[name] = r
                out[f"{name}_registered"] = len(r.registered)
                out[f"{name}_px"] = score(r.homographies)
                out[f"{name}_timings"] = r.metrics.get("timings", {})
            print(f"{preset}: {name} {out[f'{name}_s']:.1f} s ({out[f'{name}_cpu_s']:.1f} s CPU), "
                  f"{out[f'{name}_px']:.4f} px", file=sys.stderr)
        if peer:
            c0 = time.process_time()
            pr = opencv_stitch(fr)
            keep_min("peer_s", pr.time_s)
            keep_min("peer_cpu_s", time.process_time() - c0)
            out.update(peer_status=pr.status, peer_registered=len(pr.homographies),
                       peer_px=score(pr.homographies) if pr.ok else float("nan"))
            print(f"{preset}: peer {out['peer_s']:.1f} s ({out['peer_cpu_s']:.1f} s CPU), {out['peer_px']:.4f} px",
                  file=sys.stderr)
    if "old" in results:
        out["corner_diff_px"] = corner_diff_px(results["old"].homographies, results["new"].homographies, size)
    return out


def _f(v, spec=".2f"):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def markdown(rows: list[dict], old_rev: str | None) -> str:
    """The table of :func:`run`'s rows and the stage seconds.

    Parameters
    ----------
    rows : list of dict
        :func:`run`'s results.
    old_rev : str or None
        The old revision (named under the table).

    Returns
    -------
    str
        Markdown.
    """
    def ratio(r, a, b):
        return r[a] / r[b] if a in r and b in r else None

    out = ["| preset | frames | new s | old s | new/old | peer s | new/peer | new CPU s | old CPU s | new/old CPU | "
           "peer CPU s | new/peer CPU | new RMS px | old RMS px | peer RMS px | registered new / old / peer | "
           "old-new corner diff px |", "|---" * 17 + "|"]
    for r in rows:
        out.append(f"| {r['preset']} | {r['frames']} | {_f(r['new_s'], '.1f')} | {_f(r.get('old_s'), '.1f')} | "
                   f"{_f(ratio(r, 'new_s', 'old_s'))} | {_f(r.get('peer_s'), '.1f')} | "
                   f"{_f(ratio(r, 'new_s', 'peer_s'))} | {_f(r['new_cpu_s'], '.1f')} | "
                   f"{_f(r.get('old_cpu_s'), '.1f')} | {_f(ratio(r, 'new_cpu_s', 'old_cpu_s'))} | "
                   f"{_f(r.get('peer_cpu_s'), '.1f')} | {_f(ratio(r, 'new_cpu_s', 'peer_cpu_s'))} | "
                   f"{_f(r['new_px'], '.4f')} | "
                   f"{_f(r.get('old_px'), '.4f')} | {_f(r.get('peer_px'), '.4f')} | {r['new_registered']} / "
                   f"{r.get('old_registered', 'n/a')} / {r.get('peer_registered', 'n/a')} | "
                   f"{_f(r.get('corner_diff_px'), '.2e')} |")
    out += ["", "Stage seconds (new; old):", ""]
    for r in rows:
        keys = [k for k in r["new_timings"] if k != "total_s"]
        out.append(f"- {r['preset']}: " + ", ".join(
            f"{k} {r['new_timings'][k]:.1f}; {r.get('old_timings', {}).get(k, float('nan')):.1f}" for k in keys))
    if old_rev:
        out += ["", f"old = git revision `{old_rev}`."]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="folder of open_<preset> datasets")
    ap.add_argument("--presets", default="naneye,voyager")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--old-rev", default="main", help="git revision to compare with ('' for none)")
    ap.add_argument("--no-peer", action="store_true", help="skip OpenCV's Stitcher")
    ap.add_argument("--no-blend", action="store_true", help="registration only")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a StitchParams field of the new stitcher (repeatable), e.g. pair_matcher=flann")
    ap.add_argument("--repeats", type=int, default=1,
                    help="runs of old, new and peer in turn; the smallest time of each is reported")
    ap.add_argument("--out", default=None, help="also write the markdown here")
    a = ap.parse_args(argv)
    old, old_params = old_stitch(a.old_rev) if a.old_rev else (None, StitchParams)
    params = old_params(blend=not a.no_blend)  # the old revision's defaults
    fields = {f.name: f.type for f in dataclasses.fields(StitchParams)}
    new_params = dataclasses.replace(StitchParams(blend=not a.no_blend),
                                     **{k: _value(v, fields[k]) for k, v in (s.split("=", 1) for s in a.set)})
    rows = [run(p, Path(a.data), a.frames, old, params, new_params, not a.no_peer, a.repeats)
            for p in a.presets.split(",")]
    md = markdown(rows, a.old_rev or None)
    print(md)
    if a.out:
        Path(a.out).write_text(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
