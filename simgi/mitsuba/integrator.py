"""The ``simgi_integrator`` plugin: capsule-LED lighting, path tracing, ground truth and emission modes.

The capsule's LEDs sit millimetres from the camera and light the wall at grazing angles, so they are
evaluated analytically here, not as Mitsuba emitters: each LED at ``p_k`` (axis = the camera's +z)
contributes irradiance ``I * max(cos(theta_k), 0) ** mu / r_k ** 2`` with ``cos(theta_k) = <(x - p_k)/r_k,
z_cam>``, times the BSDF (``f * cos(theta_surface)``), if the shadow ray is unoccluded. For a diffuse wall
of albedo ``rho`` this is ``L = rho / pi * cos(theta_s) * I * cos(theta_led) ** mu / r ** 2`` per LED (the
``1/pi`` is Mitsuba's Lambertian BSDF).

Modes (property ``mode``):

* ``radiance``: ``max_depth`` 1 = direct light only (preview); > 1 = a path tracer (BSDF sampling,
  next-event estimation of the LEDs at every vertex, no Russian roulette) with ``max_depth`` surface
  interactions (production).
* ``gt``: one ray per pixel (the exact pixel centre); no radiance, 13 AOVs (:meth:`SimgiIntegrator.aov_names`):
  the z-depth of the hit in the camera frame (mm), a camera-frame normal flipped towards the camera
  (``gt_normal``: ``shading`` = the normal the BSDF was evaluated with, ``geometric`` = the face normal),
  the diffuse albedo (``bsdf.eval_diffuse_reflectance``), the direct glossy radiance (the film's lobe
  alone, ``BSDFContext.type_mask = GlossyReflection | DeltaReflection``; 0 with the film off) and the
  direct radiance, both from every LED without sampling noise.
* ``emit`` (calibration targets, :mod:`simgi.calib`): every hit returns ``emit_radiance * albedo`` (a
  uniformly self-lit Lambertian target, like a light box); no LEDs.

A bump map (:meth:`SimgiIntegrator.set_bump`) tilts the shading normal at every surface interaction,
radiance and ground truth alike: the blended triplanar slope ``g`` of a unit-height relief tile, projected
onto the tangent plane, ``n' = normalize(n - bump_mm * (g - (g . n) n))``. The geometry is never displaced,
so depth is always that of the triangles. The camera pose and LED positions are opaque JIT variables
(``dr.opaque``), so the compiled kernels are reused from frame to frame. Primary and shadow rays are
traced as coherent packets, as Mitsuba's own integrators trace camera rays, because they are (the shadow
rays all converge on the capsule); the time it saves is in `docs/notes.md`, "Mitsuba render passes".

Imported by :func:`simgi.mitsuba.variant.register_plugins` once a variant is loaded (the class derives from
that variant's ``mi.SamplingIntegrator``).
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from simgi.mitsuba.triplanar import AXES, OFFSETS


class SimgiIntegrator(mi.SamplingIntegrator):
    """LED direct light / path tracing, ground-truth and emission modes (see the module docstring).

    Parameters
    ----------
    props : mitsuba.Properties
        ``mode`` (str, ``radiance`` | ``gt`` | ``emit``); ``max_depth`` (int, surface interactions of a
        path, 1 = direct light only); ``intensity`` (float, LED intensity ``I``: irradiance ``I / r ** 2`` on
        the axis at ``r`` mm);
        ``mu`` (float, exponent of the LED's angular profile ``cos ** mu``); ``emit_radiance`` (float,
        ``emit`` mode's radiance per unit albedo); ``n_lights`` (int, number of LEDs); ``all_lights`` (bool,
        a shadow ray to every LED per sample, else one LED per sample); ``has_glossy`` (bool, some surface
        has a film: the ``gt`` mode then splits off the glossy lobe); ``gt_normal`` (str, ``shading`` |
        ``geometric``).
    """

    def __init__(self, props):
        super().__init__(props)
        self.scalar = mi.variant().startswith("scalar")
        self.mode = str(props.get("mode", "radiance"))  # radiance | gt | emit
        self.max_depth = int(props.get("max_depth", 1))
        self.intensity = float(props.get("intensity", 1.0))
        self.mu = float(props.get("mu", 0.0))
        self.emit_radiance = float(props.get("emit_radiance", 1.0))
        self.n_lights = int(props.get("n_lights", 0))
        self.all_lights = bool(props.get("all_lights", False))
        self.has_glossy = bool(props.get("has_glossy", True))
        self.gt_normal = str(props.get("gt_normal", "shading"))
        self.bump_mm = 0.0
        self.set_frame(np.eye(4), np.zeros((self.n_lights, 3)))

    # The bump mesh is held behind a closure (as in SimgiTriplanar): dr.freeze traverses attributes.
    def set_bump(self, mesh, texture, bump_mm: float, tile_mm: float, only_mesh: bool = True) -> None:
        """Put a triplanar bump map on one mesh.

        Parameters
        ----------
        mesh : mitsuba.Mesh or None
            The mesh, with the ``vertex_rest`` / ``vertex_restn`` attributes; None = no bump map.
        texture : mitsuba.Texture or None
            The slope tile (channels 0, 1 = ``dh/dx, dh/dy`` of a unit-amplitude height field, mm per mm).
        bump_mm : float
            Amplitude of the height field, mm.
        tile_mm : float
            Side of the tile, mm.
        only_mesh : bool
            The scene has no other mesh (skips the per-hit test of which shape was hit).
        """
        self.bump_mm = float(bump_mm) if mesh is not None else 0.0
        self.bump_tex = texture
        self.bump_inv_tile = 1.0 / float(tile_mm)
        self.bump_only_mesh = bool(only_mesh)
        self.__dict__["_bump_mesh_get"] = lambda: mesh

    def _shade(self, si, ray, active):
        """Perturb ``si``'s shading frame by the bump map (see :meth:`set_bump`); ``si`` otherwise as is."""
        if self.bump_mm == 0:
            return si
        mesh = self.__dict__["_bump_mesh_get"]()
        p = mesh.eval_attribute_3("vertex_rest", si, active)
        nr = mesh.eval_attribute_3("vertex_restn", si, active)
        w = dr.abs(nr)
        w = w * w
        w = w * w
        w = w / dr.maximum(w.x + w.y + w.z, 1e-20)
        s2 = mi.SurfaceInteraction3f(si)
        g = [0.0, 0.0, 0.0]
        for k, (a, b) in enumerate(AXES):
            ou, ov = OFFSETS[k]
            s2.uv = mi.Point2f(p[a] * self.bump_inv_tile + ou, p[b] * self.bump_inv_tile + ov)
            c = self.bump_tex.eval(s2, active)
            g[a] = g[a] + w[k] * c[0]
            g[b] = g[b] + w[k] * c[1]
        gv = mi.Vector3f(g[0], g[1], g[2])
        n = si.sh_frame.n
        gs = gv - dr.dot(gv, n) * n
        n2 = dr.normalize(n - self.bump_mm * gs)
        if not self.bump_only_mesh and not self.scalar:
            n2 = dr.select(si.shape == mi.ShapePtr(mesh), n2, n)
        si.sh_frame = mi.Frame3f(n2)
        si.wi = si.to_local(-ray.d)
        return si

    def set_frame(self, T_wc: np.ndarray, lights_cam: np.ndarray) -> None:
        """Move the camera and its LEDs.

        Parameters
        ----------
        T_wc : numpy.ndarray
            (4, 4) float camera-to-world pose (OpenCV camera frame), mm.
        lights_cam : numpy.ndarray
            (n, 3) float LED positions in the camera frame, mm (their axis is the camera's +z).
        """
        T = np.asarray(T_wc, np.float64)
        lw = np.asarray(lights_cam, np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
        if self.scalar:
            def f(v):
                return float(v)
        else:
            def f(v):
                return dr.opaque(mi.Float, float(v))
        self.lights = [mi.Point3f(f(p[0]), f(p[1]), f(p[2])) for p in lw]
        self.axis = mi.Vector3f(f(T[0, 2]), f(T[1, 2]), f(T[2, 2]))
        self.cam_o = mi.Point3f(f(T[0, 3]), f(T[1, 3]), f(T[2, 3]))
        self.cam_R = [mi.Vector3f(f(T[0, c]), f(T[1, c]), f(T[2, c])) for c in range(3)]  # columns

    def aov_names(self):
        """The AOVs of the ``gt`` mode (depth, normal, albedo, specular, direct); none otherwise."""
        if self.mode == "gt":
            return ["depth", "nx", "ny", "nz", "ar", "ag", "ab", "sr", "sg", "sb", "dr", "dg", "db"]
        return []

    def _nee(self, scene, sampler, si, bsdf, ctx, active, ctx_spec=None):
        """Direct radiance from the LEDs at ``si`` (Mitsuba's BSDF eval includes the surface cosine).

        ``all_lights``: every LED, one shadow ray each; else one LED chosen uniformly per sample and
        weighted by the LED count (unbiased; the LEDs are millimetres apart, so the estimate is
        nearly noise-free). With ``ctx_spec``, also returns the glossy-lobe part (same shadow rays);
        ``ctx`` must then select the remaining (diffuse) lobe, and the total is their sum.
        """
        scalar = self.scalar
        total = mi.Spectrum(0.0)
        spec = mi.Spectrum(0.0)
        n = len(self.lights)
        if n == 0:
            return total, spec
        if self.all_lights or n == 1 or self.mode == "gt":
            chosen = [(lp, 1.0) for lp in self.lights]
        else:
            u = sampler.next_1d(active)
            if scalar:
                chosen = [(self.lights[min(int(u * n), n - 1)], float(n))]
            else:
                k = mi.UInt32(dr.minimum(u * n, n - 1))
                lp = self.lights[0]
                for j in range(1, n):
                    lp = dr.select(k == j, self.lights[j], lp)
                chosen = [(lp, float(n))]
        for lp, weight in chosen:
            d = lp - si.p
            r2 = dr.squared_norm(d)
            wl = d * dr.rsqrt(r2)
            cos_led = -dr.dot(wl, self.axis)
            c = dr.maximum(cos_led, 0.0)
            if self.mu == 0:
                prof = dr.select(cos_led > 0, 1.0, 0.0)
            elif self.mu == int(self.mu) and self.mu <= 8:  # exact integer powers without exp/log
                prof = c
                for _ in range(int(self.mu) - 1):
                    prof = prof * c
            else:
                prof = dr.select(cos_led > 0, dr.power(dr.maximum(cos_led, 1e-20), self.mu), 0.0)
            act = active & (prof > 0)
            shadow = si.spawn_ray_to(lp)
            occ = scene.ray_test(shadow, True, act)  # coherent: all converge on the capsule
            vis = act & ((not occ) if scalar else ~occ)
            e = self.intensity * weight * prof / r2
            wo = si.to_local(wl)
            if ctx_spec is None:
                total += dr.select(vis, bsdf.eval(ctx, si, wo, vis) * e, 0.0)
            else:  # ctx: the diffuse lobe only; each lobe evaluated once, total = diffuse + glossy
                s_k = dr.select(vis, bsdf.eval(ctx_spec, si, wo, vis) * e, 0.0)
                spec += s_k
                total += dr.select(vis, bsdf.eval(ctx, si, wo, vis) * e, 0.0) + s_k
        return total, spec

    def sample(self, scene, sampler, ray, medium=None, active=True):
        """Radiance (or the ``gt`` AOVs) along ``ray`` (Mitsuba API: returns spectrum, valid, AOV list)."""
        scalar = self.scalar
        si = scene.ray_intersect(ray, mi.RayFlags.All, True, active)  # coherent: primary rays
        valid = active & si.is_valid()
        if scalar and not valid:
            return mi.Spectrum(0.0), False, [0.0] * len(self.aov_names())
        si = self._shade(si, ray, valid)
        bsdf = si.bsdf(ray)
        if self.mode == "gt":
            rel = si.p - self.cam_o
            pc = mi.Vector3f(dr.dot(rel, self.cam_R[0]), dr.dot(rel, self.cam_R[1]), dr.dot(rel, self.cam_R[2]))
            ng = si.sh_frame.n if self.gt_normal == "shading" else si.n
            nc = mi.Vector3f(dr.dot(ng, self.cam_R[0]), dr.dot(ng, self.cam_R[1]),
                             dr.dot(ng, self.cam_R[2]))
            nc = dr.select(dr.dot(nc, pc) > 0, -nc, nc)
            alb = bsdf.eval_diffuse_reflectance(si, valid)
            z = dr.select(valid, 1.0, 0.0)
            aovs = [pc.z * z, nc.x * z, nc.y * z, nc.z * z, alb[0] * z, alb[1] * z, alb[2] * z]
            # exact direct light through the pixel centre (every LED), and its glossy (film) part
            ctx = mi.BSDFContext()
            ctx_spec = mi.BSDFContext()
            ctx_spec.type_mask = mi.BSDFFlags.GlossyReflection | mi.BSDFFlags.DeltaReflection
            if self.has_glossy:  # _nee adds the glossy lobe to the diffuse one (no lobe evaluated twice)
                ctx.type_mask = mi.BSDFFlags.DiffuseReflection
            direct, spec = self._nee(scene, sampler, si, bsdf, ctx, valid, ctx_spec if self.has_glossy else None)
            aovs += [spec[0], spec[1], spec[2], direct[0], direct[1], direct[2]]
            return mi.Spectrum(0.0), valid, aovs
        if self.mode == "emit":
            alb = bsdf.eval_diffuse_reflectance(si, valid)
            return dr.select(valid, alb * self.emit_radiance, 0.0), valid, []
        ctx = mi.BSDFContext()
        L, _ = self._nee(scene, sampler, si, bsdf, ctx, valid)
        throughput = mi.Spectrum(1.0)
        act = mi.Bool(valid)
        for _depth in range(1, self.max_depth):
            bs, w = bsdf.sample(ctx, si, sampler.next_1d(act), sampler.next_2d(act), act)
            throughput = throughput * w
            act = act & (bs.pdf > 0) & (dr.max(throughput) > 0)
            if scalar and not act:
                break
            ray2 = si.spawn_ray(si.to_world(bs.wo))
            si = scene.ray_intersect(ray2, act)
            act = act & si.is_valid()
            if scalar and not act:
                break
            si = self._shade(si, ray2, act)
            bsdf = si.bsdf(ray2)
            L = L + dr.select(act, throughput * self._nee(scene, sampler, si, bsdf, ctx, act)[0], 0.0)
        return L, valid, []

    def to_string(self):
        return f"SimgiIntegrator[mode={self.mode}, max_depth={self.max_depth}]"


def register() -> None:
    """Register :class:`SimgiIntegrator` as ``simgi_integrator`` with the loaded variant."""
    cls = SimgiIntegrator  # bound now: reloading this module for another variant rebinds the global name
    mi.register_integrator("simgi_integrator", lambda props: cls(props))
