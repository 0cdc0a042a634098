"""The training loop of Algorithm 1, and its CLI.

``python -m formation_np.train [--preset NAME] [--seed S] [--out DIR] [--scenario paper|random|FILE]
[--resume] [--transitions T]``

Each vector step: every one of ``n_envs`` environments acts (random actions during the warm-up,
then the actors plus Gaussian noise), the transitions go into the replay buffer, ended
environments restart, and all agents take ``updates_per_step`` updates. Every ``eval_every``
transitions the noise-free policy is rolled out for 40 s from the paper's start and from a fixed
set of random starts; the best evaluation so far is saved as ``DIR/best.npz``, because a policy's
quality swings from one evaluation to the next. The last state is ``DIR/final.npz``.

Files in DIR: ``episodes.csv`` (one row per finished episode: the learning curve of Fig. 2),
``evals.csv`` (one row per evaluation), ``best.npz``, ``final.npz``.
``--resume`` continues from ``DIR/final.npz``: networks, targets, Adam state, counters and the
random generator are restored; the replay buffer is not saved (it would be hundreds of MB), so it
is refilled by ``warmup`` transitions of the current noisy policy before updates resume.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formation_np import checkpoint
from formation_np.config import DEFAULT_PRESET, PRESETS, TrainConfig, preset
from formation_np.env import FormationEnv
from formation_np.evaluate import EVAL_SECONDS, metrics, random_starts, rollout
from formation_np.maddpg import MADDPG, NonFiniteLossError
from formation_np.replay import ReplayBuffer
from formation_np.scenario import Scenario, load_scenario, paper_scenario

EVAL_SEED = 12345
#: the result criterion of the paper start: every robot within 0.05 m, no pair below 0.45 m
STRICT_TOL, STRICT_PAIR = 0.05, 0.45


@dataclass
class TrainResult:
    agent: MADDPG
    episodes: list = field(default_factory=list)    # dicts: episode, transitions, reward, collided
    evals: list = field(default_factory=list)       # dicts: transitions, seconds, metrics...
    best: dict | None = None
    seconds: float = 0.0
    first_success: dict | None = None


def read_log(path) -> list[dict]:
    """Rows of a training log (``episodes.csv`` or ``evals.csv``) as dicts of strings."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def episode_rewards(path) -> np.ndarray:
    """The episode rewards of an ``episodes.csv`` (the learning curve of Fig. 2)."""
    return np.array([float(row["reward"]) for row in read_log(path)])


def evaluate_agent(agent: MADDPG, scenario: Scenario, cfg: TrainConfig, n_random: int) -> dict:
    """Deterministic 40 s rollouts from the paper start and ``n_random`` fixed random starts."""
    env_cfg = cfg.env
    steps = int(round(EVAL_SECONDS / env_cfg.dt))
    paper = metrics(rollout(agent.policy, scenario, env_cfg, steps))
    out = {"paper_final_error_max": paper["final_error_max"],
           "paper_min_pair": paper["min_pair_distance"],
           "paper_success": paper["success_rate"],
           "paper_strict": float(paper["final_error_max"] <= STRICT_TOL and paper["min_pair_distance"] >= STRICT_PAIR)}
    if n_random:
        p, th = random_starts(np.random.default_rng(EVAL_SEED), n_random, scenario, env_cfg)
        rnd = metrics(rollout(agent.policy, scenario, env_cfg, steps, p, th))
        out["random_success"] = rnd["success_rate"]
        out["random_final_error_mean"] = rnd["final_error_mean"]
    return out


def _score(ev: dict) -> tuple:
    """Which evaluation is best: paper start strict, then random success, then margins."""
    return (ev["paper_strict"], ev["paper_success"], ev.get("random_success", 0.0),
            ev["paper_min_pair"] - 10 * ev["paper_final_error_max"])


def _meta(env: FormationEnv, extra: dict) -> dict:
    return {"n_agents": env.N, "obs_dim": env.obs_dim, **extra}


def train(cfg: TrainConfig, scenario: Scenario | None = None, seed: int = 0, out_dir=None,
          resume: bool = False, progress=print, progress_every: float = 5.0) -> TrainResult:
    """Train MADDPG with policy estimation; see the module docstring. Returns a TrainResult."""
    scenario = paper_scenario() if scenario is None else scenario
    out = Path(out_dir) if out_dir is not None else None
    rng = np.random.default_rng(seed)
    env = FormationEnv(scenario, cfg.env, cfg.n_envs)
    agent = MADDPG(env.N, env.obs_dim, env.act_dim, cfg, rng)
    res = TrainResult(agent)
    transitions, episodes, start_fill = 0, 0, 0
    if resume:
        if out is None or not (out / "final.npz").exists():
            raise ValueError(f"--resume needs {out}/final.npz from an earlier run")
        arrays, saved_cfg, meta = checkpoint.load(out / "final.npz")
        if saved_cfg.replace(total_transitions=cfg.total_transitions) != cfg:   # a new budget is fine
            raise ValueError("the checkpoint was trained with another configuration; resume with "
                             "the same --preset (differences: " + ", ".join(
                                 k for k in cfg.__dataclass_fields__ if getattr(cfg, k) != getattr(saved_cfg, k)) + ")")
        agent.load_arrays(arrays)
        rng.bit_generator.state = meta["rng_state"]
        transitions, episodes = meta["transitions"], meta["episodes"]
        res.best = meta.get("best")
        start_fill = transitions
        progress(f"resumed at {transitions} transitions, {episodes} episodes")
    buf = ReplayBuffer(cfg.buffer_size, env.N, env.obs_dim, env.act_dim, np.dtype(cfg.dtype))
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        mode = "a" if resume else "w"
        ep_file = open(out / "episodes.csv", mode, newline="")
        ev_file = open(out / "evals.csv", mode, newline="")
        ep_csv, ev_csv = csv.writer(ep_file), csv.writer(ev_file)
        if not resume:
            ep_csv.writerow(["episode", "transitions", "reward", "collided"])
    obs = env.reset(rng)
    ep_ret = np.zeros(env.B)
    recent = []          # (reward, collided) of the last 100 episodes
    last = {}
    t0 = time.perf_counter()
    t_print = t0
    next_eval = (transitions // cfg.eval_every + 1) * cfg.eval_every
    interrupted = False

    def save_final():
        if out is not None:
            checkpoint.save(out / "final.npz", agent.arrays(), cfg, _meta(env, {
                "transitions": transitions, "episodes": episodes, "seed": seed,
                "rng_state": rng.bit_generator.state, "best": res.best}))

    try:
        while transitions < cfg.total_transitions:
            learning = len(buf) >= max(cfg.warmup, cfg.batch_size)   # also after a resume
            if transitions < cfg.warmup:
                a = rng.uniform(-1.0, 1.0, (env.B, env.N, env.act_dim))
            else:
                a = agent.act(obs, cfg.noise(transitions), rng)
            next_obs, r, term, ended, info = env.step(a)
            buf.add(obs, a, r, next_obs, term)
            ep_ret += r.mean(1)
            transitions += env.B
            if ended.any():
                for b in np.flatnonzero(ended):
                    episodes += 1
                    col = bool(term[b].any())
                    row = {"episode": episodes, "transitions": transitions, "reward": float(ep_ret[b]),
                           "collided": col}
                    res.episodes.append(row)
                    recent = (recent + [(row["reward"], col)])[-100:]
                    if out is not None:
                        ep_csv.writerow([episodes, transitions, f"{ep_ret[b]:.4f}", int(col)])
                ep_ret[ended] = 0.0
                obs = env.reset(rng, mask=ended)
            else:
                obs = next_obs
            if learning:
                for _ in range(cfg.updates_per_step):
                    last = agent.update(buf.sample(cfg.batch_size, rng))
            if transitions >= next_eval or transitions >= cfg.total_transitions:
                next_eval += cfg.eval_every
                ev = evaluate_agent(agent, scenario, cfg, cfg.eval_random_starts)
                ev.update(transitions=transitions, updates=agent.updates,
                          seconds=round(time.perf_counter() - t0, 2),
                          approx_error=last.get("approx_error", float("nan")),
                          critic_loss=last.get("critic", float("nan")))
                res.evals.append(ev)
                if out is not None:
                    if len(res.evals) == 1 and not resume:
                        ev_csv.writerow(list(ev))
                    ev_csv.writerow([ev[k] for k in ev])
                    ev_file.flush()
                    ep_file.flush()
                if ev["paper_strict"] and res.first_success is None:
                    res.first_success = ev
                if res.best is None or _score(ev) > _score(res.best):
                    res.best = ev
                    if out is not None:
                        checkpoint.save(out / "best.npz", agent.arrays(), cfg, _meta(env, {"eval": ev, "seed": seed}))
                progress(f"  eval @ {transitions}: paper err {ev['paper_final_error_max']:.3f} m, "
                         f"min pair {ev['paper_min_pair']:.2f} m, random success "
                         f"{ev.get('random_success', float('nan')):.2f}"
                         + ("  <- best" if res.best is ev else ""))
            now = time.perf_counter()
            if now - t_print >= progress_every:
                t_print = now
                done = transitions - start_fill
                rate = done / (now - t0)
                eta = (cfg.total_transitions - transitions) / max(rate, 1e-9)
                mean_r = np.mean([x[0] for x in recent]) if recent else float("nan")
                col = np.mean([x[1] for x in recent]) if recent else float("nan")
                progress(f"episode {episodes:6d} | {transitions:8d} steps | {rate:7.0f} steps/s | "
                         f"reward {mean_r:8.2f} | collisions {col:5.1%} | approx err "
                         f"{last.get('approx_error', float('nan')):.3f} | ETA {eta:5.0f} s")
    except KeyboardInterrupt:
        interrupted = True
        progress("interrupted: saving final.npz")
    finally:
        res.seconds = time.perf_counter() - t0
        save_final()
        if out is not None:
            ep_file.close()
            ev_file.close()
    if interrupted:
        raise KeyboardInterrupt
    return res


def parse_scenario(text: str) -> tuple[Scenario, float | None]:
    """--scenario: 'paper' (the paper's start, with random starts mixed in as the preset says),
    'random' (random starts only) or a JSON file."""
    if text == "paper":
        return paper_scenario(), None
    if text == "random":
        return paper_scenario(), 1.0
    return load_scenario(text), None


def parse_override(item: str):
    """'field=value' -> (field, value); the value is read as JSON where it can be (numbers, true,
    lists), else kept as a string."""
    if "=" not in item:
        raise ValueError(f"--set takes FIELD=VALUE, got {item!r}")
    key, text = item.split("=", 1)
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        value = text
    if isinstance(value, list):
        value = tuple(value)
    fields = TrainConfig.__dataclass_fields__ if not key.startswith("env.") else \
        TrainConfig().env.__dataclass_fields__
    name = key[4:] if key.startswith("env.") else key
    if name not in fields or name == "env":
        raise ValueError(f"--set: unknown field {key!r}; see formation_np/config.py")
    return key, value


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m formation_np.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default=DEFAULT_PRESET, choices=sorted(PRESETS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/latest", help="output folder (default runs/latest)")
    ap.add_argument("--scenario", default="paper", help="paper | random | path to a scenario JSON")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/final.npz")
    ap.add_argument("--transitions", type=int, default=None, help="override the training budget")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a TrainConfig field, e.g. --set gamma=0.5 --set env.a_max=2 (repeatable)")
    ap.add_argument("--blas-threads", type=int, default=None,
                    help="BLAS threads (default 1 unless OPENBLAS_NUM_THREADS is set: faster for these small networks)")
    ap.add_argument("--no-estimation", action="store_true",
                    help="use the other agents' true target policies (plain MADDPG)")
    args = ap.parse_args(argv)
    from formation_np.runtime import cli_default
    cli_default(args.blas_threads)
    try:
        cfg = preset(args.preset)
        scenario, rand = parse_scenario(args.scenario)
        changes = {}
        if rand is not None:
            changes["env"] = {"random_start_prob": rand}
        if args.transitions is not None:
            changes["total_transitions"] = args.transitions
        if args.no_estimation:
            changes["policy_estimation"] = False
        for item in args.set:
            key, value = parse_override(item)
            if key.startswith("env."):
                changes.setdefault("env", {})[key[4:]] = value
            else:
                changes[key] = value
        try:
            cfg = cfg.replace(**changes)
        except TypeError as e:
            raise ValueError(f"--set: {e}") from None
        print(f"training preset {args.preset!r} (seed {args.seed}) into {args.out}: "
              f"{cfg.total_transitions} transitions, robot {cfg.env.robot}", flush=True)
        res = train(cfg, scenario, args.seed, args.out, args.resume,
                    progress=lambda s: print(s, flush=True))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except NonFiniteLossError as e:
        print(f"error: {e}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"stopped; resume with --resume --out {args.out}", file=sys.stderr)
        return 130
    fs = res.first_success
    print(json.dumps({"seconds": round(res.seconds, 1), "episodes": len(res.episodes),
                      "first_success_transitions": fs["transitions"] if fs else None,
                      "first_success_seconds": fs["seconds"] if fs else None,
                      "best": res.best}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
