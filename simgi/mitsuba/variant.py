"""Which Mitsuba variant renders: libLLVM discovery, subprocess probing, the choice and its report.

Rules (:func:`choose_variant`): ``cuda_ad_rgb`` where a GPU is usable (``nvidia-smi`` or ``libcuda``
present and a probe render succeeds), ``llvm_ad_rgb`` where a compatible libLLVM (>= 16) is found, else
``scalar_rgb``. Mitsuba's llvm variant *aborts the process* with LLVM 14/15 ("LLVM ERROR: Cannot select ...
fminimum"), so this module

* searches for a libLLVM >= 16 (Debian's libllvm19 works) and sets ``DRJIT_LIBLLVM_PATH`` when it is
  imported, before drjit is, if the user has not set it;
* probes a JIT variant in a *subprocess* (a tiny render) before loading it here, so an abort cannot kill the
  user's process; probe results are cached in memory and in ``~/.cache/simgi/variant_probe.json`` (keyed by
  mitsuba version and library path);
* falls back to ``scalar_rgb`` with one warning on stderr whose first line names ``scalar_rgb`` and the fix
  (:data:`FALLBACK_FIX`; :func:`fallback_message`); ``simgi render`` chooses the variant before it builds
  the scene, so that warning comes before anything else.

An explicit variant that is not usable raises ``ValueError``. :func:`set_variant` loads the chosen variant
and registers simgi's Python plugins with it (:func:`register_plugins`).
"""

from __future__ import annotations

import ctypes.util
import dataclasses
import glob
import hashlib
import importlib
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

#: The variants simgi renders with, fastest first (the order :func:`choose_variant` tries them in).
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
#: The plugin modules, registered in this order by :func:`register_plugins` (each has a ``register()``).
PLUGIN_MODULES = ("simgi.mitsuba.triplanar", "simgi.mitsuba.camera", "simgi.mitsuba.integrator")


# ---------------------------------------------------------------------------------------------------------
# libLLVM discovery and variant probing
# ---------------------------------------------------------------------------------------------------------
def llvm_major(path: str) -> int | None:
    """The LLVM major version encoded in a library path.

    Parameters
    ----------
    path : str
        A library path, e.g. ``/usr/lib/x86_64-linux-gnu/libLLVM-19.so``, ``.../libLLVM.so.19.1`` or
        ``/usr/lib/llvm-19/lib/libLLVM.so``.

    Returns
    -------
    int or None
        The major version (19 for the examples), or None where the path names none.
    """
    name = os.path.basename(path)
    for pat in (r"libLLVM-(\d+)", r"libLLVM\.so\.(\d+)", r"libLLVM\.(\d+)\.dylib"):
        m = re.search(pat, name)
        if m:
            return int(m.group(1))
    m = re.search(r"llvm-(\d+)", path)
    return int(m.group(1)) if m else None


def find_libllvm() -> str | None:
    """The newest libLLVM >= 16 in the usual system places.

    Returns
    -------
    str or None
        The resolved path of the library with the highest major version, or None where none is found.
    """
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
        return p, "found by simgi.mitsuba.find_libllvm"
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
    script = hashlib.sha256(_PROBE_SCRIPT.encode()).hexdigest()[:12]
    return f"{variant}|mitsuba {mv}|{lib}|{mtime}|{sys.executable}|{script}"


def probe_variant(variant: str, use_cache: bool = True, timeout_s: float = 120.0) -> tuple[bool, str]:
    """Try a variant in a subprocess (a tiny render), so that an aborting variant cannot end this process.

    Parameters
    ----------
    variant : str
        A name from :data:`VARIANTS`; ``scalar_rgb`` is usable without a probe.
    use_cache : bool
        Read an earlier verdict from the disk cache (``$XDG_CACHE_HOME/simgi/variant_probe.json``); the
        in-memory cache of this process is always used.
    timeout_s : float
        Limit for the probe subprocess, s.

    Returns
    -------
    tuple of (bool, str)
        ``(usable, detail)``: whether the probe render succeeded, and one line saying how it went.
    """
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
    """Which Mitsuba variant was chosen and why (``simgi doctor`` prints it, the manifest records it).

    Parameters
    ----------
    variant : str
        The chosen variant (``cuda_ad_rgb``, ``llvm_ad_rgb`` or ``scalar_rgb``).
    reason : str
        One line explaining the choice.
    requested : str
        What was asked for (``auto`` or a variant name).
    libllvm : str or None
        The libLLVM used by drjit (``DRJIT_LIBLLVM_PATH``), or None.
    libllvm_origin : str
        Where that path came from.
    tried : tuple of (str, bool, str)
        ``(variant, usable, detail)`` for every variant considered, in order.
    """

    variant: str
    reason: str
    requested: str
    libllvm: str | None
    libllvm_origin: str
    tried: tuple[tuple[str, bool, str], ...]

    def as_dict(self) -> dict:
        """The report as a JSON-ready dict (field name -> value)."""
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
    return (f"simgi: rendering with scalar_rgb, the slow CPU fallback (tens to hundreds of times slower than "
            f"llvm_ad_rgb, see docs/results.md); fix: "
            f"{FALLBACK_FIX}\nsimgi: why no faster variant: {reasons}")


_choice_cache: dict[str, VariantReport] = {}
_warned_fallback = False


def choose_variant(requested: str = "auto") -> VariantReport:
    """Decide the Mitsuba variant without loading it (the rules are in the module docstring).

    The choice is cached per ``requested`` for the life of the process, so every scene of a process renders
    with the same variant and the fallback warning is printed once.

    Parameters
    ----------
    requested : str
        ``auto`` or a name from :data:`VARIANTS`.

    Returns
    -------
    VariantReport

    Raises
    ------
    ValueError
        ``requested`` is unknown, or an explicit variant is not usable here.
    """
    global _warned_fallback
    if requested in _choice_cache:
        return _choice_cache[requested]
    if requested not in ("auto", *VARIANTS):
        raise ValueError(f"render.variant = {requested!r}: expected 'auto' or one of {', '.join(VARIANTS)}")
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
            raise ValueError(f"render.variant = {requested!r} is not usable here: {detail}; "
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
    """The variants usable on this machine.

    Returns
    -------
    list of str
        Names from :data:`VARIANTS`, in that order, whose probe succeeded (``scalar_rgb`` always).
    """
    out = []
    for v in VARIANTS:
        try:
            choose_variant(v)
            out.append(v)
        except ValueError:
            pass
    return out


def mitsuba_module():
    """The ``mitsuba`` module, imported on first use (so importing simgi never loads Mitsuba)."""
    import mitsuba as mi

    return mi


def is_scalar() -> bool:
    """Whether the loaded variant is a scalar one (plain Python floats instead of JIT arrays)."""
    return mitsuba_module().variant().startswith("scalar")


_registered: set[str] = set()


def register_plugins() -> None:
    """Register simgi's Python plugins (:data:`PLUGIN_MODULES`) with the loaded variant, once per variant.

    Each plugin class derives from a class of the loaded variant (``mi.Sensor`` is ``mi.llvm_ad_rgb.Sensor``
    under ``llvm_ad_rgb``), so the plugin modules are imported after the variant is set and re-executed
    (``importlib.reload``) for every further variant, as Mitsuba does with its own Python integrators. Each
    module's ``register()`` binds the class of that execution, so the classes registered with earlier
    variants stay registered there, and scenes of several variants can be used in turn.
    """
    mi = mitsuba_module()
    v = mi.variant()
    if v in _registered:
        return
    for name in PLUGIN_MODULES:
        module = importlib.reload(sys.modules[name]) if name in sys.modules else importlib.import_module(name)
        module.register()
    _registered.add(v)


def set_variant(requested: str = "auto") -> VariantReport:
    """Choose a variant (:func:`choose_variant`), load it in this process and register simgi's plugins.

    Parameters
    ----------
    requested : str
        ``auto`` or a name from :data:`VARIANTS`.

    Returns
    -------
    VariantReport
        The choice (cached: the same object for every call with the same ``requested``).

    Raises
    ------
    ValueError
        As :func:`choose_variant`.
    """
    rep = choose_variant(requested)
    mi = mitsuba_module()
    if mi.variant() != rep.variant:
        mi.set_variant(rep.variant)
    register_plugins()
    return rep


def set_thread_count(threads: int | None) -> None:
    """Limit Dr.Jit's CPU thread pool in this process, if the renderer has already loaded Dr.Jit.

    Parameters
    ----------
    threads : int or None
        Number of worker threads; None leaves the pool as it is. Nothing happens where Dr.Jit is not
        imported yet (a process that renders nothing never loads it).
    """
    dr = sys.modules.get("drjit")
    if threads is not None and dr is not None and hasattr(dr, "set_thread_count"):
        dr.set_thread_count(int(threads))


def versions() -> dict[str, str]:
    """Versions of the libraries the renderer depends on, without loading a variant.

    Returns
    -------
    dict of str to str
        ``python``, ``simgi``, ``mitsuba``, ``drjit``, ``numpy``, ``opencv``, ``trimesh``, ``pyvista`` ->
        version string, or ``not installed``.
    """
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for name, dist in (("simgi", "simgi"), ("mitsuba", "mitsuba"), ("drjit", "drjit"), ("numpy", "numpy"),
                       ("opencv", "opencv-python-headless"), ("trimesh", "trimesh"), ("pyvista", "pyvista")):
        try:
            out[name] = version(dist)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out
