"""LLVM discovery and variant handling."""

from __future__ import annotations

import os
import subprocess
import sys

import mitsuba as mi
import pytest

import mi_claygs
from mi_claygs import runtime


def _touch(folder, name):
    path = folder / name
    path.write_bytes(b"")
    return path


def test_llvm_version_from_names():
    assert runtime.llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM-19.so") == 19
    assert runtime.llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert runtime.llvm_major("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1") == 14
    assert runtime.llvm_major("/usr/lib/llvm-17/lib/libLLVM.so") == 17
    assert runtime.llvm_major("/opt/homebrew/opt/llvm/lib/libLLVM.18.dylib") == 18
    assert runtime.llvm_major("/usr/lib/libfoo.so") is None


def test_find_prefers_the_newest_usable(tmp_path):
    for name in ("libLLVM-14.so", "libLLVM-15.so.1", "libLLVM-17.so", "libLLVM.so.19.1"):
        _touch(tmp_path, name)
    assert runtime.find_libllvm([str(tmp_path)]).name == "libLLVM.so.19.1"
    old = tmp_path / "old"
    old.mkdir()
    _touch(old, "libLLVM-14.so")
    _touch(old, "libLLVM-15.so")
    assert runtime.find_libllvm([str(old)]) is None


def test_missing_llvm_gives_the_install_line(tmp_path, monkeypatch):
    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    with pytest.raises(runtime.LLVMNotFoundError, match="apt-get install -y libllvm19"):
        runtime.ensure_llvm([str(tmp_path)])
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "libLLVM-19.so"))
    with pytest.raises(runtime.LLVMNotFoundError, match="does not exist"):
        runtime.ensure_llvm([str(tmp_path)])
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(_touch(tmp_path, "libLLVM-15.so")))
    with pytest.raises(runtime.LLVMNotFoundError, match="LLVM 15"):
        runtime.ensure_llvm([str(tmp_path)])


def test_import_fails_at_once_with_one_line_when_no_llvm(tmp_path):
    env = {**os.environ, "DRJIT_LIBLLVM_PATH": str(tmp_path / "missing.so")}
    proc = subprocess.run([sys.executable, "-c", "import mi_claygs"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "libllvm19" in proc.stderr.strip().splitlines()[-1]


def test_register_refuses_unsupported_variants():
    try:
        mi.set_variant("scalar_rgb")
        with pytest.raises(ValueError, match=r"variant 'scalar_rgb' is not supported.*llvm_ad_rgb"):
            mi_claygs.register()
        mi.set_variant("llvm_ad_mono")
        with pytest.raises(ValueError, match="llvm_ad_mono"):
            mi_claygs.register()
        with pytest.raises(ValueError, match="not supported"):
            mi_claygs.set_variant("scalar_spectral")
    finally:
        mi.set_variant("llvm_ad_rgb")
    assert mi_claygs.register() == "llvm_ad_rgb"
    assert mi_claygs.register() == "llvm_ad_rgb"   # repeat-safe


def test_plugins_survive_a_variant_round_trip(variant):
    """Re-registering after switching variants gives working plugins again."""
    mi.set_variant("llvm_ad_mono")
    mi.set_variant(variant)
    mi_claygs.register()
    shape = mi.load_dict({"type": "surfels", "count": 10})
    assert shape.surfel_count() == 10
    integrator = mi.load_dict({"type": "claygs_clay"})
    assert integrator.aov_names() == ["alpha", "depth", "normal.X", "normal.Y", "normal.Z"]
