"""Solutions of chapter 10's exercises (run: python chapters/solutions/10_beyond_the_paper.py)."""
import numpy as np

from formation_np.evaluation.baselines import orca, pd_potential
from formation_np.config import EnvConfig
from formation_np.world.observation import observation_slices
from formation_np.evaluation.rollouts import (load_policy, metrics, random_starts, rollout,
                                              shipped_checkpoint)
from formation_np.world.scenario import Scenario, paper_scenario
from formation_np.evaluation.conditions import with_noise


def keep_right(policy, n_agents: int, robot: str, angle: float = 0.3):
    """Wrap a policy so every robot aims a little to the right of its target: the observed error
    e_i is turned clockwise by ``angle`` rad. Near the target the turned error still points
    within 90 degrees of the target, so the robot still arrives (on a slight spiral)."""
    sl = observation_slices(n_agents, "all", robot)
    c, s = np.cos(angle), np.sin(angle)
    k = sl["error"].start

    def biased(obs):
        obs = obs.copy()
        ex, ey = obs[..., k].copy(), obs[..., k + 1].copy()
        obs[..., k], obs[..., k + 1] = c * ex + s * ey, -s * ex + c * ey
        return policy(obs)
    return biased


def head_on_swap():
    return Scenario(initial_positions=[[-2.0, 0.0], [2.0, 0.0]], offsets=[[2.0, 0.0], [-2.0, 0.0]],
                    initial_headings=[0.0, np.pi])


def exercise_1(angle=0.3):
    """ORCA's head-on deadlock is broken by a common convention, "keep right": both robots
    prefer a velocity turned slightly clockwise, so they are no longer exactly opposed and
    their half-planes let them slide past. Returns the final error (m) of the exact head-on
    swap, plain and with the bias."""
    cfg = EnvConfig(robot="point", random_headings=False)
    plain = metrics(rollout(orca(cfg), head_on_swap(), cfg, 200))["final_error_max"]
    biased = metrics(rollout(keep_right(orca(cfg), 2, "point", angle), head_on_swap(), cfg, 200))["final_error_max"]
    return plain, biased


def pd_blind(obs):
    """The chapter-01 PD law, no avoidance: it ignores every other robot."""
    return np.clip((obs[..., 2:4] - 1.6 * obs[..., 0:2]) / 3.0, -1, 1)


def one_selfish(policy, who=0):
    """Robot ``who`` drives by pd_blind, the others by ``policy``."""
    def mixed(obs):
        a = np.array(policy(obs), copy=True)
        a[:, who] = pd_blind(obs)[:, who]
        return a
    return mixed


def exercise_2(k=20, seed=0):
    """Robot 1 ignores everybody (PD straight to its target); the other three run each
    controller. Measured on 20 random starts: ORCA copes best (95 % success, it was built for
    reciprocal agents but still dodges), the learned policy next (85 %; it never met a
    non-cooperative robot in training), PD + potentials worst (65 %, no better than nobody
    avoiding). Returns {controller: (success rate, collision rate)} with and without the
    selfish robot."""
    learned, cfg, _ = load_policy(shipped_checkpoint("unicycle"))
    sc = paper_scenario()
    p, th = random_starts(np.random.default_rng(seed), k, sc, cfg.env)
    out = {}
    for name, pol in {"learned": learned, "pd_potential": pd_potential(cfg.env), "orca": orca(cfg.env)}.items():
        selfish = metrics(rollout(one_selfish(pol), sc, cfg.env, 200, p, th))
        coop = metrics(rollout(pol, sc, cfg.env, 200, p, th))
        out[name] = {"selfish": (selfish["success_rate"], selfish["collision_rate"]),
                     "cooperative": (coop["success_rate"], coop["collision_rate"])}
    return out


def exercise_3(sigmas=(0.0, 0.1, 0.3), k=20, seed=0):
    """Actuation noise (std in units of a_max on every action). Measured on 20 random starts:
    the learned policy degrades least (95 %, 95 %, 85 %; a guess at why: it is a bang-bang
    controller that corrects every step anyway); ORCA holds at 0.1 and drops to about 55 % at 0.3; PD +
    potentials collapses (75 %, 10 %, 0 %): its repulsion is gentle, the noise pushes robots
    into each other. Returns {controller: [success rate at each sigma]}."""
    learned, cfg, _ = load_policy(shipped_checkpoint("unicycle"))
    sc = paper_scenario()
    p, th = random_starts(np.random.default_rng(seed), k, sc, cfg.env)
    out = {}
    for name, make in {"learned": lambda: learned, "pd_potential": lambda: pd_potential(cfg.env),
                       "orca": lambda: orca(cfg.env)}.items():
        out[name] = [metrics(rollout(with_noise(make(), 4, "unicycle", np.random.default_rng(1), act=s),
                                     sc, cfg.env, 200, p, th))["success_rate"] for s in sigmas]
    return out


if __name__ == "__main__":
    print("10.1 head-on swap final error, plain / keep right (m):", exercise_1())
    print("10.2", exercise_2())
    print("10.3", exercise_3())
