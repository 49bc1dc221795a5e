"""Runtime set-up: a usable libLLVM and the check of a Mitsuba variant (below everything:
:mod:`mi_claygs.registration` sets the variant and registers the plugins).

Dr.Jit 1.5 aborts ("LLVM ERROR: Cannot select ... fminimum") on the first
kernel that uses min/max when it runs on LLVM 14 or 15, the versions Debian 12
ships by default. :func:`ensure_llvm` looks for a libLLVM >= 16 and points
Dr.Jit at it through ``DRJIT_LIBLLVM_PATH`` *before* Dr.Jit starts its LLVM
backend. This is the one place in the package that reads the environment at
import time.
"""

from __future__ import annotations

import glob
import os
import re
from pathlib import Path
from typing import Iterable, Sequence

#: Oldest LLVM major version Dr.Jit 1.5 runs correctly on.
MIN_LLVM_MAJOR = 16

#: The one-line fix printed when no usable libLLVM is found.
LLVM_FIX = (
    "install Debian's libllvm19 (`apt-get install -y libllvm19`) or point "
    "DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= 16"
)

#: Folders searched for libLLVM, in order.
DEFAULT_SEARCH_DIRS: tuple[str, ...] = (
    "/usr/lib/x86_64-linux-gnu",
    "/usr/lib/aarch64-linux-gnu",
    "/usr/lib64",
    "/usr/lib",
    "/usr/local/lib",
    "/usr/lib/llvm-*/lib",
    "/opt/homebrew/opt/llvm/lib",
    "/usr/local/opt/llvm/lib",
)

#: Variants the package supports (JIT + AD + RGB); the first is the default.
SUPPORTED_VARIANTS: tuple[str, ...] = ("llvm_ad_rgb", "cuda_ad_rgb")

_VERSION_PATTERNS = (
    re.compile(r"libLLVM-(\d+)(?:\.\d+)*\.(?:so|dylib)"),   # libLLVM-19.so(.1)
    re.compile(r"libLLVM\.so\.(\d+)"),                      # libLLVM.so.19.1
    re.compile(r"libLLVM\.(\d+)(?:\.\d+)*\.dylib"),         # libLLVM.19.dylib
    re.compile(r"llvm-(\d+)/lib/libLLVM"),                   # llvm-19/lib/libLLVM.so
)


class VariantError(ValueError):
    """The Mitsuba variant asked for cannot run on this machine."""


class LLVMNotFoundError(ImportError):
    """No libLLVM >= 16 could be found for Dr.Jit's LLVM backend."""


def llvm_major(path: str | os.PathLike) -> int | None:
    """Major LLVM version encoded in a libLLVM file name, or ``None``."""
    text = str(path)
    for pattern in _VERSION_PATTERNS:
        match = pattern.search(text)
        if match:
            return int(match.group(1))
    return None


def find_libllvm(search_dirs: Iterable[str] = DEFAULT_SEARCH_DIRS,
                 *, min_major: int = MIN_LLVM_MAJOR) -> Path | None:
    """Finds the newest libLLVM of at least ``min_major`` in ``search_dirs``.

    Args:
        search_dirs: folders (glob patterns allowed) to look in.
        min_major: oldest acceptable LLVM major version.

    Returns:
        The path of the newest acceptable library, or ``None`` if there is none.
    """
    best: tuple[int, Path] | None = None
    for pattern in search_dirs:
        for folder in sorted(glob.glob(pattern)):
            for name in sorted(glob.glob(os.path.join(folder, "libLLVM*"))):
                major = llvm_major(name)
                if major is None:
                    major = llvm_major(os.path.realpath(name))
                if major is None or major < min_major or not os.path.isfile(name):
                    continue
                if best is None or major > best[0]:
                    best = (major, Path(name))
    return None if best is None else best[1]


def ensure_llvm(search_dirs: Sequence[str] = DEFAULT_SEARCH_DIRS) -> Path:
    """Makes sure Dr.Jit will load a libLLVM >= 16, or fails with the fix.

    Respects a ``DRJIT_LIBLLVM_PATH`` the user set (it must name an existing
    file of a usable version). Otherwise sets it to the newest library found.

    Raises:
        LLVMNotFoundError: no usable libLLVM; the message says what to install.
    """
    user = os.environ.get("DRJIT_LIBLLVM_PATH")
    if user:
        major = llvm_major(user) or llvm_major(os.path.realpath(user))
        if not os.path.isfile(user):
            raise LLVMNotFoundError(
                f"mi_claygs: DRJIT_LIBLLVM_PATH={user!r} does not exist; {LLVM_FIX}.")
        if major is not None and major < MIN_LLVM_MAJOR:
            raise LLVMNotFoundError(
                f"mi_claygs: DRJIT_LIBLLVM_PATH={user!r} is LLVM {major}, which makes "
                f"Dr.Jit 1.5 abort; {LLVM_FIX}.")
        return Path(user)
    found = find_libllvm(search_dirs)
    if found is None:
        raise LLVMNotFoundError(
            f"mi_claygs: no libLLVM >= {MIN_LLVM_MAJOR} found (Dr.Jit 1.5 aborts on "
            f"LLVM 14/15); {LLVM_FIX}.")
    os.environ["DRJIT_LIBLLVM_PATH"] = str(found)
    return found


def check_variant(variant: str | None = None) -> str:
    """Validates that ``variant`` (default: the active one) is supported.

    Raises:
        ValueError: for scalar, non-AD, spectral or polarized variants, or none set.
    """
    import mitsuba as mi

    variant = variant if variant is not None else mi.variant()
    if variant is None:
        raise ValueError(
            "mi_claygs: no Mitsuba variant is set; call mi.set_variant('llvm_ad_rgb') "
            "(or 'cuda_ad_rgb') first, or use mi_claygs.set_variant().")
    if variant not in SUPPORTED_VARIANTS:
        raise ValueError(
            f"mi_claygs: variant {variant!r} is not supported: the plugins need a JIT "
            f"variant with autodiff and RGB colour; use one of {list(SUPPORTED_VARIANTS)} "
            f"(mi.set_variant('llvm_ad_rgb')).")
    if variant.startswith("llvm"):
        import drjit as dr

        major = dr.detail.llvm_version()[0]
        if major < MIN_LLVM_MAJOR:
            raise LLVMNotFoundError(
                f"mi_claygs: Dr.Jit is running on LLVM {major}, which aborts on min/max "
                f"kernels; {LLVM_FIX}, then restart Python.")
    return variant
