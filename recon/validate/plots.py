"""The validation report's pictures: Fig. 9 and Fig. 10 (matplotlib), the peristalsis sweep, and an overlay
of a reconstruction on the true mesh (pyvista off-screen; matplotlib fallback when VTK cannot render).

Each ``*_figure`` function returns the figure (for tests and notebooks), each ``*_png`` one writes it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from recon.validate.plan import PAPER_RMS_PCT


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    """Write ``fig`` as a PNG at 100 dpi and free it."""
    fig.savefig(path, dpi=100)
    _plt().close(fig)


def fig9_png(summary: dict, path: Path) -> None:
    """Map RMS (% of mean true depth) against frames per group, one panel per camera, paper beside it."""
    _save(fig9_figure(summary), path)


def fig9_figure(summary: dict):
    """The matplotlib figure of :func:`fig9_png` (error bars only where two or more repeats gave a map)."""
    plt = _plt()
    cams = sorted({r["camera"] for r in summary["fig9"]})
    fig, axes = plt.subplots(1, len(cams), figsize=(5 * len(cams), 4), squeeze=False)
    for ax, cam in zip(axes[0], cams, strict=True):
        rows = [r for r in summary["fig9"] if r["camera"] == cam]
        for key in sorted({(r["scene"], r["label"]) for r in rows}):
            rs = sorted([r for r in rows if (r["scene"], r["label"]) == key], key=lambda r: r["group"])
            g = [r["group"] for r in rs]
            spread = all((r.get("n_map") or 0) >= 2 for r in rs)
            ax.errorbar(g, [r["map_rms_pct"] for r in rs],
                        yerr=[r["map_rms_pct_std"] for r in rs] if spread else None, marker="o",
                        capsize=3 if spread else 0, label=f"{key[1]} ({key[0]})" + ("" if spread else
                                                                                     ", 1 repeat: no spread"))
        pg = sorted(PAPER_RMS_PCT)
        ax.plot(pg, [PAPER_RMS_PCT[k] for k in pg], "k--s", label="Turan et al. (paper)")
        ax.set_xlabel("frames per group")
        ax.set_ylabel("map RMS error, % of mean true depth")
        ax.set_title(f"Fig. 9 — {cam}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def fig10_png(summary: dict, path: Path) -> None:
    """Per-frame depth RMS (%) of each ablation, grouped bars per camera and method."""
    _save(fig10_figure(summary), path)


def fig10_figure(summary: dict):
    """The matplotlib figure of :func:`fig10_png`: error bars only on bars with two or more repeats; the title
    says when there is no spread."""
    plt = _plt()
    abl = ["full", "-specular", "-vignetting", "-unsharp"]
    keys = sorted({(r["camera"], r["method"]) for r in summary["fig10"]})
    fig, ax = plt.subplots(figsize=(max(6, 2.2 * len(keys)), 4))
    x = np.arange(len(keys))
    w = 0.8 / len(abl)
    counts = [int(r.get("n_depth") or 0) for r in summary["fig10"]]
    fewest = min(counts, default=0)
    for k, a in enumerate(abl):
        vals, errs = [], []
        for key in keys:
            r = next((r for r in summary["fig10"] if (r["camera"], r["method"]) == key and r["ablation"] == a), None)
            vals.append(r["depth_rms_pct"] if r else np.nan)
            # a bar's spread only where two or more repeats went into it: never a zero-width error bar
            errs.append(r["depth_rms_pct_std"] if r and (r.get("n_depth") or 0) >= 2 else np.nan)
        spread = np.isfinite(errs).any()
        ax.bar(x + (k - 1.5) * w, vals, w, yerr=errs if spread else None, capsize=2 if spread else 0, label=a)
    ax.set_xticks(x, [f"{c}\n{m}" for c, m in keys], fontsize=8)
    ax.set_ylabel("per-frame depth RMS, % of mean true depth")
    reps = (f"{fewest} repeat: no spread, so differences between bars are not evidence" if fewest < 2 else
            f"mean ± std over {fewest} or more repeats")
    ax.set_title(f"Fig. 10 — ablations of the preprocessing (open patch)\n{reps}", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


def stress_png(sweep: dict, path: Path) -> None:
    """Error and registered / usable shares against peristalsis amplitude (static drawn as a line)."""
    plt = _plt()
    rows = [r for r in sweep["rows"] if r["amplitude"] is not None]
    st = sweep["rows"][0]
    a = [r["amplitude"] for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for key, lab in (("est_map_rms_pct", "near-light fusion, estimated path: map RMS %"),
                     ("map_rms_pct", "near-light fusion, true path (oracle): map RMS %"),
                     ("depth_rms_pct", "near-light depth RMS %"),
                     ("ts_depth_rms_pct", "Tsai-Shah depth RMS % (scale-per-frame)")):
        if any(r.get(key) is None for r in rows) or st.get(key) is None:
            continue  # a sweep recorded before that figure existed
        line = ax1.plot(a, [r[key] for r in rows], "o-", label=lab)[0]
        ax1.axhline(st[key], color=line.get_color(), ls=":", lw=1)
    ax1.set_xlabel("peristalsis amplitude (fraction of local radius)")
    ax1.set_ylabel("RMS error, % of mean true depth")
    ax1.set_title(f"Peristalsis stress — {sweep['camera']}, {sweep['n_frames']} frames (dotted: static)")
    ax1.legend(fontsize=7)
    ax1.grid(alpha=0.3)
    ax2.plot(a, [r["stitch_share"] for r in rows], "o-", label="registered by the stitcher")
    ax2.plot(a, [r["fusion_share"] for r in rows], "s-", label="usable in fusion (true path)")
    if all(r.get("est_registered") is not None for r in rows):
        ax2.plot(a, [r["est_registered"] / r["n_frames"] for r in rows], "^-", label="registered by SfM")
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_xlabel("peristalsis amplitude")
    ax2.set_ylabel("share of frames")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, path)


def overlay_png(ds_dir: str | Path, run_dir: str | Path, T: np.ndarray, path: str | Path, title: str = "",
                max_points: int = 30000) -> str:
    """Picture of the aligned reconstruction (points coloured by distance) over the true mesh.

    Parameters
    ----------
    ds_dir : str or Path, the dataset folder.
    run_dir : str or Path, the reconstruction folder (``map.ply``, ``run.json``).
    T : (4, 4) float, the alignment of the map found by the evaluation (map -> world).
    path : str or Path, the output PNG.
    title : str, caption.
    max_points : int, random subset of the map drawn (and scored for the colours).

    Returns
    -------
    ``"pyvista"`` or ``"matplotlib"``: which renderer drew it.
    """
    import simgi.dataset
    from recon.evaluate import read_ply_points, surface_distance, transform

    ds = simgi.dataset.open(ds_dir, verify_checksums=False)
    meta = json.loads((Path(run_dir) / "run.json").read_text())
    mesh = ds.mesh(int(meta["frames"][0]))
    P = transform(read_ply_points(Path(run_dir) / "map.ply"), T)
    rng = np.random.default_rng(0)
    if len(P) > max_points:
        P = P[rng.choice(len(P), max_points, replace=False)]
    d = surface_distance(mesh, P)
    # crop the mesh to the reconstructed region (plus a margin) so the view is of what was seen
    lo, hi = P.min(0) - 10, P.max(0) + 10
    keep = np.all((mesh.triangles_center >= lo) & (mesh.triangles_center <= hi), axis=1)
    sub = mesh.submesh([np.nonzero(keep)[0]], append=True) if keep.any() else mesh
    try:
        import pyvista as pv

        pv.OFF_SCREEN = True
        faces = np.hstack([np.full((len(sub.faces), 1), 3), sub.faces]).ravel()
        pl = pv.Plotter(off_screen=True, window_size=(900, 700))
        pl.add_mesh(pv.PolyData(np.asarray(sub.vertices), faces), color="lightgrey", opacity=0.6)
        cloud = pv.PolyData(P)
        cloud["distance mm"] = d
        pl.add_mesh(cloud, scalars="distance mm", point_size=3, render_points_as_spheres=False, cmap="viridis",
                    clim=(0, max(float(np.percentile(d, 95)), 1e-3)))
        pl.add_text(title, font_size=9)
        pl.view_vector(-np.asarray(ds[int(meta["frames"][0])].pose)[:3, 2])
        pl.screenshot(str(path))
        pl.close()
        return "pyvista"
    except Exception:  # no usable VTK render window: draw with matplotlib instead
        plt = _plt()
        fig = plt.figure(figsize=(8, 6))
        ax = fig.add_subplot(projection="3d")
        V = np.asarray(sub.vertices)
        ax.plot_trisurf(V[:, 0], V[:, 1], V[:, 2], triangles=sub.faces, color="lightgrey", alpha=0.3)
        s = ax.scatter(P[:, 0], P[:, 1], P[:, 2], c=d, s=1, cmap="viridis")
        fig.colorbar(s, label="distance to true mesh, mm")
        ax.set_title(title, fontsize=9)
        _save(fig, path)
        return "matplotlib"
