"""Anatomy: the rest geometry of a sequence (procedural stomach, open wall patch, or a user's mesh).

:func:`build_anatomy` turns an :class:`simgi.config.AnatomyConfig` into an :class:`Anatomy`:

- ``kind = "stomach"``: :mod:`simgi.anatomy.stomach`, a closed, watertight, procedural adult stomach.
- ``kind = "open"``: :mod:`simgi.anatomy.patch`, a 2.5D height field of stomach wall in the plane z = 0,
  seen from +z (not watertight, by design).
- ``kind = "mesh"``: :mod:`simgi.anatomy.usermesh`, the user's closed mesh with an estimated or given
  centreline.

Conventions: mm, world frame; for the closed kinds the faces are wound so that normals point INTO the
lumen (``trimesh.Trimesh.volume`` is negative); for ``open`` they point to +z (towards the camera side).

Besides the watertight mesh, every anatomy carries "render arrays" whose UV is continuous (vertices on the
UV seam are duplicated) and an index ``render_to_mesh`` so that deformed watertight positions map onto
them: ``render_vertices = mesh.vertices[render_to_mesh]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from simgi.config import AnatomyConfig

if TYPE_CHECKING:  # trimesh (and scipy with it) is imported by the builders, not by this package's import
    import trimesh


@dataclass(frozen=True, eq=False)
class Anatomy:
    """Rest geometry of a sequence, plus what motion and rendering need.

    Attributes
    ----------
    kind : ``"stomach"``, ``"open"`` or ``"mesh"``.
    mesh : trimesh.Trimesh, mm, world frame, rest shape (``process=False``: vertex order is fixed).
    centreline : (k, 3) float, mm, from the cardia (first point) to the pylorus (last point);
        for ``open`` the patch's mid line along x at z = 0.
    centreline_arclength : (k,) float, mm, cumulative arc length of ``centreline`` (starts at 0).
    centreline_up : (k, 3) float, unit vectors orthogonal to the centreline tangent (a smooth reference
        "up" used to orient the capsule; for the stomach: the anterior-posterior axis).
    vertex_arclength : (n,) float, mm, arc length of the centreline point each vertex belongs to.
    vertex_axis_point : (n, 3) float, mm, that centreline point (peristalsis pulls vertices towards it).
    render_vertices : (m, 3) float, mm, render copy of the vertices (seam vertices duplicated).
    render_faces : (f, 3) int, faces over ``render_vertices``, same winding and order as ``mesh.faces``.
    render_uv : (m, 2) float in [0, 1]: u = arc length / length, v = angle / 2 pi (``open``: x, y).
    render_to_mesh : (m,) int, render vertex -> watertight vertex.
    uv_extent_mm : (length_mm, circumference_mm): mm spanned by u = 0..1 and by v = 0..1 (for the tube,
        the largest ring circumference), so a texture of ``extent * texels_per_mm`` is fine enough everywhere.
    closed : bool, whether the mesh is a closed cavity (watertight, inward normals).
    vertex_uv : (n, 2) float, UV of the watertight vertices themselves: (arc length / length, angle / 2 pi)
        (``open``: x, y normalised). Discontinuous across the seam; render with ``render_uv`` instead.
    info : dict, measured figures (``length_mm``, ``greater_curvature_mm``, ``volume_ml``, ...).
    """

    kind: str
    mesh: trimesh.Trimesh
    centreline: np.ndarray
    centreline_arclength: np.ndarray
    centreline_up: np.ndarray
    vertex_arclength: np.ndarray
    vertex_axis_point: np.ndarray
    render_vertices: np.ndarray
    render_faces: np.ndarray
    render_uv: np.ndarray
    render_to_mesh: np.ndarray
    uv_extent_mm: tuple[float, float]
    closed: bool = True
    vertex_uv: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def length_mm(self) -> float:
        """Centreline length (mm)."""
        return float(self.centreline_arclength[-1])


def build_anatomy(cfg: AnatomyConfig, rng: np.random.Generator | int | None = None) -> Anatomy:
    """Build the rest anatomy of ``cfg``.

    Parameters
    ----------
    cfg : AnatomyConfig
    rng : Generator, int or None
        Randomness of the procedural shape; :class:`simgi.sequence.Sequence` passes
        ``simgi.rng.stream(cfg.seed, "anatomy")`` so that ``anatomy.seed`` alone drives the shape (a scene file
        that leaves it unset gets the top-level ``seed``: :func:`simgi.config.scene_from_dict`).

    Raises
    ------
    ValueError
        For ``kind = "mesh"``: missing, unreadable, non-watertight or degenerate mesh files.
    """
    rng = np.random.default_rng(rng)
    if cfg.kind == "stomach":
        from simgi.anatomy.stomach import build_stomach

        return build_stomach(cfg, rng)
    if cfg.kind == "open":
        from simgi.anatomy.patch import build_patch

        return build_patch(cfg, rng)
    if cfg.kind == "mesh":
        from simgi.anatomy.usermesh import load_user_mesh

        return load_user_mesh(cfg)
    raise ValueError(f"anatomy.kind = {cfg.kind!r}: expected 'stomach', 'open' or 'mesh'")


def tube_render_arrays(n_rings: int, n_around: int, u: np.ndarray, caps: bool = True):
    """Render arrays of a ring-grid tube (``n_rings`` x ``n_around`` vertices, ring-major, then 2 caps).

    The seam column (angle 0 = 2 pi) is duplicated so that v runs continuously from 0 to 1.

    Parameters
    ----------
    n_rings : int, rings along the tube.
    n_around : int, vertices per ring.
    u : (n_rings,) float in [0, 1], the u coordinate of each ring.
    caps : bool, whether the watertight mesh has the two cap-centre vertices after the rings.

    Returns
    -------
    render_faces : (f, 3) int, in the same order as :func:`tube_faces`.
    render_uv : (m, 2) float
    render_to_mesh : (m,) int
    """
    na = n_around + 1
    i, j = np.meshgrid(np.arange(n_rings), np.arange(na), indexing="ij")
    r2m = (i * n_around + (j % n_around)).ravel()
    uv = np.stack([np.repeat(u, na), (j / n_around).ravel()], 1)
    faces = grid_faces(n_rings, na, n_around, wrap=False)
    if caps:
        c0, c1 = n_rings * na, n_rings * na + 1
        r2m = np.concatenate([r2m, [n_rings * n_around, n_rings * n_around + 1]])
        uv = np.concatenate([uv, [[0.0, 0.5], [1.0, 0.5]]])
        faces = np.concatenate([faces, _cap_faces(n_rings, na, n_around, c0, c1)])
    return faces.astype(np.int64), uv, r2m.astype(np.int64)


def tube_faces(n_rings: int, n_around: int, caps: bool = True) -> np.ndarray:
    """Faces of a closed ring-grid tube: quads split in two, plus triangle fans to two cap centres.

    Vertex ``(i, j)`` (ring i, angle j) has index ``i * n_around + j``; the cap centres are
    ``n_rings * n_around`` (first ring's end) and ``n_rings * n_around + 1`` (last ring's end).

    Returns
    -------
    (f, 3) int64; consistently wound (which way depends on the frame; callers check the volume's sign).
    """
    faces = grid_faces(n_rings, n_around, n_around, wrap=True)
    if caps:
        c0, c1 = n_rings * n_around, n_rings * n_around + 1
        faces = np.concatenate([faces, _cap_faces(n_rings, n_around, n_around, c0, c1, wrap=True)])
    return faces.astype(np.int64)


def grid_faces(n_rings: int, stride: int, n_around: int, wrap: bool) -> np.ndarray:
    """Two triangles per grid cell: vertex ``(i, j)`` is ``i * stride + j``; ``(n_rings - 1) * n_around * 2`` faces.

    With ``wrap`` column ``n_around - 1`` connects back to column 0 (a closed ring). For a height field
    with i along x and j along y the normals point to +z.
    """
    i, j = np.meshgrid(np.arange(n_rings - 1), np.arange(n_around), indexing="ij")
    jn = (j + 1) % n_around if wrap else j + 1
    a = i * stride + j
    b = (i + 1) * stride + j
    c = (i + 1) * stride + jn
    d = i * stride + jn
    t1 = np.stack([a, b, c], -1).reshape(-1, 3)
    t2 = np.stack([a, c, d], -1).reshape(-1, 3)
    return np.stack([t1, t2], 1).reshape(-1, 3)


def _cap_faces(n_rings, stride, n_around, c0, c1, wrap=False):
    j = np.arange(n_around)
    jn = (j + 1) % n_around if wrap else j + 1
    first = np.stack([np.full_like(j, c0), j, jn], 1)
    last_i = (n_rings - 1) * stride
    last = np.stack([np.full_like(j, c1), last_i + jn, last_i + j], 1)
    return np.concatenate([first, last])


def check_closed_inward(mesh: trimesh.Trimesh) -> None:
    """Raise ``ValueError`` unless ``mesh`` is watertight, consistently wound and has inward normals.

    Inward normals are recognised by the sign of the divergence-theorem volume (``mesh.volume < 0``).
    """
    if not mesh.is_watertight:
        raise ValueError("mesh is not watertight")
    if not mesh.is_winding_consistent:
        raise ValueError("mesh winding is inconsistent")
    if not mesh.volume < 0:
        raise ValueError("mesh normals point outward (volume > 0)")


__all__ = ["Anatomy", "build_anatomy", "grid_faces", "tube_faces", "tube_render_arrays", "check_closed_inward"]
