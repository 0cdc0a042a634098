"""Helpers of the chapters (``chapters/*.py``): show the code, save and show figures, budgets.

``FORMATION_NP_SMOKE=1`` shrinks every training budget so a chapter runs in seconds (the test
suite runs every chapter that way, as a script and as a notebook). Figures go to
``FORMATION_NP_BOOK_OUT`` (default ``chapters/_out`` from the repository root, ``_out``
elsewhere); in a Jupyter kernel :func:`save` also shows each one inline.

Importing this module sets what the CLIs set (:func:`formation_np.blas_threads.cli_default`): one
BLAS thread unless ``OPENBLAS_NUM_THREADS`` says otherwise, and freed memory kept for reuse. The
chapters' networks are small; two BLAS threads made one update ~10x slower on a busy 2-core
machine (64-84 ms against 6.9 ms). OpenBLAS takes the thread count at run time, so this works
even though numpy is imported first.
"""
from __future__ import annotations

import inspect
import os
import sys
from pathlib import Path

from formation_np import blas_threads as runtime

SMOKE = os.environ.get("FORMATION_NP_SMOKE", "0") not in ("", "0", "false", "False")

runtime.cli_default(None)


def budget(full, smoke):
    """``smoke`` in smoke mode, ``full`` otherwise."""
    return smoke if SMOKE else full


def show(obj) -> None:
    """Print the source of a function, class or method, as the chapter's listing."""
    print(inspect.getsource(obj))


def in_kernel() -> bool:
    """True when running inside a Jupyter (IPython) kernel, False as a plain script."""
    ipython = sys.modules.get("IPython")
    shell = ipython.get_ipython() if ipython is not None else None
    return getattr(shell, "kernel", None) is not None


def save(fig, name: str) -> Path:
    """Save a figure under the book's output folder and return its path; in a notebook kernel
    also display it inline (once: the figure is then closed, so the inline backend does not
    show it a second time at the end of the cell)."""
    default = Path("chapters") / "_out" if Path("chapters").is_dir() else Path("_out")
    out = Path(os.environ.get("FORMATION_NP_BOOK_OUT", default))
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    fig.savefig(path, dpi=100)
    if in_kernel():
        # the saved PNG itself, so the picture shows whatever matplotlib backend the kernel has
        import matplotlib.pyplot as plt
        from IPython.display import Image, display
        display(Image(data=path.read_bytes(), format="png"))
        plt.close(fig)
    return path
