"""Every chapter runs top to bottom in smoke mode and converts to a notebook."""
import os
import subprocess
import sys
from pathlib import Path

import jupytext
import pytest

ROOT = Path(__file__).resolve().parent.parent
CHAPTERS = sorted((ROOT / "chapters").glob("[0-9][0-9]_*.py"))


def test_there_are_eleven_chapters():
    assert [c.name[:2] for c in CHAPTERS] == [f"{k:02d}" for k in range(11)]


@pytest.mark.parametrize("chapter", CHAPTERS, ids=lambda p: p.stem)
def test_chapter_runs_in_smoke_mode(chapter, tmp_path):
    env = {**os.environ, "FORMATION_NP_SMOKE": "1", "FORMATION_NP_BOOK_OUT": str(tmp_path), "MPLBACKEND": "Agg"}
    p = subprocess.run([sys.executable, str(chapter)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr[-3000:]
    assert list(tmp_path.glob("*.png")), "every chapter draws at least one picture"


@pytest.mark.parametrize("chapter", CHAPTERS, ids=lambda p: p.stem)
def test_chapter_converts_to_notebook(chapter):
    nb = jupytext.read(chapter)
    kinds = {c.cell_type for c in nb.cells}
    assert kinds == {"markdown", "code"}
    text = chapter.read_text()
    assert "## Exercises" in text and "from formation_np" in text
    assert "What the paper does not say" in text or chapter.name.startswith("02")
