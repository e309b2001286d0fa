"""The Mitsuba scene of a view: meshes seen by the simgi lens camera under the capsule LEDs.

:class:`MitsubaScene` is built once per sequence (meshes, BSDFs, the ``simgi_camera`` sensor,
:mod:`simgi.mitsuba.camera`, and the ``simgi_integrator``, :mod:`simgi.mitsuba.integrator`); per frame,
:meth:`MitsubaScene.render` moves the camera and LEDs and returns the radiance and the exact ground truth
(:class:`RenderOutput`), and :meth:`MitsubaScene.set_vertices` moves a deforming mesh.

Two passes per frame:

* radiance: ``spp`` samples box-filtered over each pixel through the lens (``quality = "preview"``: direct
  light only, ``max_depth`` 1; ``production``: path traced);
* ground truth: one ray per pixel through the exact pixel centre (the integrator's ``gt`` mode: depth,
  normal, albedo, direct and glossy-direct radiance, no sampling noise).

On the JIT variants the ground-truth pass is plain array code (:meth:`MitsubaScene._gt_launch`: the fixed
camera-frame pixel-centre directions rotated by the opaque pose, handed to the integrator's ``sample``),
scheduled so that the radiance ``mi.render`` evaluates both passes together, with no second film, sampler or
render call; for a static geometry both run as a frozen function (``dr.freeze``) that is replayed, not
traced again, after the first frames. Both exist to cut the per-frame cost; what they saved is measured in
`docs/notes.md`, "Mitsuba render passes".
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np

from simgi.anatomy.normals import VertexNormals
from simgi.mitsuba.meshes import bitmap, bsdf_dict, build_mesh, triplanar_texture
from simgi.mitsuba.variant import is_scalar, mitsuba_module, set_variant


@dataclass(frozen=True)
class RenderSettings:
    """How to render: image size, lens, LEDs, sampling and light transport.

    Parameters
    ----------
    width, height : int
        Image size, px.
    K : numpy.ndarray
        (3, 3) float intrinsics, px.
    dist : numpy.ndarray
        (5,) float Brown-Conrady coefficients ``[k1, k2, p1, p2, k3]``.
    rays : numpy.ndarray
        (height, width, 3) float64 exact pixel-centre rays ``(x, y, 1)``, camera frame
        (:meth:`simgi.camera.CameraModel.pixel_rays`).
    lights_cam : numpy.ndarray
        (n, 3) float LED positions, mm, camera frame.
    intensity : float
        LED intensity ``I`` (irradiance ``I / r ** 2`` on the LED axis at ``r`` mm).
    mu : float
        Exponent of the LEDs' angular profile ``cos(theta) ** mu``.
    spp : int
        Samples per pixel of the radiance pass.
    max_depth : int
        1 = direct light only (preview); > 1 = path-traced interreflections (production), surface
        interactions per path.
    all_lights : bool
        Trace a shadow ray to every LED per sample (else one LED per sample, chosen uniformly, weighted).
    mode : str
        ``radiance`` (LEDs) or ``emit`` (self-lit target, radiance = ``emit_radiance * albedo``).
    emit_radiance : float
        Radiance per unit albedo in ``emit`` mode.
    gt_normal : str
        Which normal the ground truth holds: ``shading`` (the normal the BSDF was evaluated with: the face
        normal of a flat mesh, the interpolated vertex normal of a smooth one, perturbed by the bump map if
        any) or ``geometric`` (the face normal of the triangle hit, whatever the shading).
    """

    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray
    rays: np.ndarray
    lights_cam: np.ndarray
    intensity: float = 60.0
    mu: float = 1.0
    spp: int = 16
    max_depth: int = 1
    all_lights: bool = False
    mode: str = "radiance"
    emit_radiance: float = 1.0
    gt_normal: str = "shading"


@dataclass
class RenderOutput:
    """One frame's raw render output (numpy float32, camera frame; 0 where no surface is hit).

    Attributes
    ----------
    radiance : numpy.ndarray
        (H, W, 3) linear radiance, box-filtered over each pixel.
    specular : numpy.ndarray
        (H, W, 3) direct glossy (film) radiance through the exact pixel centre (every LED).
    depth_mm : numpy.ndarray
        (H, W) camera-frame z of the surface seen through each pixel centre, mm.
    normals : numpy.ndarray
        (H, W, 3) camera-frame unit normals facing the camera: the shading or the geometric normal
        (:attr:`RenderSettings.gt_normal`).
    albedo : numpy.ndarray
        (H, W, 3) diffuse albedo at each pixel centre's hit.
    direct : numpy.ndarray
        (H, W, 3) direct radiance (diffuse + glossy, every LED) through the exact pixel centre.
    """

    radiance: np.ndarray
    specular: np.ndarray
    depth_mm: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    direct: np.ndarray


class MitsubaScene:
    """A Mitsuba scene of one or more meshes seen by the simgi lens camera under the capsule LEDs.

    Built once; :meth:`render` moves the camera and LEDs (``T_wc``) per frame; :meth:`set_vertices`
    updates a mesh's vertex positions (costs a BVH rebuild).

    Parameters
    ----------
    meshes : list of tuple
        ``(vertices, faces, uv, material)`` per mesh: (m, 3) float positions, mm, world frame; (k, 3) int
        triangle indices; (m, 2) float uv or None; :class:`simgi.material.Material`. At most one mesh may
        carry a bump map.
    settings : RenderSettings
        Image size, lens, LEDs, sampling.
    variant : str
        ``auto`` (:func:`simgi.mitsuba.variant.choose_variant`) or a variant name.

    Raises
    ------
    ValueError
        An unusable variant, or a setting or material out of its choices (``gt_normal``, ``shading``, a
        bump map without a triplanar tile or on two meshes).
    """

    def __init__(self, meshes, settings: RenderSettings, variant: str = "auto"):
        self.report = set_variant(variant)
        self.variant = self.report.variant
        mi = mitsuba_module()
        self.settings = settings
        s = settings
        lvl = mi.log_level() if hasattr(mi, "log_level") else None
        try:
            mi.set_log_level(mi.LogLevel.Error)
        except Exception:  # noqa: BLE001
            lvl = None
        d = {"type": "scene"}
        self._meshes = []
        self._textures = []
        self._normals: list[VertexNormals | None] = []
        bump_mesh, bump_tex, bump = None, None, (0.0, 1.0)
        if s.gt_normal not in ("shading", "geometric"):
            raise ValueError(f"RenderSettings.gt_normal = {s.gt_normal!r}: expected 'shading' or 'geometric'")
        for k, (verts, faces, uv, mat) in enumerate(meshes):
            tri = triplanar_texture(mat)
            if mat.shading not in ("flat", "smooth"):
                raise ValueError(f"Material.shading = {mat.shading!r}: expected 'flat' or 'smooth'")
            has_bump = mat.bump is not None and mat.bump_mm > 0
            if has_bump and not mat.triplanar_tile_mm > 0:
                raise ValueError("Material.bump needs triplanar_tile_mm > 0 (the bump tile is mapped like the albedo)")
            if has_bump and bump_mesh is not None:
                raise ValueError("Material.bump: at most one mesh of a scene may carry a bump map")
            vn = VertexNormals(verts, faces) if mat.shading == "smooth" else None
            self._normals.append(vn)
            m = build_mesh(f"mesh{k}", verts, faces, uv, mi.load_dict(bsdf_dict(mat, tri)),
                           rest=tri is not None or has_bump, normals=None if vn is None else vn(verts))
            if tri is not None:
                tri.mesh = m
                self._textures.append(tri)
            if has_bump:
                bump_mesh = m
                bump_tex = mi.load_dict(bitmap(mat.bump))
                bump = (float(mat.bump_mm), float(mat.triplanar_tile_mm))
            d[f"mesh{k}"] = m
            self._meshes.append(m)
        film = {"type": "hdrfilm", "width": s.width, "height": s.height, "rfilter": {"type": "box"},
                "pixel_format": "rgb", "component_format": "float32"}
        d["sensor"] = {"type": "simgi_camera", "width_px": s.width, "height_px": s.height, "film": film,
                       "sampler": {"type": "independent", "sample_count": int(s.spp)}}
        self.scene = mi.load_dict(d)
        self.sensor = self.scene.sensors()[0]
        self.gt_sensor = mi.load_dict({"type": "simgi_camera", "width_px": s.width, "height_px": s.height,
                                       "center_only": True, "film": dict(film),
                                       "sampler": {"type": "stratified", "sample_count": 1, "jitter": False}})
        n_l = len(np.asarray(s.lights_cam).reshape(-1, 3))
        self.integrator = mi.load_dict({"type": "simgi_integrator", "mode": s.mode, "max_depth": int(s.max_depth),
                                        "intensity": float(s.intensity), "mu": float(s.mu), "n_lights": n_l,
                                        "emit_radiance": float(s.emit_radiance),
                                        "all_lights": bool(s.all_lights),
                                        "has_glossy": any(m[3].film for m in meshes)})
        self.gt_integrator = mi.load_dict({"type": "simgi_integrator", "mode": "gt", "n_lights": n_l,
                                           "intensity": float(s.intensity), "mu": float(s.mu),
                                           "has_glossy": any(m[3].film for m in meshes),
                                           "gt_normal": s.gt_normal})
        for integ in (self.integrator, self.gt_integrator):
            integ.set_bump(bump_mesh, bump_tex, *bump, only_mesh=len(self._meshes) == 1)
        K, dist, rays = np.asarray(s.K, float), np.asarray(s.dist, float), np.asarray(s.rays, float)
        for sen in (self.sensor, self.gt_sensor):
            sen.set_lens(K, dist, rays)
        self._gt_dirs = None
        self._frozen = None
        if not is_scalar():  # camera-frame unit directions of the exact pixel-centre rays (row-major)
            import drjit as dr

            xy = np.ascontiguousarray(rays[..., :2].reshape(-1, 2)).astype(np.float32)
            x, y = mi.Float(xy[:, 0]), mi.Float(xy[:, 1])
            inv = dr.rsqrt(x * x + y * y + 1)
            self._gt_dirs = (x * inv, y * inv, inv)
            dr.eval(self._gt_dirs)
            me = weakref.ref(self)  # no reference cycle scene -> frozen function -> scene

            def frame(*args):
                return me()._frame_kernels(*args)

            self._frozen = dr.freeze(frame, limit=4)  # LRU: a few layouts (first frames)
        if lvl is not None:
            mi.set_log_level(lvl)

    def _activate(self):
        """Mitsuba with this scene's variant active (another scene may have switched the variant since)."""
        mi = mitsuba_module()
        if mi.variant() != self.variant:
            mi.set_variant(self.variant)
        return mi

    def set_vertices(self, vertices: np.ndarray, mesh_index: int = 0) -> None:
        """Replace the vertex positions of one mesh (a deforming anatomy), keeping its faces and rest state.

        Rebuilds the acceleration structure (its cost: `docs/notes.md`, "Mitsuba render passes"); a
        smooth-shaded mesh also gets the vertex normals of the new positions. Turns the frozen replay of
        :meth:`render` off for this scene, because a recording would hold the old geometry.

        Parameters
        ----------
        vertices : numpy.ndarray
            (m, 3) float positions, mm, world frame (the same count m as the mesh's).
        mesh_index : int
            Which mesh, in the order given to the constructor.

        Raises
        ------
        ValueError
            The vertex count differs from the mesh's.
        """
        mi = self._activate()
        if not hasattr(self, "_scene_params"):
            self._scene_params = mi.traverse(self.scene)
        v = np.ascontiguousarray(np.asarray(vertices, np.float32).ravel())
        key = f"mesh{mesh_index}.vertex_positions"
        if v.size != len(self._scene_params[key]):
            raise ValueError(f"set_vertices: expected {len(self._scene_params[key]) // 3} vertices, got {v.size // 3}")
        self._scene_params[key] = v.tolist() if is_scalar() else mi.Float(v)
        vn = self._normals[mesh_index]
        if vn is not None:
            n = np.ascontiguousarray(vn(v.reshape(-1, 3)).ravel())
            self._scene_params[f"mesh{mesh_index}.vertex_normals"] = n.tolist() if is_scalar() else mi.Float(n)
        self._scene_params.update()
        self._frozen = None  # the geometry changes: no frozen replay (see :meth:`render`)

    def _set_pose(self, T_wc: np.ndarray) -> None:
        """Move both sensors and both integrators' LEDs to the camera pose ``T_wc`` (4, 4), mm."""
        T = np.asarray(T_wc, np.float64)
        self.sensor.set_pose(T)
        self.gt_sensor.set_pose(T)
        self.integrator.set_frame(T, np.asarray(self.settings.lights_cam, float).reshape(-1, 3))
        self.gt_integrator.set_frame(T, np.asarray(self.settings.lights_cam, float).reshape(-1, 3))

    def render_radiance(self, T_wc: np.ndarray, seed: int, center: bool = False) -> np.ndarray:
        """The radiance pass alone.

        Parameters
        ----------
        T_wc : numpy.ndarray
            (4, 4) float camera-to-world pose, mm.
        seed : int
            Sampler seed (its low 31 bits).
        center : bool
            Trace one ray through each exact pixel centre instead of ``spp`` box-filtered samples (no
            antialiasing; for known-answer tests).

        Returns
        -------
        numpy.ndarray
            (H, W, 3) float32 linear radiance.
        """
        mi = self._activate()
        self._set_pose(T_wc)
        sensor = self.gt_sensor if center else self.sensor
        img = np.array(mi.render(self.scene, sensor=sensor, integrator=self.integrator,
                                 seed=int(seed) & 0x7FFFFFFF, spp=1 if center else int(self.settings.spp)),
                       dtype=np.float32)
        return img[..., :3].copy()

    def _gt_launch(self):
        """JIT variants: the ground-truth pass as plain array code (no film, no sampler, no block accumulation).

        The exact pixel-centre rays (fixed in the camera frame, :attr:`_gt_dirs`) are rotated by the current
        (opaque) pose and handed to the GT integrator's ``sample`` directly. Returns the lazy
        :meth:`_gt_pack` arrays, not yet evaluated, so the caller can evaluate them in the same launch as the
        radiance pass."""
        mi = self._activate()
        R, o = self.gt_sensor.R, self.gt_sensor.o
        dc = self._gt_dirs
        d = mi.Vector3f(R[0][0] * dc[0] + R[0][1] * dc[1] + R[0][2] * dc[2],
                        R[1][0] * dc[0] + R[1][1] * dc[1] + R[1][2] * dc[2],
                        R[2][0] * dc[0] + R[2][1] * dc[1] + R[2][2] * dc[2])
        ray = mi.RayDifferential3f(mi.Ray3f(mi.Point3f(o[0], o[1], o[2]), d, 0.0, []))
        _, _, aovs = self.gt_integrator.sample(self.scene, None, ray, None, mi.Bool(True))
        return self._gt_pack(aovs)

    def _gt_pack(self, aovs):
        """The 13 GT AOVs as the final arrays, masked (0 where no surface: depth <= 0) and with the normals
        normalised on the JIT side: 13 arrays (N,) (``aov_names`` order), N = H * W row-major.

        Done on the JIT side so that numpy only stacks the vector quantities: masking strided channels in
        numpy cost about as much as the GT kernel itself (`docs/notes.md`, "Mitsuba render passes")."""
        import drjit as dr

        mi = mitsuba_module()
        n_px = self.settings.width * self.settings.height
        depth = aovs[0]
        hit = depth > 0
        nv = mi.Vector3f(aovs[1], aovs[2], aovs[3])
        nv = nv / dr.maximum(dr.norm(nv), 1e-12)
        out = [dr.select(hit, depth, 0.0)]
        for x in (nv.x, nv.y, nv.z, *aovs[4:13]):
            out.append(dr.select(hit, x, 0.0) + dr.zeros(mi.Float, n_px))  # full width even for literals
        return out

    def _gt_arrays(self, packed) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """numpy copies of the evaluated :meth:`_gt_pack` arrays: depth (H, W), normals, albedo, specular,
        direct (H, W, 3), float32."""
        h, w = self.settings.height, self.settings.width
        ch = [np.asarray(b, dtype=np.float32).reshape(h, w) for b in packed]
        return (ch[0].copy(), *(np.stack(ch[k:k + 3], axis=-1) for k in (1, 4, 7, 10)))

    def _gt_unpack(self, img: np.ndarray):
        """The ground truth of a film image of the GT integrator (16 channels: RGB, then the 13 AOVs), masked
        as :meth:`_gt_pack` does: depth (H, W), normals, albedo, specular, direct (H, W, 3), float32."""
        depth = img[..., 3].copy()
        normals = img[..., 4:7].copy()
        albedo = img[..., 7:10].copy()
        spec = img[..., 10:13].copy()
        direct = img[..., 13:16].copy()
        hit = depth > 0
        nn = np.linalg.norm(normals, axis=-1, keepdims=True)
        normals = np.where(hit[..., None], normals / np.maximum(nn, 1e-12), 0.0).astype(np.float32)
        depth[~hit] = 0
        albedo[~hit] = 0
        spec[~hit] = 0
        direct[~hit] = 0
        return depth, normals, albedo, spec, direct

    def render_gt(self, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The ground-truth pass alone, at the exact pixel centres.

        Parameters
        ----------
        T_wc : numpy.ndarray
            (4, 4) float camera-to-world pose, mm.

        Returns
        -------
        tuple of numpy.ndarray
            float32, 0 where no surface: depth (H, W) mm; normals (H, W, 3); albedo (H, W, 3); specular
            (H, W, 3) = direct glossy (film) radiance; direct (H, W, 3) = direct radiance (every LED, no
            sampling noise).
        """
        mi = self._activate()
        self._set_pose(T_wc)
        if self._gt_dirs is not None:
            import drjit as dr

            packed = self._gt_launch()
            dr.eval(packed)
            return self._gt_arrays(packed)
        img = np.array(mi.render(self.scene, sensor=self.gt_sensor, integrator=self.gt_integrator, seed=0,
                                 spp=1), dtype=np.float32)
        return self._gt_unpack(img)

    def _frame_kernels(self, scene, sensor, gt_sensor, integrator, gt_integrator, gt_dirs, seed):
        """Both passes of one frame (JIT variants): radiance image and the packed GT arrays, evaluated.

        Every JIT input is reachable from the arguments (the pose and LEDs are opaque attributes of the
        plugins, the mesh data belong to the scene), so this function can be frozen (``dr.freeze``): after
        the first frame it is replayed without re-tracing the Python plugins."""
        import drjit as dr

        mi = mitsuba_module()
        aovs = self._gt_launch()
        dr.schedule(aovs)
        img = mi.render(scene, sensor=sensor, integrator=integrator, seed=seed, spp=int(self.settings.spp))
        dr.eval(img, aovs)
        return img, aovs

    def render(self, T_wc: np.ndarray, seed: int, frozen: bool = True) -> RenderOutput:
        """Radiance and ground truth of one view.

        JIT variants: the ground-truth arrays are scheduled before the radiance ``mi.render``, so both
        passes are compiled and launched by the same evaluation (no second film, sampler or render call).
        With ``frozen`` and a static geometry, the two passes run as a frozen function (``dr.freeze``; the
        seed is an opaque ``UInt32``), so frames after the first replay the recorded kernels without tracing
        Python again: bit-identical output, less CPU per frame. After :meth:`set_vertices` the unfrozen path
        is used (the recording would hold the old geometry).

        Parameters
        ----------
        T_wc : numpy.ndarray
            (4, 4) float camera-to-world pose, mm.
        seed : int
            Sampler seed of the radiance pass (its low 31 bits).
        frozen : bool
            Use the frozen function where the scene has one (JIT variants, static geometry).

        Returns
        -------
        RenderOutput
        """
        if self._gt_dirs is None:
            rad = self.render_radiance(T_wc, seed)
            depth, normals, albedo, spec, direct = self.render_gt(T_wc)
            return RenderOutput(rad, spec, depth, normals, albedo, direct)
        mi = self._activate()
        self._set_pose(T_wc)
        seed = int(seed) & 0x7FFFFFFF
        if frozen and self._frozen is not None:
            img, aovs = self._frozen(self.scene, self.sensor, self.gt_sensor, self.integrator, self.gt_integrator,
                                     self._gt_dirs, mi.UInt32(seed))
        else:
            img, aovs = self._frame_kernels(self.scene, self.sensor, self.gt_sensor, self.integrator,
                                            self.gt_integrator, self._gt_dirs, seed)
        rad = np.array(img, dtype=np.float32)[..., :3].copy()
        depth, normals, albedo, spec, direct = self._gt_arrays(aovs)
        return RenderOutput(rad, spec, depth, normals, albedo, direct)

    def bare_render(self, T_wc: np.ndarray, seed: int = 0) -> np.ndarray:
        """Mitsuba's own render of the same meshes: the reference of the overhead benchmark.

        Mitsuba's ``direct`` (preview) or ``path`` integrator (``max_depth + 1``, production) on a pinhole
        ``perspective`` sensor with point lights at the LED positions, same meshes, film and spp, no
        ground-truth pass and no lens distortion.

        Parameters
        ----------
        T_wc : numpy.ndarray
            (4, 4) float camera-to-world pose, mm.
        seed : int
            Sampler seed.

        Returns
        -------
        numpy.ndarray
            (H, W, 3) float32 linear radiance.
        """
        mi = self._activate()
        s = self.settings
        T = np.asarray(T_wc, np.float64)
        if not hasattr(self, "_bare"):
            fov = float(np.degrees(2 * np.arctan((s.width / 2) / float(np.asarray(s.K)[0, 0]))))
            integ = {"type": "direct"} if s.max_depth <= 1 else {"type": "path", "max_depth": int(s.max_depth) + 1}
            d = {"type": "scene", "integrator": integ}
            for k, m in enumerate(self._meshes):
                d[f"mesh{k}"] = m
            for k in range(len(np.asarray(s.lights_cam).reshape(-1, 3))):
                d[f"led{k}"] = {"type": "point", "position": [0.0, 0.0, 0.0],
                                "intensity": {"type": "rgb", "value": float(s.intensity)}}
            d["sensor"] = {"type": "perspective", "fov": fov, "fov_axis": "x",
                           "film": {"type": "hdrfilm", "width": s.width, "height": s.height,
                                    "rfilter": {"type": "box"}, "pixel_format": "rgb"},
                           "sampler": {"type": "independent", "sample_count": int(s.spp)}}
            self._bare = mi.load_dict(d)
            self._bare_params = mi.traverse(self._bare)
        p = self._bare_params
        flip = np.diag([-1.0, -1.0, 1.0, 1.0])  # Mitsuba camera: +x left, +y up, +z forward
        p["sensor.to_world"] = mi.ScalarTransform4f(T @ flip) if is_scalar() else mi.Transform4f(T @ flip)
        lw = np.asarray(s.lights_cam, float).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
        for k, q in enumerate(lw):
            p[f"led{k}.position"] = mi.ScalarPoint3f(*map(float, q)) if is_scalar() else mi.Point3f(*map(float, q))
        p.update()
        return np.array(mi.render(self._bare, seed=int(seed)), dtype=np.float32)


