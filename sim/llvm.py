"""Which libLLVM Mitsuba's llvm_ad_rgb variant runs on: found on this machine, or named by
DRJIT_LIBLLVM_PATH, at least MIN_VERSION (``scripts/bootstrap.sh`` installs libllvm19).

drjit 1.5 aborts the whole process on the first render with libLLVM 14 or 15, so the renderer
(sim/render.py, ``variant``) asks here before drjit ever compiles a kernel, and falls back to
scalar_rgb, naming FAST_LLVM_HINT, when there is none. Standard library only.
"""

from __future__ import annotations

import ctypes
import glob
import os
import re

__all__ = ["FAST_LLVM_HINT", "libllvm_version", "find_libllvm", "usable_libllvm", "host_cpu"]

MIN_VERSION = 16
_LLVM_GLOBS = ("/usr/lib/x86_64-linux-gnu/libLLVM*.so*", "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
               "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib64/libLLVM*.so*",
               "/usr/local/lib/libLLVM*.so*")
FAST_LLVM_HINT = "apt-get update && apt-get install libllvm19"


def libllvm_version(path: str) -> int | None:
    """Major version from a libLLVM file name: libLLVM-15.so.1 -> 15, libLLVM.so.19.1 -> 19."""
    m = re.search(r"libLLVM(?:-(\d+)|\.so\.(\d+))", os.path.basename(path))
    return int(m.group(1) or m.group(2)) if m else None


def find_libllvm(min_version: int = MIN_VERSION) -> str | None:
    """Path of the newest libLLVM >= min_version on this machine, or None."""
    found = [(libllvm_version(p), p) for pattern in _LLVM_GLOBS for p in glob.glob(pattern)]
    good = sorted((v, p) for v, p in found if v is not None and v >= min_version)
    return good[-1][1] if good else None


def usable_libllvm() -> str | None:
    """The libLLVM for drjit: DRJIT_LIBLLVM_PATH when it names one >= MIN_VERSION (or one whose
    name carries no version), else the newest found (:func:`find_libllvm`); None without one."""
    given = os.environ.get("DRJIT_LIBLLVM_PATH")
    return given if given and (libllvm_version(given) or 99) >= MIN_VERSION else find_libllvm()


def host_cpu(path: str | None = None) -> str | None:
    """LLVM's name for this CPU (LLVMGetHostCPUName, e.g. "znver4", "znver5", "skylake-avx512"):
    the target drjit's JIT compiles for, so two machines with the same instruction-set flags but
    another name may render other last bits. None without a usable libLLVM."""
    path = path or usable_libllvm()
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(path)
    except OSError:
        return None
    lib.LLVMGetHostCPUName.restype = ctypes.c_void_p
    name = lib.LLVMGetHostCPUName()
    try:
        return ctypes.string_at(name).decode()
    finally:
        lib.LLVMDisposeMessage(ctypes.c_void_p(name))
