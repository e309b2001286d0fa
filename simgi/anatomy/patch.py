"""An open patch of stomach wall: a 2.5D height field ``z = h(x, y)`` seen from +z.

As in experiments on the opened half of a stomach simulator: the mean wall lies in the world plane z = 0,
centred on the origin, over ``anatomy.patch_size_mm = (Lx, Ly)``; rugae run along x (longitudinal folds,
meandering, Gaussian cross profile about 2.5 mm wide, height ``rugae_height_mm * (1 - 0.8 *
distension)``, spaced about 10-14 mm) and the mucosal relief is the same Worley cell field as the closed
stomach's (``relief_mm``, ``relief_scale_mm``). Folds and relief rise towards +z (towards the camera).

The mesh is a regular grid of spacing ``resolution_mm``, split into triangles wound so that normals point
to +z. It is NOT watertight (an open sheet with a boundary) by design; ``Anatomy.closed`` is False.
UV is ``((x + Lx/2) / Lx, (y + Ly/2) / Ly)``, so there is no seam and the render arrays are the mesh
itself. The "centreline" is the patch's mid line along x (y = 0, z = 0); peristalsis does not apply.
"""

from __future__ import annotations

import numpy as np
import trimesh

from simgi.anatomy import Anatomy, grid_faces
from simgi.anatomy.stomach import _worley_relief, smoothstep
from simgi.config import AnatomyConfig


def build_patch(cfg: AnatomyConfig, rng: np.random.Generator) -> Anatomy:
    """Build the open wall patch of ``cfg`` (see the module docstring).

    Parameters
    ----------
    cfg : AnatomyConfig, ``kind = "open"``.
    rng : Generator, the anatomy stream.

    Returns
    -------
    Anatomy, ``closed = False``, normals +z.
    """
    rng = np.random.default_rng(rng)
    Lx, Ly = (float(v) for v in cfg.patch_size_mm)
    res = float(cfg.resolution_mm)
    nx = int(np.ceil(Lx / res)) + 1
    ny = int(np.ceil(Ly / res)) + 1
    x = np.linspace(-Lx / 2, Lx / 2, nx)
    y = np.linspace(-Ly / 2, Ly / 2, ny)
    X, Y = np.meshgrid(x, y, indexing="ij")
    H = np.zeros_like(X)
    h_rugae = float(cfg.rugae_height_mm) * (1.0 - 0.8 * float(cfg.distension))
    spacing = rng.uniform(10.0, 14.0)
    n_folds = max(1, int(round(Ly / spacing)))
    y0s = -Ly / 2 + (np.arange(n_folds) + 0.5) * Ly / n_folds + rng.uniform(-0.25, 0.25, n_folds) * spacing
    for y0 in y0s:
        period = rng.uniform(40.0, 90.0)
        yk = y0 + rng.uniform(1.0, 3.5) * np.sin(2 * np.pi * X / period + rng.uniform(0, 2 * np.pi))
        width = 2.5 * rng.uniform(0.8, 1.3)
        amp = h_rugae * rng.uniform(0.6, 1.0)
        mod = 0.75 + 0.25 * np.sin(2 * np.pi * X / rng.uniform(30, 70) + rng.uniform(0, 2 * np.pi))
        # folds fade in/out at random points along x
        xa, xb = np.sort(rng.uniform(-Lx, Lx, 2))
        fade = smoothstep((X - xa) / 15.0 + 0.5) * smoothstep((xb - X) / 15.0 + 0.5) if xb - xa > Lx / 2 else 1.0
        H += amp * mod * fade * np.exp(-0.5 * ((Y - yk) / width) ** 2)
    if cfg.relief_mm > 0:
        pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], 1)
        H += float(cfg.relief_mm) * _worley_relief(pts, float(cfg.relief_scale_mm), rng).reshape(X.shape)
    vertices = np.stack([X.ravel(), Y.ravel(), H.ravel()], 1)
    faces = grid_faces(nx, ny, ny - 1, wrap=False).astype(np.int64)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    uv = np.stack([(X.ravel() + Lx / 2) / Lx, (Y.ravel() + Ly / 2) / Ly], 1)
    cl_s = x + Lx / 2
    centreline = np.stack([x, np.zeros(nx), np.zeros(nx)], 1)
    axis_pts = np.stack([X.ravel(), np.zeros(X.size), np.zeros(X.size)], 1)
    info = {"length_mm": Lx, "patch_size_mm": (Lx, Ly), "n_folds": n_folds, "rugae_height_mm": h_rugae,
            "height_range_mm": (float(H.min()), float(H.max()))}
    return Anatomy(
        kind="open", mesh=mesh, centreline=centreline, centreline_arclength=cl_s,
        centreline_up=np.tile([0.0, 1.0, 0.0], (nx, 1)), vertex_arclength=X.ravel() + Lx / 2,
        vertex_axis_point=axis_pts, render_vertices=vertices.copy(), render_faces=faces.copy(), render_uv=uv,
        render_to_mesh=np.arange(len(vertices), dtype=np.int64), uv_extent_mm=(Lx, Ly), closed=False,
        vertex_uv=uv.copy(), info=info)
