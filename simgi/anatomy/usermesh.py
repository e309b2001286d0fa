"""A user's own closed mesh (OBJ/PLY/STL, mm) as the anatomy.

Loading: ``trimesh.load(..., force="mesh")`` (duplicate vertices merged, so STL works), degenerate and
duplicate faces and unreferenced vertices removed. The mesh must be watertight with consistent winding
and enclose a non-trivial volume, else ``ValueError`` names the file and the problem.
Outward-facing meshes (positive volume) are flipped so that normals point into the lumen.

Centreline: read from ``anatomy.centreline_path`` (one ``x y z`` per line, mm) or estimated as the
medial path through the voxelised interior: voxels of pitch ``clip(max extent / 60, 1, 5)`` mm, filled;
the two ends are the farthest pair of interior voxels along geodesic (voxel-graph) paths; the centreline is
the shortest path between them with edge costs ``length / (d + pitch)^2`` (``d`` the distance-transform
value, so the path keeps to the middle of the lumen), smoothed (Gaussian, sigma 3 voxels) and resampled
every ``resolution_mm``. It starts at the end with the wider lumen (for a stomach: the fundus, near the
cardia) and ends at the narrower one (the pylorus). A given polyline is used as is (first point = cardia).

Per vertex: the nearest centreline point (its arc length and position). Render UV: ``u = s / L``,
``v`` = angle around the centreline / 2 pi in a rotation-minimising frame; faces straddling the seam get
duplicated vertices with ``v + 1``, so ``v`` is continuous per face but may exceed 1 slightly at the seam
(textures must wrap in v).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from simgi.anatomy import Anatomy
from simgi.anatomy.centreline import (
    project_to_polyline,
    read_polyline,
    resample,
    rotation_minimising_normals,
)
from simgi.config import AnatomyConfig


def load_mesh_file(path: str) -> trimesh.Trimesh:
    """Load and validate a closed mesh; returns it with INWARD normals (``volume < 0``), ``process=False``.

    Raises
    ------
    ValueError
        Missing or unreadable file, no triangles, not watertight, inconsistent winding, degenerate.
    """
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: mesh file not found (anatomy.path)")
    try:
        m = trimesh.load(str(p), force="mesh")
    except Exception as e:  # trimesh raises many types for bad files
        raise ValueError(f"{p}: cannot read mesh ({type(e).__name__}: {e}); expected OBJ, PLY or STL") from None
    if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
        raise ValueError(f"{p}: no triangles found; expected a closed triangle mesh (OBJ, PLY or STL, mm)")
    m.update_faces(m.nondegenerate_faces())
    m.update_faces(m.unique_faces())
    m.remove_unreferenced_vertices()
    if len(m.faces) < 4:
        raise ValueError(f"{p}: degenerate mesh ({len(m.faces)} non-degenerate faces); expected a closed surface")
    if not m.is_watertight:
        from trimesh.grouping import group_rows

        n_open = len(group_rows(m.edges_sorted, require_count=1))
        raise ValueError(f"{p}: mesh is not watertight ({n_open} boundary edges); expected a closed surface")
    if not m.is_winding_consistent:
        raise ValueError(f"{p}: inconsistent face winding; expected a consistently oriented closed surface")
    vol = float(m.volume)
    ext = m.extents
    if not np.isfinite(vol) or abs(vol) < 1e-3 * float(np.prod(ext)) or ext.min() <= 0:
        raise ValueError(f"{p}: degenerate mesh (volume {vol:.3g} mm^3, extents {np.round(ext, 3).tolist()} mm)")
    faces = np.asarray(m.faces, np.int64)
    if vol > 0:
        faces = faces[:, ::-1].copy()
    return trimesh.Trimesh(np.asarray(m.vertices, np.float64), faces, process=False)


def estimate_centreline(mesh: trimesh.Trimesh, pitch_mm: float | None = None) -> np.ndarray:
    """Medial polyline through a closed mesh's interior (see the module docstring).

    Parameters
    ----------
    mesh : trimesh.Trimesh, closed.
    pitch_mm : float, optional voxel size (mm).

    Returns
    -------
    (k, 3) float, mm, from the wider end to the narrower end.
    """
    pitch = float(pitch_mm or np.clip(mesh.extents.max() / 60.0, 1.0, 5.0))
    outward = trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1] if mesh.volume < 0 else mesh.faces, process=False)
    vg = outward.voxelized(pitch).fill()
    occ = np.pad(vg.matrix.astype(bool), 1)
    dist = ndimage.distance_transform_edt(occ) * pitch
    idx = np.argwhere(occ)
    if len(idx) < 2:
        raise ValueError("mesh too small for its centreline estimate: set anatomy.centreline_path")
    lin = -np.ones(occ.shape, np.int64)
    lin[tuple(idx.T)] = np.arange(len(idx))
    rows, cols, w_len, w_med = [], [], [], []
    offs = [o for o in np.ndindex(3, 3, 3) if o != (1, 1, 1)]
    for o in offs:
        o = np.array(o) - 1
        nb = idx + o
        ok = np.all((nb >= 0) & (nb < occ.shape), axis=1)
        j = np.full(len(idx), -1)
        j[ok] = lin[tuple(nb[ok].T)]
        good = j >= 0
        i = np.flatnonzero(good)
        rows.append(i)
        cols.append(j[good])
        ln = pitch * np.linalg.norm(o)
        dm = 0.5 * (dist[tuple(idx[i].T)] + dist[tuple(idx[j[good]].T)])
        w_len.append(np.full(len(i), ln))
        w_med.append(ln / (dm + pitch) ** 2)
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    n = len(idx)
    G_len = coo_matrix((np.concatenate(w_len), (rows, cols)), shape=(n, n)).tocsr()
    G_med = coo_matrix((np.concatenate(w_med), (rows, cols)), shape=(n, n)).tocsr()
    d0 = dijkstra(G_len, indices=int(np.argmax(dist[tuple(idx.T)])))
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    da = dijkstra(G_len, indices=a)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
    _, pred = dijkstra(G_med, indices=a, return_predecessors=True)
    path = [b]
    while path[-1] != a and pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    path = np.array(path[::-1])
    origin = vg.transform[:3, 3] - pitch  # padding shifted indices by one voxel
    pts = idx[path] * pitch + origin
    pts = ndimage.gaussian_filter1d(pts, sigma=3.0, axis=0, mode="nearest")
    # orient: wider end first
    w_start = dist[tuple(idx[path[: max(1, len(path) // 5)]].T)].mean()
    w_end = dist[tuple(idx[path[-max(1, len(path) // 5):]].T)].mean()
    return pts if w_start >= w_end else pts[::-1].copy()


def mesh_render_arrays(vertices: np.ndarray, faces: np.ndarray, u: np.ndarray, v: np.ndarray):
    """Split the v = 0 / 1 seam so that every face has continuous UV.

    Parameters
    ----------
    vertices : (n, 3) float, mm, the watertight mesh's vertices.
    faces : (f, 3) int, its faces.
    u : (n,) float in [0, 1), texture coordinate u of each vertex.
    v : (n,) float in [0, 1), texture coordinate v of each vertex (the seam is at v = 0 / 1).

    Returns
    -------
    render_faces : (f, 3) int
        Faces over the render vertices.
    render_uv : (m, 2) float
        UV of the render vertices (v may exceed 1 across the seam).
    render_to_mesh : (m,) int
        Render vertex -> watertight vertex.
    """
    fv = v[faces]
    wrap = (fv.max(1) - fv.min(1)) > 0.5
    shift = wrap[:, None] & (fv < 0.5)
    key = faces * 2 + shift
    uniq, inv = np.unique(key.ravel(), return_inverse=True)
    r2m = uniq // 2
    uv = np.stack([u[r2m], v[r2m] + (uniq % 2)], 1)
    return inv.reshape(-1, 3).astype(np.int64), uv, r2m.astype(np.int64)


def load_user_mesh(cfg: AnatomyConfig) -> Anatomy:
    """The user's mesh of ``cfg.path`` as an :class:`Anatomy` (see the module docstring)."""
    if not cfg.path:
        raise ValueError("anatomy.path is empty: expected a mesh file (OBJ/PLY/STL, mm) for anatomy.kind = 'mesh'")
    mesh = load_mesh_file(cfg.path)
    if cfg.centreline_path:
        raw = read_polyline(cfg.centreline_path)
    else:
        raw = estimate_centreline(mesh)
    C, cs = resample(raw, max(float(cfg.resolution_mm), 0.5))
    if cs[-1] <= 0:
        raise ValueError(f"{cfg.centreline_path or cfg.path}: centreline has zero length")
    up = rotation_minimising_normals(C)
    V = np.asarray(mesh.vertices)
    foot, s = project_to_polyline(V, C, cs)
    # angle around the centreline in the (up, side) frame at the foot point
    Tg = np.gradient(C, cs, axis=0)
    Tg /= np.linalg.norm(Tg, axis=1, keepdims=True)
    side = np.cross(up, Tg)
    k = np.clip(np.searchsorted(cs, s), 0, len(cs) - 1)
    rel = V - foot
    ang = np.arctan2(np.einsum("ij,ij->i", rel, side[k]), np.einsum("ij,ij->i", rel, up[k]))
    v = (ang / (2 * np.pi)) % 1.0
    u = s / cs[-1]
    r_faces, r_uv, r2m = mesh_render_arrays(V, mesh.faces, u, v)
    radius = np.linalg.norm(rel, axis=1)
    info = {"length_mm": float(cs[-1]), "volume_ml": float(-mesh.volume) / 1000.0,
            "centreline_source": cfg.centreline_path or "estimated", "max_radius_mm": float(radius.max())}
    return Anatomy(
        kind="mesh", mesh=mesh, centreline=C, centreline_arclength=cs, centreline_up=up, vertex_arclength=s,
        vertex_axis_point=foot, render_vertices=V[r2m], render_faces=r_faces, render_uv=r_uv, render_to_mesh=r2m,
        uv_extent_mm=(float(cs[-1]), float(2 * np.pi * radius.max())), closed=True,
        vertex_uv=np.stack([u, v], 1), info=info)
