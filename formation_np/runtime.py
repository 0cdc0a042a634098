"""Two process-wide speed settings for the CLIs: BLAS threads and the memory allocator.

BLAS threads. The networks here are small (64 units, batches of 130-256): OpenBLAS spreading
each matmul over two threads makes an update ~40 % *slower* on a 2-core machine (measured:
5.0-5.8 ms vs 3.6 ms), and leaves no core for a second run. The training and benchmark CLIs
therefore ask for one thread unless ``OPENBLAS_NUM_THREADS`` is set.

Allocator. glibc hands every freed block above its threshold (128 KB at first) back to the
kernel, so the next array of that size arrives as fresh pages that fault in one by one; a
(256, 4, 20) observation is 160 KB. :func:`keep_freed_memory` raises the thresholds so that such
temporaries are reused (measured: an environment step at B = 256 from 0.80 to 0.64-0.67 ms,
p10). Nothing else about the numbers changes. Library code never calls either function (the
approximators' worker process of :mod:`formation_np.parallel` is not library code in this
sense: it is a process of our own, and keeps freed memory as the CLIs do).
"""
from __future__ import annotations

import ctypes
import functools
import glob
import os

import numpy as np


@functools.lru_cache(maxsize=None)
def _openblas():
    """numpy's OpenBLAS library, loaded once (the learner asks for the thread count often)."""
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


def keep_freed_memory(mmap_threshold: int = 64 << 20, trim_threshold: int = 256 << 20,
                      top_pad: int = 16 << 20) -> bool:
    """Ask glibc's malloc to keep freed memory for reuse (``mallopt``); False where there is no
    glibc (macOS, Windows, musl), in which case nothing changes. Sizes in bytes: blocks above
    ``mmap_threshold`` still come straight from the kernel (the replay buffer)."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3            # glibc's malloc.h
    return all(mallopt(k, int(v)) == 1 for k, v in ((M_MMAP_THRESHOLD, mmap_threshold),
                                                    (M_TRIM_THRESHOLD, trim_threshold),
                                                    (M_TOP_PAD, top_pad)))


def cli_default(requested: int | None) -> None:
    """What the CLIs do: keep freed memory; BLAS threads as requested, else OPENBLAS_NUM_THREADS,
    else 1."""
    keep_freed_memory()
    if requested is not None:
        set_threads(requested)
    elif "OPENBLAS_NUM_THREADS" not in os.environ:
        set_threads(1)
