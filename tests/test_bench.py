"""formation_np.bench's options: --agents alone times the per-agent learner at that size (it is not
ignored), its range 2..64, and --phases refuses the options it would not use."""
import json

import pytest

from formation_np.training import bench


def test_agents_alone_times_the_per_agent_learner_at_that_size(capsys):
    assert bench.main(["--agents", "3", "--quick", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["learner"] == "per_agent" and out["agents"] == 3


@pytest.mark.parametrize("argv, needle", [
    (["--agents", "1"], "--agents"), (["--agents", "65"], "--agents"),
    (["--phases", "--agents", "8"], "--phases"), (["--phases", "--learner", "shared"], "--phases"),
    (["--processes", "2"], "--processes"), (["--learner", "shared", "--processes", "3"], "--processes")])
def test_options_it_would_not_use_or_out_of_range_are_refused(refused, argv, needle):
    assert needle in refused(bench.main, argv + ["--quick"])     # (and nothing timed)


def test_bad_input_met_while_timing_is_one_line_and_exit_2(refused, monkeypatch):
    """main() is the function behind the one-line errors (the decorator once sat on
    time_learner, leaving main to crash on the int it returned)."""
    def bad(*args, **kwargs):
        raise ValueError("a learner that cannot be built")
    monkeypatch.setattr(bench, "time_learner", bad)
    assert "cannot be built" in refused(bench.main, ["--agents", "3", "--quick"])


def test_the_shared_floor_counts_the_shared_updates_products():
    """39 products: approximator forward 3 + backward 3 weight and 2 input gradients on the S k
    slots, target approximator 3 on S k, target actor 3 and target critic 3 on S, critic 3 + 5,
    actor path 3 + 3 (critic again) + 2 + 1 (the a_i rows) + 5; the FLOPs from the widths."""
    S, k, O, A, H = 7, 3, 5, 2, 8
    ops, flops = bench.shared_floor_plan(obs=O, act=A, k=k, hidden=H, batch=S)
    assert len(ops) == (3 + 5) + 3 + 3 + 3 + (3 + 5) + (3 + 3 + 3 + 5) == 39
    D = (k + 1) * (O + A) + k
    fwd = lambda rows, i, o: 2 * rows * (i * H + H * H + H * o)
    hid = lambda rows, o: 2 * rows * (H * H + H * o)            # the input gradients below the top
    want = (2 * fwd(S * k, O, 2 * A) + hid(S * k, 2 * A) + fwd(S * k, O, 2 * A)
            + fwd(S, O, A) + fwd(S, D, 1)
            + 2 * fwd(S, D, 1) + hid(S, 1)
            + fwd(S, O, A) + fwd(S, D, 1) + hid(S, 1) + 2 * S * H * A + fwd(S, O, A) + hid(S, A))
    assert flops == want == sum(2 * a.shape[0] * a.shape[1] * b.shape[1] for a, b, _ in ops)


def test_the_shared_learners_update_against_its_floor_in_two_processes(capsys):
    assert bench.main(["--learner", "shared", "--agents", "3", "--processes", "2", "--quick",
                       "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["learner"] == "shared" and out["processes"] == 2 and out["batch"] == 768
    assert out["update_over_floor"] == out["update_ms_median_vs_floor"] / out["floor_ms_median"] > 0
