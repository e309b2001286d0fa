"""The mucosa's appearance as plain data: albedo texture, dielectric film, shading normals, bump map.

A :class:`Material` says what a surface looks like without naming a renderer, so scene building, tests and
calibration targets can describe surfaces with numpy arrays alone; :mod:`simgi.mitsuba.meshes` turns it into
Mitsuba BSDFs and textures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Material:
    """The mucosa: a diffuse albedo texture under an optional dielectric film.

    How the renderer shows it: a two-sided ``diffuse`` BSDF (film off), ``plastic`` (film on, roughness 0)
    or ``roughplastic`` (GGX, film on), with the albedo as the diffuse reflectance.

    Parameters
    ----------
    albedo : numpy.ndarray
        (h, w, 3) float32 linear RGB texture over uv in [0, 1]^2 (u along columns, v along rows), or (3,)
        constant linear RGB albedo; values in [0, 1].
    film : bool
        Put a dielectric film (mucus) over the diffuse layer.
    film_ior : float
        Refractive index of the film (dimensionless; water-like mucus 1.33-1.47).
    film_roughness : float
        GGX roughness ``alpha`` of the film (dimensionless); 0 = a smooth film.
    nearest : bool
        Nearest-texel lookup (sharp chessboards); else bilinear.
    triplanar_tile_mm : float
        > 0: ignore the mesh uv and map the (periodic) albedo tile, ``triplanar_tile_mm`` mm wide, by
        triplanar projection of the mesh's *rest* positions, so the texture sticks to the tissue when it
        deforms, is isotropic in mm whatever the uv parametrisation, and has no seams. 0 = use the mesh uv.
    shading : str
        ``flat``: shade with the geometric (face) normal; ``smooth``: with area-weighted vertex normals
        (:func:`simgi.anatomy.normals.rest_normals`, recomputed after the vertices move) interpolated across
        each face (Phong normals). The geometry, hence depth, is the same either way.
    bump : numpy.ndarray or None
        (h, w, 3) float32 periodic relief tile for a triplanar bump map, or None: channels 0, 1 = the slopes
        ``dh/dx, dh/dy`` of a height field of unit amplitude (mm per mm), mapped like the albedo tile
        (``triplanar_tile_mm`` wide, which must then be > 0); channel 2 unused.
    bump_mm : float
        Amplitude (mm) of the bump map's height field: the shading normal is ``normalize(n - bump_mm *
        grad_s h)`` (``grad_s``: the blended triplanar slope projected onto the tangent plane of ``n``, the
        flat or smooth normal). 0 = no bump map.
    """

    albedo: np.ndarray
    film: bool = True
    film_ior: float = 1.47
    film_roughness: float = 0.08
    nearest: bool = False
    triplanar_tile_mm: float = 0.0
    shading: str = "flat"
    bump: np.ndarray | None = None
    bump_mm: float = 0.0
