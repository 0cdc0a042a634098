"""Mutation check: break the learner one line at a time in a copy of the package and see which
breaks the tests miss (issue 15, part 1).

    python benchmarks/mutation_check.py [--ref REF] [--groups new,old] [--only NAME ...] [--list]

The package and its tests are copied to a temporary folder (the working tree, or with ``--ref``
the files of a commit, through ``git archive``, so that other people's half-done edits stay
out). For each mutation below -- a list of (file, old text, new text) substitutions, tried in
order until one applies -- the one file is changed in the copy, the test files of each group are
run against it (``PYTHONPATH`` = the copy, ``pytest -x``) and the file is restored. A mutation is
*killed* when a test fails, *survives* when all pass (a timeout, ``--timeout``, is reported as
such and decides nothing), and is *not applicable* when none of its
old texts occurs exactly once (the code moved: update the list). The unmutated copy must pass
first. Groups, as pytest markers: ``new`` = the tests marked ``breaks``, written against these
breaks (tests/test_maddpg_update.py, tests/test_learns.py, a few in test_loop.py and
test_replay.py); ``old`` = the learner's earlier tests, marked ``learner`` (tests/test_maddpg.py,
tests/test_optim.py, tests/test_replay.py), to show what they alone would miss.
Exit status 1 if any mutation survives (or times out in) a group that was run. Standard library
only.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# pytest arguments of each group: the markers registered in pyproject.toml
GROUPS = {"new": ["-m", "breaks", "tests"], "old": ["-m", "learner and not breaks", "tests"]}
M, T = "formation_np/learners/maddpg.py", "formation_np/training/loop.py"
AC = "formation_np/ml/actor_critic.py"                 # what both learners share
O, R = "formation_np/ml/optim.py", "formation_np/ml/replay.py"


@dataclass
class Mutation:
    name: str
    what: str
    path: str
    subs: list          # [(old, new), ...]: the first old text found exactly once is replaced
    every: bool = False  # replace every occurrence of the old text (>= 1) instead of exactly one


MUTATIONS = [
    # ---- the twelve breaks of issue 15 ----
    Mutation("soft_update_swapped", "soft update direction swapped (live pulled to target)", AC,
             [("soft_update(self.targets[name].params, net.params,",
               "soft_update(net.params, self.targets[name].params,")]),
    Mutation("tau_one", "tau set to 1 (hard copy)", AC,
             [("net.params, self.config.tau, buf=net.grads)", "net.params, 1.0, buf=net.grads)")]),
    Mutation("approx_targets_frozen", "the approximators' targets never updated", AC,
             [("soft_update(self.targets[name].params, net.params, self.config.tau, buf=net.grads)",
               'name == "approx" or soft_update(self.targets[name].params, net.params, '
               "self.config.tau, buf=net.grads)")]),
    Mutation("live_actor_in_target", "the live actors in the critic target", M,
             [('t["actors"]', "self.actors")], every=True),
    Mutation("live_critic_in_target", "the live critics in the critic target", M,
             [('t["critics"]', "self.critics")], every=True),
    Mutation("no_grad_clip", "no gradient clipping", AC,
             [("clip_grad_norm(net.grads, self.config.grad_clip)", "None  # mutation: no clipping")]),
    Mutation("replay_never_stores_done", "the replay never stores done (train loop)", T,
             [("buf.store(loop.obs, a, r, next_obs, term, info)",
               "buf.store(loop.obs, a, r, next_obs, 0 * term, info)")]),
    Mutation("time_limit_terminal", "the time limit stored as terminal (train loop)", T,
             [("buf.store(loop.obs, a, r, next_obs, term, info)",
               "buf.store(loop.obs, a, r, next_obs, term | ended[:, None], info)")]),
    Mutation("exploration_unclipped", "exploration actions left unclipped", AC,
             [("a = np.clip(a + noise * rng.standard_normal(a.shape), -1.0, 1.0)",
               "a = a + noise * rng.standard_normal(a.shape)")]),
    Mutation("no_done_mask", "no (1 - d) mask in the target", M,
             [("y = (1.0 - d) * q2", "y = 1.0 * q2")]),
    Mutation("absorbing_factor", "a wrong absorbing factor (1 / (1 - gamma))", M,
             [("(cfg.gamma / (1.0 - cfg.gamma))", "(1.0 / (1.0 - cfg.gamma))")]),
    Mutation("other_agents_done", "another agent's done in agent i's target", M,
             [("d = np.ascontiguousarray(done.T)[..., None]",
               "d = np.ascontiguousarray(done.T[::-1])[..., None]")]),
    # ---- near relatives ----
    Mutation("live_approx_in_target", "the live approximators in the critic target", M,
             [('t["approx"]', "self.approx")], every=True),
    Mutation("true_actors_with_estimation", "estimation on, but the target uses the true actors", M,
             [("N + i * (N - 1) + m if cfg.policy_estimation else j", "j")]),
    Mutation("own_actor_for_all_plain", "policy_estimation=False uses agent i's actor for all", M,
             [("N + i * (N - 1) + m if cfg.policy_estimation else j",
               "N + i * (N - 1) + m if cfg.policy_estimation else i")]),
    Mutation("gamma_dropped", "gamma left out of the target", M, [("y *= cfg.gamma", "y *= 1.0")]),
    Mutation("reward_scale_dropped", "reward_scale left out", M,
             [("r *= cfg.reward_scale", "r *= 1.0")]),
    Mutation("target_from_obs", "critic target computed from s instead of s'", M,
             [("xo, act, rew, xn, done = self.prepare(batch)\n",
               "xo, act, rew, xn, done = self.prepare(batch)\n        xn = xo\n"),
              ("y = self._critic_target(xn, rew, done)", "y = self._critic_target(xo, rew, done)"),
              ("y = self.critic_target(next_obs, rew, done)", "y = self.critic_target(obs, rew, done)")]),
    Mutation("rewards_scaled_in_place", "critic_target scales the caller's rewards in place (S = 1)", M,
             [('r = np.array(rew.T, order="C")[..., None]', "r = np.ascontiguousarray(rew.T)[..., None]")]),
    Mutation("actor_descends_q", "the actor's gradient sign flipped (descends Q)", M,
             [("np.full_like(qa, -1.0 / S)", "np.full_like(qa, 1.0 / S)")]),
    Mutation("clip_one_global_norm", "one clipping norm over all stacked networks", O,
             [("scale = np.minimum(1.0, max_norm / np.maximum(norms, 1e-12))",
               "scale = np.minimum(1.0, max_norm / "
               "np.maximum(np.sqrt((norms * norms).sum()) + 0 * norms, 1e-12))")]),
    Mutation("soft_update_ignores_tau", "soft_update copies (tau ignored)", O,
             [("buf *= target.dtype.type(tau)", "buf *= target.dtype.type(1.0)")]),
    Mutation("replay_drops_done", "the replay buffer does not write done", R,
             [("getattr(self, name)[idx] = x", 'if name != "done": getattr(self, name)[idx] = x')]),
    Mutation("warmup_actions_wide", "warm-up actions drawn from [-2, 2]", T,
             [("rng.uniform(-1.0, 1.0, env.action_shape)", "rng.uniform(-2.0, 2.0, env.action_shape)")]),
    Mutation("no_exploration_noise", "the train loop explores without noise", T,
             [("a = agent.act(loop.obs, cfg.noise(loop.transitions), rng)",
               "a = agent.act(loop.obs, 0.0, rng)"),
              ("a = agent.act(obs, cfg.noise(transitions), rng)", "a = agent.act(obs, 0.0, rng)")]),
    Mutation("obs_never_advances", "the train loop never moves obs on to next_obs", T,
             [("        loop.obs = next_obs\n", "        loop.obs = loop.obs\n"),
              ("            obs = next_obs\n", "            obs = obs\n")]),
    Mutation("never_updates", "the train loop samples but never updates", T,
             [("loop.last_losses = agent.update(buf.sample(cfg.batch_size, rng))",
               "loop.last_losses = {} if buf.sample(cfg.batch_size, rng) else {}"),
              ("last = agent.update(buf.sample(cfg.batch_size, rng))",
               "last = {} if buf.sample(cfg.batch_size, rng) else {}")]),
    # ---- issue 24: the world's breaks (env, rewards, consensus, restarts) ----
    Mutation("progress_from_start", "the progress reward measured from the episode's start "
             "(prev_err never moved on)", "formation_np/world/env.py",
             [("self.prev_nearest, self.prev_err = nearest, e",
               "self.prev_nearest, self.prev_err = nearest, self.prev_err")]),
    Mutation("deepening_from_start", "the deepening collision rule compares with the start's "
             "distance (prev_nearest never moved on)", "formation_np/world/env.py",
             [("self.prev_nearest, self.prev_err = nearest, e",
               "self.prev_nearest, self.prev_err = self.prev_nearest, e")]),
    Mutation("consensus_ignores_links", "Consensus.step mixes over every edge of G whatever the "
             "links mask says", "formation_np/world/consensus.py",
             [("laplacian(self.A * links)", "laplacian(self.A)")]),
    Mutation("env_links_unused", "the env never hands its working links to the consensus step",
             "formation_np/world/env.py", [("self._links(), self._frame)", "None, self._frame)")]),
    Mutation("link_dropout_no_effect", "link_dropout draws failures but no link fails",
             "formation_np/world/env.py",
             [("links = links * (up | up.transpose(0, 2, 1))", "links = links * 1.0")]),
    Mutation("switching_no_effect", "switch_every keeps the whole graph in every phase",
             "formation_np/world/env.py",
             [("links[sw] = np.stack(self._edge_parity)[phase[sw]]", "links[sw] = 1.0")]),
    Mutation("loop_acts_on_old_obs", "after a restart the train loop (both learners') acts on the "
             "old episode's last observation", T,
             [("loop.obs = env.reset(rng, mask=ended)",
               "loop.obs = (env.reset(rng, mask=ended), next_obs)[1]")]),
    Mutation("env_reset_returns_old_obs", "FormationEnv.reset(mask) returns the restarted "
             "environments' old observations", "formation_np/world/env.py",
             [("obs[idx] = self._observe(idx)", "obs[idx] = (self._observe(idx), obs[idx])[1]")]),
    Mutation("task_reset_keeps_old_obs", "TaskWorld.reset(mask) keeps the restarted "
             "environments' old observations", "formation_np/world/tasks.py",
             [("self._obs[gi][idx] = fresh[idx]", "self._obs[gi][idx] = self._obs[gi][idx]")]),
    Mutation("vector_autoreset_old_obs", "the vector env's autoreset returns the discarded "
             "step's observation, not the new episode's first", "formation_np/adapters/vector.py",
             [("obs = self.world.reset(self._np_random, mask=restart)",
               "self.world.reset(self._np_random, mask=restart)")]),
    Mutation("lossy_tasks_keep_every_link", "TaskWorld's lossy episodes get no link failures "
             "and no switching (own estimates only)", "formation_np/world/tasks.py",
             [("link_dropout=[tasks.link_dropout if lossy else cfg.link_dropout],\n"
               "                         switch_every=[tasks.switch_every if lossy else cfg.switch_every])",
               "link_dropout=[cfg.link_dropout],\n"
               "                         switch_every=[cfg.switch_every])")]),
    # (end of the world's block)
    # ---- issue 24: the learner's breaks (deployment, schedule, plain reference, reports) ----
    Mutation("deploy_live_actors", "the live actors deployed when the config asks for the target actors", AC,
             [('net = self.targets["actors"] if self.config.deploy_target_actor else self.actors',
               "net = self.actors")]),
    Mutation("export_live_actors", "export_policy ships the live actors when the config asks for the "
             "target actors", "formation_np/training/checkpoint.py",
             [('key = "actors.target" if config.deploy_target_actor else "actors.params"',
               'key = "actors.params"')]),
    Mutation("load_policy_live_actors", "a checkpoint's policy loaded (evaluate) with its live actors as the "
             "deployed ones", AC,
             [('(f"{name}.target", self.targets[name].params)):',
               '(f"{name}.params" if policy_only else f"{name}.target", self.targets[name].params)):')]),
    Mutation("first_update_late", "the first update one vector step late (train loop)", T,
             [("    held = len(buf)\n", "    held = len(buf) - env.rows_per_step\n")]),
    Mutation("shared_first_update_late", "the first update one vector step late (the shared learner's "
             "rule of the train loop)", T,
             [("held = len(buf)                                  # (the shared",
               "held = len(buf) - env.rows_per_step             # (the shared")]),
    Mutation("noise_schedule_backwards", "the exploration noise schedule running backwards (noise_end "
             "to noise_start)", "formation_np/config.py",
             [("return self.noise_start + frac * (self.noise_end - self.noise_start)",
               "return self.noise_end + frac * (self.noise_start - self.noise_end)")]),
    Mutation("lr_schedule_backwards", "the shared learner's learning-rate decay running backwards (lr_end "
             "up to the full rates)", AC,
             [("frac = 1.0 - (1.0 - self.config.lr_end) * min(1.0, fraction)",
               "frac = self.config.lr_end + (1.0 - self.config.lr_end) * min(1.0, fraction)")]),
    Mutation("plain_clamp_passes_gradient", "the plain reference's log-std clamp passing gradient outside "
             "its range", "formation_np/learners/plain.py",
             [("dls = -(z * z - 1.0 + lam) / S * (raw == log_std)", "dls = -(z * z - 1.0 + lam) / S * 1.0")]),
    Mutation("plain_shared_clamp_passes_gradient", "the shared plain reference's log-std clamp passing "
             "gradient outside its range", "formation_np/learners/plain_shared.py",
             [("dls = -(z * z - 1.0 + lam) * w / n * (raw == log_std)", "dls = -(z * z - 1.0 + lam) * w / n * 1.0")]),
    Mutation("clamp_passes_gradient", "the fast learners' log-std clamp passing gradient outside its range",
             "formation_np/ml/distributions.py",
             [("return log_std, (raw == log_std)", "return log_std, (raw == raw)")]),
    Mutation("reported_q_is_target", "the reported critic value (update's \"q\") being the target's mean", M,
             [("return loss, float(q.sum()) / q.size", "return loss, float(y.sum()) / y.size")]),
    Mutation("shared_reported_q_is_target", "the shared learner's reported critic value being the target's mean",
             "formation_np/learners/parameter_sharing.py",
             [("return loss, float(q.mean())", "return loss, float(y.mean())")]),
    # (end of the learner's block)
]


def make_copy(dest: Path, ref: str | None) -> None:
    """The package, the tests, pyproject.toml and the README, from the working tree or from commit ``ref``."""
    parts = ["formation_np", "tests", "pyproject.toml", "README.md"]  # (tests read the README)
    if ref is None:
        for p in parts:
            src = ROOT / p
            if src.is_dir():
                shutil.copytree(src, dest / p, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
            else:
                shutil.copy2(src, dest / p)
        return
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", ref, *parts], capture_output=True,
                             check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)


def apply(m: Mutation, text: str):
    """(mutated text, old) for the first substitution that applies, else (None, reason)."""
    for old, new in m.subs:
        n = text.count(old)
        if n == 1 or (m.every and n >= 1):
            return text.replace(old, new), old
    counts = [text.count(old) for old, _ in m.subs]
    return None, ("ambiguous" if any(counts) else "code moved") + f" (counts {counts})"


def run_tests(copy: Path, files: list[str], timeout: float) -> tuple[str, str]:
    """('pass' | 'fail' | 'timeout', the first failing test) of pytest -x on ``files`` in ``copy``."""
    # the derandomised hypothesis profile without shrinking (tests/conftest.py): the same
    # examples for every mutation, and a failure is reported at once instead of minimised
    env = dict(os.environ, PYTHONPATH=str(copy), PYTHONDONTWRITEBYTECODE="1", OPENBLAS_NUM_THREADS="1",
               FORMATION_NP_TEST_PROFILE="mutation")
    cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", "-rf", *files]
    try:
        p = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout", ""
    if p.returncode == 0:
        return "pass", ""
    failed = [ln.split(" ", 1)[1].split(" - ")[0] for ln in p.stdout.splitlines()
              if ln.startswith(("FAILED", "ERROR"))]
    return "fail", (failed[0] if failed else p.stdout.strip().splitlines()[-1] if p.stdout.strip() else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ref", default=None, help="copy this commit (git archive) instead of the working tree")
    ap.add_argument("--groups", default="new", help="comma-separated test groups: " + ", ".join(GROUPS))
    ap.add_argument("--only", nargs="*", default=None, metavar="NAME", help="run these mutations only")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per test run")
    args = ap.parse_args(argv)
    if args.list:
        for m in MUTATIONS:
            print(f"{m.name:28s} {m.path:34s} {m.what}")
        return 0
    groups = [g for g in args.groups.split(",") if g]
    bad = [g for g in groups if g not in GROUPS]
    if bad or not groups:
        ap.error(f"--groups: unknown {bad}; choose from {sorted(GROUPS)}")
    chosen = MUTATIONS if args.only is None else [m for m in MUTATIONS if m.name in args.only]
    if args.only is not None and len(chosen) != len(set(args.only)):
        ap.error(f"--only: unknown names {sorted(set(args.only) - {m.name for m in MUTATIONS})}")
    survived = timeouts = 0
    with tempfile.TemporaryDirectory(prefix="mutation_") as tmp:
        copy = Path(tmp)
        make_copy(copy, args.ref)
        probe = subprocess.run([sys.executable, "-c", "import formation_np; print(formation_np.__file__)"],
                               cwd=copy, env=dict(os.environ, PYTHONPATH=str(copy)),
                               capture_output=True, text=True)
        if not probe.stdout.strip().startswith(str(copy)):
            print(f"error: the copy's package is not the one imported: {probe.stdout}{probe.stderr}",
                  file=sys.stderr)
            return 2
        print(f"copy of {'the working tree' if args.ref is None else args.ref} in {copy}; groups: "
              + "; ".join(f"{g} = {' '.join(GROUPS[g])}" for g in groups))
        for g in groups:
            status, first = run_tests(copy, GROUPS[g], args.timeout)
            if status != "pass":
                print(f"error: the unmutated copy does not pass group {g!r}: {status} {first}",
                      file=sys.stderr)
                return 2
        print(f"{'mutation':28s} " + " ".join(f"{g:8s}" for g in groups) + " first failing test")
        for m in chosen:
            path = copy / m.path
            original = path.read_text()
            mutated, old = apply(m, original)
            if mutated is None:
                print(f"{m.name:28s} " + " ".join(f"{'n/a':8s}" for _ in groups) + f" not applicable: {old}")
                continue
            try:
                compile(mutated, str(path), "exec")
            except SyntaxError as e:
                print(f"{m.name:28s} invalid mutation: {e}")
                continue
            path.write_text(mutated)
            t0 = time.perf_counter()
            try:
                verdicts, firsts = [], []
                for g in groups:
                    status, first = run_tests(copy, GROUPS[g], args.timeout)
                    verdicts.append({"pass": "SURVIVED", "fail": "killed", "timeout": "timeout"}[status])
                    firsts.append(first)
                    survived += status == "pass"
                    timeouts += status == "timeout"
            finally:
                path.write_text(original)
            shown = next((f for f in firsts if f), "")
            print(f"{m.name:28s} " + " ".join(f"{v:8s}" for v in verdicts)
                  + f" {shown}  [{time.perf_counter() - t0:.0f} s]", flush=True)
    print(f"{len(chosen)} mutations, {survived} survivals, {timeouts} timeouts (inconclusive: "
          "a loaded machine, or a mutation that hangs; rerun with a larger --timeout)")
    return 1 if survived or timeouts else 0


if __name__ == "__main__":
    sys.exit(main())
