"""Find a libLLVM that Dr.Jit's CPU backend can use, before Dr.Jit is imported.

Dr.Jit 1.5 crashes with LLVM 14 and 15 ("Cannot select ... fminimum"); it needs LLVM >= 16.
Debian's ``libllvm19`` works. :func:`import_mitsuba` is the only way the package loads
Mitsuba/Dr.Jit, so importing ``simtest`` for anything else never loads them.
"""

from __future__ import annotations

import glob
import os
import re
from collections.abc import MutableMapping
from pathlib import Path

from simtest.errors import LLVMNotFoundError, UsageError

MIN_LLVM = 16
_FIX = ("install LLVM >= 16 (Debian/Ubuntu: `apt-get install -y libllvm19`) "
        "or point DRJIT_LIBLLVM_PATH at a libLLVM.so of version >= 16")

_SEARCH = (
    "/usr/lib/x86_64-linux-gnu/libLLVM*.so*",
    "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
    "/usr/lib/llvm-*/lib/libLLVM*.so*",
    "/usr/lib64/libLLVM*.so*",
    "/usr/local/lib/libLLVM*.so*",
    "/opt/homebrew/opt/llvm/lib/libLLVM*.dylib",
    "/usr/local/opt/llvm/lib/libLLVM*.dylib",
)


def llvm_version(path: str | Path) -> int | None:
    """Major version from a libLLVM file name (``libLLVM-19.so``, ``libLLVM.so.19.1``)."""
    name = Path(path).name
    m = re.search(r"libLLVM[-.]?(?:so\.)?(\d+)", name) or re.search(r"(\d+)", name)
    return int(m.group(1)) if m else None


def find_llvm() -> str | None:
    """Path of the newest libLLVM >= 16 on this machine, or None."""
    found: list[tuple[int, str]] = []
    for pattern in _SEARCH:
        for path in glob.glob(pattern):
            v = llvm_version(path)
            if v is not None and v >= MIN_LLVM and os.path.isfile(path):
                found.append((v, path))
    return max(found)[1] if found else None


def configure_llvm(environ: MutableMapping[str, str] = os.environ) -> str:
    """Set ``DRJIT_LIBLLVM_PATH`` in ``environ`` to a usable libLLVM and return it, or raise one line."""
    current = environ.get("DRJIT_LIBLLVM_PATH")
    if current:
        v = llvm_version(current)
        if not os.path.isfile(current):
            raise LLVMNotFoundError(f"DRJIT_LIBLLVM_PATH={current} does not exist: {_FIX}")
        if v is not None and v < MIN_LLVM:
            raise LLVMNotFoundError(f"DRJIT_LIBLLVM_PATH={current} is LLVM {v}, Dr.Jit needs >= 16: {_FIX}")
        return current
    path = find_llvm()
    if path is None:
        raise LLVMNotFoundError(f"no libLLVM >= 16 found: {_FIX}")
    environ["DRJIT_LIBLLVM_PATH"] = path
    return path


_VARIANT = "llvm_ad_mono_polarized"
BACKEND_ENV = "SIMTEST_BACKEND"   # "llvm" (CPU, the default) or "cuda" (an NVIDIA GPU)
BACKENDS = ("llvm", "cuda")


def backend() -> str:
    """The Dr.Jit backend this process runs Mitsuba on: ``$SIMTEST_BACKEND``, default ``llvm``."""
    name = os.environ.get(BACKEND_ENV, "llvm")
    if name not in BACKENDS:
        raise UsageError(f"{BACKEND_ENV}={name}: not a backend; use one of {', '.join(BACKENDS)}")
    return name


def variant_name(variant: str) -> str:
    """``variant`` (named for the CPU, ``llvm_...``) on this process's backend (:func:`backend`)."""
    b = backend()
    return f"{b}_{variant[len('llvm_'):]}" if variant.startswith("llvm_") and b != "llvm" else variant


def cuda_available() -> bool:
    """True when Dr.Jit finds a CUDA device (the driver and a GPU), without selecting a variant."""
    configure_llvm()
    import drjit as dr

    return bool(dr.has_backend(dr.JitBackend.CUDA))


def import_mitsuba(variant: str = _VARIANT):
    """Configure LLVM, import Mitsuba with the given variant (on this process's backend) and return the module."""
    variant = variant_name(variant)
    configure_llvm()
    import mitsuba as mi

    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi
