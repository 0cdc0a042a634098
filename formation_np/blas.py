"""Set the number of BLAS threads at run time (numpy's bundled OpenBLAS), for the CLIs.

The networks here are small (64 units, batches of 130-256): OpenBLAS spreading each matmul over
two threads makes an update ~40 % *slower* on a 2-core machine (measured: 5.0-5.8 ms vs 3.6 ms),
and leaves no core for a second run. The training and benchmark CLIs therefore ask for one
thread unless ``OPENBLAS_NUM_THREADS`` is set. Library code never calls this.
"""
from __future__ import annotations

import ctypes
import glob
import os

import numpy as np


def _openblas():
    here = os.path.dirname(np.__file__)
    for path in glob.glob(os.path.join(here, "..", "numpy.libs", "libscipy_openblas*")) + \
            glob.glob(os.path.join(here, ".dylibs", "libscipy_openblas*")):
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    return None


def set_threads(n: int) -> bool:
    """Ask numpy's OpenBLAS for ``n`` threads; False if this numpy has no such OpenBLAS
    (e.g. MKL or Accelerate builds), in which case nothing changes."""
    if int(n) != n or n < 1:
        raise ValueError(f"BLAS threads must be a positive integer, got {n!r}")
    lib = _openblas()
    if lib is None:
        return False
    for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
                 "openblas_set_num_threads64_", "openblas_set_num_threads"):
        fn = getattr(lib, name, None)
        if fn is not None:
            fn(int(n))
            return True
    return False


def get_threads() -> int | None:
    """The current number of OpenBLAS threads, or None if unknown."""
    lib = _openblas()
    for name in ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
                 "openblas_get_num_threads64_", "openblas_get_num_threads"):
        fn = getattr(lib, name, None) if lib is not None else None
        if fn is not None:
            return int(fn())
    return None


def cli_default(requested: int | None) -> None:
    """What the CLIs do: honour an explicit request, else OPENBLAS_NUM_THREADS, else 1 thread."""
    if requested is not None:
        set_threads(requested)
    elif "OPENBLAS_NUM_THREADS" not in os.environ:
        set_threads(1)
