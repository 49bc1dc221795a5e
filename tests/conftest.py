"""Shared fixtures: the Mitsuba variant (llvm here, cuda where present) and tiny scenes."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import pytest

import mi_claygs


def _variants() -> list[str]:
    out = ["llvm_ad_rgb"]
    try:
        if dr.has_backend(dr.JitBackend.CUDA):
            out.append("cuda_ad_rgb")
    except Exception:  # no CUDA driver
        pass
    return out


@pytest.fixture(params=_variants(), scope="module")
def variant(request) -> str:
    """Sets a JIT variant, registers the plugins and cleans the kernel cache after."""
    mi.set_variant(request.param)
    mi_claygs.register()
    yield request.param
    dr.sync_thread()
    dr.flush_kernel_cache()
    dr.flush_malloc_cache()


@pytest.fixture
def llvm() -> str:
    """The llvm_ad_rgb variant only (for tests about the CPU backend)."""
    mi.set_variant("llvm_ad_rgb")
    mi_claygs.register()
    return "llvm_ad_rgb"
