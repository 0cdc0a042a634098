"""Two process-wide speed settings for the CLIs: BLAS threads and the memory allocator.

BLAS threads. The networks here are small (64 units, batches of 130-256): OpenBLAS spreading
each matmul over two threads makes an update ~40 % *slower* on a 2-core machine (measured:
5.0-5.8 ms vs 3.6 ms), and leaves no core for a second run. The training and benchmark CLIs
therefore ask for one thread unless ``OPENBLAS_NUM_THREADS`` is set to a count in
[1, ``MAX_BLAS_THREADS``]. A count is an integer in [1, ``MAX_BLAS_THREADS``] = [1, 256] (far
more than a workstation's cores; OpenBLAS itself caps the count at the maximum it was built
for, 64 in numpy's wheels); ``--blas-threads`` outside it is refused, and a garbage
``OPENBLAS_NUM_THREADS`` (``abc``, ``0``, ``1e20``: OpenBLAS then silently takes every core) is
ignored with one note line on stderr, and one thread is used (an empty one counts as unset).

Allocator. glibc hands every freed block above its threshold (128 KB at first) back to the
kernel, so the next array of that size arrives as fresh pages that fault in one by one; a
(256, 4, 20) observation is 160 KB. :func:`keep_freed_memory` raises the thresholds so that such
temporaries are reused (measured: an environment step at B = 256 from 0.80 to 0.64-0.67 ms,
p10). Nothing else about the numbers changes. Library code never calls either function (the
approximators' worker process of :mod:`formation_np.learners.worker` is not library code in this
sense: it is a process of our own, and keeps freed memory as the CLIs do).
"""
from __future__ import annotations

import ctypes
import functools
import glob
import os
import sys

import numpy as np

#: the largest BLAS thread count a CLI or :func:`set_threads` accepts
MAX_BLAS_THREADS = 256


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
    (e.g. MKL or Accelerate builds), in which case nothing changes. ValueError unless ``n`` is
    an integer in [1, ``MAX_BLAS_THREADS``] (a larger one would overflow the C int)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_BLAS_THREADS:
        raise ValueError(f"BLAS threads must be an integer in [1, {MAX_BLAS_THREADS}], got {n!r}")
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


def env_threads() -> int | None:
    """The thread count ``OPENBLAS_NUM_THREADS`` asks for, if it is an integer in
    [1, ``MAX_BLAS_THREADS``]; else (unset, empty, ``abc``, ``0``, ``1e20``) None."""
    text = os.environ.get("OPENBLAS_NUM_THREADS", "").strip()
    if not text.isdigit() or len(text) > 4:            # (isdigit: no sign, no exponent, no point)
        return None
    n = int(text)
    return n if 1 <= n <= MAX_BLAS_THREADS else None


def cli_default(requested: int | None) -> None:
    """What the CLIs do: keep freed memory; BLAS threads as requested (an integer in
    [1, ``MAX_BLAS_THREADS``], else ValueError), else as a valid ``OPENBLAS_NUM_THREADS`` says
    (OpenBLAS read it when it loaded), else 1. A set but invalid ``OPENBLAS_NUM_THREADS`` is
    ignored with one note line on stderr (see the module docstring)."""
    keep_freed_memory()
    if requested is not None:
        set_threads(requested)
        return
    if env_threads() is None:
        raw = os.environ.get("OPENBLAS_NUM_THREADS", "")
        if raw.strip():                                   # (set and empty counts as unset)
            print(f"note: ignoring OPENBLAS_NUM_THREADS={raw[:20]!r} (not an integer in "
                  f"[1, {MAX_BLAS_THREADS}]); using 1 BLAS thread", file=sys.stderr)
        set_threads(1)
