"""benchmarks/compare.py (the side-by-side comparison): its argument checks and output parsing.
A full run needs the PyTorch reference scripts (outside this repository) and a torch environment, so it is a documented command, not a test."""
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "compare.py"


def load():
    spec = importlib.util.spec_from_file_location("compare", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_refuses_a_folder_without_the_floor_script(tmp_path):
    p = subprocess.run([sys.executable, str(SCRIPT), "--shared", str(tmp_path)], capture_output=True, text=True)
    assert p.returncode == 2 and "numpy_floor.py" in p.stderr


def test_last_json_line_is_parsed_and_failures_are_reported():
    compare = load()
    out = compare.last_json([sys.executable, "-c", "print('warming up'); print('{\"a\": 1}'); print('{\"b\": 2}')"])
    assert out == {"b": 2}
    with pytest.raises(SystemExit, match="printed no JSON"):
        compare.last_json([sys.executable, "-c", "print('no json')"])
    with pytest.raises(SystemExit, match="failed"):
        compare.last_json([sys.executable, "-c", "import sys; sys.exit(3)"])


def test_without_torch_the_torch_rows_are_skipped(tmp_path):
    names = list(load().commands(tmp_path, None))
    assert names == ["floor (as shipped)", "floor (1 thread)", "formation_np"]
