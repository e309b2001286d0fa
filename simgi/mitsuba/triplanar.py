"""The ``simgi_triplanar`` texture plugin: a periodic tile projected onto the mesh's rest positions.

Anatomy uv parametrisations are anisotropic (up to 8x on the procedural stomach) and have seams; a triplanar
projection of the rest positions gives texels of the same size in mm everywhere, no seams, and a texture that
moves with the tissue when the mesh deforms. The three axis-aligned projections are blended with weights
``|n_rest|^4`` (normalised: narrow blend zones) and offset by :data:`OFFSETS` so they show different
patches of the tile. The mesh carries the rest positions and normals as the vertex attributes
``vertex_rest`` and ``vertex_restn`` (:mod:`simgi.mitsuba.scene`).

Imported by :func:`simgi.mitsuba.variant.register_plugins` once a variant is loaded (the class derives from
that variant's ``mi.Texture``).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi

#: Offsets (in tiles) of the projections along x, y and z, so the three planes do not show the same patch.
OFFSETS = ((0.0, 0.0), (0.37, 0.61), (0.71, 0.23))
#: Rest-position coordinates (a, b) that each projection maps to the tile's (u, v).
AXES = ((1, 2), (0, 2), (0, 1))


class SimgiTriplanar(mi.Texture):
    """Triplanar projection of a periodic tile onto the mesh's rest positions.

    Parameters
    ----------
    props : mitsuba.Properties
        ``inner`` (texture): the tile, a ``bitmap`` with ``wrap_mode = repeat``; ``tile_mm`` (float,
        default 100): side of the tile, mm; ``mean_value`` (float, default 0.5): the tile's mean, returned
        by :meth:`mean`.
    """

    def __init__(self, props):
        super().__init__(props)
        self.inner = props["inner"]
        self.inv_tile = 1.0 / float(props.get("tile_mm", 100.0))
        self.mean_value = float(props.get("mean_value", 0.5))
        self.mesh = None

    # The mesh is held behind a closure, not as an attribute: the mesh's BSDF holds this texture, and
    # dr.freeze traverses plugin attributes, so a plain attribute would make a cycle (runaway recursion).
    @property
    def mesh(self):
        """The mesh whose ``vertex_rest`` / ``vertex_restn`` attributes are projected (set after loading)."""
        get = self.__dict__.get("_mesh_get")
        return get() if get is not None else None

    @mesh.setter
    def mesh(self, m):
        self.__dict__["_mesh_get"] = lambda: m

    def eval(self, si, active=True):
        """The blended tile colour at surface interaction ``si`` (Mitsuba API)."""
        p = self.mesh.eval_attribute_3("vertex_rest", si, active)
        n = self.mesh.eval_attribute_3("vertex_restn", si, active)
        w = dr.abs(n)
        w = w * w
        w = w * w  # |n|^4: narrow blend zones
        w = w / dr.maximum(w.x + w.y + w.z, 1e-20)
        s2 = mi.SurfaceInteraction3f(si)
        out = mi.Color3f(0.0)
        for k, (a, b) in enumerate(AXES):
            ou, ov = OFFSETS[k]
            s2.uv = mi.Point2f(p[a] * self.inv_tile + ou, p[b] * self.inv_tile + ov)
            out += self.inner.eval(s2, active) * w[k]
        return out

    def mean(self):
        return self.mean_value

    def is_spatially_varying(self):
        return True

    def to_string(self):
        return f"SimgiTriplanar[tile={1 / self.inv_tile} mm]"


def register() -> None:
    """Register :class:`SimgiTriplanar` as ``simgi_triplanar`` with the loaded variant."""
    cls = SimgiTriplanar  # bound now: reloading this module for another variant rebinds the global name
    mi.register_texture("simgi_triplanar", lambda props: cls(props))
