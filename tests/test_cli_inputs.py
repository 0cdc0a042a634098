"""The hostile-input plan of the command-line tools: one table per CLI of (arguments, expected
exit code, a fragment the one-line message or the output must hold), run by one parametrised
test, in-process through each module's main(argv).

A refusal (exit 2) must be exactly one line on stderr, no traceback, naming what was wrong, and
come before any work (the rows run in a temporary folder; none of them trains). To extend the
plan, add a row: ``{tmp}`` in an argument is the test's temporary folder, and ``setup`` (the
optional fourth item) prepares it: ``"file:NAME"`` makes a regular file, ``"dir:NAME"`` a
folder, ``"text:NAME=CONTENT"`` a file holding CONTENT, ``"fifo:NAME"`` a named pipe (which a
reader would wait on for ever), ``"link:NAME"`` a symlink to a file outside (which must stay
unchanged). A row the program fails today is a ``pytest.param(..., marks=xfail(strict=True))``
whose reason says what it does instead.
"""
import importlib
import importlib.util
import json
import math
import os
import subprocess
import sys

import pytest

def _grid(n: int) -> str:
    """A ``text:`` setup: a scenario file of n robots on a grid (the memory rows at 64 and 256)."""
    side = int(math.ceil(math.sqrt(n)))
    pts = [(i % side - (side - 1) / 2, i // side - (side - 1) / 2) for i in range(n)]
    return (f"text:g{n}.json=" + json.dumps({"initial_positions": [[1.5 * x + 0.3, 1.5 * y] for x, y in pts],
                                             "offsets": [[1.2 * x, 1.2 * y] for x, y in pts]}))


#: a complete graph of 9 robots: the checkpoints' consensus_eps = 0.25 diverges on it
COMPLETE9 = "text:c9.json=" + json.dumps({
    "initial_positions": [[4 * math.cos(2 * math.pi * i / 9), 4 * math.sin(2 * math.pi * i / 9)] for i in range(9)],
    "offsets": [[2 * math.cos(2 * math.pi * i / 9), 2 * math.sin(2 * math.pi * i / 9)] for i in range(9)],
    "graph": "complete"})
SMOKE = ["--preset", "smoke", "--out", "{tmp}/run"]
TRAIN = [
    (SMOKE + ["--set", "eval_random_starts=-1"], 2, "eval_random_starts"),
    (SMOKE + ["--set", "env.dt=1e-310"], 2, "dt must lie in"),
    (SMOKE + ["--set", "env.a_max=1e308"], 2, "a_max"),
    (SMOKE + ["--set", "env.collision_reward=-1e308"], 2, "collision_reward"),
    (SMOKE + ["--set", "env.collision_reward=1e30"], 2, "collision_reward"),
    (SMOKE + ["--set", "critic_lr=1e10"], 2, "critic_lr"),
    (SMOKE + ["--set", "reward_scale=1e308"], 2, "reward_scale"),
    (SMOKE + ["--set", "gamma=1"], 2, "gamma"),
    (SMOKE + ["--set", "nope=1"], 2, "unknown field"),
    (SMOKE + ["--set", "hidden=[8,x]"], 2, "hidden"),
    (SMOKE + ["--seed", "-1"], 2, "--seed"),
    (SMOKE + ["--seed", "1.5"], 2, "--seed"),
    (SMOKE + ["--transitions", "0"], 2, "--transitions"),
    (SMOKE + ["--scenario", "{tmp}/missing.json"], 2, "missing.json"),
    (SMOKE + ["--scenario", "{tmp}/bad.json"], 2, "bad.json", "file:bad.json"),
    (SMOKE + ["--resume"], 2, "resume.npz"),
    (["--preset", "nope", "--out", "{tmp}/run"], 2, "--preset"),
    (["--preset", "smoke", "--out", "{tmp}/f"], 2, "is a file", "file:f"),
    (SMOKE, 2, "final.npz exists and is not a regular file", "dir:run/final.npz"),
    (SMOKE, 2, "evals.csv is a symlink", "link:run/evals.csv"),
    (SMOKE + ["--blas-threads", "0"], 2, "--blas-threads"),
    (SMOKE + ["--save-replay", "sometimes"], 2, "--save-replay"),
    (SMOKE + ["--set", "env.dt=nan"], 2, "env.dt"),
    (SMOKE + ["--set", "env.dt=-0.0"], 2, "dt must be > 0"),
    (SMOKE + ["--set", "batch_size=0"], 2, "batch_size"),
    (SMOKE + ["--set", "n_envs=1e3"], 2, "n_envs"),
    (SMOKE + ["--set", "hidden=[]"], 2, "hidden"),
    (SMOKE + ["--set", "processes=3"], 2, "processes"),
    (SMOKE + ["--set", "dtype=float16"], 2, "dtype"),
    (SMOKE + ["--set", "grad_clip=-inf"], 2, "grad_clip"),
    (SMOKE + ["--set", "lr_end=0"], 2, "lr_end"),
    (SMOKE + ["--set", "env.leaders=[7]"], 2, "leader 7"),
    (SMOKE + ["--set", "env.k_nearest=17"], 2, "k_nearest"),
    (SMOKE + ["--set", "env.link_seed=-1"], 2, "link_seed"),
    (SMOKE + ["--set", "env.random_min_separation=1000"], 2, "could not place"),
    (SMOKE + ["--set", "tasks.n_min=1"], 2, "n_min"),
    (SMOKE + ["--set", "tasks.spacing=[300,90]"], 2, "spacing"),
    (SMOKE + ["--set", "tasks.sense_noise_max=nan"], 2, "sense_noise_max"),
    (SMOKE + ["--set", "=0.5"], 2, "unknown field"),
    (SMOKE + ["--set", "gamma"], 2, "FIELD=VALUE"),
    (SMOKE + ["--seed", ""], 2, "--seed"),
    (SMOKE + ["--transitions", "1e3"], 2, "--transitions"),
    (["--preset", "smoke", "--out", ""], 2, "--out"),
    (SMOKE + ["--scenario", "{tmp}/d.json"], 2, "d.json", "dir:d.json"),
    (SMOKE + ["--scenario", "{tmp}/fifo.json"], 2, "fifo.json", "fifo:fifo.json"),
    (SMOKE, 2, "best.npz exists and is not a regular file", "dir:run/best.npz"),
    (SMOKE, 2, "refusing to use it as a lock", "link:run/.lock"),
    (SMOKE, 2, "episodes.csv is a symlink", "link:run/episodes.csv"),
    pytest.param(SMOKE + ["--blas-threads", "99999999999999999999"], 2, "--blas-threads"),
    (SMOKE + ["--transitions", "99999999999999999999"], 2, "--transitions"),
    # issue 31: every numeric field of TaskConfig has a range (1e19 wrapped negative)
    (SMOKE + ["--set", "tasks.switch_every=10000000000000000000"], 2, "switch_every must lie in"),
    (SMOKE + ["--set", "tasks.turn_max=5"], 2, "turn_max must lie in"),
]
EVALUATE = [
    (["--episodes", "0"], 2, "--episodes"),
    (["--steps", "-5"], 2, "--steps"),
    (["--seed", "x"], 2, "--seed"),
    (["--controller", "nope"], 2, "--controller"),
    (["--sense-noise", "nan"], 2, "--sense-noise"),
    (["--scenario", "{tmp}/missing.json"], 2, "missing.json"),
    (["--checkpoint", "{tmp}/missing.npz"], 2, "missing.npz"),
    (["--checkpoint", "{tmp}/junk.npz"], 2, "junk.npz", "file:junk.npz"),
    (["--policy", "nope"], 2, "nope"),
    (["--shift", "1", "2"], 2, "--shift"),
    (["--controller", "orca", "--scenario", "hard", "--episodes", "1", "--steps", "3",
      "--formation", "formation_np/scenarios/line3.json", "--json"], 0, '"families"'),
    (["--controller", "orca", "--scenario", "random", "--episodes", "2", "--steps", "3",
      "--json"], 0, '"success_rate"'),
    (["--checkpoint", "", "--json"], 2, "--checkpoint"),
    (["--shift", "nan", "0", "0"], 2, "--shift"),
    (["--shift", "1e308", "0", "0"], 2, "--shift"),
    (["--shift", "0", "0", "1e308"], 2, "--shift"),
    (["--reference-velocity", "1e308", "0", "0"], 2, "--reference-velocity"),
    (["--act-noise", "-1"], 2, "--act-noise"),
    (["--sense-noise", "1e308"], 2, "--sense-noise"),
    (["--link-dropout", "1"], 2, "--link-dropout"),
    (["--switch-every", "-1"], 2, "--switch-every"),
    (["--episodes", "99999999999999999999"], 2, "--episodes"),
    (["--steps", "99999999999999999999"], 2, "--steps"),
    (["--checkpoint", " "], 2, "--checkpoint"),
    (["--checkpoint", "{tmp}/d.npz"], 2, "d.npz", "dir:d.npz"),
    (["--scenario", "paper", "--formation", "formation_np/scenarios/line3.json"], 2, "--formation goes with"),
    (["--scenario", "{tmp}/fifo.json"], 2, "fifo.json", "fifo:fifo.json"),
    (["--scenario", "{tmp}/nan.json"], 2, "nan.json", 'text:nan.json={"initial_positions": [[0, 0], [1, 1], '
     '[2, 2], [3, 3]], "offsets": [[NaN, 0], [1, 0], [0, 1], [1, 1]]}'),
    (["--scenario", "{tmp}/dup.json", "--episodes", "1", "--steps", "3", "--json"], 2, "offsets",
                 'text:dup.json={"initial_positions": [[-2, -2], [2, 2], [-2, 2], [2, -2]], '
                 '"offsets": [[1.5, 1.5], [-1.5, 1.5], [1.5, -1.5], [-1.5, -1.5]], '
                 '"offsets": [[9, 9], [-9, 9], [9, -9], [-9, -9]]}'),
    (["--scenario", "{tmp}/big.json"], 2, "big.json",
                 'text:big.json={"initial_positions": [[-2, -2], [2, 2], [-2, 2], [2, -2]], '
                 '"offsets": [[1.5, 1.5], [-1.5, 1.5], [1.5, -1.5], [-1.5, -1.5]], "reference": [' + "9" * 5000 + ', 0, 0]}'),
    (["--scenario", ""], 2, "--scenario"),
    (["--scenario", "random", "--formation", ""], 2, "--formation"),
    (["--scenario", "random", "--seed", "99999999999999999999999"], 2, "--seed"),
    # not a row until the lead's fix: today it runs ~100 minutes of rollouts before answering
    # (["--controller", "orca", "--scenario", "hard", "--episodes", "16000"], 2, "bound"),
    # issue 31, memory: the estimate counts what the rollouts keep (a MemoryError after the
    # work, or 3.3 GB against 247 MB, before)
    (["--scenario", "random", "--formation", "{tmp}/g256.json", "--policy", "general", "--episodes",
      "1000"], 2, "1000 rollouts of 200 steps of 256 robots would take about", _grid(256)),
    (["--scenario", "hard", "--formation", "{tmp}/g256.json", "--policy", "general", "--episodes",
      "300"], 2, "256 robots, 300 at a time would take about", _grid(256)),
    (["--scenario", "hard", "--formation", "{tmp}/g64.json", "--controller", "orca", "--episodes",
      "2000"], 2, "of 64 robots, 2000 at a time would take about", _grid(64)),
    (["--scenario", "random", "--formation", "{tmp}/g64.json", "--policy", "general", "--episodes",
      "5000"], 2, "GiB of memory; the bound is", _grid(64)),
    # the baselines' feed-forward in every family (ORCA scored 0.00 under hard before)
    (["--controller", "orca", "--scenario", "hard", "--episodes", "1", "--reference-velocity", "0.1",
      "0", "0.02", "--json"], 0, '"success_rate": 1.0, "collision_rate": 0.0'),
    # messages that name the flag given
    (["--shift", "9999", "0", "0"], 2, "--shift 9999 0 0 moves the task out"),
    (["--scenario", "{tmp}/c9.json", "--controller", "orca"], 2, "consensus_eps", COMPLETE9),
    (["--scenario", "hard", "--formation", "{tmp}/c9.json", "--controller", "orca"], 2,
     "--formation", COMPLETE9),
    (["--steps", "100001"], 2, "--steps 100001"),
]
REPRODUCE = [
    ([], 2, "--fig"),
    (["--fig", "11", "--out", "{tmp}/o"], 2, "unknown figure"),
    (["--fig", "1", "--out", "{tmp}/f"], 2, "is a file", "file:f"),
    (["--fig", "1", "--out", ""], 2, "--out"),
    (["--fig", "1", "--window", "0", "--out", "{tmp}/o"], 2, "--window"),
    (["--fig", "1", "--policy", "nope", "--out", "{tmp}/o"], 2, "--policy"),
    (["--fig", "1", "--out", "{tmp}/o"], 2, "symlink", "link:o/fig1_formation.png"),
    (["--fig", "all", "--out", "{tmp}/o"], 2, "is not a regular file", "dir:o/crossing.gif"),
    (["--fig", "0", "--out", "{tmp}/o"], 2, "unknown figure '0'"),
    (["--fig", "", "--out", "{tmp}/o"], 2, "unknown figure ''"),
    (["--fig", "\uff11", "--out", "{tmp}/o"], 2, "unknown figure"),     # a full-width digit one
    (["--fig", "2", "--window", "nan", "--out", "{tmp}/o"], 2, "--window"),
    (["--fig", "7", "--train", "--seed", "-1", "--out", "{tmp}/o"], 2, "--seed"),
    (["--fig", "7", "--out", "/dev/null"], 2, "is a file"),
    (["--fig", "7", "--out", "{tmp}/o"], 2, "is not a regular file", "dir:o/fig7_trajectories.png"),
    (["--fig", "gif", "--out", "{tmp}/o"], 2, "symlink", "link:o/crossing.gif"),
    (["--fig", "2", "--window", "99999999999999999999", "--out", "{tmp}/o"], 2, "--window"),
    (["--fig", "1", "--out", "{tmp}/o"], 0, "fig1_formation.png"),
]
ABL = ["--preset", "smoke", "--seeds", "1", "--transitions", "600", "--out", "{tmp}/runs"]
ABLATION = [
    (ABL + ["--figure", "/nonexistent/"], 2, "is a folder"),
    (ABL + ["--figure", "{tmp}/a.xyz"], 2, "give a file name ending"),
    (ABL + ["--figure", "{tmp}/noext"], 2, "--figure"),
    (ABL + ["--json", ""], 2, "--json"),
    (ABL + ["--json", "{tmp}/j.json"], 2, "symlink", "link:j.json"),
    (ABL + ["--figure", "{tmp}/a.png"], 2, "symlink", "link:a.png"),
    (ABL + ["--seeds", "0"], 2, "--seeds"),
    (ABL + ["--seeds", "101"], 2, "at most 100"),
    (ABL + ["--jobs", "0"], 2, "--jobs"),
    (ABL + ["--transitions", "0"], 2, "--transitions"),
    (ABL + ["--json", "{tmp}/d"], 2, "is a folder", "dir:d"),
    (ABL + ["--figure", "/proc/x.png"], 2, "--figure's folder"),
    (ABL[:-1] + ["{tmp}/r2"], 2, "train.log is a symlink", "link:r2/estimated_s0/train.log"),
    (ABL + ["--transitions", "99999999999999999999"], 2, "--transitions"),
    (["--out", "{tmp}/f"], 2, "is a file", "file:f"),
]
STUDY = [
    (["--jobs", "0", "--out", "{tmp}/o"], 2, "--jobs"),
    (["--out", "{tmp}/f"], 2, "is a file", "file:f"),
    (["--ppo", "{tmp}/missing.json", "--out", "{tmp}/o"], 2, "--ppo"),
    (["--ppo", "{tmp}/d", "--out", "{tmp}/o"], 2, "--ppo", "dir:d"),
    (["--jobs", "1.5", "--out", "{tmp}/o"], 2, "--jobs"),
    (["--out", "/dev/null"], 2, "is a file"),
    # not rows (each runs ~60 s of rollouts before it answers today): --ppo "" is silently
    # ignored (exit 0), and a symlink or a folder at OUT/study.md is refused only after the work
    (["--bogus"], 2, "--bogus"),
    # issue 31: --ppo read as a validated regular file, every value within its bound
    (["--ppo", "{tmp}/p.fifo", "--out", "{tmp}/o"], 2, "p.fifo is not a regular file (a FIFO)", "fifo:p.fifo"),
    (["--ppo", "/dev/zero", "--out", "{tmp}/o"], 2, "not a regular file (a device)"),
    (["--ppo", "{tmp}/eval_str.json", "--out", "{tmp}/o"], 2, "'evaluation' object", 'text:eval_str.json={"evaluation": "x"}'),
    (["--ppo", "{tmp}/eval_list.json", "--out", "{tmp}/o"], 2, "'evaluation' object", 'text:eval_list.json={"evaluation": [1]}'),
    (["--ppo", "{tmp}/inf_steps.json", "--out", "{tmp}/o"], 2, "robot_steps must be a number",
     'text:inf_steps.json={"evaluation": {"success_rate": 0.5}, "robot_steps": Infinity, "train_seconds": 1}'),
    (["--ppo", "{tmp}/nan_rate.json", "--out", "{tmp}/o"], 2, "evaluation.success_rate",
     'text:nan_rate.json={"evaluation": {"success_rate": NaN}, "robot_steps": 1, "train_seconds": 1}'),
    (["--ppo", "{tmp}/rate_700.json", "--out", "{tmp}/o"], 2, "evaluation.success_rate",
     'text:rate_700.json={"evaluation": {"success_rate": 7}, "robot_steps": 1, "train_seconds": 1}'),
    (["--ppo", "{tmp}/str_rate.json", "--out", "{tmp}/o"], 2, "evaluation.collision_rate",
     'text:str_rate.json={"evaluation": {"success_rate": 0.5, "collision_rate": "0.1"}, "robot_steps": 1, "train_seconds": 1}'),
    (["--ppo", "{tmp}/neg_steps.json", "--out", "{tmp}/o"], 2, "robot_steps must be a number",
     'text:neg_steps.json={"evaluation": {"success_rate": 0.5}, "robot_steps": -5, "train_seconds": 1}'),
]
BENCH = [
    (["--bogus"], 2, "--bogus"),
    (["--learner", "shared", "--agents", "1"], 2, "--agents"),
    (["--learner", "shared", "--agents", "99999999999999999999"], 2, "--agents"),
    (["--agents", "nan"], 2, "--agents"),
    (["--json=1"], 2, "--json"),
    (["--blas-threads", "99999999999999999999"], 2, "--blas-threads"),
    (["--blas-threads", "0"], 2, "--blas-threads"),
    # issue 31: the learner's memory estimated before the work (a MemoryError traceback before)
    (["--agents", "64"], 2, "--learner per_agent --agents 64 (its learner and a replay of random data) needs about"),
    (["--learner", "maddpg", "--agents", "64", "--json"], 2, "needs about"),
]
#: benchmarks/general_targets.py, a user-facing command: the CLIs' manners (issue 31)
GENERAL_TARGETS = [
    (["--checkpoint", "{tmp}/missing.npz"], 2, "missing.npz does not exist"),
    (["--checkpoint", "formation_np/weights/unicycle.npz"], 2, "per-agent policy"),
    (["--checkpoint", "{tmp}/nan.npz"], 2, "contains NaN or inf", "nan:nan.npz"),
    (["--checkpoint", "{tmp}/c.fifo"], 2, "is not a regular file", "fifo:c.fifo"),
    (["--episodes", "1e9"], 2, "--episodes"),
    (["--episodes", "1000000000"], 2, "--episodes: 1000000000 rollouts"),
    (["--json", "{tmp}/d"], 2, "is a folder", "dir:d"),
    (["--json", "{tmp}/j.json"], 2, "symlink", "link:j.json"),
    (["--json", ""], 2, "--json"),
    (["--checkpoint", ""], 2, "--checkpoint"),
    (["--bogus"], 2, "--bogus"),
]
#: benchmarks/generalisation_ablation.py: the square-alone arm against the distribution's
_GA = ["--distribution", "formation_np/weights/general.npz"]
GENERALISATION_ABLATION = [
    (["--square", "{tmp}/missing.npz", *_GA], 2, "missing.npz is neither a checkpoint"),
    (["--square", "{tmp}/d", *_GA], 2, "d holds no best.npz", "dir:d"),
    (["--square", "formation_np/weights/horizon.npz", *_GA], 2, "--square: formation_np/weights/horizon.npz is a 'per_agent'-learner"),
    (["--square", "{tmp}/nan.npz", *_GA], 2, "--square: ", "nan:nan.npz"),
    (["--square", "{tmp}/c.fifo", *_GA], 2, "is neither a checkpoint", "fifo:c.fifo"),
    (["--square", "formation_np/weights/general.npz", "--distribution", "{tmp}/x.npz"], 2, "--distribution: "),
    (["--square", "formation_np/weights/general.npz"], 2, "--distribution"),
    (["--square", "", *_GA], 2, "--square"),
    (["--square", "formation_np/weights/general.npz", *_GA, "--episodes", "0"], 2, "--episodes"),
    (["--square", "formation_np/weights/general.npz", *_GA, "--episodes", "1000000000"], 2, "--episodes: 1000000000 rollouts"),
    (["--square", "formation_np/weights/general.npz", *_GA, "--formations", "square,star"], 2, "--formations"),
    (["--square", "formation_np/weights/general.npz", *_GA, "--reference", "general"], 2, "--reference: 'general' is a shared"),
    (["--help"], 0, "Observation or distribution?"),
]
PACKAGE = [
    ([], 0, "python -m formation_np.reproduce"),
    (["--help"], 0, "python -m formation_np.train"),
    (["bogus"], 2, "unknown command"),
    (["evaluate", "--episodes", "0"], 2, "--episodes"),
    ([""], 2, "unknown command"),
    (["--json"], 2, "unknown command"),
    (["evaluate", "--episodes", "1", "--steps", "3", "--json"], 0, '"success_rate"'),
    (["reproduce", "--fig", "11", "--out", "{tmp}/o"], 2, "unknown figure"),
]
PARALLEL = [
    ([], 2, "not a command"),
    (["x"], 2, "not a command"),
    (["-1"], 2, "not a command"),
    (["3", "4"], 2, "not a command"),
    (["99999"], 2, "not an open descriptor"),
]

PLAN = {"train": TRAIN, "evaluate": EVALUATE, "reproduce": REPRODUCE, "ablation": ABLATION,
        "study": STUDY, "bench": BENCH, "__main__": PACKAGE, "learners.worker": PARALLEL,
        "benchmarks/general_targets.py": GENERAL_TARGETS,
        "benchmarks/generalisation_ablation.py": GENERALISATION_ABLATION}


def _rows():
    for module, rows in PLAN.items():
        for row in rows:
            marks = getattr(row, "marks", ())         # a pytest.param row carries its marks
            values = list(getattr(row, "values", row))
            yield pytest.param(module, *values, *([None] * (4 - len(values))), marks=marks,
                               id=f"{module}:{_short(' '.join(values[0]))}")


def _short(text: str) -> str:
    """A row's id: its arguments, the end kept when long (where the rows of a table differ)."""
    return text if len(text) <= 60 else "..." + text[-57:]


def _setup(tmp_path, setup):
    if setup is None:
        return None
    kind, name = setup.split(":", 1)
    name, text = name.split("=", 1) if kind == "text" else (name, "not what it should be\n")
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    if kind in ("file", "text"):
        path.write_text(text)
    elif kind == "dir":
        path.mkdir()
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "nan":                       # the shipped general policy, its weights NaN
        import numpy as np
        from formation_np.training import checkpoint
        from formation_np.evaluation.rollouts import shipped_checkpoint
        arrays, cfg, meta = checkpoint.load(shipped_checkpoint("general"))
        checkpoint.save(path, {k: np.full_like(v, np.nan) for k, v in arrays.items()}, cfg, meta)
    elif kind == "link":
        victim = tmp_path / "victim.txt"
        victim.write_text("precious")
        os.symlink(victim, path)
        return victim
    return None


def _main(module: str):
    """The main(argv) of ``formation_np.MODULE``, or of a script of the repository (a path)."""
    if not module.endswith(".py"):
        return importlib.import_module(f"formation_np.{module}").main
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location(os.path.basename(module)[:-3], os.path.join(root, module))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


@pytest.mark.parametrize("module, argv, code, fragment, setup", _rows())
def test_hostile_input(tmp_path, monkeypatch, capsys, module, argv, code, fragment, setup):
    monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    victim = _setup(tmp_path, setup)
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    main = _main(module)
    try:
        rc = main(argv)
    except SystemExit as e:              # argparse's own exits (--help)
        rc = e.code
    out, err = capsys.readouterr()
    assert "Traceback" not in err, err
    assert (rc or 0) == code, (rc, err[-600:])
    if code == 2:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, err
        assert fragment in lines[0], lines[0]
        assert ".tmp" not in lines[0], lines[0]
        log = tmp_path / "run" / "episodes.csv"          # (a row may plant a link or a folder there)
        assert not (log.is_file() and not log.is_symlink()), "trained before refusing"
        assert not any((tmp_path / "runs").glob("*_s0")), "trained before refusing"
    else:
        assert fragment in out, out[-600:]
    if victim is not None:
        assert victim.read_text() == "precious"



def _blocked_reading_stdin(pid: int) -> bool:
    """Whether process ``pid`` sleeps in a read of a pipe (Linux /proc; OSError elsewhere)."""
    with open(f"/proc/{pid}/wchan") as f:
        wchan = f.read()
    with open(f"/proc/{pid}/syscall") as f:
        call = f.read().split()
    return "pipe" in wchan or call[:2] == ["0", "0x0"]          # x86-64: read(0, ...)


def test_the_worker_module_run_by_hand_ends_at_ctrl_c(tmp_path):
    """``python -m formation_np.learners.worker 1`` typed in a terminal: stdin stays open and
    descriptor 1 is open. It must either refuse at once (exit 2, "not a command") or, while it
    waits for a start message, end at a Ctrl-C (SIGINT) within a few seconds."""
    import signal
    import time
    proc = subprocess.Popen([sys.executable, "-m", "formation_np.learners.worker", "1"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        end = time.monotonic() + 60                  # its start (NumPy's import) on a loaded machine
        while proc.poll() is None and time.monotonic() < end:
            try:
                if _blocked_reading_stdin(proc.pid):
                    break
            except (OSError, IndexError):
                pytest.skip("needs Linux's /proc/PID/wchan and /proc/PID/syscall")
            time.sleep(0.05)
        if proc.poll() is None:                      # waiting on its stdin: the user presses Ctrl-C
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=5)                 # not communicate(): that would close its stdin
            except subprocess.TimeoutExpired:
                pytest.fail("still waiting on its stdin 5 s after a Ctrl-C")
            assert b"Traceback" not in proc.stderr.read()
        else:
            assert proc.returncode == 2 and b"not a command" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()                              # SIGKILL: the one signal it does not ignore
        proc.wait()
        for f in (proc.stdin, proc.stdout, proc.stderr):
            f.close()
