"""Scenario files (formation_np.world.scenario.load_scenario): what the JSON parser would let through
silently or explain badly (a key given twice, an integer too long for Python's int), files that
are not regular files, and a graph no leader reaches, each refused with one message that names
the file (and the key)."""
import json
import os
import signal
import sys

import numpy as np
import pytest

from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv
from formation_np.world.scenario import PAPER_OFFSETS, PAPER_STARTS, load_scenario

STARTS = json.dumps([list(p) for p in PAPER_STARTS])
OFFSETS = json.dumps([list(f) for f in PAPER_OFFSETS])


def write(tmp_path, text, name="s.json"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_a_plain_file_loads_and_remembers_where_it_came_from(tmp_path):
    f = write(tmp_path, f'{{"initial_positions": {STARTS}, "offsets": {OFFSETS}, "reference": [1, 2, 0]}}')
    sc = load_scenario(f)
    assert np.array_equal(sc.offsets, PAPER_OFFSETS) and np.array_equal(sc.reference, [1, 2, 0])
    assert sc.source == str(f)


@pytest.mark.parametrize("key, text", [
    ("offsets", f'{{"initial_positions": {STARTS}, "offsets": {OFFSETS}, "offsets": [[9, 9], [-9, 9], [9, -9], [-9, -9]]}}'),
    ("initial_positions", f'{{"initial_positions": {STARTS}, "offsets": {OFFSETS}, "initial_positions": {STARTS}}}'),
    ("v_max", f'{{"initial_positions": {STARTS}, "offsets": {OFFSETS}, "v_max": 1.0, "v_max": 2.0}}'),
    ("x", f'{{"initial_positions": {STARTS}, "offsets": {OFFSETS}, "graph": [{{"x": 1, "x": 2}}]}}'),
])
def test_a_key_given_twice_is_refused_naming_the_file_and_the_key(tmp_path, key, text):
    f = write(tmp_path, text)
    with pytest.raises(ValueError, match=rf"scenario file {f}: key '{key}' is given twice") as e:
        load_scenario(f)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("key, digits", [("reference", 5000), ("initial_positions", 4301),
                                         ("safe_distance", 10_000), ("offsets", 100_000)])
def test_an_integer_too_long_for_python_is_refused_naming_the_file_and_the_key(tmp_path, key, digits):
    d = {"initial_positions": json.loads(STARTS), "offsets": json.loads(OFFSETS),
         "reference": [0, 0, 0], "safe_distance": 0.6}
    big = "-" + "7" * digits
    text = json.dumps(d).replace(json.dumps(d[key]), json.dumps(d[key]).replace("0", big, 1)
                                 if key == "reference" else big if key == "safe_distance"
                                 else json.dumps(d[key]).replace("-1.5", big, 1).replace("-1.83", big, 1))
    f = write(tmp_path, text)
    with pytest.raises(ValueError, match=rf"scenario file {f}: '{key}' holds an integer of {digits} digits"):
        load_scenario(f)


def test_long_integers_python_can_read_keep_their_own_messages(tmp_path):
    # 400 digits: an int Python reads; the bound of the key refuses it as before
    f = write(tmp_path, f'{{"initial_positions": {STARTS}, "offsets": {OFFSETS}, "v_max": {"9" * 400}}}')
    with pytest.raises(ValueError, match=rf"scenario file {f}: 'v_max' is too large"):
        load_scenario(f)


def test_a_directory_a_device_and_a_missing_file_are_told_apart(tmp_path):
    with pytest.raises(ValueError, match=rf"scenario file {tmp_path} is not a regular file \(a directory\)"):
        load_scenario(tmp_path)
    with pytest.raises(ValueError, match=r"scenario file \S+ does not exist"):
        load_scenario(tmp_path / "none.json")
    with pytest.raises(ValueError, match="does not exist"):
        load_scenario("a\0b.json")
    if not os.path.exists("/dev/zero"):
        pytest.skip("no /dev/zero")
    link = tmp_path / "zero.json"
    link.symlink_to("/dev/zero")
    with pytest.raises(ValueError, match=rf"scenario file {link} is not a regular file \(a device\)"):
        load_scenario(link)


@pytest.mark.skipif(not hasattr(os, "mkfifo") or sys.platform == "win32", reason="no FIFOs")
def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path):
    fifo = tmp_path / "fifo.json"
    os.mkfifo(fifo)

    def hung(*_):
        raise AssertionError("load_scenario blocked on a FIFO")
    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(5)
    try:
        with pytest.raises(ValueError, match=rf"scenario file {fifo} is not a regular file \(a FIFO\)"):
            load_scenario(fifo)
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def test_a_graph_no_leader_reaches_names_the_file_and_the_graph(tmp_path):
    f = write(tmp_path, f'{{"initial_positions": {STARTS}, "offsets": {OFFSETS}, "graph": [[0, 1], [1, 3]]}}')
    sc = load_scenario(f)          # the leaders are the world's (EnvConfig.leaders): checked there
    with pytest.raises(ValueError, match=rf"scenario file {f}: 'graph' with leaders \[0\]: agents \[2\] form a component"):
        FormationEnv(sc, EnvConfig(robot="point"))
    assert FormationEnv(sc, EnvConfig(robot="point", leaders=(0, 2))).consensus.pinned
