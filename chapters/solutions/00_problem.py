"""Solutions of chapter 00's exercises (run: python chapters/solutions/00_problem.py)."""
import json
import tempfile
from pathlib import Path

import numpy as np

from formation_np.evaluation import plots
from formation_np.world.consensus import desired_positions
from formation_np.book.exercises import check, segment_distance
from formation_np.world.scenario import load_scenario, paper_scenario


def exercise_1():
    """The pairs of straight paths that cross or touch (robots from 1), and the closest miss."""
    sc = paper_scenario()
    gaps = {(i + 1, j + 1): segment_distance(sc.initial_positions[i], sc.offsets[i],
                                             sc.initial_positions[j], sc.offsets[j])
            for i in range(4) for j in range(i + 1, 4)}
    pairs = {p for p, g in gaps.items() if g < 0.05}
    # within 5 cm counts as touching. Robots 1 and 4 drive head-on along the same diagonal
    # (robot 1's target lies on robot 4's path); robot 2 starts 1.4 cm from robot 4's path;
    # robot 3 crosses 1, 2 and 4 near the centre: {(1, 3), (1, 4), (2, 3), (2, 4), (3, 4)}.
    # Only robots 1 and 2 miss each other, by 0.273 m: robot 2's path ends at (-1.5, 1.5),
    # robot 1's passes (-1.5, -1.5) ... (1.5, 1.5), and the closest points are robot 2's start
    # (1.78, 1.80) and robot 1's target (1.5, 1.5)
    gap = min(g for g in gaps.values() if g >= 0.05)
    return pairs, gap


def exercise_2():
    """The targets of the formation turned by 45 degrees about the origin, Eq. (15)."""
    sc = paper_scenario().with_reference([0.0, 0.0, np.pi / 4])
    targets = desired_positions(np.broadcast_to(sc.reference, (4, 3)), sc.offsets)
    # by hand: (1.5, 1.5) turned by 45 degrees is (0, 1.5 sqrt 2) = (0, 2.12)
    fig = plots.formation_diagram(sc.offsets, sc.reference, sc.initial_positions, sc.safe_distance)
    return targets, fig


def exercise_3(folder=None):
    """A 5-robot pentagon as a scenario file; returns its path."""
    folder = Path(folder or tempfile.mkdtemp())
    k = np.arange(5)
    offsets = 1.5 * np.stack([np.cos(np.pi / 2 + 2 * np.pi * k / 5), np.sin(np.pi / 2 + 2 * np.pi * k / 5)], 1)
    starts = 2.2 * np.stack([np.cos(2 * np.pi * k / 5 + 0.6), np.sin(2 * np.pi * k / 5 + 0.6)], 1)
    path = folder / "pentagon5.json"
    path.write_text(json.dumps({"initial_positions": starts.round(3).tolist(),
                                "offsets": offsets.round(6).tolist()}, indent=1))
    sc = load_scenario(path)
    plots.formation_diagram(sc.offsets, sc.reference, sc.initial_positions, sc.safe_distance)
    return path


if __name__ == "__main__":
    check("00.1", exercise_1())
    check("00.2", exercise_2()[0])
    check("00.3", exercise_3())
