"""formation_np.bench's options: --agents alone times the maddpg learner at that size (it is not
ignored), its range 2..64, and --phases refuses the options it would not use."""
import json

import pytest

from formation_np import bench


def test_agents_alone_times_the_maddpg_learner_at_that_size(capsys):
    assert bench.main(["--agents", "3", "--quick", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["learner"] == "maddpg" and out["agents"] == 3


@pytest.mark.parametrize("argv, needle", [
    (["--agents", "1"], "--agents"), (["--agents", "65"], "--agents"),
    (["--phases", "--agents", "8"], "--phases"), (["--phases", "--learner", "shared"], "--phases")])
def test_options_it_would_not_use_or_out_of_range_are_refused(refused, argv, needle):
    assert needle in refused(bench.main, argv + ["--quick"])     # (and nothing timed)


def test_bad_input_met_while_timing_is_one_line_and_exit_2(refused, monkeypatch):
    """main() is the function behind the one-line errors (the decorator once sat on
    time_learner, leaving main to crash on the int it returned)."""
    def bad(*args, **kwargs):
        raise ValueError("a learner that cannot be built")
    monkeypatch.setattr(bench, "time_learner", bad)
    assert "cannot be built" in refused(bench.main, ["--agents", "3", "--quick"])
