"""``simgi preview``: a 3D look at a dataset: the mesh, the capsule's trajectory and camera frustums.

Rendered off screen with pyvista (VTK) as two views side by side: the whole mesh drawn semi-transparent (so
the trajectory inside a closed stomach shows through), and a close-up of the faces inside a box around the
trajectory (:func:`closeup_box`: grown to take in the wall the cameras look at, so an open patch seen from
20 mm shows too), with mm axes on the box and an orientation marker. Frustums are
drawn every ``every`` frames, their far rectangle at ``frustum_mm`` along the optical axis, through the four
distorted image corners (so their shape is the true field of view). If VTK cannot render on this machine,
the same content is drawn with matplotlib's 3D axes instead (``backend`` reports which).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simgi.dataset import format as fmt
from simgi.dataset.reader import Dataset, open_dataset
from simgi.io import atomic_write_bytes


def frustum_lines(camera, T_wc: np.ndarray, length_mm: float) -> np.ndarray:
    """Line segments of a camera frustum in world coordinates.

    Parameters
    ----------
    camera : simgi.camera.CameraModel
    T_wc : (4, 4) float, camera-to-world, mm.
    length_mm : depth of the far rectangle along the optical axis (mm).

    Returns
    -------
    (8, 2, 3) float64: 4 edges apex -> corner, then the 4 sides of the far rectangle (mm, world).
    """
    w, h = camera.width - 1, camera.height - 1
    corners_px = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
    xy = camera.undistort_pixels(corners_px)
    corners = np.concatenate([xy, np.ones((4, 1))], 1) * length_mm
    world = corners @ T_wc[:3, :3].T + T_wc[:3, 3]
    apex = T_wc[:3, 3]
    segs = [(apex, c) for c in world] + [(world[k], world[(k + 1) % 4]) for k in range(4)]
    return np.array(segs)


def _scene_data(ds: Dataset, every: int, frustum_mm: float | None):
    mesh = ds.mesh()
    centres = ds.poses[ds.indices, :3, 3] if len(ds) else ds.poses[:, :3, 3]
    size = float(np.linalg.norm(mesh.extents)) if len(mesh.vertices) else 100.0
    length = frustum_mm if frustum_mm is not None else max(2.0, 0.04 * size)
    step = max(1, int(every))
    frusta = [frustum_lines(ds.camera, ds.poses[i], length) for i in ds.indices[::step]]
    return mesh, centres, frusta


def closeup_box(mesh, centres: np.ndarray, frusta: list[np.ndarray]) -> tuple[float, ...]:
    """The close-up's box: the trajectory and frusta, grown by half their extent (at least 5 mm), and in the
    direction the cameras look far enough to take in the wall they see.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh (mm, world), used when there is no trajectory.
    centres : (n, 3) float
        Camera centres (mm, world).
    frusta : list of (8, 2, 3) float
        :func:`frustum_lines` of the drawn cameras.

    Returns
    -------
    (xmin, xmax, ymin, ymax, zmin, zmax) in mm.
    """
    centres = np.asarray(centres, float).reshape(-1, 3)
    segs = np.concatenate(frusta, 0).reshape(-1, 3) if frusta else np.zeros((0, 3))
    pts = np.concatenate([centres, segs], 0) if len(centres) else np.asarray(mesh.vertices, float)
    lo, hi = pts.min(0), pts.max(0)
    margin = max(5.0, 0.5 * float(np.max(hi - lo)))
    lo, hi = lo - margin, hi + margin
    if len(centres) and frusta:
        # along the mean viewing direction, reach the nearest wall each camera sees (the open patch's wall
        # lies a working distance below the cameras, beyond a short frustum)
        view = np.mean([(f[:4, 1].mean(0) - f[0, 0]) for f in frusta], 0)
        view /= max(np.linalg.norm(view), 1e-12)
        d = (np.asarray(mesh.vertices, float) - centres.mean(0)) @ view
        ahead = d[d > 0]
        if ahead.size:
            reach = centres.mean(0) + view * (float(np.percentile(ahead, 5)) + margin)
            lo, hi = np.minimum(lo, reach), np.maximum(hi, reach)
    return (lo[0], hi[0], lo[1], hi[1], lo[2], hi[2])


def closeup_mesh(mesh, box: tuple[float, ...]):
    """The faces of ``mesh`` whose centroids lie inside ``box`` (a trimesh; empty when none do).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh (mm, world).
    box : (xmin, xmax, ymin, ymax, zmin, zmax) in mm, e.g. :func:`closeup_box`.
    """
    import trimesh

    c = np.asarray(mesh.triangles_center)
    lo, hi = np.array(box[0::2]), np.array(box[1::2])
    keep = np.nonzero(np.all((c >= lo) & (c <= hi), axis=1))[0]
    if not len(keep):
        return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), int), process=False)
    return mesh.submesh([keep], append=True)


def _render_pyvista(mesh, centres, frusta, size: tuple[int, int]) -> np.ndarray:
    """Two views side by side: the whole mesh (semi-transparent), and a close-up of the trajectory with the
    mesh clipped to a box around it (so the wall next to the capsule shows from inside)."""
    import pyvista as pv
    from vtkmodules.vtkCommonCore import vtkObject

    pv.OFF_SCREEN = True
    # without an X display VTK warns "bad X server connection" on every window, then renders off screen anyway
    vtkObject.GlobalWarningDisplayOff()
    faces = np.hstack([np.full((len(mesh.faces), 1), 3), mesh.faces]).ravel()
    poly = pv.PolyData(np.asarray(mesh.vertices, float), faces)
    centres = np.asarray(centres, float).reshape(-1, 3)
    p = pv.Plotter(off_screen=True, window_size=list(size), shape=(1, 2), border=False)

    def overlay() -> None:
        for segs in frusta:
            pts = segs.reshape(-1, 3)
            lines = np.hstack([np.full((len(segs), 1), 2), np.arange(2 * len(segs)).reshape(-1, 2)]).ravel()
            p.add_mesh(pv.PolyData(pts, lines=lines), color="blue", line_width=2)
        if len(centres) > 1:
            p.add_mesh(pv.lines_from_points(centres), color="red", line_width=6, render_lines_as_tubes=True)
        if len(centres):
            p.add_mesh(pv.PolyData(centres[:1]), color="green", point_size=12, render_points_as_spheres=True)

    p.subplot(0, 0)
    p.set_background("white")
    p.add_mesh(poly, color=(0.85, 0.55, 0.5), opacity=0.25, smooth_shading=True)
    overlay()
    p.add_text("whole mesh (semi-transparent); red: trajectory, green: start, blue: frusta", font_size=10,
               color="black")
    p.add_axes(color="black", line_width=2)
    p.camera_position = "iso"
    p.reset_camera()
    p.camera.zoom(1.2)

    p.subplot(0, 1)
    p.set_background("white")
    box = closeup_box(mesh, centres, frusta)
    near = closeup_mesh(mesh, box)
    if len(near.faces):
        nf = np.hstack([np.full((len(near.faces), 1), 3), near.faces]).ravel()
        p.add_mesh(pv.PolyData(np.asarray(near.vertices, float), nf), color=(0.85, 0.55, 0.5), opacity=0.6,
                   smooth_shading=True)
    overlay()
    p.add_text("close-up: mesh near the trajectory (axes in mm)", font_size=10, color="black")
    p.show_bounds(bounds=box, xtitle="x (mm)", ytitle="y (mm)", ztitle="z (mm)", font_size=9, color="black",
                  location="outer", ticks="outside", minor_ticks=False)
    p.add_axes(color="black", line_width=2)
    p.camera_position = "iso"
    p.reset_camera(bounds=box)
    img = p.screenshot(return_img=True)
    p.close()
    return np.asarray(img)[..., :3].astype(np.uint8)


def _render_matplotlib(mesh, centres, frusta, size: tuple[int, int]) -> np.ndarray:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    box = closeup_box(mesh, centres, frusta)
    for k, (m, title) in enumerate(((mesh, "whole mesh"), (closeup_mesh(mesh, box), "close-up near the trajectory"))):
        ax = fig.add_subplot(1, 2, k + 1, projection="3d")
        if len(m.faces):
            f = m.faces[:: max(1, len(m.faces) // 4000)]
            ax.plot_trisurf(m.vertices[:, 0], m.vertices[:, 1], m.vertices[:, 2], triangles=f,
                            color=(0.85, 0.55, 0.5), alpha=0.2 if k == 0 else 0.5, linewidth=0)
        for segs in frusta:
            for a, b in segs:
                ax.plot(*np.stack([a, b]).T, color="blue", lw=1)
        if len(centres):
            ax.plot(*np.asarray(centres).T, color="red", lw=3)
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_zlabel("z (mm)")
        ax.set_title(title, fontsize=9)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img


def preview_image(ds: Dataset, every: int = 10, frustum_mm: float | None = None,
                  size: tuple[int, int] = (1400, 700), backend: str = "auto") -> tuple[np.ndarray, str]:
    """Render the preview.

    Parameters
    ----------
    ds : the dataset.
    every : draw a frustum every ``every`` frames.
    frustum_mm : frustum depth (mm); default 4 % of the mesh's bounding-box diagonal (at least 2 mm).
    size : (width, height) px.
    backend : ``auto`` (pyvista, falling back to matplotlib), ``pyvista`` or ``matplotlib``.

    Returns
    -------
    (image (H, W, 3) uint8 RGB, the backend that drew it).
    """
    mesh, centres, frusta = _scene_data(ds, every, frustum_mm)
    if backend in ("auto", "pyvista"):
        try:
            return _render_pyvista(mesh, centres, frusta, size), "pyvista"
        except Exception:
            if backend == "pyvista":
                raise
    return _render_matplotlib(mesh, centres, frusta, size), "matplotlib"


def write_preview(root: str | Path, out: str | Path, every: int = 10, frustum_mm: float | None = None,
                  size: tuple[int, int] = (1400, 700), backend: str = "auto") -> tuple[Path, str]:
    """Open the dataset in ``root``, render its preview and write it to ``out`` (PNG, atomically)."""
    ds = open_dataset(root, allow_incomplete=True)
    img, used = preview_image(ds, every, frustum_mm, size, backend)
    out = Path(out)
    try:
        atomic_write_bytes(out, fmt.png_bytes(np.ascontiguousarray(img[..., ::-1])))
    except OSError as e:
        raise ValueError(f"{out}: cannot write ({e.strerror or e})") from None
    return out, used
