"""Known-answer views for shape from shading: a distant light, an orthographic camera, a Lambertian mesh.

Tsai and Shah's method assumes exactly this scene, so rendering it with Mitsuba's own plugins (the
``directional`` emitter, the ``orthographic`` sensor, the ``diffuse`` BSDF and the ``direct`` integrator;
no lens, no LEDs, none of simgi's plugins) tests an implementation against a renderer that shares none of
its code.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from simgi.mitsuba.meshes import build_mesh
from simgi.mitsuba.variant import mitsuba_module, set_variant


@dataclass
class DistantLightView:
    """One orthographic view under a distant light (:func:`render_distant_light_view`), numpy float32.

    Attributes
    ----------
    radiance : numpy.ndarray
        (H, W, 3) linear radiance, ``spp`` samples box-filtered over each pixel (Mitsuba ``direct``).
    depth_mm : numpy.ndarray
        (H, W) camera-frame z of the surface hit by the ray through each exact pixel centre, mm (0 = none).
    normals : numpy.ndarray
        (H, W, 3) camera-frame shading normals at the pixel-centre hits, flipped towards the camera (0 = none).
    variant : str
        The Mitsuba variant that rendered it.
    """

    radiance: np.ndarray
    depth_mm: np.ndarray
    normals: np.ndarray
    variant: str


def render_distant_light_view(vertices: np.ndarray, faces: np.ndarray, albedo: float,
                              light_dir_cam: np.ndarray, width: int, height: int, pixel_size_mm: float,
                              spp: int = 16, irradiance: float = 1.0, vertex_normals: np.ndarray | None = None,
                              seed: int = 0, variant: str = "auto") -> DistantLightView:
    """Render a Lambertian mesh under a distant light, seen by an orthographic camera (Tsai-Shah's assumptions).

    Mitsuba scene: the mesh with a ``twosided`` ``diffuse`` BSDF of constant albedo, a ``directional`` emitter,
    an ``orthographic`` sensor with a box pixel filter, the ``direct`` integrator (the light is a delta, so
    the only noise is the pixel-area average of the ``spp`` samples). The ground truth is a second pass (the
    ``aov`` integrator, one ray through each exact pixel centre).

    Frames and units. The world frame *is* the OpenCV camera frame (x right, y down, z forward), mm. The
    ray of pixel ``(row i, column j)`` (centre of the top-left pixel = (0, 0)) starts at
    ``((j - (W - 1) / 2) * pixel_size_mm, (i - (H - 1) / 2) * pixel_size_mm, 0)`` and runs along +z, so
    the geometry must lie at ``z > 0``. A Lambertian point with unit normal ``n`` (towards the camera) then
    shows ``L = albedo / pi * irradiance * max(<n, l>, 0)`` (Mitsuba's diffuse BSDF is ``albedo / pi``;
    no cast shadows are computed beyond what the ray tracer sees: the shadow ray is traced).

    Parameters
    ----------
    vertices : numpy.ndarray
        (m, 3) float positions, mm, camera frame (z > 0).
    faces : numpy.ndarray
        (k, 3) int triangle vertex indices.
    albedo : float
        Diffuse reflectance (grey), in [0, 1].
    light_dir_cam : numpy.ndarray
        (3,) float direction from the surface towards the light, camera frame (normalised here); for
        Tsai-Shah's slant/tilt it is ``(cos(tilt) sin(slant), sin(tilt) sin(slant), -cos(slant))``.
    width, height : int
        Image size, px.
    pixel_size_mm : float
        Side of a (square) pixel on the image plane, mm (> 0).
    spp : int
        Samples per pixel of the radiance pass.
    irradiance : float
        Irradiance of the directional emitter on a surface facing it (Mitsuba's units).
    vertex_normals : numpy.ndarray or None
        (m, 3) float smooth-shading normals (e.g. the exact ones of a tessellated sphere); None = flat
        shading with the face normals.
    seed : int
        Sampler seed of the radiance pass (its low 31 bits).
    variant : str
        ``auto`` (:func:`simgi.mitsuba.variant.choose_variant`) or a variant name.

    Returns
    -------
    DistantLightView

    Raises
    ------
    ValueError
        A non-positive image size or pixel size, or an unusable variant.
    """
    rep = set_variant(variant)
    mi = mitsuba_module()
    if width < 1 or height < 1 or not pixel_size_mm > 0:
        raise ValueError(f"render_distant_light_view: width {width}, height {height}, pixel_size_mm "
                         f"{pixel_size_mm}: expected positive values")
    ld = np.asarray(light_dir_cam, np.float64).reshape(3)
    ld = ld / np.linalg.norm(ld)
    v = np.ascontiguousarray(np.asarray(vertices, np.float32).reshape(-1, 3))
    f = np.ascontiguousarray(np.asarray(faces, np.uint32).reshape(-1, 3))
    bsdf = mi.load_dict({"type": "twosided", "bsdf": {"type": "diffuse",
                                                      "reflectance": {"type": "rgb", "value": float(albedo)}}})
    n = None
    if vertex_normals is not None:
        n = np.asarray(vertex_normals, np.float64).reshape(-1, 3)
        n = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)
    mesh = build_mesh("sfs_mesh", v, f, None, bsdf, normals=n)
    near = 1e-3
    half = 0.5 * width * float(pixel_size_mm)      # Mitsuba's orthographic sensor spans [-1, 1] along x
    # sensor local frame: +x left, +y up, +z forward (-> flip to OpenCV); rays start at local z = near_clip
    T = np.diag([-half, -half, 1.0, 1.0])
    T[2, 3] = -near
    film = {"type": "hdrfilm", "width": int(width), "height": int(height), "rfilter": {"type": "box"},
            "pixel_format": "rgb", "component_format": "float32"}
    xf = mi.ScalarTransform4f(T)
    scene = mi.load_dict({
        "type": "scene", "mesh": mesh,
        "light": {"type": "directional", "direction": [float(c) for c in -ld],
                  "irradiance": {"type": "rgb", "value": float(irradiance)}},
        "sensor": {"type": "orthographic", "to_world": xf, "near_clip": near, "far_clip": 1e6, "film": film,
                   "sampler": {"type": "independent", "sample_count": int(spp)}}})
    rad = np.array(mi.render(scene, integrator=mi.load_dict({"type": "direct"}), seed=int(seed) & 0x7FFFFFFF,
                             spp=int(spp)), dtype=np.float32)[..., :3].copy()
    gt_sensor = mi.load_dict({"type": "orthographic", "to_world": xf, "near_clip": near, "far_clip": 1e6,
                              "film": dict(film), "sampler": {"type": "stratified", "sample_count": 1,
                                                              "jitter": False}})
    aov = mi.load_dict({"type": "aov", "aovs": "t:depth,p:position,n:sh_normal"})
    img = np.array(mi.render(scene, sensor=gt_sensor, integrator=aov, seed=0, spp=1), dtype=np.float32)
    hit = img[..., 0] > 0
    depth = np.where(hit, img[..., 3], 0.0).astype(np.float32)
    nrm = img[..., 4:7]
    nrm = nrm * np.where(nrm[..., 2:3] > 0, -1.0, 1.0) / np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
    nrm = np.where(hit[..., None], nrm, 0.0).astype(np.float32)
    return DistantLightView(rad, depth, nrm, rep.variant)
