"""Solutions of chapter 08's exercises (run: python chapters/solutions/08_environment.py)."""
import json
import tempfile
from pathlib import Path

import numpy as np

from formation_np.config import EnvConfig
from formation_np.world.env import FormationEnv
from formation_np.book.exercises import check, paper_start_rewards, pd_episode_end
from formation_np.world.scenario import load_scenario


def exercise_1():
    """By hand, zero actions, nobody moves. Robot 2 at (1.78, 1.80), target (-1.5, 1.5):
    -(3.28 + 0.30) = -3.58. Its nearest neighbour, robot 4, is 0.49 m away, inside d_i, but the
    distance did not shrink, so under "deepening" it is no collision. Robot 3 at (-2.01, 2.135),
    target (1.5, -1.5): -(3.51 + 3.635) = -7.145."""
    by_hand = np.array([-(abs(1.78 + 1.5) + abs(1.80 - 1.5)), -(abs(-2.01 - 1.5) + abs(2.135 + 1.5))])
    assert np.allclose(by_hand, paper_start_rewards()[1:3])
    return by_hand


def exercise_2():
    """The chapter-01 PD controller from the paper's start ends at step 1 under "literal"
    (robots 2 and 4 start inside 0.6 m) *and* under "deepening": both robots head left and
    down, so their distance shrinks in the very first step while still inside 0.6 m. Under
    "radius" (0.4 m) it runs until robots 1 and 3 meet near the centre at step 13. So "radius" ends
    fewer episodes and is easier to *learn* at first, but it lets robots pass at 0.4 m,
    closer than the paper's d_i, and punishes nothing between 0.4 and 0.6 m."""
    return {rule: pd_episode_end(rule) for rule in ("literal", "deepening", "radius")}


def exercise_3(folder=None, steps=20, seed=0):
    """Three robots on a line; the two ends swap places, the middle one stays.
    Returns the scenario file's path; steps it with random actions."""
    folder = Path(folder or tempfile.mkdtemp())
    path = folder / "swap3.json"
    path.write_text(json.dumps({"initial_positions": [[-2.0, 0.0], [0.0, 0.0], [2.0, 0.0]],
                                "offsets": [[2.0, 0.0], [0.0, 0.0], [-2.0, 0.0]]}))
    sc = load_scenario(path)
    env = FormationEnv(sc, EnvConfig(robot="point", random_headings=False))
    rng = np.random.default_rng(seed)
    env.reset(rng, random_prob=0.0)
    for _ in range(steps):
        env.step(rng.uniform(-1, 1, (1, 3, 2)))
    return path


if __name__ == "__main__":
    check("08.1", exercise_1())
    check("08.2", exercise_2())
    check("08.3", exercise_3())
