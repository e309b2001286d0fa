"""The Mitsuba 3 renderer: the only part of simgi that imports mitsuba or drjit.

Everything else (geometry, motion, appearance, the sensor model) is numpy, so it runs and is tested without
a renderer, and importing this package loads neither library: they are imported when a scene is built.

* :mod:`~simgi.mitsuba.variant`: which variant renders (cuda, llvm or scalar), libLLVM discovery, probing.
* :mod:`~simgi.mitsuba.scene`: :class:`MitsubaScene`, the scene of a view and its two passes (radiance and
  exact ground truth); :mod:`~simgi.mitsuba.meshes` builds its meshes, BSDFs and textures.
* simgi's Mitsuba plugins, registered with each variant by :func:`~simgi.mitsuba.variant.set_variant`:
  :mod:`~simgi.mitsuba.camera` (``simgi_camera``, exact lens rays), :mod:`~simgi.mitsuba.integrator`
  (``simgi_integrator``, capsule LEDs and ground truth), :mod:`~simgi.mitsuba.triplanar`
  (``simgi_triplanar``, the texture that follows the tissue).
* :mod:`~simgi.mitsuba.distant`: known-answer views for shape from shading.
"""

from simgi.mitsuba.distant import DistantLightView, render_distant_light_view
from simgi.mitsuba.scene import MitsubaScene, RenderOutput, RenderSettings
from simgi.mitsuba.variant import (
    FALLBACK_FIX,
    VARIANTS,
    VariantReport,
    available_variants,
    choose_variant,
    fallback_message,
    find_libllvm,
    llvm_major,
    probe_variant,
    set_thread_count,
    set_variant,
    versions,
)

__all__ = ["DistantLightView", "FALLBACK_FIX", "MitsubaScene", "RenderOutput", "RenderSettings", "VARIANTS",
           "VariantReport", "available_variants", "choose_variant", "fallback_message", "find_libllvm",
           "llvm_major", "probe_variant", "render_distant_light_view", "set_thread_count", "set_variant",
           "versions"]
