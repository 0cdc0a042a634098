"""Scenarios: where the robots start, the formation they must reach, and its limits.

The default is the paper's experiment (Sec. IV, Table II). Users define their own formation, for
any N >= 2, in a JSON file::

    {"initial_positions": [[x, y], ...],     # m, N rows
     "offsets": [[x, y], ...],               # m, N rows: desired offset from the centre, Eq. (15)
     "initial_headings": [...],              # rad, optional (default 0)
     "reference": [x_c, y_c, theta_c],       # optional (default [0, 0, 0], PAPER.md §6.6)
     "graph": [[i, j], ...] or "ring",       # optional communication graph (default "ring")
     "safe_distance": 0.6,                   # m, optional (Table II)
     "v_max": 1.0}                           # m/s, optional (Table II)
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from formation_np.consensus import graph_edges

#: Initial positions of robots 1..4 (Sec. IV), m.
PAPER_STARTS = ((-1.83, -1.82), (1.78, 1.80), (-2.01, 2.135), (2.135, 2.135))
#: Desired offsets from the formation centre (Table II), m.
PAPER_OFFSETS = ((1.5, 1.5), (-1.5, 1.5), (1.5, -1.5), (-1.5, -1.5))
_KEYS = {"initial_positions", "offsets", "initial_headings", "reference", "graph",
         "safe_distance", "v_max"}


@dataclass(frozen=True)
class Scenario:
    """A formation task.

    Attributes
    ----------
    initial_positions : (N, 2) m, the off-axle points of the robots at t = 0
    offsets : (N, 2) m, desired offsets f_i from the formation centre (Eq. 15)
    initial_headings : (N,) rad
    reference : (3,) [x_c, y_c, theta_c] of the formation at t = 0 (m, m, rad)
    reference_velocity : (3,) its constant velocity (m/s, m/s, rad/s); zero for the paper
    graph : "ring" | "complete" | "path" | edge list, the communication graph G
    safe_distance : d_i of Eq. (16), m
    v_max : speed limit (17), m/s
    """
    initial_positions: np.ndarray = field(default_factory=lambda: np.array(PAPER_STARTS))
    offsets: np.ndarray = field(default_factory=lambda: np.array(PAPER_OFFSETS))
    initial_headings: np.ndarray | None = None
    reference: np.ndarray = field(default_factory=lambda: np.zeros(3))
    reference_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    graph: object = "ring"
    safe_distance: float = 0.6
    v_max: float = 1.0

    def __post_init__(self):
        p = np.asarray(self.initial_positions, float)
        f = np.asarray(self.offsets, float)
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2:
            raise ValueError(f"initial_positions must be a list of N >= 2 [x, y] pairs, got shape {p.shape}")
        if f.shape != p.shape:
            raise ValueError(f"offsets must have one [x, y] pair per robot ({p.shape[0]}), got shape {f.shape}")
        h = np.zeros(len(p)) if self.initial_headings is None else np.asarray(self.initial_headings, float)
        if h.shape != (len(p),):
            raise ValueError(f"initial_headings must have one angle per robot ({len(p)}), got shape {h.shape}")
        ref = np.asarray(self.reference, float)
        if ref.shape != (3,):
            raise ValueError(f"reference must be [x_c, y_c, theta_c], got shape {ref.shape}")
        vel = np.asarray(self.reference_velocity, float)
        if vel.shape != (3,):
            raise ValueError(f"reference_velocity must be [vx, vy, omega], got shape {vel.shape}")
        arrays = {"initial_positions": p, "offsets": f, "initial_headings": h, "reference": ref,
                  "reference_velocity": vel}
        for name, x in arrays.items():
            if not np.all(np.isfinite(x)):
                raise ValueError(f"{name} must be finite numbers")
        if not (np.isfinite(self.safe_distance) and self.safe_distance > 0):
            raise ValueError(f"safe_distance must be a positive distance in m, got {self.safe_distance}")
        if not (np.isfinite(self.v_max) and self.v_max > 0):
            raise ValueError(f"v_max must be a positive speed in m/s, got {self.v_max}")
        graph_edges(self.graph, len(p))   # validates
        for name, x in arrays.items():
            object.__setattr__(self, name, x)

    @property
    def n_agents(self) -> int:
        return len(self.initial_positions)

    def with_reference(self, reference) -> "Scenario":
        """The same task around another reference [x_c, y_c, theta_c]."""
        return replace(self, reference=np.asarray(reference, float))


def paper_scenario() -> Scenario:
    """The paper's experiment: Sec. IV starts, Table II offsets, centre at the origin, theta_c = 0."""
    return Scenario()


def load_scenario(path) -> Scenario:
    """Read a scenario JSON file (see the module docstring); errors name the offending key."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"scenario file {path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"scenario file {path} is not valid JSON: {e}") from None
    if not isinstance(data, dict):
        raise ValueError(f"scenario file {path} must hold a JSON object with keys {sorted(_KEYS)}")
    unknown = set(data) - _KEYS
    if unknown:
        raise ValueError(f"scenario file {path}: unknown key(s) {sorted(unknown)}; allowed: {sorted(_KEYS)}")
    for key in ("initial_positions", "offsets"):
        if key not in data:
            raise ValueError(f"scenario file {path}: missing key {key!r} (a list of [x, y] pairs)")
    kwargs = {}
    for key, value in data.items():
        if key in ("safe_distance", "v_max"):
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ValueError(f"scenario file {path}: {key!r} must be a number, got {value!r}")
        elif key == "graph":
            if not isinstance(value, (str, list)):
                raise ValueError(f"scenario file {path}: 'graph' must be a name or a list of [i, j] edges")
        else:
            try:
                value = np.asarray(value, float)
            except (TypeError, ValueError):
                raise ValueError(f"scenario file {path}: {key!r} must hold numbers, got {value!r}") from None
        kwargs[key] = value
    try:
        return Scenario(**kwargs)
    except ValueError as e:
        raise ValueError(f"scenario file {path}: {e}") from None


def random_positions(rng: np.random.Generator, B: int, n: int, half_width: float = 2.5,
                     min_separation: float = 0.8, max_tries: int = 1000) -> np.ndarray:
    """B random starts of n robots, uniform in the box [-half_width, half_width]^2 (m), every pair
    at least ``min_separation`` apart (rejection sampling per start). Returns (B, n, 2)."""
    out = np.empty((B, n, 2))
    diag = np.eye(n, dtype=bool)
    for b in range(B):
        for _ in range(max_tries):
            p = rng.uniform(-half_width, half_width, (n, 2))
            dx = p[:, None, 0] - p[None, :, 0]
            dy = p[:, None, 1] - p[None, :, 1]
            d2 = dx * dx + dy * dy
            d2[diag] = np.inf
            if d2.min() >= min_separation ** 2:
                out[b] = p
                break
        else:
            raise ValueError(f"could not place {n} robots {min_separation} m apart in a box of "
                             f"half-width {half_width} m; enlarge the box or lower the separation")
    return out
