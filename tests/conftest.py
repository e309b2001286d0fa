"""Shared fixtures: external test data, and the Mitsuba variants usable on this machine.

The variants are probed once per test run (in subprocesses, through :func:`simgi.mitsuba.choose_variant`, so
no variant is loaded into the pytest process by the probe). A test that takes ``variant`` runs once per
variant, ``cuda_ad_rgb`` included, and is skipped with the probe's reason where that variant is not usable.
Fixtures used by a single test module live in that module.

Hypothesis draws the same cases on every run of the suite (``derandomize``), so a CI failure reproduces here;
tests marked ``slow`` that set ``derandomize=False`` explore new cases.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("suite", derandomize=True, database=None)
settings.load_profile("suite")

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

#: Every variant simgi can render with, slowest first (the order of the parametrised test ids).
ALL_VARIANTS = ("scalar_rgb", "llvm_ad_rgb", "cuda_ad_rgb")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """../shared/data (external test data); tests that need it skip where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"external test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def variant_status() -> dict[str, tuple[bool, str]]:
    """``{variant: (usable, reason)}`` for every variant in :data:`ALL_VARIANTS`, probed once per run."""
    from simgi.mitsuba import choose_variant

    out = {}
    for v in ALL_VARIANTS:
        try:
            out[v] = (True, choose_variant(v).reason)
        except Exception as e:  # the probe's verdict: not usable here, and why
            out[v] = (False, str(e))
    return out


@pytest.fixture(scope="session")
def usable_variants(variant_status) -> list[str]:
    """The usable variants, in the order of :data:`ALL_VARIANTS` (``scalar_rgb`` always first)."""
    return [v for v in ALL_VARIANTS if variant_status[v][0]]


@pytest.fixture(scope="session")
def fast_variant(variant_status) -> str:
    """The variant of the tests that run once: ``llvm_ad_rgb``, else ``cuda_ad_rgb``, else ``scalar_rgb``."""
    return next(v for v in ("llvm_ad_rgb", "cuda_ad_rgb", "scalar_rgb") if variant_status[v][0])


@pytest.fixture(params=ALL_VARIANTS)
def variant(request, variant_status) -> str:
    """Each Mitsuba variant in turn; skipped, with the probe's reason, where it is not usable."""
    ok, reason = variant_status[request.param]
    if not ok:
        pytest.skip(reason)  # the probe names the variant and why
    return request.param


def analytic_moving_dataset(out: Path, seed: int) -> Path:
    """A complete 3-frame analytic dataset (40x30, a moving plane with per-frame meshes, no Mitsuba) at ``out``."""
    from simgi.config import load_scene
    from simgi.dataset import analytic, render_dataset

    sf, rf = analytic.factories(moving_plane=True)
    render_dataset(load_scene(None, [f"seed={seed}"]), out, frames=3, quiet=True, sequence_factory=sf,
                   renderer_factory=rf)
    return out
