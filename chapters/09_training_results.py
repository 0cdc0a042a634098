# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 09 · Training and results (Table I, Figs. 2-7)
#
# Table I of the paper: actor learning rate $10^{-4}$, critic $10^{-5}$, batch 130,
# $\gamma = 0.001$, 60 steps an episode. The `paper` preset is that table verbatim; the
# `unicycle` and `point` presets are what this project measured to learn in minutes:

# %%
import json
from pathlib import Path

import numpy as np

from formation_np import book, plots
from formation_np.config import PRESETS, TrainConfig
from formation_np.evaluate import EVAL_SECONDS, load_policy, metrics, random_starts, rollout, shipped_checkpoint
from formation_np.reproduce import shipped_log
from formation_np.train import episode_rewards
from formation_np.scenario import paper_scenario

keys = ("actor_lr", "critic_lr", "batch_size", "gamma", "n_envs", "updates_per_step", "total_transitions")
print(f"{'preset':>9} " + " ".join(f"{k:>17}" for k in keys))
for name in ("paper", "point", "unicycle"):
    print(f"{name:>9} " + " ".join(f"{getattr(PRESETS[name], k)!s:>17}" for k in keys))

# %% [markdown]
# Train from scratch with `python -m formation_np.train --preset unicycle` (a progress line
# every 5 s; `OPENBLAS_NUM_THREADS=1` is faster on 2 cores). Here we use the shipped policy.
#
# ## Figs. 3-7 from the shipped weights

# %%
policy, cfg, meta = load_policy(shipped_checkpoint("unicycle"))
sc = paper_scenario()
ro = rollout(policy, sc, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)))
m = metrics(ro)
print({k: round(v, 3) if isinstance(v, float) else v for k, v in m.items()})
for q in ("x", "y", "vx", "vy"):
    print(book.save(plots.time_series(ro, q), f"09_{q}.png"))
print(book.save(plots.trajectories(ro), "09_trajectories.png"))

# %% [markdown]
# ## Fig. 2: the learning curve of the shipped run

# %%
rewards = episode_rewards(shipped_log("unicycle"))
print(book.save(plots.learning_curve({"unicycle preset": [rewards]}, window=200), "09_learning_curve.png"))

# %% [markdown]
# The paper's curve climbs from about −250 to near 0 over 5000 episodes. Ours climbs quickly
# and then stays near −55: the episode reward sums the L1 error over all 60 steps, and most of
# it is paid *on the way* across the arena, which no policy can avoid. The curve is an honest
# sum; the success criterion below is what says the task is solved.
#
# ## Random starts and a shifted, rotated formation

# %%
k = book.budget(100, 10)
p, th = random_starts(np.random.default_rng(0), k, sc, cfg.env)
rnd = metrics(rollout(policy, sc, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)), p, th))
print(f"{k} random starts: success {rnd['success_rate']:.0%}, collision rate {rnd['collision_rate']:.0%}, "
      f"final error mean {rnd['final_error_mean']:.3f} m")
x, y, t = 1.0, -0.5, 0.6
R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
moved = sc.with_reference([x, y, t])
sh = metrics(rollout(policy, moved, cfg.env, int(round(EVAL_SECONDS / cfg.env.dt)),
                     sc.initial_positions[None] @ R.T + [x, y], sc.initial_headings[None] + t))
print(f"shifted by ({x}, {y}) m, turned {t} rad: final error max {sh['final_error_max']:.3f} m, "
      f"min pair {sh['min_pair_distance']:.2f} m")

# %% [markdown]
# ## γ = 0.001, Table I's rates, and the ablation
# Measured runs are summarised in `figures/README.md` and `figures/study.md` with the commands
# that made them. In short: **γ = 0.001 works** because the reward (16) is computed on the next state, so a
# nearly myopic critic is a one-step look-ahead of the very quantity to minimise, including the
# −10 a step would cause; a standard γ must learn a long-horizon value from a sparse
# collision signal. The ablation of the paper's claim — estimated against true policies — is
# in `figures/ablation.json` (`python -m formation_np.ablation`):

# %%
ablation = Path("figures") / "ablation.json"
if ablation.exists():
    data = json.loads(ablation.read_text())
    print("made by:", data["command"])
    for variant, runs in data["runs"].items():
        first = [r["first_success_transitions"] for r in runs]
        best = [r["best_random_success"] for r in runs]
        print(f"{variant:>9} policies: first paper-start success after {first} transitions; "
              f"best random-start success {best}")
else:
    print("figures/ablation.json not found (run from the repository root, or run python -m formation_np.ablation)")

# %% [markdown]
# > **What the paper does not say.** How long training takes and which checkpoint to keep. The
# > paper reports 500,000 episodes; here a few hundred thousand transitions (a few thousand
# > episodes of 32 parallel environments) suffice. A policy's quality swings from one
# > evaluation to the next, so training keeps the best of its periodic deterministic
# > evaluations (`best.npz`), not the last weights.
#
# ## Exercises
# 1. Train the `paper` preset for 300k transitions. Does Table I learn? How far does it get?
# 2. Train with `--set gamma=0.95`. Where do the robots stop, and why?
# 3. Evaluate the shipped policy on 300 random starts (`python -m formation_np.evaluate --scenario random --episodes 300 --json`). What do the failures have in common?
