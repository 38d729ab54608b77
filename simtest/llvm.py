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
    if variant.startswith("llvm_"):
        apply_llvm_target()
    return mi


VECTOR_WIDTH_ENV = "SIMTEST_LLVM_VECTOR_WIDTH"
_TARGET_APPLIED = False


def _jit_core():
    """Dr.Jit's core library (ctypes), for the LLVM target calls its Python module does not expose."""
    import ctypes

    import drjit as dr

    return ctypes.CDLL(str(Path(dr.__file__).parent / "libdrjit-core.so"))


def apply_llvm_target(environ: MutableMapping[str, str] = os.environ) -> None:
    """Compile Dr.Jit's CPU kernels for another vector width when ``$SIMTEST_LLVM_VECTOR_WIDTH`` is set.

    Dr.Jit picks the host's width (8 float32 lanes with AVX2, 16 with AVX-512); another width changes
    the order of its reductions and so the last bits of the path solver's output, as another CPU
    does. This is how one machine checks that a store's numeric fingerprint holds across CPUs
    (:mod:`simtest.fingerprint`). The host's CPU name and features are kept. Once per process,
    before the first kernel is compiled.
    """
    global _TARGET_APPLIED
    value = environ.get(VECTOR_WIDTH_ENV)
    if not value or _TARGET_APPLIED:
        return
    if value not in ("4", "8", "16"):
        raise UsageError(f"{VECTOR_WIDTH_ENV}={value}: not a vector width; use 4, 8 or 16")
    import ctypes

    lib = _jit_core()
    cpu, features = lib._Z19jit_llvm_target_cpuv, lib._Z24jit_llvm_target_featuresv
    cpu.restype = features.restype = ctypes.c_char_p
    set_target = lib._Z19jit_llvm_set_targetPKcS0_j
    set_target.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_uint32]
    set_target(cpu(), features(), int(value))
    _TARGET_APPLIED = True


def llvm_target() -> dict | None:
    """Dr.Jit's LLVM target of this process (CPU name, vector width), or None before Mitsuba is loaded."""
    import ctypes
    import sys

    if "drjit" not in sys.modules:
        return {"vector_width_env": os.environ.get(VECTOR_WIDTH_ENV)}
    try:
        lib = _jit_core()
        cpu, width = lib._Z19jit_llvm_target_cpuv, lib._Z21jit_llvm_vector_widthv
        cpu.restype, width.restype = ctypes.c_char_p, ctypes.c_uint32
        return {"cpu": (cpu() or b"").decode(), "vector_width": int(width()),
                "vector_width_env": os.environ.get(VECTOR_WIDTH_ENV)}
    except (OSError, AttributeError):
        return {"vector_width_env": os.environ.get(VECTOR_WIDTH_ENV)}
