"""Mitsuba meshes, BSDFs and textures from numpy arrays and a :class:`simgi.material.Material`.

The meshes are built in memory (``mi.Mesh`` filled through ``mi.traverse``), not written to PLY files,
because a deforming anatomy replaces its vertex positions every frame.

Surfaces: a ``twosided`` wrapper around ``diffuse`` (film off), ``plastic`` (film on, roughness 0) or
``roughplastic`` (GGX, film on), with the albedo texture as ``diffuse_reflectance`` (bilinear, repeat),
looked up either through the mesh uv or (``Material.triplanar_tile_mm > 0``, used for anatomies) by the
``simgi_triplanar`` texture (:mod:`simgi.mitsuba.triplanar`) on the mesh's rest positions. What a pixel then
shows (Mitsuba 3 BSDFs, ``eval`` includes ``cos(theta_o)``): film off, ``rho / pi * cos(theta_o)``; film on
(``nonlinear = false``), the diffuse part ``rho / pi * cos(theta_o) * t(theta_i) * t(theta_o) / (eta^2 * (1 -
R_int))`` (``t`` = Mitsuba's tabulated rough-dielectric transmittance, ``R_int`` its internal diffuse
reflectance) plus the GGX glossy lobe of the film.

Shading normals (``Material.shading``): ``flat`` loads the mesh without vertex normals (every facet shaded
with its face normal); ``smooth`` passes area-weighted vertex normals
(:class:`simgi.anatomy.normals.VertexNormals`, seam duplicates welded), which Mitsuba interpolates across
each triangle.
"""

from __future__ import annotations

import numpy as np

from simgi.material import Material
from simgi.mitsuba.variant import is_scalar, mitsuba_module


def bitmap(image: np.ndarray, nearest: bool = False) -> dict:
    """A ``bitmap`` texture dict of a periodic image (raw values, no colour-space conversion, repeat).

    Parameters
    ----------
    image : numpy.ndarray
        (h, w, >= 3) float linear RGB; channels past the third are dropped.
    nearest : bool
        Nearest-texel lookup; else bilinear.

    Returns
    -------
    dict
        For ``mi.load_dict`` or as a BSDF's reflectance.
    """
    mi = mitsuba_module()
    return {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(np.asarray(image, np.float32)[..., :3])),
            "raw": True, "filter_type": "nearest" if nearest else "bilinear", "wrap_mode": "repeat"}


def triplanar_texture(mat: Material):
    """The loaded ``simgi_triplanar`` albedo texture of ``mat``, or None where it maps through the uv.

    Parameters
    ----------
    mat : Material
        Triplanar where ``triplanar_tile_mm > 0`` and the albedo is an (h, w, 3) tile (bilinear lookup).

    Returns
    -------
    mitsuba.Texture or None
        Its ``mesh`` must be set to the mesh it is drawn on before rendering.
    """
    if not (mat.triplanar_tile_mm > 0 and np.asarray(mat.albedo).ndim == 3):
        return None
    mi = mitsuba_module()
    return mi.load_dict({"type": "simgi_triplanar", "inner": mi.load_dict(bitmap(mat.albedo)),
                         "tile_mm": float(mat.triplanar_tile_mm), "mean_value": float(np.mean(mat.albedo))})


def bsdf_dict(mat: Material, triplanar=None) -> dict:
    """The Mitsuba BSDF dict of a material (see the module docstring for what each choice shows).

    Parameters
    ----------
    mat : Material
        The surface.
    triplanar : mitsuba.Texture or None
        The albedo texture to use instead of the uv-mapped bitmap (:func:`triplanar_texture`); ignored for
        a constant albedo.

    Returns
    -------
    dict
        A ``twosided`` BSDF dict for ``mi.load_dict``.
    """
    alb = np.asarray(mat.albedo, np.float32)
    if alb.ndim == 1:
        refl = {"type": "rgb", "value": [float(c) for c in alb[:3]]}
    elif triplanar is not None:
        refl = triplanar
    else:
        refl = bitmap(alb, nearest=mat.nearest)
    if not mat.film:
        inner = {"type": "diffuse", "reflectance": refl}
    elif mat.film_roughness <= 0:
        inner = {"type": "plastic", "diffuse_reflectance": refl, "int_ior": float(mat.film_ior),
                 "ext_ior": 1.0, "nonlinear": False}
    else:
        inner = {"type": "roughplastic", "diffuse_reflectance": refl, "int_ior": float(mat.film_ior),
                 "ext_ior": 1.0, "alpha": float(mat.film_roughness), "distribution": "ggx",
                 "nonlinear": False}
    return {"type": "twosided", "bsdf": inner}


def _buffer(a: np.ndarray, kind):
    """A flat Mitsuba buffer of ``a``: a Python list on scalar variants, a JIT array of ``kind`` otherwise."""
    return a.ravel().tolist() if is_scalar() else kind(a.ravel())


def build_mesh(name: str, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None, bsdf,
               rest: bool = False, normals: np.ndarray | None = None):
    """A Mitsuba triangle mesh from numpy arrays.

    Parameters
    ----------
    name : str
        Mesh id; its parameters are then ``<name>.vertex_positions`` etc. in ``mi.traverse`` of the scene.
    vertices : numpy.ndarray
        (m, 3) float positions, mm, world frame (stored as float32).
    faces : numpy.ndarray
        (k, 3) int triangle vertex indices.
    uv : numpy.ndarray or None
        (m, 2) float texture coordinates, or None (no uv).
    bsdf : mitsuba.BSDF
        The loaded BSDF (:func:`bsdf_dict`).
    rest : bool
        Also store these positions and their area-weighted normals as the vertex attributes
        ``vertex_rest`` and ``vertex_restn`` (the rest state that triplanar textures and bump maps follow).
    normals : numpy.ndarray or None
        (m, 3) float unit vertex normals for smooth shading, or None (flat: face normals).

    Returns
    -------
    mitsuba.Mesh
    """
    mi = mitsuba_module()
    v = np.ascontiguousarray(np.asarray(vertices, np.float32).reshape(-1, 3))
    f = np.ascontiguousarray(np.asarray(faces, np.uint32).reshape(-1, 3))
    props = mi.Properties()
    props["bsdf"] = bsdf
    has_uv = uv is not None
    has_n = normals is not None
    m = mi.Mesh(name, len(v), len(f), props=props, has_vertex_normals=has_n, has_vertex_texcoords=has_uv)
    params = mi.traverse(m)
    params["vertex_positions"] = _buffer(v, mi.Float)
    params["faces"] = _buffer(f, mi.UInt32)
    if has_n:
        params["vertex_normals"] = _buffer(np.ascontiguousarray(np.asarray(normals, np.float32).reshape(-1, 3)),
                                           mi.Float)
    if has_uv:
        params["vertex_texcoords"] = _buffer(np.ascontiguousarray(np.asarray(uv, np.float32).reshape(-1, 2)),
                                             mi.Float)
    params.update()
    if rest:
        from simgi.anatomy.normals import rest_normals  # here: simgi.anatomy brings trimesh and scipy

        n = rest_normals(v, f)
        for attr, arr in (("vertex_rest", v), ("vertex_restn", n)):
            m.add_attribute(attr, 3, _buffer(arr, mi.Float))
    return m
