"""Test set-up: the hypothesis profile is chosen by FORMATION_NP_TEST_PROFILE
(ci | fixed | mutation | dev | thorough).

The profiles, and why:

* ``ci`` (the default): 25 examples a property, **randomised**, deadline off. A property test
  is a search for a counterexample; derandomised it would try the same 25 inputs on every run,
  fixed examples that never find anything new. Randomised, every run (every CI job, every
  developer's run) searches 25 fresh inputs, so the suite keeps looking. The seed of the run is
  printed in pytest's header ("hypothesis seed: S"); ``pytest --hypothesis-seed=S`` (or
  ``FORMATION_NP_HYPOTHESIS_SEED=S``) replays it, and a failing example is also kept in
  ``.hypothesis/`` and tried first next time. 25 is what the time budget allows: the heaviest
  properties are finite-difference gradient checks (~0.1 s an example). The deadline is off
  because the machines that run the suite are shared and slow (2 cores, training runs beside
  it): a deadline would fail on load, not on a bug; the too_slow health check is off likewise.
* ``fixed``: the old derandomised ``ci`` (the same 25 examples every run), for bisecting a
  change with everything else held still.
* ``mutation``: ``fixed`` without shrinking, for ``benchmarks/mutation_check.py``, which only
  needs to know whether a test fails (shrinking a counterexample can take minutes).
* ``dev`` (60) and ``thorough`` (500 a property, all passing when this was written): longer
  searches, randomised, for before a release or after touching the maths.
"""
import os

import matplotlib
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, settings

matplotlib.use("Agg")

# one BLAS thread, as the CLIs and the chapters run: training's second process (the
# approximators' worker) has the other core, and warns otherwise
from formation_np import blas_threads as runtime  # noqa: E402

runtime.set_threads(1)

_SLOW_OK = [HealthCheck.too_slow]
settings.register_profile("ci", max_examples=25, deadline=None, suppress_health_check=_SLOW_OK)
settings.register_profile("fixed", max_examples=25, deadline=None, derandomize=True,
                          suppress_health_check=_SLOW_OK)
settings.register_profile("mutation", max_examples=25, deadline=None, derandomize=True,
                          suppress_health_check=_SLOW_OK,
                          phases=[Phase.explicit, Phase.reuse, Phase.generate])
settings.register_profile("dev", max_examples=60, deadline=None, suppress_health_check=_SLOW_OK)
settings.register_profile("thorough", max_examples=500, deadline=None, suppress_health_check=_SLOW_OK)
PROFILE = os.environ.get("FORMATION_NP_TEST_PROFILE", "ci")
settings.load_profile(PROFILE)


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config):
    """Choose the run's hypothesis seed before hypothesis's own plugin reads --hypothesis-seed,
    so that it can be printed and replayed (not for ``fixed``, which has no seed to choose)."""
    if PROFILE in ("fixed", "mutation") or config.getoption("hypothesis_seed", None) is not None:
        return
    seed = os.environ.get("FORMATION_NP_HYPOTHESIS_SEED")
    if seed is None:
        seed = int(np.random.SeedSequence().entropy % 2**32)     # fresh entropy from the OS
    config.option.hypothesis_seed = str(int(seed))


def pytest_report_header(config):
    seed = config.getoption("hypothesis_seed", None)
    if seed is None:
        return f"hypothesis profile {PROFILE!r}: derandomised"
    return f"hypothesis seed: {seed} (replay with --hypothesis-seed={seed}), profile {PROFILE!r}"


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """The seed again after a failing run (the header is not shown under -q)."""
    seed = config.getoption("hypothesis_seed", None)
    if seed is not None and terminalreporter.stats.get("failed"):
        terminalreporter.write_line(f"hypothesis seed of this run: {seed} "
                                    f"(replay with --hypothesis-seed={seed})")


@pytest.fixture
def refused(capsys):
    """``refused(main, argv)``: run a CLI's ``main(argv)`` and return its one stderr line,
    asserting what every refusal of bad input is: exit code 2, exactly one line on stderr, no
    traceback, and nothing on stdout (no work reported)."""
    def run(main, argv):
        try:
            code = main(argv)
        except SystemExit as e:             # argparse's own checks exit from inside main
            code = e.code
        out, err = capsys.readouterr()
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code == 2 and len(lines) == 1 and "Traceback" not in err, (code, err)
        assert out == "", out
        return lines[0]
    return run


@pytest.fixture
def no_pass_fds(monkeypatch):
    """A system where processes cannot be handed descriptors: as on Windows, where CPython's
    Popen *asserts* that pass_fds is empty (an AssertionError, not an OSError), so the
    approximators' worker (formation_np.learners.worker) cannot start."""
    import subprocess
    from formation_np.learners import worker as parallel
    real = subprocess.Popen

    def windows_popen(*args, **kw):
        assert not kw.get("pass_fds"), "pass_fds not supported on Windows."   # as CPython does
        return real(*args, **kw)
    monkeypatch.setattr(parallel.subprocess, "Popen", windows_popen)
