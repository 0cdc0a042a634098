"""Helpers of the chapters (``chapters/*.py``): show the package's code, save figures, budgets.

``FORMATION_NP_SMOKE=1`` shrinks every training budget so a chapter runs in seconds (the test
suite runs every chapter that way). Figures go to ``FORMATION_NP_BOOK_OUT`` (default
``chapters/_out`` from the repository root, ``_out`` elsewhere), or are shown inline when running as a notebook.
"""
from __future__ import annotations

import inspect
import os
from pathlib import Path

SMOKE = os.environ.get("FORMATION_NP_SMOKE", "0") not in ("", "0", "false", "False")


def budget(full, smoke):
    """``smoke`` in smoke mode, ``full`` otherwise."""
    return smoke if SMOKE else full


def show(obj) -> None:
    """Print the source of a function, class or method of formation_np, as the chapter's listing."""
    print(inspect.getsource(obj))


def save(fig, name: str) -> Path:
    """Save a figure under the book's output folder and return its path."""
    default = Path("chapters") / "_out" if Path("chapters").is_dir() else Path("_out")
    out = Path(os.environ.get("FORMATION_NP_BOOK_OUT", default))
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    fig.savefig(path, dpi=100)
    return path
