"""Area-weighted vertex normals of triangle meshes (numpy only).

Smooth shading and the triplanar texture need one normal per vertex. The anatomies duplicate the vertices on
their uv seams (:mod:`simgi.anatomy`), so coincident vertices are grouped and share one normal: otherwise a
seam would show as a crease in the shading.
"""

from __future__ import annotations

import numpy as np

#: Grid step (mm) to which positions are rounded to find coincident vertices (the seam duplicates).
WELD_MM = 1e-4


def _groups(v: np.ndarray) -> np.ndarray:
    """Index (m,) int of the group of coincident vertices (to :data:`WELD_MM`) of each row of ``v`` (m, 3)."""
    _, group = np.unique(np.round(v / WELD_MM).astype(np.int64), axis=0, return_inverse=True)
    return group.ravel()


def rest_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals; coincident (seam-duplicated) vertices share one.

    Parameters
    ----------
    vertices : numpy.ndarray
        (m, 3) float vertex positions, mm.
    faces : numpy.ndarray
        (k, 3) int triangle vertex indices; the winding orients the normals (right-hand rule).

    Returns
    -------
    numpy.ndarray
        (m, 3) float32 unit normals (the sum of the adjacent faces' normals weighted by their areas).
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    group = _groups(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    acc = np.zeros((group.max() + 1, 3))
    for c in range(3):
        np.add.at(acc, group[f[:, c]], fn)
    n = acc[group]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    return n.astype(np.float32)


class VertexNormals:
    """Area-weighted unit vertex normals of a fixed triangulation, for any vertex positions.

    The same normals as :func:`rest_normals` (coincident, seam-duplicated vertices share one normal), with
    the grouping of coincident vertices computed once from the first positions, so that a deforming mesh
    (peristalsis: same faces, new positions every frame) costs one cross product and three bincounts.

    Parameters
    ----------
    vertices : numpy.ndarray
        (m, 3) float positions, mm, that define which vertices coincide (rounded to :data:`WELD_MM`).
    faces : numpy.ndarray
        (k, 3) int triangle vertex indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        v = np.asarray(vertices, np.float64).reshape(-1, 3)
        self.faces = np.asarray(faces, np.int64).reshape(-1, 3)
        self.group = _groups(v)
        self.n_groups = int(self.group.max()) + 1 if len(self.group) else 0

    def __call__(self, vertices: np.ndarray) -> np.ndarray:
        """Unit normals of new positions of the same vertices.

        Parameters
        ----------
        vertices : numpy.ndarray
            (m, 3) float positions, mm (same count and order as at construction).

        Returns
        -------
        numpy.ndarray
            (m, 3) float32 unit normals, oriented by the face winding.
        """
        v = np.asarray(vertices, np.float64).reshape(-1, 3)
        f = self.faces
        fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 x area
        idx = self.group[f]  # (k, 3)
        acc = np.stack([np.bincount(idx.ravel(), weights=np.repeat(fn[:, c], 3), minlength=self.n_groups)
                        for c in range(3)], 1)
        n = acc[self.group]
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        return n.astype(np.float32)
