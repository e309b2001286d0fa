"""The Mitsuba 3 backend: variant choice, scene building and rendering (the only module importing mitsuba/drjit).

Variant choice (:func:`choose_variant`)
---------------------------------------
``cuda_ad_rgb`` where a GPU is usable (``nvidia-smi`` or ``libcuda`` present and a probe render succeeds),
``llvm_ad_rgb`` where a compatible libLLVM (>= 16) is found, else ``scalar_rgb``. Mitsuba's llvm variant
*aborts the process* with LLVM 14/15 ("LLVM ERROR: Cannot select ... fminimum"), so this module

* searches for a libLLVM >= 16 (Debian's libllvm19 works) and sets ``DRJIT_LIBLLVM_PATH`` before drjit is
  imported, if the user has not set it;
* probes a JIT variant in a *subprocess* (a tiny render) before loading it here, so an abort cannot kill the
  user's process; probe results are cached in memory and in ``~/.cache/simgi/variant_probe.json`` (keyed by
  mitsuba version and library path);
* falls back to ``scalar_rgb`` with one warning on stderr whose first line names ``scalar_rgb`` and the fix
  (:data:`FALLBACK_FIX`; :func:`fallback_message`); ``simgi render`` chooses the variant before it builds
  the scene, so that warning comes before anything else.

An explicit ``render.variant`` that is not usable raises :class:`simgi.errors.UserError`.

What is rendered (all exact, no resampling)
-------------------------------------------
* Camera: a Python sensor (``simgi_camera``) that generates rays through the Brown-Conrady lens model
  itself. Mitsuba's film coordinate ``x`` (pixel ``i`` covers ``[i, i+1)``) maps to the OpenCV pixel
  coordinate ``u = x - 0.5``. The ray of a film sample is the exact undistorted direction: the float64
  pixel-centre ray (:meth:`simgi.camera.CameraModel.pixel_rays`) refined by 3 Newton steps to the sample's
  sub-pixel position. Camera frame = OpenCV (x right, y down, z forward); the pose ``T_wc`` maps it to the
  world directly (no axis flip is needed because the sensor builds its own rays).
* Lights: the capsule LEDs are evaluated analytically by the integrator (``simgi_integrator``), not as
  Mitsuba emitters: each LED at ``p_k`` (camera frame, axis +z) contributes irradiance
  ``I * max(cos(theta_k), 0) ** mu / r_k ** 2`` with ``cos(theta_k) = <(x - p_k)/r_k, z_cam>``, times the BSDF
  (``f * cos(theta_surface)``), if the shadow ray is unoccluded. For a diffuse wall of albedo ``rho`` this is
  ``L = rho / pi * cos(theta_s) * I * cos(theta_led) ** mu / r ** 2`` per LED (the ``1/pi`` is Mitsuba's
  Lambertian BSDF).
* Surfaces: ``twosided`` wrapper around ``diffuse`` (film off), ``plastic`` (film on, roughness 0) or
  ``roughplastic`` (GGX, film on), with the albedo texture as ``diffuse_reflectance`` (bilinear, repeat),
  looked up either through the mesh uv or (``Material.triplanar_tile_mm > 0``, used for anatomies) by a
  triplanar projection of the periodic tile onto the mesh's rest positions (``simgi_triplanar``: blend
  weights ``|n_rest|^4``, normalised; the three projections offset so they show different patches).
  Shading normals (``Material.shading``): ``flat`` loads the mesh without vertex normals (every facet shaded
  with its face normal); ``smooth`` passes area-weighted vertex normals (:class:`VertexNormals`, seam
  duplicates welded, recomputed when the vertices move), which Mitsuba interpolates across each triangle.
  A bump map (``Material.bump``, ``bump_mm``) then tilts that normal in the integrator (``_shade``, at
  every surface interaction, radiance and GT alike): the blended triplanar slope ``g`` of a unit-height
  relief tile, projected onto the tangent plane, ``n' = normalize(n - bump_mm * (g - (g . n) n))``. Depth
  is always on the triangles (the geometry is never displaced).
  What a pixel then shows (Mitsuba 3 BSDFs, ``eval`` includes ``cos(theta_o)``): film off,
  ``rho / pi * cos(theta_o)``; film on (``roughplastic``, ``nonlinear = false``), the diffuse part is
  ``rho / pi * cos(theta_o) * t(theta_i) * t(theta_o) / (eta^2 * (1 - R_int))`` (``t`` = Mitsuba's
  tabulated rough-dielectric transmittance, ``R_int`` its internal diffuse reflectance) plus the GGX
  glossy lobe of the film. Per-frame camera and LED moves are plain attributes of the Python plugins held as
  opaque JIT variables (``dr.opaque``), so the compiled kernels are reused from frame to frame.
* ``quality = "preview"``: direct light only (max_depth 1). ``production``: a path tracer (BSDF sampling,
  next-event estimation of every LED at every vertex, no Russian roulette) with ``max_depth`` surface
  interactions.
* Ground truth (a second set of rays, 1 per pixel through the exact pixel centre): z-depth of the hit point in
  the camera frame (mm), a normal in the camera frame flipped towards the camera (``RenderSettings.gt_normal``:
  ``shading`` = the normal the BSDF was evaluated with, i.e. the face normal of a flat mesh, the
  interpolated and bump-tilted normal of a smooth one; ``geometric`` = the face normal), the
  diffuse albedo (``bsdf.eval_diffuse_reflectance``).
* Specular part (ground-truth pass): the direct radiance through the exact pixel centre from every LED,
  and its glossy part (the film's specular lobe alone, ``BSDFContext.type_mask = GlossyReflection |
  DeltaReflection``), both without sampling noise. The glossy part is 0 everywhere when the film is off.
* Emission mode (calibration targets): every hit returns ``L0 * albedo`` (a uniformly self-lit
  Lambertian target, like a light box); no LEDs. Used by :mod:`simgi.calib`.
* Distant-light view (:func:`render_distant_light_view`, shape-from-shading known answers): Mitsuba's own
  ``directional`` emitter, ``orthographic`` sensor and ``diffuse`` BSDF, the ``direct`` integrator; no lens,
  no LEDs (Tsai-Shah's assumptions).

Per-frame cost (JIT variants; measured with ``bench/bench_render.py``)
--------------------------------------------------------------------
* The GT pass is plain array code (:meth:`MitsubaScene._gt_launch`: the fixed camera-frame pixel-centre
  directions rotated by the opaque pose, handed to the GT integrator's ``sample``), scheduled so that the
  radiance ``mi.render`` evaluates both passes together: no second film, sampler or render call.
* Primary and shadow rays are traced as coherent (Embree packets), as Mitsuba's own integrators do for
  camera rays: NanEye preview radiance pass 66 -> 40 ms CPU, same hits.
* For a static geometry the two passes run as a frozen function (``dr.freeze``, opaque ``UInt32`` seed):
  after the first frames they are replayed without tracing the Python plugins again (bit-identical).
  :meth:`MitsubaScene.set_vertices` turns this off for the scene.
* What remains over a bare ``mi.render`` is the GT pass itself (one more ray per pixel and a shadow ray
  plus two BSDF evaluations per LED and pixel) and the numpy sensor model.
"""

from __future__ import annotations

import ctypes.util
import dataclasses
import glob
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from simgi.anatomy.normals import VertexNormals, rest_normals
from simgi.errors import UserError
from simgi.material import Material

VARIANTS = ("cuda_ad_rgb", "llvm_ad_rgb", "scalar_rgb")
_LLVM_MIN_MAJOR = 16
_LLVM_GLOBS = (
    "/usr/lib/x86_64-linux-gnu/libLLVM-[0-9][0-9].so",
    "/usr/lib/x86_64-linux-gnu/libLLVM.so.[0-9][0-9]*",
    "/usr/lib/llvm-[0-9][0-9]/lib/libLLVM.so*",
    "/usr/lib/llvm-[0-9][0-9]/lib/libLLVM-[0-9][0-9]*.so*",
    "/usr/lib/*/libLLVM-[0-9][0-9]*.so*",
    "/usr/lib64/libLLVM-[0-9][0-9]*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
)


# ---------------------------------------------------------------------------------------------------------
# libLLVM discovery and variant probing
# ---------------------------------------------------------------------------------------------------------
def llvm_major(path: str) -> int | None:
    """LLVM major version encoded in a library path (``libLLVM-19.so``, ``llvm-19/``, ``libLLVM.so.19.1``)."""
    name = os.path.basename(path)
    for pat in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"libLLVM\.(\d+)\.dylib"):
        m = re.search(pat, name)
        if m:
            return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def find_libllvm() -> str | None:
    """The newest libLLVM >= 16 in the usual places, or None."""
    found: dict[str, int] = {}
    for g in _LLVM_GLOBS:
        for p in glob.glob(g):
            v = llvm_major(p)
            if v is not None and v >= _LLVM_MIN_MAJOR and os.path.isfile(p):
                found.setdefault(os.path.realpath(p), v)
    if not found:
        return None
    return max(found.items(), key=lambda kv: (kv[1], kv[0]))[0]


def _ensure_llvm_env() -> tuple[str | None, str]:
    """Set ``DRJIT_LIBLLVM_PATH`` if unset (must happen before drjit is imported). Returns (path, origin)."""
    cur = os.environ.get("DRJIT_LIBLLVM_PATH")
    if cur:
        return cur, "DRJIT_LIBLLVM_PATH (set by the user)"
    p = find_libllvm()
    if p is not None and "drjit" not in sys.modules:
        os.environ["DRJIT_LIBLLVM_PATH"] = p
        return p, "found by simgi.backend.find_libllvm"
    return p, ("found, but drjit was already imported" if p else "no libLLVM >= 16 found")


_LIBLLVM, _LIBLLVM_ORIGIN = _ensure_llvm_env()

_PROBE_SCRIPT = r"""
import sys
import mitsuba as mi
mi.set_variant(sys.argv[1])
import numpy as np
scene = mi.load_dict({"type": "scene", "integrator": {"type": "direct"},
    "s": {"type": "perspective", "film": {"type": "hdrfilm", "width": 8, "height": 8},
          "sampler": {"type": "independent", "sample_count": 2}},
    "l": {"type": "point", "position": [0, 0, 0], "intensity": {"type": "rgb", "value": 1.0}},
    "r": {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0, 0, 3]),
          "bsdf": {"type": "twosided", "bsdf": {"type": "roughplastic"}}}})
a = np.array(mi.render(scene))
assert np.isfinite(a).all() and a.max() > 0
print("ok", mi.__version__)
"""

_probe_cache: dict[str, tuple[bool, str]] = {}


def _cache_file() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "simgi" / "variant_probe.json"


def _probe_key(variant: str) -> str:
    try:
        from importlib.metadata import version

        mv = version("mitsuba")
    except Exception:  # noqa: BLE001 - metadata may be missing in odd installs
        mv = "?"
    lib = os.environ.get("DRJIT_LIBLLVM_PATH", "")
    mtime = os.path.getmtime(lib) if lib and os.path.exists(lib) else 0
    import hashlib

    script = hashlib.sha256(_PROBE_SCRIPT.encode()).hexdigest()[:12]
    return f"{variant}|mitsuba {mv}|{lib}|{mtime}|{sys.executable}|{script}"


def probe_variant(variant: str, use_cache: bool = True, timeout_s: float = 120.0) -> tuple[bool, str]:
    """Try ``variant`` in a subprocess (a tiny render); returns ``(ok, detail)``. Never aborts this process."""
    if variant == "scalar_rgb":
        return True, "scalar_rgb needs no JIT backend"
    key = _probe_key(variant)
    if key in _probe_cache:
        return _probe_cache[key]
    cf = _cache_file()
    disk: dict = {}
    if use_cache:
        try:
            disk = json.loads(cf.read_text())
            if key in disk:
                res = (bool(disk[key][0]), str(disk[key][1]) + " (cached probe)")
                _probe_cache[key] = res
                return res
        except (OSError, ValueError, KeyError, IndexError, TypeError):
            disk = {}
    try:
        cp = subprocess.run([sys.executable, "-c", _PROBE_SCRIPT, variant], capture_output=True, text=True,
                            timeout=timeout_s, env=dict(os.environ))
        ok = cp.returncode == 0 and "ok" in cp.stdout
        tail = (cp.stderr or cp.stdout).strip().splitlines()[-1:] or [""]
        detail = "probe render succeeded" if ok else f"probe failed (exit {cp.returncode}): {tail[0][:200]}"
    except subprocess.TimeoutExpired:
        ok, detail = False, f"probe timed out after {timeout_s:.0f} s"
    res = (ok, detail)
    _probe_cache[key] = res
    try:
        disk[key] = [ok, detail]
        cf.parent.mkdir(parents=True, exist_ok=True)
        from simgi.io import atomic_write_text

        atomic_write_text(cf, json.dumps(disk, indent=1))
    except OSError:
        pass
    return res


def _gpu_present() -> tuple[bool, str]:
    if shutil.which("nvidia-smi"):
        return True, "nvidia-smi found"
    if ctypes.util.find_library("cuda"):
        return True, "libcuda found"
    return False, "no nvidia-smi / libcuda"


@dataclass(frozen=True)
class VariantReport:
    """Which Mitsuba variant was chosen and why."""

    variant: str
    """The chosen variant (``cuda_ad_rgb``, ``llvm_ad_rgb`` or ``scalar_rgb``)."""
    reason: str
    """One line explaining the choice."""
    requested: str
    """What was asked for (``auto`` or a variant name)."""
    libllvm: str | None
    """The libLLVM used by drjit (``DRJIT_LIBLLVM_PATH``), or None."""
    libllvm_origin: str
    """Where that path came from."""
    tried: tuple[tuple[str, bool, str], ...]
    """``(variant, usable, detail)`` for every variant considered, in order."""

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _llvm_status() -> tuple[bool, str]:
    lib = os.environ.get("DRJIT_LIBLLVM_PATH")
    if not lib:
        return False, f"no libLLVM >= {_LLVM_MIN_MAJOR} found (install Debian's libllvm19)"
    major = llvm_major(lib)
    if major is not None and major < _LLVM_MIN_MAJOR:
        return False, (f"DRJIT_LIBLLVM_PATH={lib} is LLVM {major}; Mitsuba's llvm variant aborts with "
                       f"LLVM < {_LLVM_MIN_MAJOR} (install libllvm19)")
    ok, detail = probe_variant("llvm_ad_rgb")
    return ok, f"{lib}: {detail}"


#: What to do when ``auto`` falls back to ``scalar_rgb`` (the first line of the warning).
FALLBACK_FIX = ("install libLLVM 19 (Debian/Ubuntu: apt install libllvm19, or `make setup`, which does it) or "
                "set DRJIT_LIBLLVM_PATH to a libLLVM >= 16; `simgi doctor` shows what was found")


def fallback_message(tried) -> str:
    """The two-line warning of an ``auto`` choice that fell back to ``scalar_rgb``.

    Parameters
    ----------
    tried : iterable of (variant, usable, detail)
        The variants considered (:attr:`VariantReport.tried`); the unusable ones are listed as the reasons.

    Returns
    -------
    str
        Line 1 names ``scalar_rgb``, says it is slow and gives the fix; line 2 the reasons, one line each
        shortened to its first line.
    """
    reasons = "; ".join(f"{v}: {str(d).strip().splitlines()[0] if str(d).strip() else '?'}"
                        for v, ok, d in tried if not ok)
    return (f"simgi: rendering with scalar_rgb, the slow CPU fallback (about 2x slower than llvm_ad_rgb); fix: "
            f"{FALLBACK_FIX}\nsimgi: why no faster variant: {reasons}")


_choice_cache: dict[str, VariantReport] = {}
_warned_fallback = False


def choose_variant(requested: str = "auto") -> VariantReport:
    """Decide the Mitsuba variant (does not load it). See the module docstring for the rules.

    Raises
    ------
    UserError
        ``requested`` is unknown, or an explicit variant is not usable here.
    """
    global _warned_fallback
    if requested in _choice_cache:
        return _choice_cache[requested]
    if requested not in ("auto", *VARIANTS):
        raise UserError(f"render.variant = {requested!r}: expected 'auto' or one of {', '.join(VARIANTS)}")
    tried: list[tuple[str, bool, str]] = []

    def check(v: str) -> tuple[bool, str]:
        if v == "cuda_ad_rgb":
            gpu, why = _gpu_present()
            ok, detail = probe_variant(v) if gpu else (False, why)
        elif v == "llvm_ad_rgb":
            ok, detail = _llvm_status()
        else:
            ok, detail = True, "always available"
        tried.append((v, ok, detail))
        return ok, detail

    if requested != "auto":
        ok, detail = check(requested)
        if not ok:
            raise UserError(f"render.variant = {requested!r} is not usable here: {detail}; "
                            "use render.variant = 'auto' to fall back automatically")
        rep = VariantReport(requested, f"requested explicitly; {detail}", requested,
                            os.environ.get("DRJIT_LIBLLVM_PATH"), _LIBLLVM_ORIGIN, tuple(tried))
    else:
        chosen, why = "scalar_rgb", ""
        for v in VARIANTS:
            ok, detail = check(v)
            if ok:
                chosen, why = v, detail
                break
        if chosen == "scalar_rgb":
            reasons = "; ".join(f"{v}: {d}" for v, ok, d in tried if not ok)
            why = f"fallback (slow): {reasons}"
            if not _warned_fallback:
                print(fallback_message(tried), file=sys.stderr)
                _warned_fallback = True
        rep = VariantReport(chosen, why, requested, os.environ.get("DRJIT_LIBLLVM_PATH"), _LIBLLVM_ORIGIN,
                            tuple(tried))
    _choice_cache[requested] = rep
    return rep


def available_variants() -> list[str]:
    """Variants usable on this machine (probed; scalar_rgb always)."""
    out = []
    for v in VARIANTS:
        try:
            choose_variant(v)
            out.append(v)
        except UserError:
            pass
    return out


def set_variant(requested: str = "auto") -> VariantReport:
    """Choose (see :func:`choose_variant`), load it in this process and register simgi's plugins."""
    rep = choose_variant(requested)
    mi = _mi()
    if mi.variant() != rep.variant:
        mi.set_variant(rep.variant)
    _register_plugins()
    return rep


def versions() -> dict[str, str]:
    """Versions of the libraries the renderer depends on (without loading a variant)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for name, dist in (("simgi", "simgi"), ("mitsuba", "mitsuba"), ("drjit", "drjit"), ("numpy", "numpy"),
                       ("opencv", "opencv-python-headless"), ("trimesh", "trimesh"), ("pyvista", "pyvista")):
        try:
            out[name] = version(dist)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def _mi():
    import mitsuba as mi

    return mi


# ---------------------------------------------------------------------------------------------------------
# Python plugins: the lens sensor and the LED integrator
# ---------------------------------------------------------------------------------------------------------
_registered: set[str] = set()


def _is_scalar() -> bool:
    return _mi().variant().startswith("scalar")


def _register_plugins() -> None:
    mi = _mi()
    v = mi.variant()
    if v in _registered:
        return
    import drjit as dr

    scalar = v.startswith("scalar")

    class SimgiCamera(mi.Sensor):
        """Brown-Conrady lens sensor: exact rays through any film position (see the module docstring)."""

        def __init__(self, props):
            super().__init__(props)
            self.w = int(props.get("width_px"))
            self.h = int(props.get("height_px"))
            self.center_only = bool(props.get("center_only", False))
            self.fx = self.fy = self.cx = self.cy = 0.0
            self.dist = (0.0,) * 5
            self.table = None
            self.set_pose(np.eye(4))

        def set_lens(self, K: np.ndarray, dist: np.ndarray, rays: np.ndarray) -> None:
            self.fx, self.fy, self.cx, self.cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
            self.skew = float(K[0, 1])
            self.dist = tuple(float(c) for c in dist)
            xy = np.ascontiguousarray(rays[..., :2].reshape(-1, 2))
            if scalar:
                self.table = xy.astype(np.float64)
            else:
                self.table = (mi.Float(xy[:, 0].astype(np.float32)), mi.Float(xy[:, 1].astype(np.float32)))

        def set_pose(self, T_wc: np.ndarray) -> None:
            T = np.asarray(T_wc, np.float64)
            if scalar:
                self.R = [[float(T[r, c]) for c in range(3)] for r in range(3)]
                self.o = [float(T[r, 3]) for r in range(3)]
            else:
                self.R = [[dr.opaque(mi.Float, float(T[r, c])) for c in range(3)] for r in range(3)]
                self.o = [dr.opaque(mi.Float, float(T[r, 3])) for r in range(3)]

        def _lookup(self, idx):
            if scalar:
                x, y = self.table[int(idx)]
                return float(x), float(y)
            return dr.gather(mi.Float, self.table[0], idx), dr.gather(mi.Float, self.table[1], idx)

        def _ray_cam(self, pos):
            xf = pos.x * self.w
            yf = pos.y * self.h
            px = dr.clip(mi.Int32(dr.floor(xf)), 0, self.w - 1)
            py = dr.clip(mi.Int32(dr.floor(yf)), 0, self.h - 1)
            idx = mi.UInt32(py * self.w + px)
            x, y = self._lookup(idx)
            if self.center_only:
                return x, y
            # target distorted normalised coordinates of this sub-pixel film position (OpenCV u = x_film - 0.5)
            yt = (yf - 0.5 - self.cy) / self.fy
            xt = (xf - 0.5 - self.cx - self.skew * yt) / self.fx
            k1, k2, p1, p2, k3 = self.dist
            for _ in range(3):  # Newton from the exact pixel-centre solution (<= 0.5 px away)
                r2 = x * x + y * y
                radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
                dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)
                fx_ = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xt
                fy_ = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yt
                j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
                j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
                j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
                inv_det = 1 / (j11 * j22 - j12 * j12)
                x = x - (j22 * fx_ - j12 * fy_) * inv_det
                y = y - (-j12 * fx_ + j11 * fy_) * inv_det
            return x, y

        def sample_ray(self, time, wavelength_sample, position_sample, aperture_sample, active=True):
            x, y = self._ray_cam(position_sample)
            inv = dr.rsqrt(x * x + y * y + 1)
            dc = (x * inv, y * inv, inv)
            R, o = self.R, self.o
            d = mi.Vector3f(R[0][0] * dc[0] + R[0][1] * dc[1] + R[0][2] * dc[2],
                            R[1][0] * dc[0] + R[1][1] * dc[1] + R[1][2] * dc[2],
                            R[2][0] * dc[0] + R[2][1] * dc[1] + R[2][2] * dc[2])
            ray = mi.Ray3f(mi.Point3f(o[0], o[1], o[2]), d, time, [])
            return ray, mi.Color3f(1.0)

        def sample_ray_differential(self, time, wavelength_sample, position_sample, aperture_sample,
                                    active=True):
            ray, w = self.sample_ray(time, wavelength_sample, position_sample, aperture_sample, active)
            return mi.RayDifferential3f(ray), w

        def bbox(self):
            return mi.ScalarBoundingBox3f()

        def to_string(self):
            return f"SimgiCamera[{self.w}x{self.h}, center_only={self.center_only}]"

    class SimgiIntegrator(mi.SamplingIntegrator):
        """LED direct light / path tracing, ground-truth and emission modes (see the module docstring)."""

        def __init__(self, props):
            super().__init__(props)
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
            """Triplanar bump map on ``mesh`` (None = none): slope tile ``texture``, amplitude ``bump_mm``."""
            self.bump_mm = float(bump_mm) if mesh is not None else 0.0
            self.bump_tex = texture
            self.bump_inv_tile = 1.0 / float(tile_mm)
            self.bump_only_mesh = bool(only_mesh)
            self.__dict__["_bump_mesh_get"] = lambda: mesh

        def _shade(self, si, ray, active):
            """Perturb ``si``'s shading frame by the bump map (see :class:`Material`); ``si`` otherwise as is."""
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
            for k, (a, b) in enumerate(((1, 2), (0, 2), (0, 1))):
                ou, ov = SimgiTriplanar._OFFSETS[k]
                s2.uv = mi.Point2f(p[a] * self.bump_inv_tile + ou, p[b] * self.bump_inv_tile + ov)
                c = self.bump_tex.eval(s2, active)
                g[a] = g[a] + w[k] * c[0]
                g[b] = g[b] + w[k] * c[1]
            gv = mi.Vector3f(g[0], g[1], g[2])
            n = si.sh_frame.n
            gs = gv - dr.dot(gv, n) * n
            n2 = dr.normalize(n - self.bump_mm * gs)
            if not self.bump_only_mesh and not scalar:
                n2 = dr.select(si.shape == mi.ShapePtr(mesh), n2, n)
            si.sh_frame = mi.Frame3f(n2)
            si.wi = si.to_local(-ray.d)
            return si

        def set_frame(self, T_wc: np.ndarray, lights_cam: np.ndarray) -> None:
            T = np.asarray(T_wc, np.float64)
            lw = np.asarray(lights_cam, np.float64).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
            if scalar:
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

    class SimgiTriplanar(mi.Texture):
        """Triplanar projection of a periodic tile onto the mesh's rest positions (see Material)."""

        #: offsets (in tiles) of the three projections, so the planes do not show the same patch
        _OFFSETS = ((0.0, 0.0), (0.37, 0.61), (0.71, 0.23))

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
            get = self.__dict__.get("_mesh_get")
            return get() if get is not None else None

        @mesh.setter
        def mesh(self, m):
            self.__dict__["_mesh_get"] = lambda: m

        def eval(self, si, active=True):
            p = self.mesh.eval_attribute_3("vertex_rest", si, active)
            n = self.mesh.eval_attribute_3("vertex_restn", si, active)
            w = dr.abs(n)
            w = w * w
            w = w * w  # |n|^4: narrow blend zones
            w = w / dr.maximum(w.x + w.y + w.z, 1e-20)
            s2 = mi.SurfaceInteraction3f(si)
            out = mi.Color3f(0.0)
            for k, (a, b) in enumerate(((1, 2), (0, 2), (0, 1))):
                ou, ov = self._OFFSETS[k]
                s2.uv = mi.Point2f(p[a] * self.inv_tile + ou, p[b] * self.inv_tile + ov)
                out += self.inner.eval(s2, active) * w[k]
            return out

        def mean(self):
            return self.mean_value

        def is_spatially_varying(self):
            return True

        def to_string(self):
            return f"SimgiTriplanar[tile={1 / self.inv_tile} mm]"

    mi.register_texture("simgi_triplanar", lambda props: SimgiTriplanar(props))
    mi.register_sensor("simgi_camera", lambda props: SimgiCamera(props))
    mi.register_integrator("simgi_integrator", lambda props: SimgiIntegrator(props))
    _registered.add(v)


# ---------------------------------------------------------------------------------------------------------
# Scene description (numpy side) and the Mitsuba scene
# ---------------------------------------------------------------------------------------------------------
def _bsdf_dict(mat: Material, triplanar=None) -> dict:
    mi = _mi()
    alb = np.asarray(mat.albedo, np.float32)
    if alb.ndim == 1:
        refl = {"type": "rgb", "value": [float(c) for c in alb[:3]]}
    else:
        refl = {"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(alb[..., :3])), "raw": True,
                "filter_type": "nearest" if mat.nearest else "bilinear", "wrap_mode": "repeat"}
        if triplanar is not None:
            refl = triplanar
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


def _mesh(name: str, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None, bsdf, rest: bool = False,
          normals: np.ndarray | None = None):
    mi = _mi()
    v = np.ascontiguousarray(np.asarray(vertices, np.float32).reshape(-1, 3))
    f = np.ascontiguousarray(np.asarray(faces, np.uint32).reshape(-1, 3))
    props = mi.Properties()
    props["bsdf"] = bsdf
    has_uv = uv is not None
    has_n = normals is not None
    m = mi.Mesh(name, len(v), len(f), props=props, has_vertex_normals=has_n, has_vertex_texcoords=has_uv)
    params = mi.traverse(m)
    params["vertex_positions"] = mi.Float(v.ravel()) if not _is_scalar() else v.ravel().tolist()
    params["faces"] = mi.UInt32(f.ravel()) if not _is_scalar() else f.ravel().tolist()
    if has_n:
        nn = np.ascontiguousarray(np.asarray(normals, np.float32).reshape(-1, 3))
        params["vertex_normals"] = mi.Float(nn.ravel()) if not _is_scalar() else nn.ravel().tolist()
    if has_uv:
        t = np.ascontiguousarray(np.asarray(uv, np.float32).reshape(-1, 2))
        params["vertex_texcoords"] = mi.Float(t.ravel()) if not _is_scalar() else t.ravel().tolist()
    params.update()
    if rest:
        n = rest_normals(v, f)
        for attr, arr in (("vertex_rest", v), ("vertex_restn", n)):
            m.add_attribute(attr, 3, arr.ravel().tolist() if _is_scalar() else mi.Float(arr.ravel()))
    return m


@dataclass(frozen=True)
class RenderSettings:
    """How to render: image size, lens, quality."""

    width: int
    height: int
    K: np.ndarray
    """(3, 3) float intrinsics (px)."""
    dist: np.ndarray
    """(5,) Brown-Conrady ``[k1, k2, p1, p2, k3]``."""
    rays: np.ndarray
    """(height, width, 3) float64 exact pixel-centre rays ``(x, y, 1)`` (CameraModel.pixel_rays())."""
    lights_cam: np.ndarray
    """(n, 3) float LED positions, mm, camera frame."""
    intensity: float = 60.0
    mu: float = 1.0
    spp: int = 16
    max_depth: int = 1
    """1 = direct light only (preview); > 1 = path-traced interreflections (production)."""
    all_lights: bool = False
    """Trace a shadow ray to every LED per sample (else one LED per sample, chosen uniformly, weighted)."""
    mode: str = "radiance"
    """``radiance`` (LEDs) or ``emit`` (self-lit target, radiance = emit_radiance * albedo)."""
    emit_radiance: float = 1.0
    gt_normal: str = "shading"
    """Which normal the ground truth holds: ``shading`` (the normal the BSDF was evaluated with: the face
    normal of a flat mesh, the interpolated vertex normal of a smooth one, perturbed by the bump map if
    any) or ``geometric`` (the face normal of the triangle hit, whatever the shading)."""


@dataclass
class RenderOutput:
    """One frame's raw backend output (numpy, float32)."""

    radiance: np.ndarray
    """(H, W, 3) linear radiance, box-filtered over each pixel."""
    specular: np.ndarray
    """(H, W, 3) direct glossy (film) radiance through the exact pixel centre (every LED)."""
    depth_mm: np.ndarray
    """(H, W) camera-frame z of the surface seen through each pixel centre (0 = none)."""
    normals: np.ndarray
    """(H, W, 3) camera-frame unit normals facing the camera (0 = none): the shading or the geometric
    normal (:attr:`RenderSettings.gt_normal`)."""
    albedo: np.ndarray
    """(H, W, 3) diffuse albedo at each pixel centre's hit (0 = none)."""
    direct: np.ndarray
    """(H, W, 3) direct radiance (diffuse + glossy, every LED) through the exact pixel centre."""


class MitsubaScene:
    """A Mitsuba scene of one or more meshes seen by the simgi lens camera under the capsule LEDs.

    Built once; :meth:`render` moves the camera and LEDs (``T_wc``) per frame; :meth:`set_vertices`
    updates a mesh's vertex positions (costs a BVH rebuild).

    Parameters
    ----------
    meshes : list of (vertices (m, 3) float mm world, faces (k, 3) int, uv (m, 2) float or None, Material)
    settings : RenderSettings
    variant : str, ``auto`` or a variant name.
    """

    def __init__(self, meshes, settings: RenderSettings, variant: str = "auto"):
        self.report = set_variant(variant)
        self.variant = self.report.variant
        mi = _mi()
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
            tri = None
            if mat.triplanar_tile_mm > 0 and np.asarray(mat.albedo).ndim == 3:
                inner = mi.load_dict({"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(
                    np.asarray(mat.albedo, np.float32)[..., :3])), "raw": True, "filter_type": "bilinear",
                    "wrap_mode": "repeat"})
                tri = mi.load_dict({"type": "simgi_triplanar", "inner": inner,
                                    "tile_mm": float(mat.triplanar_tile_mm),
                                    "mean_value": float(np.mean(mat.albedo))})
            if mat.shading not in ("flat", "smooth"):
                raise ValueError(f"Material.shading = {mat.shading!r}: expected 'flat' or 'smooth'")
            has_bump = mat.bump is not None and mat.bump_mm > 0
            if has_bump and not mat.triplanar_tile_mm > 0:
                raise ValueError("Material.bump needs triplanar_tile_mm > 0 (the bump tile is mapped like the albedo)")
            if has_bump and bump_mesh is not None:
                raise ValueError("Material.bump: at most one mesh of a scene may carry a bump map")
            vn = VertexNormals(verts, faces) if mat.shading == "smooth" else None
            self._normals.append(vn)
            m = _mesh(f"mesh{k}", verts, faces, uv, mi.load_dict(_bsdf_dict(mat, tri)),
                      rest=tri is not None or has_bump, normals=None if vn is None else vn(verts))
            if tri is not None:
                tri.mesh = m
                self._textures.append(tri)
            if has_bump:
                bump_mesh = m
                bump_tex = mi.load_dict({"type": "bitmap", "bitmap": mi.Bitmap(np.ascontiguousarray(
                    np.asarray(mat.bump, np.float32)[..., :3])), "raw": True, "filter_type": "bilinear",
                    "wrap_mode": "repeat"})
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
        if not _is_scalar():  # camera-frame unit directions of the exact pixel-centre rays (row-major)
            import drjit as dr

            xy = np.ascontiguousarray(rays[..., :2].reshape(-1, 2)).astype(np.float32)
            x, y = mi.Float(xy[:, 0]), mi.Float(xy[:, 1])
            inv = dr.rsqrt(x * x + y * y + 1)
            self._gt_dirs = (x * inv, y * inv, inv)
            dr.eval(self._gt_dirs)
            import weakref

            me = weakref.ref(self)  # no reference cycle scene -> frozen function -> scene

            def frame(*args):
                return me()._frame_kernels(*args)

            self._frozen = dr.freeze(frame, limit=4)  # LRU: a few layouts (first frames)
        if lvl is not None:
            mi.set_log_level(lvl)

    def _activate(self):
        """Mitsuba with this scene's variant active (another scene may have switched the variant since)."""
        mi = _mi()
        if mi.variant() != self.variant:
            mi.set_variant(self.variant)
        return mi

    def set_vertices(self, vertices: np.ndarray, mesh_index: int = 0) -> None:
        """Replace the vertex positions of mesh ``mesh_index``: (m, 3) float, mm, world (same count).

        Rebuilds the acceleration structure (about 90 ms per 80k faces on 2 cores); a smooth-shaded mesh also
        gets the vertex normals of the new positions."""
        mi = self._activate()
        if not hasattr(self, "_scene_params"):
            self._scene_params = mi.traverse(self.scene)
        v = np.ascontiguousarray(np.asarray(vertices, np.float32).ravel())
        key = f"mesh{mesh_index}.vertex_positions"
        if v.size != len(self._scene_params[key]):
            raise ValueError(f"set_vertices: expected {len(self._scene_params[key]) // 3} vertices, got {v.size // 3}")
        self._scene_params[key] = v.tolist() if _is_scalar() else mi.Float(v)
        vn = self._normals[mesh_index]
        if vn is not None:
            n = np.ascontiguousarray(vn(v.reshape(-1, 3)).ravel())
            self._scene_params[f"mesh{mesh_index}.vertex_normals"] = n.tolist() if _is_scalar() else mi.Float(n)
        self._scene_params.update()
        self._frozen = None  # the geometry changes: no frozen replay (see :meth:`render`)

    def _set_pose(self, T_wc: np.ndarray) -> None:
        T = np.asarray(T_wc, np.float64)
        self.sensor.set_pose(T)
        self.gt_sensor.set_pose(T)
        self.integrator.set_frame(T, np.asarray(self.settings.lights_cam, float).reshape(-1, 3))
        self.gt_integrator.set_frame(T, np.asarray(self.settings.lights_cam, float).reshape(-1, 3))

    def render_radiance(self, T_wc: np.ndarray, seed: int, center: bool = False) -> np.ndarray:
        """Radiance (H, W, 3) float32 for camera pose ``T_wc`` (4, 4), ``spp`` samples box-filtered per pixel.

        ``center=True`` traces one ray through each exact pixel centre instead of ``spp`` box-filtered
        samples (no antialiasing; for known-answer tests)."""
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
        normalised on the JIT side: 13 arrays (N,) (``aov_names`` order), N = H * W row-major, so that numpy
        only stacks the vector quantities (writing 13 strided channels into one (H, W, 16) array and masking
        them in numpy cost about as much as the GT kernel at 720x480)."""
        import drjit as dr

        mi = _mi()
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
        """Ground truth at the exact pixel centres, float32: depth (H, W), normals (H, W, 3), albedo (H, W, 3),
        specular (H, W, 3) = direct glossy (film) radiance, direct (H, W, 3) = direct radiance (every LED,
        no sampling noise)."""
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

        mi = _mi()
        aovs = self._gt_launch()
        dr.schedule(aovs)
        img = mi.render(scene, sensor=sensor, integrator=integrator, seed=seed, spp=int(self.settings.spp))
        dr.eval(img, aovs)
        return img, aovs

    def render(self, T_wc: np.ndarray, seed: int, frozen: bool = True) -> RenderOutput:
        """Radiance and ground truth of one view.

        JIT variants: the ground-truth arrays are scheduled before the radiance ``mi.render``, so both
        passes are compiled and launched by the same evaluation (no second film, sampler or render call).
        With ``frozen`` (default) and a static geometry, the two passes run as a frozen function
        (``dr.freeze``; the seed is an opaque ``UInt32``), so frames after the first replay the recorded
        kernels without tracing Python again: bit-identical output, less CPU per frame. After
        :meth:`set_vertices` the unfrozen path is used (the recording would hold the old geometry)."""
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
        """Mitsuba's own integrator (``direct`` for preview, ``path`` with ``max_depth + 1`` for production) on
        a pinhole ``perspective`` sensor with point lights at the LED positions, same meshes, film and spp,
        no ground-truth pass: the reference for the overhead benchmark."""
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
        p["sensor.to_world"] = mi.ScalarTransform4f(T @ flip) if _is_scalar() else mi.Transform4f(T @ flip)
        lw = np.asarray(s.lights_cam, float).reshape(-1, 3) @ T[:3, :3].T + T[:3, 3]
        for k, q in enumerate(lw):
            p[f"led{k}.position"] = mi.ScalarPoint3f(*map(float, q)) if _is_scalar() else mi.Point3f(*map(float, q))
        p.update()
        return np.array(mi.render(self._bare, seed=int(seed)), dtype=np.float32)


# ---------------------------------------------------------------------------------------------------------
# Known-answer view for shape from shading: distant light, orthographic camera, Lambertian surface
# ---------------------------------------------------------------------------------------------------------
@dataclass
class DistantLightView:
    """One orthographic view under a distant light (:func:`render_distant_light_view`), numpy float32."""

    radiance: np.ndarray
    """(H, W, 3) linear radiance, ``spp`` samples box-filtered over each pixel (Mitsuba ``direct``)."""
    depth_mm: np.ndarray
    """(H, W) camera-frame z of the surface hit by the ray through each exact pixel centre, mm (0 = none)."""
    normals: np.ndarray
    """(H, W, 3) camera-frame shading normals at the pixel-centre hits, flipped towards the camera (0 = none)."""
    variant: str
    """The Mitsuba variant that rendered it."""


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
    vertices : (m, 3) float, mm, camera frame (z > 0).
    faces : (k, 3) int, triangle vertex indices.
    albedo : float in [0, 1], diffuse reflectance (grey).
    light_dir_cam : (3,) float, direction from the surface towards the light, camera frame (normalised here);
        for Tsai-Shah's slant/tilt it is ``(cos(tilt) sin(slant), sin(tilt) sin(slant), -cos(slant))``.
    width, height : int, image size, px.
    pixel_size_mm : float > 0, side of a (square) pixel on the image plane, mm.
    spp : int, samples per pixel of the radiance pass.
    irradiance : float, irradiance of the directional emitter on a surface facing it (W / m^2 units of Mitsuba).
    vertex_normals : (m, 3) float or None, smooth-shading normals (e.g. the exact ones of a tessellated
        sphere); None = flat shading with the face normals.
    seed : int, sampler seed of the radiance pass.
    variant : str, ``auto`` (simgi's choice, :func:`choose_variant`) or a variant name.

    Returns
    -------
    DistantLightView
    """
    rep = set_variant(variant)
    mi = _mi()
    if width < 1 or height < 1 or not pixel_size_mm > 0:
        raise ValueError(f"render_distant_light_view: width {width}, height {height}, pixel_size_mm "
                         f"{pixel_size_mm}: expected positive values")
    ld = np.asarray(light_dir_cam, np.float64).reshape(3)
    ld = ld / np.linalg.norm(ld)
    v = np.ascontiguousarray(np.asarray(vertices, np.float32).reshape(-1, 3))
    f = np.ascontiguousarray(np.asarray(faces, np.uint32).reshape(-1, 3))
    scalar = _is_scalar()

    def buf(a, kind):
        return a.ravel().tolist() if scalar else kind(a.ravel())

    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "twosided", "bsdf": {"type": "diffuse",
                                                               "reflectance": {"type": "rgb", "value": float(albedo)}}})
    has_n = vertex_normals is not None
    mesh = mi.Mesh("sfs_mesh", len(v), len(f), props=props, has_vertex_normals=has_n)
    params = mi.traverse(mesh)
    params["vertex_positions"] = buf(v, mi.Float)
    params["faces"] = buf(f, mi.UInt32)
    if has_n:
        n = np.asarray(vertex_normals, np.float64).reshape(-1, 3)
        n = (n / np.linalg.norm(n, axis=1, keepdims=True)).astype(np.float32)
        params["vertex_normals"] = buf(np.ascontiguousarray(n), mi.Float)
    params.update()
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
