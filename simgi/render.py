"""Frames with exact ground truth: numpy-side orchestration of :mod:`simgi.mitsuba` and :mod:`simgi.sensor`.

:class:`Renderer` renders frame ``i`` of a :class:`simgi.sequence.Sequence` into a :class:`FrameTruth`:
linear radiance, the sensor image and the clean image (10-bit codes), z-depth, camera-frame normals, the
specular-highlight mask and the albedo. What the renderer draws (lens rays, LED model, BSDFs, the
ground-truth pass) is documented in :mod:`simgi.mitsuba` and its modules.

Specular-highlight mask (exact criterion)
-----------------------------------------
The ground-truth pass returns, through each exact pixel centre, the direct radiance ``D`` from every LED
and ``S``, its part reflected by the film's glossy lobe alone (both noise-free). A pixel is specular where
``lum(S) > SPECULAR_MASK_FRACTION * lum(D)`` and ``lum(S) > SPECULAR_MIN_RADIANCE`` (``lum`` = Rec. 709
luminance of linear RGB): the highlight carries more than that fraction of the direct light the pixel
sees. With the film off ``S = 0`` and the mask is empty. (Interreflected light is not part of the
criterion, so the mask is the same for preview and production quality.)

Determinism
-----------
Frame ``i`` uses Mitsuba seed ``stream(seed, "noise", i, 1)`` for its ray samples and
``stream(seed, "noise", i)`` for sensor noise, so the arrays depend only on (scene, seed, i, variant), not
on which frames were rendered before in the process.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from simgi import sensor
from simgi.camera import CameraModel
from simgi.exposure import LUMA, METER_PX, auto_exposure
from simgi.material import Material
from simgi.mitsuba import MitsubaScene, RenderOutput, RenderSettings, VariantReport
from simgi.rng import stream
from simgi.texture import mucosa_albedo, relief_tile

#: A pixel is specular where the direct glossy radiance exceeds this fraction of the direct radiance.
SPECULAR_MASK_FRACTION = 0.25
#: ... and exceeds this absolute radiance (render units), so that black pixels are never "specular".
SPECULAR_MIN_RADIANCE = 1e-4



@dataclass
class FrameTruth:
    """One rendered frame and its exact ground truth (camera frame: OpenCV)."""

    radiance: np.ndarray
    """(H, W, 3) float32 linear radiance (no vignetting, no noise), box-filtered over each pixel."""
    rgb: np.ndarray
    """(H, W, 3) uint16 sensor image, ``bit_depth``-bit codes (vignetted, noisy)."""
    clean: np.ndarray
    """(H, W, 3) uint16 clean image codes (V = 1, no noise)."""
    depth_mm: np.ndarray
    """(H, W) float32 z-depth at each pixel centre, mm (0 = no surface)."""
    normals: np.ndarray
    """(H, W, 3) float32 unit face normals, camera frame, facing the camera (0 = no surface)."""
    specular: np.ndarray
    """(H, W) bool specular-highlight mask (criterion in the module docstring)."""
    albedo: np.ndarray
    """(H, W, 3) float32 diffuse albedo at each pixel centre (0 = no surface)."""
    specular_radiance: np.ndarray | None = None
    """(H, W, 3) float32 direct glossy (film) radiance at the pixel centre (the mask's source)."""
    direct_radiance: np.ndarray | None = None
    """(H, W, 3) float32 direct radiance (every LED) at the pixel centre (the mask's reference)."""
    exposure: float = 1.0
    """The exposure the frame was taken with (the camera's, or auto-exposure's: :mod:`simgi.exposure`)."""


def specular_mask(direct: np.ndarray, specular_radiance: np.ndarray,
                  fraction: float = SPECULAR_MASK_FRACTION, min_radiance: float = SPECULAR_MIN_RADIANCE
                  ) -> np.ndarray:
    """The specular-highlight mask: (H, W) bool from the direct radiance and its glossy part, both (H, W, 3)."""
    ls = np.asarray(specular_radiance, np.float64) @ LUMA
    lt = np.asarray(direct, np.float64) @ LUMA
    return (ls > fraction * lt) & (ls > min_radiance)


def settings_for(camera: CameraModel, *, spp: int = 16, quality: str = "preview", max_depth: int = 6,
                 mode: str = "radiance", emit_radiance: float = 1.0, all_lights: bool = False,
                 gt_normal: str = "shading") -> RenderSettings:
    """Backend settings of a camera model and render quality (``preview`` = direct only); ``gt_normal``
    as :attr:`simgi.mitsuba.RenderSettings.gt_normal`."""
    lt = camera.lights
    return RenderSettings(
        width=camera.width, height=camera.height, K=camera.K_array, dist=camera.dist_array,
        rays=camera.pixel_rays(), lights_cam=np.asarray(lt.positions_mm, float).reshape(-1, 3),
        intensity=float(lt.intensity), mu=float(lt.mu), spp=int(spp),
        max_depth=1 if quality == "preview" else int(max_depth), mode=mode, emit_radiance=float(emit_radiance),
        all_lights=bool(all_lights), gt_normal=gt_normal)


def finish_frame(out: RenderOutput, camera: CameraModel, noise_rng, vignetting: np.ndarray | None = None
                 ) -> FrameTruth:
    """Apply the sensor model to a render output: sensor and clean images, specular mask."""
    rgb = sensor.sensor_image(out.radiance, camera, vignetting, rng=noise_rng)
    clean = sensor.clean_image(out.radiance, camera)
    spec = specular_mask(out.direct, out.specular)
    f32 = np.float32  # the renderer's arrays are float32 already: no copies (they belong to this frame)
    return FrameTruth(radiance=out.radiance.astype(f32, copy=False), rgb=rgb, clean=clean,
                      depth_mm=out.depth_mm.astype(f32, copy=False), normals=out.normals.astype(f32, copy=False),
                      specular=spec, albedo=out.albedo.astype(f32, copy=False),
                      specular_radiance=out.specular.astype(f32, copy=False),
                      direct_radiance=out.direct.astype(f32, copy=False), exposure=float(camera.exposure))


class ViewRenderer:
    """Lower-level renderer for arbitrary test scenes: meshes + camera, any pose.

    Parameters
    ----------
    meshes : list of (vertices (m, 3) float mm world, faces (k, 3) int, uv (m, 2) float or None,
        :class:`simgi.material.Material`).
    camera : CameraModel (lens, sensor, LEDs).
    spp : int, samples per pixel.
    quality : ``preview`` (direct light only) or ``production`` (path-traced interreflections).
    max_depth : int, path length of ``production`` (ignored by ``preview``).
    variant : str, ``auto`` or a Mitsuba variant name.
    mode : ``radiance`` (LEDs) or ``emit`` (self-lit targets, radiance = ``emit_radiance * albedo``).
    emit_radiance : float, radiance of a white self-lit target (``mode="emit"``).
    all_lights : bool, one shadow ray to every LED per sample (default: one LED per sample, chosen uniformly).
    gt_normal : ``shading`` or ``geometric``, which normal the ground truth holds
        (:attr:`simgi.mitsuba.RenderSettings.gt_normal`).
    """

    def __init__(self, meshes, camera: CameraModel, *, spp: int = 16, quality: str = "preview",
                 max_depth: int = 6, variant: str = "auto", mode: str = "radiance", emit_radiance: float = 1.0,
                 all_lights: bool = False, gt_normal: str = "shading"):
        self.camera = camera
        self.settings = settings_for(camera, spp=spp, quality=quality, max_depth=max_depth, mode=mode,
                                     emit_radiance=emit_radiance, all_lights=all_lights, gt_normal=gt_normal)
        self.scene = MitsubaScene(meshes, self.settings, variant=variant)
        self.vignetting = camera.vignetting_field()

    @property
    def variant(self) -> str:
        return self.scene.variant

    def render_raw(self, T_wc: np.ndarray, seed: int = 0) -> RenderOutput:
        """Backend output (radiance, specular part, depth, normals, albedo) for pose ``T_wc`` (4, 4)."""
        return self.scene.render(np.asarray(T_wc, float), seed)

    def render(self, T_wc: np.ndarray, seed: int = 0, noise_rng=None) -> FrameTruth:
        """A full :class:`FrameTruth` for pose ``T_wc``; ``noise_rng`` seeds the sensor noise."""
        return finish_frame(self.render_raw(T_wc, seed), self.camera, noise_rng, self.vignetting)


def render_view(meshes, camera: CameraModel, T_wc: np.ndarray, *, seed: int = 0, noise_rng=None,
                **kwargs) -> FrameTruth:
    """Render one view of test meshes (builds a :class:`ViewRenderer`; see it for the arguments)."""
    return ViewRenderer(meshes, camera, **kwargs).render(T_wc, seed, noise_rng)


# ---- simple test scenes (world frame, mm) ------------------------------------------------------------------
def plane_mesh(z_mm: float = 20.0, half_size_mm: float = 200.0, normal_tilt_deg: float = 0.0, uv_scale: float = 1.0
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A square plane through ``(0, 0, z_mm)``, tilted about the x axis by ``normal_tilt_deg``.

    Returns
    -------
    vertices (4, 3) float64 mm, faces (2, 3) int, uv (4, 2) float in ``[0, uv_scale]``.
    """
    a = np.radians(normal_tilt_deg)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    h = half_size_mm
    v = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], float) @ R.T + [0, 0, z_mm]
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float) * uv_scale
    return v, np.array([[0, 1, 2], [0, 2, 3]]), uv


def box_cavity(extents_mm=(60.0, 60.0, 80.0), subdivisions: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A closed box centred at the origin (seen from inside), subdivided; uv from x, y (tiled).

    Returns
    -------
    vertices (m, 3) float64 mm, faces (k, 3) int, uv (m, 2) float.
    """
    import trimesh

    box = trimesh.creation.box(extents=extents_mm)
    for _ in range(subdivisions):
        box = box.subdivide()
    v = np.asarray(box.vertices, float)
    uv = (v[:, :2] - v[:, :2].min(0)) / max(extents_mm[0], extents_mm[1]) + v[:, 2:3] / (2 * extents_mm[2])
    return v, np.asarray(box.faces), uv


def sphere_cavity(radius_mm: float = 30.0, subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An icosphere of ``radius_mm`` centred at the origin (seen from inside); spherical uv.

    Returns
    -------
    vertices (m, 3) float64 mm, faces (k, 3) int, uv (m, 2) float.
    """
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius_mm)
    v = np.asarray(s.vertices, float)
    uv = np.stack([np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi) + 0.5, np.arccos(np.clip(v[:, 2] / radius_mm, -1, 1))
                   / np.pi], 1)
    return v, np.asarray(s.faces), uv


#: Side of the periodic albedo tile mapped onto anatomies by triplanar projection (mm).
TEXTURE_TILE_MM = 128.0


def material_from_config(mat_cfg, seed: int, tile_mm: float = TEXTURE_TILE_MM) -> Material:
    """The mucosa :class:`simgi.material.Material` of a :class:`simgi.config.MaterialConfig`.

    The albedo is a periodic ``tile_mm`` x ``tile_mm`` tile (:func:`simgi.texture.mucosa_albedo`, stream
    ``stream(seed, "texture")``) mapped by triplanar projection of the rest mesh, so texel size in mm is
    the same everywhere, whatever the anatomy's uv parametrisation (the procedural stomach's uv is up to 8x
    anisotropic), with no seams, and the texture moves with the tissue under peristalsis. With
    ``material.bump_mm > 0`` the areae-gastricae bump tile (:func:`simgi.texture.relief_tile`, stream
    ``stream(seed, "relief")``) is mapped the same way; ``material.shading`` picks flat or smooth normals.
    """
    tex = mucosa_albedo((tile_mm, tile_mm), albedo_mean=mat_cfg.albedo_mean,
                        albedo_variation=mat_cfg.albedo_variation, vessel_density=mat_cfg.vessel_density,
                        px_per_mm=mat_cfg.texture_px_per_mm, rng=stream(seed, "texture"))
    bump = None
    if mat_cfg.bump_mm > 0:
        bump = relief_tile(tile_mm, cell_mm=mat_cfg.bump_cell_mm, px_per_mm=mat_cfg.texture_px_per_mm,
                           rng=stream(seed, "relief"))
    return Material(albedo=tex, film=mat_cfg.film, film_ior=mat_cfg.film_ior,
                    film_roughness=mat_cfg.film_roughness, triplanar_tile_mm=tile_mm,
                    shading=mat_cfg.shading, bump=bump, bump_mm=float(mat_cfg.bump_mm))


def frame_seed(seed: int, i: int) -> int:
    """Mitsuba sampler seed of frame ``i`` (independent of the other frames)."""
    return int(stream(seed, "noise", i, 1).integers(0, 2**31 - 1))


class Renderer:
    """Renders frames of a :class:`simgi.sequence.Sequence` (the scene is built once).

    The texture, BSDF and LEDs are set up in the constructor; :meth:`render` moves the camera and LEDs to
    the frame's pose and updates the mesh's vertex positions only when peristalsis is on.

    Parameters
    ----------
    seq : simgi.sequence.Sequence (config, camera, anatomy, poses, render_vertices_at, n_frames).
    variant : override ``seq.config.render.variant``.
    """

    def __init__(self, seq, variant: str | None = None):
        self.seq = seq
        cfg = seq.config
        rc = cfg.render
        self.camera: CameraModel = seq.camera
        anat = seq.anatomy
        material = material_from_config(cfg.material, cfg.seed)
        self.deforming = bool(getattr(seq, "deforming", cfg.peristalsis.enabled))
        verts = anat.render_vertices  # rest positions: the triplanar texture is attached to them
        self._current_frame_vertices = None
        self.view = ViewRenderer([(verts, anat.render_faces, anat.render_uv, material)], self.camera, spp=rc.spp,
                                 quality=rc.quality, max_depth=rc.max_depth,
                                 variant=variant if variant is not None else rc.variant, gt_normal=rc.gt_normal)
        self.quality = rc.quality
        cc = cfg.camera
        self.auto_exposure = (float(cc.ae_target), float(cc.ae_max_gain), float(cc.ae_clip_pct)) \
            if cc.auto_exposure else None
        """(target, max_gain, clip_pct) of auto-exposure (:func:`simgi.exposure.auto_exposure`), or None: the
        camera's exposure for every frame."""

    @property
    def variant(self) -> str:
        """The Mitsuba variant in use."""
        return self.view.variant

    @property
    def variant_report(self) -> VariantReport:
        return self.view.scene.report

    def render(self, i: int) -> FrameTruth:
        """Frame ``i``: deterministic for (sequence, i, variant) whatever was rendered before."""
        i = int(i)
        if not 0 <= i < self.seq.n_frames:
            raise IndexError(f"frame {i} out of range 0..{self.seq.n_frames - 1}")
        if self.deforming and self._current_frame_vertices != i:
            self.view.scene.set_vertices(self.seq.render_vertices_at(i))
            self._current_frame_vertices = i
        seed = self.seq.config.seed
        raw = self.view.render_raw(np.asarray(self.seq.poses[i], float), frame_seed(seed, i))
        camera = self.camera
        if self.auto_exposure is not None:
            e = auto_exposure(raw.radiance, self.view.vignetting, camera, *self.auto_exposure)
            camera = dataclasses.replace(camera, exposure=e)
        return finish_frame(raw, camera, stream(seed, "noise", i), self.view.vignetting)

    def describe(self) -> dict:
        """What is rendered, for the manifest."""
        s = self.view.settings
        d = {"variant": self.variant, "variant_reason": self.variant_report.reason, "quality": self.quality,
                "light_transport": "direct light only" if s.max_depth == 1 else
                f"path traced, max_depth {s.max_depth}", "spp": s.spp,
                "specular_mask": {"criterion": "lum(S) > fraction * lum(D) and lum(S) > min_radiance",
                                  "fraction": SPECULAR_MASK_FRACTION, "min_radiance": SPECULAR_MIN_RADIANCE,
                                  "S": "direct glossy (film) radiance through the pixel centre, every LED",
                                  "D": "direct radiance through the pixel centre, every LED"},
                "lens": "Brown-Conrady applied to the rays (exact)", "gt": "exact pixel-centre rays"}
        if self.auto_exposure is not None:  # only then: the manifests of fixed-exposure renders stay as they were
            target, max_gain, clip_pct = self.auto_exposure
            d["exposure"] = {"control": "auto", "target_mean_luma": target, "max_gain": max_gain,
                             "clip_pct": clip_pct, "metering": f"noise-free V * L, ~{METER_PX} px grid",
                             "per_frame": "manifest frames[i].exposure"}
        return d


__all__ = ["FrameTruth", "Renderer", "ViewRenderer", "render_view", "specular_mask", "settings_for",
           "finish_frame", "material_from_config", "frame_seed"]
