"""The machine a number was measured on, written beside the number.

The same seed gives the same episodes on the same machine class, not on every machine:
the policy's forward pass goes through numpy's OpenBLAS, which picks its kernels by CPU
at run time, and kernels that round differently in the last bit change some of a 30 s
contact-rich episode's outcomes (README "Reproducing a number" measures it). A reader
who gets other numbers can see here whether the machine differs.
"""

from __future__ import annotations

import ctypes
import os
import platform
from functools import cache
from typing import Any

import numpy as np

# numpy's SIMD targets that change which float kernels run (its ufuncs dispatch on them)
_SIMD = ("SSE42", "AVX", "FMA3", "AVX2", "AVX512F", "AVX512_SKX")


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _openblas_core() -> str | None:
    """The kernel family OpenBLAS chose at run time (``Haswell``, ``SkylakeX``, ``Zen``...)."""
    try:
        with open("/proc/self/maps") as f:
            libs = {line.split()[-1] for line in f if "openblas" in line and line.rstrip().endswith(".so")}
    except OSError:
        return None
    for so in sorted(libs):
        try:
            lib = ctypes.CDLL(so)
        except OSError:
            continue
        for name in ("scipy_openblas_get_corename64_", "scipy_openblas_get_corename", "openblas_get_corename"):
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_char_p
                return fn().decode()
    return None


@cache
def machine() -> dict[str, Any]:
    """CPU, numpy's SIMD targets and OpenBLAS's kernels, and the numeric libraries' versions."""
    import mujoco

    feats = np._core._multiarray_umath.__cpu_features__
    return {"cpu": _cpu_model(), "arch": platform.machine(), "numpy": np.__version__, "mujoco": mujoco.__version__,
            "numpy_simd": [k for k in _SIMD if feats.get(k)], "openblas_core": _openblas_core(),
            "openblas_coretype_env": os.environ.get("OPENBLAS_CORETYPE")}
