"""One BLAS/OpenMP thread per process, whatever was imported first.

Bit-identical results need one BLAS thread: multi-threaded reductions change the last bits,
and the thread count is not part of any cache key. The stages' matrices are small, so one
thread is also the fastest. A user's explicit setting wins.

BLAS libraries read OMP_NUM_THREADS / OPENBLAS_NUM_THREADS / MKL_NUM_THREADS when they are
loaded, so setting them is enough before numpy (and scipy.linalg) load, and does nothing for a
library already loaded. `pin_blas_threads` therefore does both: it sets the variables (for the
libraries still to load, and for the processes this one starts) and tells every OpenBLAS
already mapped into this process (numpy's and scipy's bundled copies, found in
/proc/self/maps) to use that many threads, through OpenBLAS's own `*_set_num_threads`. On a
system without /proc (macOS, Windows) only the variables are set: import `pipeline` before
numpy there, or set the variables yourself.

This module imports nothing that loads a BLAS.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

__all__ = ["THREAD_VARIABLES", "loaded_openblas", "pin_blas_threads"]

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# OpenBLAS's setter under the names its builds export: numpy's ILP64 copy
# (scipy_openblas64_), scipy's (scipy_openblas), and plain OpenBLAS builds.
_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
            "openblas_set_num_threads64_", "openblas_set_num_threads")


def loaded_openblas(maps: Path = Path("/proc/self/maps")) -> list[str]:
    """The OpenBLAS shared libraries mapped into this process (empty without /proc)."""
    try:
        text = maps.read_text()
    except OSError:
        return []
    found = set()
    for line in text.splitlines():
        parts = line.split(maxsplit=5)
        if len(parts) == 6 and parts[5].startswith("/") and \
                "openblas" in parts[5].rsplit("/", 1)[-1].lower():
            found.add(parts[5])
    return sorted(found)


def _threads() -> int | None:
    try:
        n = int(os.environ["OPENBLAS_NUM_THREADS"])
    except (KeyError, ValueError):
        return None
    return n if n >= 1 else None


def pin_blas_threads() -> None:
    """Set the thread variables to 1 where unset, and apply OPENBLAS_NUM_THREADS to every
    OpenBLAS already loaded (see the module docstring)."""
    for var in THREAD_VARIABLES:
        os.environ.setdefault(var, "1")
    n = _threads()
    if n is None:
        return
    for path in loaded_openblas():
        try:
            lib = ctypes.CDLL(path)  # already loaded: the same library, not a second copy
        except OSError:
            continue
        for name in _SETTERS:
            setter = getattr(lib, name, None)
            if setter is not None:
                setter.argtypes = [ctypes.c_int]
                setter.restype = None
                setter(n)
                break
