"""Our stitcher (Algorithm 2) vs OpenCV's Stitcher (SCANS) on 100-frame ``open`` sequences of each camera
preset, scored against ground truth, plus the feature-matching table (Algorithm 1) and the drift.

    .venv/bin/python bench/bench_stitch.py [--data DIR] [--presets naneye,voyager,potensic] [--frames 100]
    .venv/bin/python bench/bench_stitch.py --synthetic      # synthetic textured planes (no renderer needed)

For every preset, ``DIR/open_<preset>`` is used when it exists, else rendered first with
``simgi render scenes/open_stomach.toml --camera <preset> --frames N --spp 4`` (preview quality: direct
light). Frames are undistorted (``recon.undistort``, alpha 0.5) and given to both stitchers. Error: RMS
over all truly overlapping frame pairs of ``H_b^-1 H_a`` against the correspondences from depth + poses
(px, and mm on the wall). A blank and a blurred frame inserted into 20 frames check that frames which
cannot be registered are reported and left out. Prints markdown and writes it (and JSON) to
``DIR/bench_stitch_<presets>.md``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from recon.features import benchmark, best_method, summarize  # noqa: E402
from recon.frames import DatasetFrames, read_frames  # noqa: E402
from recon.stitch import compare_on_group, prepare_frames  # noqa: E402

GROUPS = (2, 10, 50, 100)
FEATURE_METHODS = ["SIFT", "SIFT-lowc", "ORB", "DenseSIFT", "FAST+SIFT", "GFTT+SIFT"]


def _render(preset: str, out: Path, frames: int) -> None:
    cmd = [str(REPO / ".venv/bin/simgi"), "render", str(REPO / "scenes/open_stomach.toml"), "-o", str(out),
           "--camera", preset, "--frames", str(frames), "--spp", "4", "--no-albedo", "-q"]
    print("rendering:", " ".join(cmd), file=sys.stderr)
    subprocess.run(cmd, check=True)


def _synthetic(preset: str, frames: int) -> DatasetFrames:
    from simgi.camera import preset as cam_preset
    from tests.synth_plane import serpentine_sequence

    cam = cam_preset(preset)
    s = serpentine_sequence(frames, size=(cam.width, cam.height), f_px=cam.K[0][0], dist=cam.dist,
                            step_mm=0.45 if preset == "naneye" else 1.3, mm_per_texel=0.03, rng=7)
    return DatasetFrames(s.images, s.depths, s.poses, s.K, s.dist, list(range(frames)), f"synthetic_{preset}")


def _fmt(v, spec=".3f"):
    return "n/a" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def run_preset(preset: str, seq: DatasetFrames, groups: tuple[int, ...], quiet: bool) -> dict:
    n_all = len(seq.images)
    frames, masks, K_new = prepare_frames(seq.images, seq.K, seq.dist, 0.5)
    pairs = [(i, i + g) for g in (1, 3, 6) for i in np.linspace(0, n_all - 1 - g, 5).round().astype(int)]
    rows = benchmark(seq.images, pairs, seq.depths, seq.poses, seq.K, seq.dist, FEATURE_METHODS, undistort=True)
    summ = summarize(rows)
    res = {"preset": preset, "name": seq.name, "frames": n_all, "features": summ, "best": best_method(summ),
           "groups": []}
    for n in groups:
        if n > n_all:
            continue
        t0 = time.perf_counter()
        g = compare_on_group(frames, masks, K_new, seq.depths, seq.poses, seq.K, seq.dist, n, peer=True)
        if not quiet:
            print(f"{preset} N={n}: ours {g['ours']['rms_px']:.3f} px ({g['ours']['time_s']:.1f} s), "
                  f"peer {g['peer'].get('rms_px', float('nan')):.3f} px ({g['peer']['time_s']:.1f} s) "
                  f"[{time.perf_counter() - t0:.0f} s]", file=sys.stderr)
        res["groups"].append(g)
    return res


def robustness(preset: str, seq: DatasetFrames, n: int = 20) -> dict:
    """Both stitchers on ``n`` frames with a blank frame (index 5) and a heavily blurred one (index 12)
    inserted: are they reported and left out, and does the rest still register?"""
    import cv2

    frames, masks, K_new = prepare_frames(seq.images[:n], seq.K, seq.dist, 0.5)
    frames = list(frames)
    frames.insert(min(5, len(frames)), np.zeros_like(frames[0]))
    k = min(12, len(frames))
    frames.insert(k, cv2.GaussianBlur(frames[k - 1], (0, 0), 15))
    masks = [masks[0]] * len(frames)
    from recon.stitch import StitchParams, opencv_stitch, stitch

    r = stitch(frames, K_new, StitchParams(blend=False), masks)
    try:
        pr = opencv_stitch(frames)
        peer = {"ok": pr.ok, "status": pr.status, "registered": len(pr.homographies),
                "left_out": sorted(set(range(len(frames))) - set(pr.homographies))}
    except Exception as e:  # the peer crashing is a result too
        peer = {"ok": False, "status": f"exception: {e}", "registered": 0, "left_out": []}
    return {"preset": preset, "frames": len(frames), "ours_registered": len(r.registered),
            "ours_left_out": {int(k): v for k, v in sorted(r.unregistered.items())}, "peer": peer}


def robustness_markdown(rows: list[dict]) -> str:
    out = ["## Unregistrable frames: 20 frames + a blank frame (index 5) + a blurred one (index 12)", "",
           "| preset | frames | ours registered | ours left out (reason) | peer status | peer registered | "
           "peer left out |", "|---" * 7 + "|"]
    for r in rows:
        left = "; ".join(f"{k}: {v}" for k, v in r["ours_left_out"].items()) or "none"
        p = r["peer"]
        out.append(f"| {r['preset']} | {r['frames']} | {r['ours_registered']} | {left} | {p['status']} | "
                   f"{p['registered']} | {p['left_out']} |")
    return "\n".join(out) + "\n"


def floors(preset: str, seq: DatasetFrames, groups: tuple[int, ...]) -> dict:
    """Parallax floor (best homography per pair from the true correspondences) for each group size."""
    from recon.correspondence import homography_floor

    _, _, K_new = prepare_frames(seq.images[:1], seq.K, seq.dist, 0.5)
    out = {"preset": preset}
    for n in groups:
        f = homography_floor(list(range(min(n, len(seq.images)))), seq.depths, seq.poses, seq.K, seq.dist,
                             seq.size, K_new)
        out[n] = {"floor_rms_px": f["floor_rms_px"], "floor_rms_mm": f["floor_rms_mm"], "pairs": f["pairs"]}
    return out


def floors_markdown(rows: list[dict], groups: tuple[int, ...]) -> str:
    out = ["## Parallax floor: best homography per pair fitted to the true correspondences", "",
           "| preset | N | pairs | floor RMS px | floor RMS mm |", "|---" * 5 + "|"]
    for r in rows:
        for n in groups:
            f = r[n]
            out.append(f"| {r['preset']} | {'1 pair' if n == 2 else n} | {f['pairs']} | {_fmt(f['floor_rms_px'])} | "
                       f"{_fmt(f['floor_rms_mm'], '.4f')} |")
    return "\n".join(out) + "\n"


def _on_peer(o: dict) -> tuple[float, float]:
    """Our (px, mm) over the peer's frames: the 'common' score where the frame sets differ, else all."""
    c = o.get("common")
    return (c["rms_px"], c["rms_mm"]) if c else (o["rms_px"], o["rms_mm"])


def markdown(results: list[dict], source: str) -> str:
    out = [f"# Stitching benchmark ({source})", ""]
    out += ["## Ours vs OpenCV Stitcher (SCANS), all frames of each sequence", "",
            "'ours (all frames)' scores every overlapping pair of the frames we registered; 'ours (on the "
            "peer's frames)' scores the same mosaic (our transforms from the full sequence) only over the pairs "
            "among the frames the peer registered, the pairs the peer's own figure is computed on.", "",
            "| preset | frames | ours: registered | ours (all frames): RMS px | ours (all frames): RMS mm | "
            "ours (on the peer's frames): RMS px | ours (on the peer's frames): RMS mm | ours: time s | "
            "peer: status | peer: registered | peer: RMS px | peer: RMS mm | peer (as composed): RMS px | "
            "peer: time s | ours <= peer |", "|---" * 15 + "|"]
    for r in results:
        g = max(r["groups"], key=lambda x: x["n"])
        o, p = g["ours"], g["peer"]
        oc = _on_peer(o)
        better = ("yes" if o["rms_px"] <= p.get("rms_px", np.inf) else "NO") if p["ok"] else \
            ("yes (peer failed)" if o["ok"] else "both failed")
        if p["ok"] and "common" in o:
            better += f" (on its frames: {'yes' if oc[0] <= p.get('rms_px', np.inf) else 'NO'})"
        out.append(f"| {r['preset']} | {g['n']} | {o['registered']} | {_fmt(o['rms_px'])} | {_fmt(o['rms_mm'], '.4f')} "
                   f"| {_fmt(oc[0])} | {_fmt(oc[1], '.4f')} "
                   f"| {_fmt(o['time_s'], '.1f')} | {p['status']} | {p['registered']} | {_fmt(p.get('rms_px'))} | "
                   f"{_fmt(p.get('rms_mm'), '.4f')} | {_fmt(p.get('rms_px_as_composed'))} | "
                   f"{_fmt(p['time_s'], '.1f')} | {better} |")
    out += ["", "## Drift: RMS error (px / mm) over all overlapping pairs vs frames stitched", "",
            "| preset | N | pairs | ours (all frames) px | ours (all frames) mm | peer: registered | "
            "ours (on the peer's frames) px | peer px | peer mm | ours s | peer s |", "|---" * 11 + "|"]
    for r in results:
        for g in r["groups"]:
            o, p = g["ours"], g["peer"]
            oc = _on_peer(o)
            label = "1 pair" if g["n"] == 2 else str(g["n"])
            out.append(f"| {r['preset']} | {label} | {o['pairs']} | {_fmt(o['rms_px'])} | {_fmt(o['rms_mm'], '.4f')} | "
                       f"{p['registered']} | {_fmt(oc[0])} | "
                       f"{_fmt(p.get('rms_px'))} | {_fmt(p.get('rms_mm'), '.4f')} | {_fmt(o['time_s'], '.1f')} | "
                       f"{_fmt(p['time_s'], '.1f')} |")
    out += ["", "## Feature matching (Algorithm 1), 15 pairs per preset (gaps 1, 3, 6), undistorted frames", "",
            "| preset | best by true error | method | matches | inliers | reproj px | true px (inliers) | "
            "correct (<3 px) | ms/pair |", "|---" * 9 + "|"]
    for r in results:
        for s in r["features"]:
            out.append(f"| {r['preset']} | {'**best**' if s['method'] == r['best'] else ''} | {s['method']} | "
                       f"{s['matches']:.0f} | {s['inliers']:.0f} | {_fmt(s['reproj_px'])} | "
                       f"{_fmt(s['true_inlier_px'])} | {_fmt(s['correct_frac'], '.2f')} | {s['time_s'] * 1000:.0f} |")
    out += ["", "Error = RMS over every truly overlapping frame pair (a, b) of |H_b^-1 H_a p - q|, q the true "
            "correspondence of p from depth + poses (undistorted pixels); mm = px x depth / f. Peer homographies: "
            "the stitcher's registration R^-1 from stitcher.cameras(); 'as composed' = where OpenCV's affine "
            "warper actually put the pixels (see recon/stitch/peer.py). DenseSIFT stands in for dense SURF "
            "(non-free). N = '1 pair' is the first two frames.", ""]
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="/tmp/simgi_bench", help="folder of open_<preset> datasets (rendered if absent)")
    ap.add_argument("--presets", default="naneye,voyager,potensic")
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--synthetic", action="store_true", help="synthetic textured planes instead of renders")
    ap.add_argument("--floor-only", action="store_true", help="only the parallax-floor table")
    ap.add_argument("--robustness-only", action="store_true",
                    help="only the blank/blurred-frame run (20 frames per preset)")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    data = Path(a.data)
    data.mkdir(parents=True, exist_ok=True)
    groups = tuple(n for n in GROUPS if n <= a.frames)
    results, robust, floor_rows = [], [], []
    for preset in a.presets.split(","):
        if a.synthetic:
            seq = _synthetic(preset, a.frames)
        else:
            root = data / f"open_{preset}"
            if not (root / "manifest.json").exists():
                _render(preset, root, a.frames)
            seq = read_frames(root, f"0:{a.frames}")
        floor_rows.append(floors(preset, seq, groups))
        if a.floor_only:
            continue
        robust.append(robustness(preset, seq))
        if not a.robustness_only:
            results.append(run_preset(preset, seq, groups, a.quiet))
    src = "synthetic textured planes" if a.synthetic else f"simgi open scene renders in {data}"
    md = (markdown(results, src) if results else f"# Stitching benchmark ({src})\n") + "\n" + \
        (robustness_markdown(robust) + "\n" if robust else "") + floors_markdown(floor_rows, groups)
    print(md)
    name = ("bench_stitch_synthetic" if a.synthetic else "bench_stitch") + "_" + a.presets.replace(",", "_")
    name += "_floor" if a.floor_only else ("_robustness" if a.robustness_only else "")
    (data / f"{name}.md").write_text(md)
    (data / f"{name}.json").write_text(json.dumps({"results": results, "robustness": robust,
                                                   "floor": floor_rows}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
