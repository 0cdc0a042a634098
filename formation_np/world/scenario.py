"""Scenarios: where the robots start, the formation they must reach, and its limits.

The default is the paper's experiment (Sec. IV, Table II). Users define their own formation, for
any N >= 2, in a JSON file::

    {"initial_positions": [[x, y], ...],     # m, N rows (optional for a formation file, below)
     "offsets": [[x, y], ...],               # m, N rows: desired offset from the centre, Eq. (15)
     "initial_headings": [...],              # rad, optional (default 0)
     "reference": [x_c, y_c, theta_c],       # optional (default [0, 0, 0]; chapters/paper.md, decision 6)
     "graph": [[i, j], ...] or "ring",       # optional communication graph (default "ring")
     "safe_distance": 0.6,                   # m, optional (Table II)
     "v_max": 1.0}                           # m/s, optional (Table II)

A *formation* file (``evaluate --scenario random|hard --formation FILE``,
``load_scenario(path, start_required=False)``) may leave ``initial_positions`` out: random or
hard starts replace the start, and the robots are placed on their targets (Eq. (15) at the
reference) as a stand-in, which is also the start that the hard families "paper_transformed"
and "reference_moved" transform.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from formation_np.world.consensus import desired_positions, graph_edges

#: Initial positions of robots 1..4 (Sec. IV), m.
PAPER_STARTS = ((-1.83, -1.82), (1.78, 1.80), (-2.01, 2.135), (2.135, 2.135))
#: Desired offsets from the formation centre (Table II), m.
PAPER_OFFSETS = ((1.5, 1.5), (-1.5, 1.5), (1.5, -1.5), (-1.5, -1.5))
_KEYS = {"initial_positions", "offsets", "initial_headings", "reference", "graph",
         "safe_distance", "v_max"}
#: Bounds of a scenario (a file outside them is refused, with a message that names the bound):
#: coordinates and offsets within +-MAX_COORD m (10 km: far beyond any formation, and the
#: squares of the distances stay exact in float64); at most MAX_ROBOTS robots; no two robots
#: starting closer than MIN_START_SEPARATION m (they would overlap), no two targets (offsets)
#: closer than the safe distance (the formation itself would be a collision); a scenario file
#: of at most MAX_FILE_BYTES.
MAX_COORD = 1e4
MAX_ROBOTS = 256
MIN_START_SEPARATION = 0.1
MAX_FILE_BYTES = 1 << 20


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
    source : the scenario file it was read from (:func:`load_scenario`), for error messages
        that must name the file (a graph no leader reaches is found only when the world is
        built); None for a scenario made in code. Not compared.
    """
    initial_positions: np.ndarray = field(default_factory=lambda: np.array(PAPER_STARTS))
    offsets: np.ndarray = field(default_factory=lambda: np.array(PAPER_OFFSETS))
    initial_headings: np.ndarray | None = None
    reference: np.ndarray = field(default_factory=lambda: np.zeros(3))
    reference_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    graph: object = "ring"
    safe_distance: float = 0.6
    v_max: float = 1.0
    source: str | None = field(default=None, compare=False)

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
        for name in ("initial_positions", "offsets", "reference", "reference_velocity"):
            if np.abs(arrays[name]).max() > MAX_COORD:
                raise ValueError(f"{name} must lie within +-{MAX_COORD:g} (m, rad), got "
                                 f"{np.abs(arrays[name]).max():.3g}")
        if np.abs(h).max() > MAX_COORD:
            raise ValueError(f"initial_headings must lie within +-{MAX_COORD:g} rad")
        if len(p) > MAX_ROBOTS:
            raise ValueError(f"at most {MAX_ROBOTS} robots (scenario.MAX_ROBOTS), got {len(p)}")
        if not (np.isfinite(self.safe_distance) and 0 < self.safe_distance <= MAX_COORD):
            raise ValueError(f"safe_distance must be a positive distance in m, got {self.safe_distance}")
        if not (np.isfinite(self.v_max) and 0 < self.v_max <= MAX_COORD):
            raise ValueError(f"v_max must be a positive speed in m/s, got {self.v_max}")
        i, j, d = _closest_pair(p)
        if d < MIN_START_SEPARATION:
            raise ValueError(f"initial_positions: robots {i} and {j} start {d:.3g} m apart, closer "
                             f"than {MIN_START_SEPARATION} m (scenario.MIN_START_SEPARATION)")
        i, j, d = _closest_pair(f)
        if d < self.safe_distance:
            raise ValueError(f"offsets: the targets of robots {i} and {j} are {d:.3g} m apart, closer "
                             f"than the safe distance {self.safe_distance} m")
        _check_graph(self.graph, len(p))
        for name, x in arrays.items():
            object.__setattr__(self, name, x)

    @property
    def n_agents(self) -> int:
        return len(self.initial_positions)

    def targets(self) -> np.ndarray:
        """The desired positions at t = 0, Eq. (15) around ``reference``: (N, 2), m."""
        c, s = np.cos(self.reference[2]), np.sin(self.reference[2])
        f = self.offsets
        return self.reference[:2] + np.stack([c * f[:, 0] - s * f[:, 1], s * f[:, 0] + c * f[:, 1]], -1)

    def with_reference(self, reference) -> "Scenario":
        """The same task around another reference [x_c, y_c, theta_c]."""
        return replace(self, reference=np.asarray(reference, float))


def _closest_pair(p: np.ndarray):
    """(i, j, distance) of the two closest points of p (N, 2)."""
    d = np.sqrt(((p[:, None] - p[None]) ** 2).sum(-1)) + np.diag(np.full(len(p), np.inf))
    i, j = np.unravel_index(np.argmin(d), d.shape)
    return int(min(i, j)), int(max(i, j)), float(d[i, j])


def _check_graph(graph, n: int) -> None:
    """A graph name or a list of [i, j] pairs of distinct robot indices in 0..n-1 (integers,
    not bools or floats); ValueError otherwise."""
    if isinstance(graph, str):
        graph_edges(graph, n)
        return
    if not isinstance(graph, (list, tuple, np.ndarray)):
        raise ValueError(f"graph must be a name or a list of [i, j] edges, got {type(graph).__name__}")
    for e in graph:
        if (not isinstance(e, (list, tuple, np.ndarray)) or len(e) != 2
                or not all(isinstance(k, (int, np.integer)) and not isinstance(k, bool) for k in e)):
            raise ValueError(f"graph edges must be pairs [i, j] of robot indices, got {e!r}"[:200])
        if not (0 <= e[0] < n and 0 <= e[1] < n) or e[0] == e[1]:
            raise ValueError(f"graph edge {list(e)!r} must join two different robots in 0..{n - 1}")
    graph_edges(graph, n)


def paper_scenario() -> Scenario:
    """The paper's experiment: Sec. IV starts, Table II offsets, centre at the origin, theta_c = 0."""
    return Scenario()


def load_scenario(path, start_required: bool = True) -> Scenario:
    """Read a scenario JSON file (see the module docstring); errors name the file and the
    offending key. With ``start_required=False`` the file may leave ``initial_positions`` out
    (a formation for random or hard starts): the robots then start on their targets. The file must be a regular file of at most MAX_FILE_BYTES (a FIFO or a
    device is refused without reading it), each key given once (JSON allows a repeated key and
    keeps the last; a scenario refuses it, since one of the two values would be ignored)."""
    path = Path(path)
    try:
        data = json.loads(_read_regular_file(path), object_pairs_hook=_once_each,
                          parse_int=_int_or_digits)
    except _Refused as e:
        raise ValueError(f"scenario file {path}: {e}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"scenario file {path} is not valid JSON: {e}") from None
    except RecursionError:
        raise ValueError(f"scenario file {path} is nested too deeply") from None
    if not isinstance(data, dict):
        raise ValueError(f"scenario file {path} must hold a JSON object with keys {sorted(_KEYS)}")
    unknown = set(data) - _KEYS
    if unknown:
        raise ValueError(f"scenario file {path}: unknown key(s) {sorted(unknown)}; allowed: {sorted(_KEYS)}")
    for key in ("initial_positions", "offsets"):
        if key not in data and (key == "offsets" or start_required):
            optional = ("; it may be left out only for a formation of random or hard starts "
                        "(evaluate --scenario random|hard --formation FILE)") if key == "initial_positions" else ""
            raise ValueError(f"scenario file {path}: missing key {key!r} (a list of [x, y] pairs){optional}")
    kwargs = {}
    for key, value in data.items():
        if key in ("safe_distance", "v_max"):
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ValueError(f"scenario file {path}: {key!r} must be a number, got {value!r}"[:300])
            try:
                value = float(value)
            except OverflowError:
                raise ValueError(f"scenario file {path}: {key!r} is too large") from None
        elif key == "graph":
            if not isinstance(value, (str, list)):
                raise ValueError(f"scenario file {path}: 'graph' must be a name or a list of [i, j] edges")
        else:
            if not _numbers_only(value):
                raise ValueError(f"scenario file {path}: {key!r} must hold numbers (lists of "
                                 f"[x, y] pairs), got {json.dumps(value)[:80]}")
            try:
                value = np.asarray(value, float)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"scenario file {path}: {key!r} must hold numbers, got "
                                 f"{json.dumps(value)[:80]}") from None
        kwargs[key] = value
    try:
        if "initial_positions" not in kwargs:              # a formation only: start on the targets
            kwargs["initial_positions"] = _targets(kwargs)
        return Scenario(**kwargs, source=str(path))
    except (ValueError, TypeError) as e:
        raise ValueError(f"scenario file {path}: {e}") from None


def _targets(kwargs: dict) -> np.ndarray:
    """The desired positions (N, 2) of Eq. (15) of a scenario file's offsets around its
    reference (default [0, 0, 0]), the start of a file without ``initial_positions``."""
    f = np.asarray(kwargs["offsets"], float)
    ref = np.asarray(kwargs.get("reference", np.zeros(3)), float)
    if f.ndim != 2 or f.shape[1:] != (2,) or ref.shape != (3,):
        return f                                # Scenario's own checks name the bad shape
    return desired_positions(np.broadcast_to(ref, (len(f), 3)), f)


class _Refused(ValueError):
    """A scenario file's JSON that parses but cannot be a scenario (the message names the key)."""


class _Digits:
    """An integer literal too long for Python's int (its digit limit, 4300 by default)."""

    def __init__(self, n: int):
        self.n = n


def _int_or_digits(text: str):
    """json's parse_int: the integer, or a _Digits marker that _once_each reports with its key
    (Python's own error would name neither the file nor the key)."""
    try:
        return int(text)
    except ValueError:
        return _Digits(len(text.lstrip("-")))


def _once_each(pairs: list) -> dict:
    """json's object_pairs_hook: the object as a dict, refusing a key given twice or a value
    holding an integer too long to read."""
    out = {}
    for key, value in pairs:
        if key in out:
            raise _Refused(f"key {key!r} is given twice (JSON would silently keep the last); give it once")
        out[key] = value
        stack = [value]
        while stack:                           # lists only: an inner object was checked by its own call
            v = stack.pop()
            if isinstance(v, _Digits):
                raise _Refused(f"{key!r} holds an integer of {v.n} digits, beyond every bound of a "
                               f"scenario (coordinates within +-{MAX_COORD:g} m)")
            if isinstance(v, list):
                stack.extend(v)
    return out


def _read_regular_file(path: Path) -> str:
    """The text of the regular file ``path`` (UTF-8), at most MAX_FILE_BYTES. Opened without
    blocking, so a FIFO or a device is refused, not read (nor waited on)."""
    from formation_np.cli import read_regular_file
    return read_regular_file(path, "scenario file", MAX_FILE_BYTES)


def _numbers_only(x, depth: int = 0) -> bool:
    """x is a number (not a bool, not null) or a list (at most 3 deep) of such."""
    if isinstance(x, bool) or x is None:
        return False
    if isinstance(x, (int, float)):
        return True
    return isinstance(x, list) and depth < 3 and all(_numbers_only(v, depth + 1) for v in x)


#: Expected close pairs of a whole-set draw (``random_positions``) beyond which it is not tried:
#: its chance of success is about exp(-this), so 1000 tries of it would rarely find a start.
WHOLE_SET_CLOSE_PAIRS = 6.0


def start_box(targets: np.ndarray, half_width: float = 2.5, density: float = 0.32) -> float:
    """The half-width w of the box [-w, w]^2 of random starts for a formation, m.

    w = max(half_width, reach + 0.5, sqrt(N / density) / 2): the configured box, wide enough to
    hold every target with 0.5 m to spare (reach = the largest |x| or |y| of ``targets``
    (N, 2), m), and wide enough that its N robots stand at most ``density`` robots per m^2.
    The default density, 0.32 per m^2, is eight robots in the 5 m box: the densest random start
    the shared learner trains on, so a larger team starts no more crowded (N = 64: w = 7.07 m).
    Every random start of the package (training, its validation, ``evaluate --scenario random``,
    the adapters, ``bench``) is drawn in this box; ``EnvConfig.random_half_width`` and
    ``EnvConfig.random_density`` set it (``evaluate --start-box W`` fixes w itself)."""
    t = np.asarray(targets, float)
    if t.ndim != 2 or t.shape[1] != 2 or len(t) < 1:
        raise ValueError(f"targets must have shape (N, 2), got {t.shape}")
    if not density > 0:
        raise ValueError(f"density must be > 0 robots per m^2, got {density}")
    return max(float(half_width), float(np.abs(t).max()) + 0.5, 0.5 * float(np.sqrt(len(t) / density)))


def random_positions(rng: np.random.Generator, B: int, n: int, half_width: float = 2.5,
                     min_separation: float = 0.8, max_tries: int = 1000) -> np.ndarray:
    """B random starts of n robots, uniform in the box [-half_width, half_width]^2 (m), every pair
    at least ``min_separation`` apart. Returns (B, n, 2).

    Each start is drawn whole and redrawn until no pair is too close (rejection sampling: every
    admissible start equally likely). When that has little chance — more than
    ``WHOLE_SET_CLOSE_PAIRS`` close pairs expected in a draw, as for tens of robots — or fails
    ``max_tries`` times, the robots are placed one by one instead, each drawn until it stands
    ``min_separation`` from those placed before it (random sequential adsorption)."""
    out = np.empty((B, n, 2))
    diag = np.eye(n, dtype=bool)
    area = (2.0 * half_width) ** 2
    whole = n * (n - 1) / 2 * np.pi * min_separation ** 2 / area <= WHOLE_SET_CLOSE_PAIRS
    for b in range(B):
        for _ in range(max_tries if whole else 0):
            p = rng.uniform(-half_width, half_width, (n, 2))
            dx = p[:, None, 0] - p[None, :, 0]
            dy = p[:, None, 1] - p[None, :, 1]
            d2 = dx * dx + dy * dy
            d2[diag] = np.inf
            if d2.min() >= min_separation ** 2:
                out[b] = p
                break
        else:
            out[b] = _one_by_one(rng, n, half_width, min_separation, max_tries)
    return out


def _one_by_one(rng: np.random.Generator, n: int, half_width: float, min_separation: float,
                max_tries: int) -> np.ndarray:
    """n robots placed one at a time in the box, each at least ``min_separation`` from the
    robots before it (random sequential adsorption); ValueError if one finds no place."""
    p = np.empty((n, 2))
    for i in range(n):
        for _ in range(max_tries):
            x = rng.uniform(-half_width, half_width, 2)
            d = p[:i] - x
            if i == 0 or (d * d).sum(1).min() >= min_separation ** 2:
                p[i] = x
                break
        else:
            raise ValueError(f"could not place {n} robots {min_separation} m apart in a box of "
                             f"half-width {half_width} m; enlarge the box or lower the separation")
    return p
